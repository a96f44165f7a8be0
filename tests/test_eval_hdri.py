"""The real-panorama suite's machinery on a made-up panorama (the CC0 ones in
../shared are used when present), and on a real one when ../shared is there."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthlight_usd.bench.rooms import box_room_panorama
from depthlight_usd.console.main import main
from depthlight_usd.core import image_io
from depthlight_usd.core.colour import acescg_to_rec709
from depthlight_usd.eval.hdri import default_panoramas


@pytest.fixture
def panorama(tmp_path):
    ldr, _ = box_room_panorama(256)
    hdr = acescg_to_rec709(ldr)
    hdr[30:38, 100:110] = 40.0  # a lamp
    return image_io.write_exr(tmp_path / "room.exr", hdr.astype(np.float32), force_float=True)


def test_hdri_suite_on_a_made_up_panorama(tmp_path, panorama, capsys):
    out = tmp_path / "report"
    assert main(["eval", "--suite", "hdri", "--panorama", str(panorama), "--out", str(out)]) == 0
    assert "crop 3/3" in capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    assert len(results["crops"]) == 3
    for crop in results["crops"]:
        for method in ("depthlight", "mirror"):
            for material in ("diffuse", "matte_silver", "mirror"):
                row = crop["methods"][method][material]
                assert np.isfinite([row["rmse"], row["si_rmse"], row["angular_deg"]]).all()
                assert row["si_rmse"] <= row["rmse"] + 1e-12  # the best scale can only help
    assert 0.0 <= results["summary"]["diffuse_wins"] <= 1.0
    assert "below mirror's" in (out / "summary.md").read_text()


@pytest.mark.skipif(not default_panoramas(), reason="../shared/data/hdri is not here")
def test_hdri_suite_on_a_real_panorama(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["eval", "--suite", "hdri", "--panorama", str(default_panoramas()[0]), "--out", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["summary"]["depthlight"]["diffuse"]["si_rmse"] > 0


def test_eval_bad_seeds_and_missing_panorama(tmp_path, capsys):
    assert main(["eval", "--out", str(tmp_path / "r"), "--seeds", "one"]) == 1
    assert "--seeds" in capsys.readouterr().err
    assert main(["eval", "--suite", "hdri", "--panorama", str(tmp_path / "none.hdr"), "--out", str(tmp_path / "r")]) == 1
    assert "not found" in capsys.readouterr().err
