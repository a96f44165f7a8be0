"""NVIDIA's USD validator (``nvidia_usd_validate``, usd-validation-nvidia) on the
demo shot and its package: no failure, and every warning it still gives is one
docs/usd.md lists with the reason it is accepted.

The validator lives in its own venv (its usd-core must not meet ours):
``make nvval`` creates ``.venv-nvval`` and ``make test`` depends on it.
``DEPTHLIGHT_USD_VALIDATE`` may name another ``nvidia_usd_validate``.
"""

import json
import os
import re
import subprocess
from pathlib import Path

import pytest

from depthlight_usd.usd.package import package_shot
from depthlight_usd.usd.schema import SCHEMA_DIR

ROOT = Path(__file__).resolve().parents[1]
VALIDATOR = Path(os.environ.get("DEPTHLIGHT_USD_VALIDATE", ROOT / ".venv-nvval" / "bin" / "nvidia_usd_validate"))

pytestmark = pytest.mark.skipif(not VALIDATOR.is_file(),
                                reason=f"{VALIDATOR} not installed (run 'make nvval'; 'make test' does)")


def _validate(asset: Path, tmp_path: Path) -> list:
    """Every issue the validator reports: ``(severity, rule, message)``."""
    report = tmp_path / f"{asset.name}.json"
    env = {**os.environ, "PXR_PLUGINPATH_NAME": str(SCHEMA_DIR)}  # so it knows DepthLightShadowCatcherAPI
    done = subprocess.run([str(VALIDATOR), str(asset), "--json-output", str(report)], capture_output=True,
                          text=True, env=env, timeout=300)
    assert report.is_file(), done.stderr[-2000:]
    rules = json.loads(report.read_text())["rules"]
    return [(issue["severity"], rule["rule"]["name"], issue["message"]) for rule in rules for issue in rule["issues"]]


def _accepted_warnings() -> set:
    """The checker names in docs/usd.md's table of accepted validator warnings."""
    text = (ROOT / "docs" / "usd.md").read_text()
    section = text.split("### Accepted validator warnings", 1)[1].split("\n#", 1)[0]
    return set(re.findall(r"^\| `(\w+Checker)` \|", section, flags=re.M))


@pytest.mark.parametrize("packaged", [False, True], ids=["shot.usda", "shot.usdz"])
def test_nvidia_validator_finds_no_failure_and_only_documented_warnings(shot_copy, tmp_path, packaged):
    asset = package_shot(shot_copy) if packaged else shot_copy / "shot.usda"
    issues = _validate(asset, tmp_path)
    failures = [i for i in issues if i[0] != "WARNING"]
    assert failures == []
    accepted = _accepted_warnings()
    assert accepted, "docs/usd.md has no table of accepted validator warnings"
    assert {rule for _severity, rule, _message in issues} <= accepted, issues


def test_the_validator_would_see_a_failure(shot_copy, tmp_path):
    # the check can fail: an untyped prim (the catchers' Looks before issue 14) is a TypeChecker failure
    layer = shot_copy / "layers" / "catcher.usda"
    layer.write_text(layer.read_text().replace('def Scope "Looks"', 'def "Looks"', 1))
    issues = _validate(shot_copy / "shot.usda", tmp_path)
    assert ("FAILURE", "TypeChecker") in {i[:2] for i in issues}


def test_hybrid_emitter_with_far_field_and_sun_passes(tmp_path):
    # the hybrid representation's lights (a DomeLight of the texture, a DistantLight with its transform,
    # normalize, angle and colour space) and an adaptive mesh opened at the far field: no failure and only
    # the documented warnings (tests/test_hybrid.py builds the same room)
    import numpy as np
    from pxr import Usd

    from depthlight_usd.stages import emitter
    from test_hybrid import _room_with_window, _sky_with_sun

    depth_m, radiance, window = _room_with_window(512)
    sky, _toward, _disc = _sky_with_sun(512, sun_az_deg=36.0, sun_el_deg=30.0)  # inside the window
    radiance = np.where(window[..., None], sky, radiance).astype(np.float32)
    mesh, emission, sun, result = emitter.represent(depth_m, radiance, 1.2, 20_000, method="adaptive",
                                                    representation="hybrid", objects_at_m=[(0.0, 0.0, 1.5)])
    assert sun is not None and result["far_share"] > 0
    from render_helpers import make_shot

    shot = make_shot(tmp_path / "hybrid", radiance_acescg=emission, depth_m=depth_m)
    stage = Usd.Stage.Open(str(shot))
    stage.RemovePrim("/World/DepthLight")
    from depthlight_usd.usd.authoring import add_crate_sublayer

    geometry = add_crate_sublayer(stage, tmp_path / "hybrid" / "emitter_geometry.usdc")  # as the stage writes it
    emitter.author_emitter(stage, mesh, "./pano_hdr.exr", geometry_layer=geometry, far_field=True, sun=sun)
    geometry.Save()
    stage.GetRootLayer().Save()
    issues = _validate(shot, tmp_path)
    assert [i for i in issues if i[0] != "WARNING"] == []
    assert {rule for _severity, rule, _message in issues} <= _accepted_warnings(), issues
