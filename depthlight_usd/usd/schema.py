"""Registration of the codeless ``DepthLightShadowCatcherAPI`` schema.

The plugin lives in the top-level ``schemas/`` folder (installed next to the
``depthlight_usd`` package). :func:`register` runs when ``depthlight_usd`` is
imported, before the first stage opens; tools outside Python (usdview,
Houdini) find it through ``PXR_PLUGINPATH_NAME=<that folder>``.
"""

from __future__ import annotations

from pathlib import Path

from depthlight_usd.errors import SchemaError

SHADOW_CATCHER_API = "DepthLightShadowCatcherAPI"
SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas"


def register() -> None:
    """Register the plugin with ``Plug.Registry`` (idempotent)."""
    from pxr import Plug

    info = SCHEMA_DIR / "plugInfo.json"
    if not info.exists():
        raise SchemaError(f"DepthLight schema plugin missing: {info} (reinstall depthlight-usd)")
    Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
