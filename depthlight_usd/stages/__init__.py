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

ORDER = ("camera", "panorama", "hdr", "depth", "emitter", "objects", "catcher", "preview", "shot")
STAGES = {name: globals()[name].SPEC for name in ORDER}

__all__ = ["ORDER", "STAGES", *ORDER]
