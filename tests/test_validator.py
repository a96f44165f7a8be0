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
