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
    assert "] 3/3 100 %" in capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    assert len(results["crops"]) == 3
    for crop in results["crops"]:
        for method in ("depthlight", "mirror"):
            for material in ("diffuse", "matte_silver", "mirror"):
                row = crop["methods"][method][material]
                assert np.isfinite([row["rmse"], row["si_rmse"], row["angular_deg"]]).all()
                assert row["si_rmse"] <= row["rmse"] + 1e-12  # the best scale can only help
    wins = results["summary"]["diffuse_wins"]
    assert set(wins) == {"depthlight", "oracle-fill", "oracle-elevation"} and all(0 <= w <= 1 for w in wins.values())
    assert "below mirror's" in (out / "summary.md").read_text()


def test_a_perfect_outpainter_on_an_unclipped_room_gives_back_the_truth(tmp_path):
    """oracle-fill: where nothing clips, the HDR stage keeps linear values, so the
    photo plus the true LDR panorama is the truth up to 8-bit quantisation."""
    from depthlight_usd.eval.hdri import SIZES, run_crop

    ldr, _ = box_room_panorama(256)
    hdr = acescg_to_rec709(ldr).astype(np.float32)  # 0.03..0.6: after auto exposure the max is 0.51, unclipped
    size = {**SIZES["small"], "pano_px": 256}
    crop = run_crop(tmp_path / "room.exr", hdr, 120.0, 75.0, size, tmp_path,
                    methods=("oracle-fill", "mirror"))["methods"]
    # the true diffuse sphere is about 0.2 here; one 8-bit step of sRGB near 0.2 is about 0.002 and
    # the sphere averages many such steps, so 1e-3 leaves room only for the probes' Monte Carlo noise
    assert crop["oracle-fill"]["diffuse"]["rmse"] < 1e-3
    assert crop["mirror"]["diffuse"]["rmse"] > 10 * crop["oracle-fill"]["diffuse"]["rmse"]


def test_a_configured_panorama_method_is_run_as_configured(tmp_path, panorama):
    """A config whose [panorama] is the mirror fill must reproduce the mirror row exactly."""
    config = tmp_path / "studio.toml"
    config.write_text('[panorama]\nmethod = "mirror"\n')
    out = tmp_path / "report"
    assert main(["eval", "--suite", "hdri", "--panorama", str(panorama), "--config", str(config),
                 "--out", str(out)]) == 0
    for crop in json.loads((out / "results.json").read_text())["crops"]:
        for material, row in crop["methods"]["mirror"].items():
            # the same panorama rendered twice: Mitsuba's threads add up in their own order, so the
            # last bits differ (1e-13 relative measured); a different fill changes the 3rd digit
            assert crop["methods"]["configured"][material] == pytest.approx(row, rel=1e-7)
    bad = tmp_path / "bad.toml"
    bad.write_text('[panorama]\nmethod = "onnx"\nmodel = "missing.onnx"\n')
    assert main(["eval", "--suite", "hdri", "--panorama", str(panorama), "--config", str(bad),
                 "--out", str(tmp_path / "r2")]) == 1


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
