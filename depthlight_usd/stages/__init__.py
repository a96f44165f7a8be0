"""The pipeline's stages, in the order a shot is built.

Each module holds one stage: its ``SPEC`` (see :class:`~depthlight_usd.core.stage.StageSpec`),
its methods' registry where it has a choice, and ``run(shot_dir, ...)`` to
re-run it alone on an existing shot.
"""

from depthlight_usd.stages import (  # noqa: F401  (imported for their SPECs)
    camera,
    catcher,
    depth,
    emitter,
    hdr,
    objects,
    panorama,
    preview,
    shot,
)

from depthlight_usd.comp import stage as _comp_stage  # noqa: E402
from depthlight_usd.render import stage as _render_stage  # noqa: E402

ORDER = ("camera", "panorama", "hdr", "depth", "emitter", "objects", "catcher", "preview", "shot")
#: after the shot, on request (``depthlight run --render --comp``, ``depthlight render``, ``depthlight comp``)
RENDER_ORDER = ("render", "comp")
STAGES = {name: globals()[name].SPEC for name in ORDER}
STAGES.update(render=_render_stage.SPEC, comp=_comp_stage.SPEC)
render = _render_stage
comp = _comp_stage

__all__ = ["ORDER", "RENDER_ORDER", "STAGES", *ORDER, *RENDER_ORDER]
