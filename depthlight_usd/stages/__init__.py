"""The estimation stages, in the order a shot is built.

Each module holds one stage: its ``SPEC`` (see
:class:`~depthlight_usd.framework.stage.StageSpec`) and its methods' registry
where it has a choice. No stage module imports another: what they share
(paths, stage order, AOV names) is in :mod:`depthlight_usd.core.layout`.
Re-run one alone with :func:`depthlight_usd.run_stage`.
"""

from depthlight_usd.core.layout import ORDER
from depthlight_usd.stages import (
    camera,
    catcher,
    depth,
    emitter,
    hdr,
    light,
    objects,
    panorama,
    preview,
    shot,
)

#: stage name -> StageSpec of the estimation stages
SPECS = {module.SPEC.name: module.SPEC
         for module in (camera, panorama, hdr, depth, light, emitter, objects, catcher, preview, shot)}
assert tuple(SPECS) == ORDER, "stage modules and core.layout.ORDER disagree"

__all__ = ["ORDER", "SPECS", *ORDER]
