"""DepthLight-USD: one photo in, a USD shot out whose emissive mesh lights
virtual objects and catches their shadows.

Python API (mirrors the CLI)::

    import depthlight_usd
    depthlight_usd.run_shot("photo.jpg", out="shots/x", fov_deg=90, camera_height_m=1.2)
    depthlight_usd.run_stage("depth", "shots/x", method="room-prior")

Importing the package registers the ``DepthLightShadowCatcherAPI`` schema
plugin with USD (before any stage is opened).
"""

from depthlight_usd.usd import schema as _schema
from depthlight_usd.version import __version__

_schema.register()

from depthlight_usd import stages  # noqa: E402
from depthlight_usd.pipeline import ObjectSpec, ShotParams, run_shot, run_stage  # noqa: E402

__all__ = ["ObjectSpec", "ShotParams", "run_shot", "run_stage", "stages", "__version__"]
