"""The synthetic-room suite end to end (small size): truth renders, the three
methods, the report; and the paper's claim in its weakest form, asserted:
on the averaged suite the emissive mesh beats the same panorama at infinity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from depthlight_usd.console.main import main
from depthlight_usd.core import layout
from depthlight_usd.core.records import read_layer_record
from depthlight_usd.eval import scenes
from depthlight_usd.render.variant import choose_variant


def test_rooms_render_plate_panorama_and_depth():
    r = scenes.room(3)
    shapes = scenes.room_shapes(r)
    frame = scenes.Frame.level(r.camera_height_m)
    pano, distance = scenes.render_panorama(shapes, frame, 64, 4)
    assert pano.shape == (32, 64, 3) and np.isfinite(pano).all()
    # straight down the floor is the camera height away; straight up the ceiling
    assert distance[-1].mean() == pytest.approx(r.camera_height_m, rel=0.02)
    assert distance[0].mean() == pytest.approx(r.height_m - r.camera_height_m, rel=0.02)
    plate = scenes.phone_ldr(scenes.render_view(shapes, frame, 80.0, (40, 30), 8), 1.0)
    assert plate.min() >= 0 and plate.max() <= 1 and np.allclose(plate * 255, np.round(plate * 255))


@pytest.mark.skipif(choose_variant(log=lambda *_: None) != "llvm_ad_rgb", reason="the suite needs llvm_ad_rgb")
def test_small_suite_report_and_direction(tmp_path, capsys):
    out = tmp_path / "report"
    config = tmp_path / "studio.toml"
    config.write_text("[hdr]\nlight_gain = 40.0\n")  # a studio's own choice, run as one more method
    assert main(["eval", "--suite", "scenes", "--out", str(out), "--seeds", "1", "--config", str(config)]) == 0
    assert "] 2/2 100 %" in capsys.readouterr().out  # progress
    results = json.loads((out / "results.json").read_text())
    assert len(results["cases"]) == 2
    for case in results["cases"]:
        assert case["object_px"] > 20 and set(case["methods"]) == {"depthlight", "hdri-infinite", "mirror",
                                                                    "depthlight-oracle", "hdri-infinite-oracle",
                                                                    "configured"}
        assert (out / "cases" / f"room1_diffuse-sphere_{case['position']}" / "contact.png").is_file()
        assert case["world"] == "room1"
    summary = results["summary"]
    # measured on this room: 0.080 / 0.107 far, 0.107 / 0.127 near (ratio ~0.8); with the true
    # panorama and depth 0.013 / 0.136 and 0.046 / 0.144: the gap is the representation's
    assert summary["depthlight"]["objects_rmse"]["mean"] < summary["hdri-infinite"]["objects_rmse"]["mean"]
    assert summary["oracle_objects_rmse_ratio_vs_hdri_infinite"] < 0.5
    assert "depthlight / hdri-infinite object RMSE" in (out / "summary.md").read_text()
    # the suite's default emitter is the hybrid (issue 15): every depthlight shot models it
    assert results["emitter"] == "hybrid" and "Emitter: hybrid" in (out / "summary.md").read_text()
    for folder in ("shot", "oracle", "mirror", "configured", "preset_draft"):
        record = read_layer_record(out / "cases" / "room1_diffuse-sphere_near" / folder / layout.EMITTER_LAYER)
        assert (record["method"], record["result"]["representation"]) == ("adaptive", "hybrid"), folder


SHARED_SCENES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scenes"


@pytest.mark.skipif(not (SHARED_SCENES / "cornell-box").is_dir(), reason="../shared/data/scenes is not here")
def test_a_mitsuba_xml_scene_by_path(tmp_path):
    """The Cornell box (camera outside the box, 19.5 degrees): levelled camera,
    floor found in view, the object inserted into the true scene."""
    from depthlight_usd.eval import worlds

    world = worlds.from_xml(SHARED_SCENES / "cornell-box")
    assert world.frame.camera_height_m == pytest.approx(1.0, abs=0.01) and world.aspect == 1.0
    assert main(["eval", "--scene", str(SHARED_SCENES / "cornell-box"), "--out", str(tmp_path / "r")]) == 0
    results = json.loads((tmp_path / "r" / "results.json").read_text())
    assert results["cases"] and all(c["world"] == "cornell-box" and c["object_px"] > 0 for c in results["cases"])


def test_the_truth_with_objects_shares_the_plates_noise(monkeypatch):
    """The true shadow is a ratio of two renders: ``render_view_like`` repeats the second until it shares
    the first's random numbers (Mitsuba here sometimes gives one seed other numbers), so away from what
    was added the ratio is exactly 1, not noise."""
    world = scenes.room(4)
    shapes, frame = scenes.room_shapes(world), scenes.Frame.level(world.camera_height_m)
    plate = scenes.render_view(shapes, frame, 80.0, (80, 60), 16, seed=4)
    probe = {"probe": {"type": "sphere", "center": [0.8, 0.15, 2.8], "radius": 0.15, "bsdf": {"type": "diffuse"}}}
    image, tries = scenes.render_view_like({**shapes, **probe}, frame, 80.0, (80, 60), 16, plate, seed=4)
    def median_rel(a):
        return float(np.median(np.abs(a - plate).mean(axis=-1) / np.maximum(plate.mean(axis=-1), 1e-6)))

    assert median_rel(image) < scenes.SAME_STREAM_REL and tries <= scenes.SAME_STREAM_TRIES
    # a render with other numbers is told apart and rendered again
    other = scenes.render_view(shapes, frame, 80.0, (80, 60), 16, seed=5)
    assert median_rel(other) > 3 * scenes.SAME_STREAM_REL
    calls = iter([other, plate])
    monkeypatch.setattr(scenes, "render_view", lambda *a, **k: next(calls))
    image, tries = scenes.render_view_like(shapes, frame, 80.0, (80, 60), 16, plate, seed=4)
    assert tries == 2 and np.array_equal(image, plate)
