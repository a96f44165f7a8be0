"""Plate sequences and the farm (docs/sequences.md): frame patterns and
ranges, camera tracks against poses computed here, the fused panorama
against the panorama the frames were cut from, the object's projection on
every frame against a pinhole of the known pose, and the farm: serial and
Dask runs byte-identical, resumable, a killed worker's frames re-run whole,
the OpenCue job parsed back."""

from __future__ import annotations

import math
import os
import shlex
import shutil
import signal
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import maximum_filter
from scipy.spatial.transform import Rotation

import depthlight_usd
from depthlight_usd.bench.sequence import (
    pan_headings_deg,
    write_csv_track,
    write_pan_plate,
)
from depthlight_usd.console.main import build_parser, main
from depthlight_usd.core import conventions, layout
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.sequence import frames as seqframes
from depthlight_usd.sequence import fusion, tracks

FIRST = 1001
N_FRAMES = 6
FOV_DEG = 60.0
HEIGHT_M = 1.5
PANO_PX = 256
PHOTO_PX = (64, 48)
#: the track's own space: the camera stands at this origin, turned by this heading (anchoring removes both)
TRACK_ORIGIN_M = (2.0, 0.0, -1.0)
TRACK_YAW_DEG = 30.0
#: the sphere the projection test follows (world, metres): at a heading every frame of the pan sees
SPHERE_AT_M = (0.4, 1.0, 2.5)
SPHERE_RADIUS_M = 0.12
#: the animated sphere: x moves by this many metres per frame from its --at
ANIMATED_AT_M = (-0.3, 1.2, 3.0)
ANIMATED_STEP_M = 0.05
RENDER = {"width_px": 48, "spp": 4, "variant": "scalar_rgb", "seed": 0}


def truth_panorama() -> np.ndarray:
    """A smooth room-like HDR panorama (linear Rec.709) with a bright window."""
    u, v = conventions.pixel_centres_uv(PANO_PX, PANO_PX // 2)
    pano = np.stack([0.3 + 0.2 * np.sin(4 * np.pi * u), 0.3 + 0.15 * np.cos(2 * np.pi * v),
                     0.35 + 0.1 * np.sin(2 * np.pi * (u + v))], axis=-1)
    window = (np.abs(u - 0.42) < 0.04) & (np.abs(v - 0.4) < 0.06)
    pano[window] = 6.0
    return pano.astype(np.float32)


def headings_deg() -> list:
    return pan_headings_deg(N_FRAMES, 30.0, PANO_PX)


def write_sphere(path, radius_m, animated_step_m=None):
    """A USD sphere asset; ``animated_step_m``: its translate has one sample
    per frame, x moving by that step (an animated object)."""
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/ball")
    stage.SetDefaultPrim(root.GetPrim())
    body = UsdGeom.Xform.Define(stage, "/ball/Body")
    if animated_step_m is not None:
        op = body.AddTranslateOp()
        for k in range(N_FRAMES):
            op.Set(Gf.Vec3d(animated_step_m * k, 0.0, 0.0), float(FIRST + k))
    sphere = UsdGeom.Sphere.Define(stage, "/ball/Body/Geom")
    sphere.CreateRadiusAttr(float(radius_m))
    sphere.CreateExtentAttr([Gf.Vec3f(-radius_m), Gf.Vec3f(radius_m)])
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def plate(tmp_path_factory) -> dict:
    """A 6-frame pan across :func:`truth_panorama`, its CSV track in a turned
    and shifted track space."""
    folder = tmp_path_factory.mktemp("plate")
    pattern = write_pan_plate(folder / "plate", truth_panorama(), headings_deg(), FOV_DEG, PHOTO_PX, 1.0)
    track = write_csv_track(folder / "track.csv", headings_deg(), FOV_DEG, HEIGHT_M, origin_m=TRACK_ORIGIN_M,
                            yaw_offset_deg=TRACK_YAW_DEG)
    return {"folder": folder, "pattern": pattern, "track": track}


@pytest.fixture(scope="module")
def shot(plate, tmp_path_factory) -> Path:
    """A draft sequence shot of the pan (light fit off: speed) with a still
    and an animated sphere."""
    folder = tmp_path_factory.mktemp("seqshot")
    still = write_sphere(folder / "ball.usda", SPHERE_RADIUS_M)
    moving = write_sphere(folder / "moving.usda", SPHERE_RADIUS_M, ANIMATED_STEP_M)
    out = folder / "shot"
    depthlight_usd.run_shot(plate["pattern"], out=out, camera_height_m=HEIGHT_M, quality="draft",
                            frames=f"{FIRST}-{FIRST + N_FRAMES - 1}", camera_track=str(plate["track"]), frame_step=1,
                            methods={"light": "none"},
                            objects=[depthlight_usd.ObjectSpec(str(still), SPHERE_AT_M, 1.0),
                                     depthlight_usd.ObjectSpec(str(moving), ANIMATED_AT_M, 1.0)],
                            log=lambda *_: None)
    return out


# ------------------------------------------------------------------ frames
def test_frame_ranges_and_patterns():
    assert seqframes.parse_frame_range("1001-1096") == seqframes.FrameRange(1001, 1096)
    assert len(seqframes.parse_frame_range(" 7 ")) == 1
    for bad, said in (("1096-1001", "before the first"), ("a-b", "not a frame range"), ("1001:1096", "FIRST-LAST")):
        with pytest.raises(InvalidParameterError, match=said):
            seqframes.parse_frame_range(bad)
    assert seqframes.frame_path("/p/plate.####.exr", 1001) == Path("/p/plate.1001.exr")
    assert seqframes.frame_path("/p/plate.%04d.exr", 7) == Path("/p/plate.0007.exr")
    assert seqframes.frame_path("/p/plate.##.exr", 1001) == Path("/p/plate.1001.exr")  # never truncated
    assert not seqframes.is_pattern("/p/plate.1001.exr")


# ------------------------------------------------------------------ tracks
def test_chan_reads_nuke_zxy_rotation_and_vertical_fov(tmp_path):
    chan = tmp_path / "cam.chan"
    chan.write_text("1001 1 2 3 10 20 30 40\n1002 1.5 2 3 -5 95 0 40\n")
    track = tracks.read_chan(chan, plate_aspect=1.5)
    for i, (rx, ry, rz) in enumerate(((10, 20, 30), (-5, 95, 0))):
        # Nuke's ZXY order: R = Ry Rx Rz, scipy's intrinsic "YXZ"
        expected = Rotation.from_euler("YXZ", [ry, rx, rz], degrees=True).as_matrix()
        np.testing.assert_allclose(track.rotation[i], expected, atol=1e-12)
    np.testing.assert_allclose(track.position_m[1], (1.5, 2, 3))
    hfov = math.degrees(2 * math.atan(math.tan(math.radians(20)) * 1.5))
    np.testing.assert_allclose(track.fov_x_deg, [hfov, hfov])


def test_csv_focal_length_becomes_fov(tmp_path):
    csv = tmp_path / "cam.csv"
    csv.write_text("frame,tx_m,ty_m,tz_m,rx_deg,ry_deg,rz_deg,focal_mm\n1001,0,1.5,0,0,180,0,18\n")
    track = tracks.read_csv(csv)
    assert track.fov_x_deg[0] == pytest.approx(90.0)  # 36 mm filmback at 18 mm
    np.testing.assert_allclose(track.forward(1001), (0, 0, 1), atol=1e-12)  # ry 180: looks along +Z


def test_usd_track_reads_every_frame(tmp_path):
    from pxr import Gf, Usd, UsdGeom

    path = tmp_path / "track.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)  # a centimetre track
    cam = UsdGeom.Camera.Define(stage, "/shot/cam")
    translate, rotate = cam.AddTranslateOp(), cam.AddRotateYOp()
    for k in range(3):
        translate.Set(Gf.Vec3d(100.0 * k, 150.0, 0.0), 1001.0 + k)
        rotate.Set(180.0 + 10.0 * k, 1001.0 + k)
        cam.GetFocalLengthAttr().Set(1.8 + 0.6 * k, 1001.0 + k)  # tenths of a centimetre: 18 .. 30 mm
    cam.GetHorizontalApertureAttr().Set(3.6)
    stage.GetRootLayer().Save()
    track = tracks.read_track(path)
    assert list(track.frames) == [1001, 1002, 1003]
    for k in range(3):
        np.testing.assert_allclose(track.position_m[k], (1.0 * k, 1.5, 0.0), atol=1e-9)
        heading = math.degrees(math.atan2(*track.forward(1001 + k)[[0, 2]]))
        assert heading == pytest.approx(10.0 * k)
        focal = 18.0 + 6.0 * k
        assert track.fov_x_deg[k] == pytest.approx(math.degrees(2 * math.atan(18.0 / focal)))


def test_anchoring_puts_the_reference_at_the_shot_camera(plate):
    track = tracks.anchor(tracks.read_track(plate["track"]), FIRST, HEIGHT_M)
    np.testing.assert_allclose(track.rotation[0], conventions.camera_rotation(0.0), atol=1e-12)
    for k, heading in enumerate(headings_deg()):
        np.testing.assert_allclose(track.position_m[k], (0.0, HEIGHT_M, 0.0), atol=1e-12)
        expected = (math.sin(math.radians(heading)), 0.0, math.cos(math.radians(heading)))
        np.testing.assert_allclose(track.forward(FIRST + k), expected, atol=1e-12)


BAD_TRACKS = {
    "short": ("frame,tx_m,ty_m,tz_m,rx_deg,ry_deg,rz_deg\n1001,0,1,0,0,180,0\n1002,0,1,0,0,180,0\n",
              "covers frames 1001-1002 (2 frames) but --frames needs 1003..1006"),
    "column": ("frame,tx_m,ty_m,rx_deg,ry_deg,rz_deg\n1001,0,1,0,180,0\n", "missing column(s) tz_m"),
    "value": ("frame,tx_m,ty_m,tz_m,rx_deg,ry_deg,rz_deg\n1001,0,one,0,0,180,0\n", "line 2: a value that is not"),
}


@pytest.mark.parametrize("case", sorted(BAD_TRACKS))
def test_bad_track_is_one_line(plate, tmp_path, capsys, case):
    text, said = BAD_TRACKS[case]
    track = tmp_path / "bad.csv"
    track.write_text(text)
    code = main(["run", plate["pattern"], "--frames", f"{FIRST}-{FIRST + N_FRAMES - 1}", "--camera", str(track),
                 "--camera-height", "1.5", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1 and said in err and str(track) in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, said", [
    (["--frames", "1001-1009"], "frame 1007 of"),
    (["--frames", "1006-1001"], "is before the first"),
    ([], "give its frame range"),
    (["--frames", "1001-1006"], "give its camera track"),
    (["--frames", "1001-1006", "--camera", "CHAN"], "line 1: 3 columns"),
])
def test_bad_sequence_input_is_one_line(plate, tmp_path, capsys, args, said):
    chan = tmp_path / "bad.chan"
    chan.write_text("1001 0 1\n")
    args = [str(chan) if a == "CHAN" else a for a in args]
    if "--frames" in args and "--camera" not in args and said != "give its camera track":
        args += ["--camera", str(plate["track"])]
    code = main(["run", plate["pattern"], *args, "--camera-height", "1.5", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1 and said in err and err.count("\n") == 1 and "Traceback" not in err


# ------------------------------------------------------------------ fusion
def test_median_outvotes_a_disagreeing_view():
    values = np.array([[[1.0, 1.0, 1.0]], [[1.2, 1.2, 1.2]], [[9.0, 9.0, 9.0]]])  # (3 views, 1 texel, rgb)
    seen = np.array([[True], [True], [True]])
    fused, mask = fusion.robust_median(values, seen)
    np.testing.assert_allclose(fused, [[1.2, 1.2, 1.2]])
    fused, mask = fusion.robust_median(values, np.array([[False], [False], [True]]))
    np.testing.assert_allclose(fused, [[9.0, 9.0, 9.0]])  # the only view that saw it
    fused, mask = fusion.robust_median(values, np.zeros((3, 1), bool))
    assert mask.sum() == 0 and fused.sum() == 0
    assert fusion.frames_used(range(1001, 1013), 4, 1003) == [1003, 1007, 1011]


def test_fused_panorama_is_the_panorama_the_frames_came_from(plate):
    """Every texel the fused frames saw holds the true panorama (as the
    frames recorded it), and each view added grows the seen part."""
    from depthlight_usd.core.colour import rec709_to_acescg, srgb_decode, srgb_encode
    from depthlight_usd.pipeline import ShotParams
    from depthlight_usd.stages.panorama import fused_sequence

    truth = rec709_to_acescg(srgb_decode(np.round(srgb_encode(np.clip(truth_panorama(), 0, 1)) * 255) / 255))
    seen_by = {}
    for step in (N_FRAMES, 1):
        sequence = {"pattern": plate["pattern"], "first": FIRST, "last": FIRST + N_FRAMES - 1, "reference": FIRST,
                    "track": str(plate["track"]), "step": step, "fps": 24.0}
        params = ShotParams(input_path=str(seqframes.frame_path(plate["pattern"], FIRST)), camera_height_m=HEIGHT_M,
                            fov_deg=FOV_DEG, input_kind="photo", sequence=sequence)
        pano, mask, used = fused_sequence(params, PANO_PX)
        seen = mask > 0
        # away from the window's edges (where a frame's bilinear sample mixes it with the wall)
        jump = np.abs(truth - np.roll(truth, 1, axis=1)).max(axis=-1) + np.abs(np.diff(truth, axis=0, append=truth[-1:])).max(axis=-1)
        smooth = seen & (maximum_filter(jump, size=7, mode="wrap") < 0.02)
        error = np.abs(pano[smooth] - truth[smooth]).max()
        assert error < 0.03, (step, error)
        seen_by[len(used)] = seen.mean()
    assert seen_by[N_FRAMES] > 1.4 * seen_by[1]  # a 30 degree pan at 60 degrees: 1.5x the columns


# ------------------------------------------------------------------ the shot
def _pinhole_px(point_m, heading_deg, width_px, height_px):
    """Pixel (x right, y down, pixel centres at +0.5) of a world point seen
    by a camera at (0, h, 0) with heading ``heading_deg`` (toward +X),
    level, of horizontal field of view FOV_DEG: the known pose, computed here."""
    a = math.radians(heading_deg)
    forward = np.array([math.sin(a), 0.0, math.cos(a)])
    right = np.array([-math.cos(a), 0.0, math.sin(a)])  # image right is the camera's -X when heading 0
    rel = np.asarray(point_m) - np.array([0.0, HEIGHT_M, 0.0])
    f_px = 0.5 * width_px / math.tan(math.radians(FOV_DEG) / 2)
    return (0.5 * width_px + f_px * (rel @ right) / (rel @ forward),
            0.5 * height_px - f_px * rel[1] / (rel @ forward))


def _world_centre(stage, path, frame):
    from pxr import Usd, UsdGeom

    cache = UsdGeom.BBoxCache(Usd.TimeCode(frame), [UsdGeom.Tokens.default_])
    box = cache.ComputeWorldBound(stage.GetPrimAtPath(path)).ComputeAlignedRange()
    return (np.array(box.GetMin()) + np.array(box.GetMax())) / 2


def test_shot_camera_carries_the_track(shot):
    from pxr import Usd

    from depthlight_usd.usd.scene import describe_camera

    stage = Usd.Stage.Open(str(shot / layout.SHOT))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (FIRST, FIRST + N_FRAMES - 1)
    assert stage.GetTimeCodesPerSecond() == 24.0
    width, height = 64, 48
    for k, heading in enumerate(headings_deg()):
        frame = FIRST + k
        camera = describe_camera(stage, layout.CAMERA_PATH, (width, height), frame)
        assert camera.fov_x_deg == pytest.approx(FOV_DEG)
        assert Path(camera.plate).name == f"plate.{frame}.png"
        for path in ("/World/Objects/ball", "/World/Objects/moving"):
            centre = _world_centre(stage, path, frame)
            ndc = np.append(centre, 1.0) @ camera.world_to_ndc
            x_px = (ndc[0] / ndc[3] + 1) / 2 * width
            y_px = (1 - ndc[1] / ndc[3]) / 2 * height
            expected = _pinhole_px(centre, heading, width, height)
            assert abs(x_px - expected[0]) < 0.5 and abs(y_px - expected[1]) < 0.5, (frame, path)
    moved = _world_centre(stage, "/World/Objects/moving", FIRST + 3) - _world_centre(stage, "/World/Objects/moving",
                                                                                     FIRST)
    np.testing.assert_allclose(moved, (3 * ANIMATED_STEP_M, 0, 0), atol=1e-6)


def _exr_files(shot_dir: Path) -> dict:
    return {str(p.relative_to(shot_dir)): p.read_bytes()
            for p in sorted(list((shot_dir / "render").glob("*.exr")) + list((shot_dir / "comp").glob("*.exr")))}


@pytest.fixture(scope="module")
def serial(shot, tmp_path_factory) -> Path:
    """The shot's frames rendered and composited serially (its own copy)."""
    from depthlight_usd.farm.batch import render_sequence

    out = tmp_path_factory.mktemp("serial") / "shot"
    shutil.copytree(shot, out)
    result = render_sequence(out, render=RENDER, log=lambda *_: None)
    assert result["frames_rendered"] == N_FRAMES
    return out


def test_rendered_object_lands_where_the_track_says(serial):
    """The still sphere's coverage in each frame's mask AOV is centred on
    the pinhole projection of its centre by the known pose (0.5 px)."""
    from depthlight_usd.comp.composite import read_aovs

    for k, heading in enumerate(headings_deg()):
        aovs = read_aovs(serial / layout.frame_relpath(layout.AOVS_FRAMES, FIRST + k))
        height, width = aovs["mask"].shape[:2]
        centre = np.array(SPHERE_AT_M) + (0.0, SPHERE_RADIUS_M, 0.0)  # --at is where its base rests
        expected = _pinhole_px(centre, heading, width, height)
        mask = aovs["mask"][..., 0]
        ys, xs = np.mgrid[:height, :width] + 0.5
        near = (np.abs(xs - expected[0]) < 6) & (np.abs(ys - expected[1]) < 6)  # the still sphere only
        weight = mask * near
        got = ((weight * xs).sum() / weight.sum(), (weight * ys).sum() / weight.sum())
        assert abs(got[0] - expected[0]) < 0.5 and abs(got[1] - expected[1]) < 0.5, (FIRST + k, got, expected)


def test_nuke_script_reads_the_sequences(serial):
    text = (serial / layout.NUKE_SEQUENCE).read_text()
    assert f"first_frame {FIRST}" in text and f"last_frame {FIRST + N_FRAMES - 1}" in text
    assert "render/aovs.####.exr" in text and "plate.####.exr" in text and "comp_nuke.####.exr" in text
    assert text.count(f" first {FIRST}") == 2 and text.count(f" last {FIRST + N_FRAMES - 1}") == 2
    for frame in range(FIRST, FIRST + N_FRAMES):
        assert (serial / layout.frame_relpath(layout.COMP_PLATE_FRAMES, frame)).is_file()


def test_resume_skips_what_is_done(serial, tmp_path):
    from depthlight_usd.farm.batch import render_sequence

    out = tmp_path / "shot"
    shutil.copytree(serial, out)
    assert render_sequence(out, render=RENDER, log=lambda *_: None)["frames_rendered"] == 0
    (out / layout.frame_relpath(layout.COMP_FRAMES, FIRST + 2)).unlink()
    result = render_sequence(out, render=RENDER, log=lambda *_: None)
    redone = [r for r in result["shots"]["shot"]["frames"]]
    assert [(r["frame"], r["rendered"], r["composited"]) for r in redone] == [(FIRST + 2, False, True)]
    assert _exr_files(out) == _exr_files(serial)
    forced = render_sequence(out, (FIRST + 1, FIRST + 1), render=RENDER, force=True, log=lambda *_: None)
    assert forced["frames_rendered"] == 1 and _exr_files(out) == _exr_files(serial)


def test_dask_matches_serial_byte_for_byte(shot, serial, tmp_path):
    from depthlight_usd.farm.batch import dask_client, render_sequence

    out = tmp_path / "shot"
    shutil.copytree(shot, out)
    lines = []
    client = dask_client(None, 2)
    try:
        result = render_sequence(out, render=RENDER, client=client, chunk=2, log=lines.append)
    finally:
        client.close()
    assert result["frames_rendered"] == N_FRAMES
    assert len({r["pid"] for r in result["shots"]["shot"]["frames"]} - {os.getpid()}) >= 1  # not in this process
    assert _exr_files(out) == _exr_files(serial)
    assert any(f"frames {N_FRAMES}/{N_FRAMES} done, 0 left" in line and "ETA" in line for line in lines)


def test_killed_worker_frames_are_rerun_whole(shot, serial, tmp_path):
    """SIGKILL the worker busy with a frame: the batch still finishes, every
    frame is there once and whole (the bytes of the serial run), no partial
    file is left."""
    from depthlight_usd.farm.batch import dask_client, render_sequence

    out = tmp_path / "shot"
    shutil.copytree(shot, out)
    client = dask_client(None, 2)
    done, killed = {}, []

    def run():
        done["result"] = render_sequence(out, render=RENDER, client=client, chunk=1, log=lambda *_: None)

    try:
        thread = threading.Thread(target=run)
        thread.start()
        deadline = time.monotonic() + 60
        while not killed and time.monotonic() < deadline:
            busy = [addr for addr, keys in client.processing().items() if keys]
            if busy and list((out / "render").glob("aovs.*.exr")):
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.05)
        thread.join(timeout=120)
    finally:
        client.close()
    assert killed, "no worker was busy to kill"
    assert "result" in done
    assert _exr_files(out) == _exr_files(serial)
    assert not list((out / "render").glob(".*")) and not list((out / "comp").glob(".*"))


@pytest.mark.parametrize("extra, said", [([], "is not a DepthLight shot"), (["--chunk", "0"], "--chunk must be at least 1"),
                                         (["--workers", "-1"], "--workers must be at least 1")])
def test_frames_of_no_shot_is_one_line(tmp_path, capsys, extra, said):
    assert main(["render", str(tmp_path / "nothing"), "--frames", "1001-1002", *extra]) == 1
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1


def test_a_moving_camera_is_noted(plate, tmp_path):
    """Parallax is what the fusion ignores: a dolly says so, a pan does not."""
    from depthlight_usd.pipeline import ShotParams
    from depthlight_usd.stages.panorama import _sequence_notes

    dolly = tmp_path / "dolly.csv"
    rows = [f"{FIRST + k},{0.1 * k},1.5,0,0,180,0,{FOV_DEG}" for k in range(N_FRAMES)]
    dolly.write_text("frame,tx_m,ty_m,tz_m,rx_deg,ry_deg,rz_deg,hfov_deg\n" + "\n".join(rows) + "\n")
    for track, said in ((plate["track"], None), (dolly, "moves up to 0.50 m")):
        sequence = {"pattern": plate["pattern"], "first": FIRST, "last": FIRST + N_FRAMES - 1, "reference": FIRST,
                    "track": str(track), "step": 1, "fps": 24.0}
        notes = _sequence_notes(ShotParams(input_path=str(seqframes.frame_path(plate["pattern"], FIRST)),
                                           camera_height_m=HEIGHT_M, input_kind="photo", sequence=sequence))
        assert (notes == []) if said is None else (said in notes[0])


# ------------------------------------------------------------------ batch files and OpenCue
def _batch_file(tmp_path, plate, shot_out, assets: Path) -> Path:
    """The two-shot batch: the pan (as the ``shot`` fixture made it) and a still."""
    text = f"""
[defaults]
camera_height_m = {HEIGHT_M}
quality = "draft"

[render]
width_px = 48
spp = 4
variant = "scalar_rgb"

[[shot]]
name = "sh010"
input = "{plate['pattern']}"
frames = "{FIRST}-{FIRST + N_FRAMES - 1}"
camera = "{plate['track']}"
out = "{shot_out}"
methods = {{ light = "none" }}
objects = [{{ path = "{assets / 'ball.usda'}", at = {list(SPHERE_AT_M)} }},
           {{ path = "{assets / 'moving.usda'}", at = {list(ANIMATED_AT_M)} }}]

[[shot]]
name = "still"
input = "{seqframes.frame_path(plate['pattern'], FIRST)}"
fov_deg = {FOV_DEG}
out = "shots/still"
"""
    path = tmp_path / "batch.toml"
    path.write_text(text)
    return path


def test_opencue_job_parses_back(plate, shot, tmp_path, capsys):
    batch = _batch_file(tmp_path, plate, tmp_path / "sh010", shot.parent)
    job_xml = tmp_path / "job.xml"
    assert main(["batch", str(batch), "--export-opencue", str(job_xml), "--user", "wrangler", "--chunk", "3"]) == 0
    text = job_xml.read_text()
    assert '<!DOCTYPE spec PUBLIC "SPI Cue Specification Language"' in text and "cjsl-1.14.dtd" in text
    spec = ET.fromstring(text.split("\n", 2)[2])
    # cjsl-1.14: spec (facility?, dept?, show, shot, user, email?, uid?, job*, depends*)
    assert [c.tag for c in spec] == ["show", "shot", "user", "job", "job", "depends"]
    assert spec.findtext("user") == "wrangler"
    jobs = {j.get("name"): j for j in spec.findall("job")}
    assert set(jobs) == {"depthlight-sh010", "depthlight-still"}
    parser = build_parser()
    layers = {}
    for job in jobs.values():
        assert [c.tag for c in job] == ["maxretries", "layers"]  # the DTD's order
        for layer in job.find("layers"):
            assert [c.tag for c in layer] == ["cmd", "range", "chunk"]
            assert layer.get("type") in ("Render", "Util", "Post")
            layers[layer.get("name")] = layer
    assert set(layers) == {"sh010_estimate", "sh010_frames", "still_estimate"}
    frames = layers["sh010_frames"]
    assert frames.get("type") == "Render" and frames.findtext("range") == f"{FIRST}-{FIRST + N_FRAMES - 1}"
    assert frames.findtext("chunk") == "3" and layers["sh010_estimate"].findtext("range") == "1"
    # every command is one the depthlight parser takes (RQD fills in the chunk's frames)
    for layer in layers.values():
        argv = shlex.split(layer.findtext("cmd").replace("#FRAME_START#", "1001").replace("#FRAME_END#", "1003"))
        assert argv[0] == "depthlight"
        args = parser.parse_args(argv[1:])
        if layer.get("name") == "sh010_frames":
            assert (args.command, args.frames, args.no_shot_lock, args.spp) == ("render", "1001-1003", True, 4)
        if layer.get("name") == "sh010_estimate":
            assert args.command == "run" and args.frames == f"{FIRST}-{FIRST + N_FRAMES - 1}"
            assert args.camera_track == str(plate["track"]) and args.light_method == "none"
            assert [o["path"] for o in args.objects] == [str(shot.parent / "ball.usda"), str(shot.parent / "moving.usda")]
            assert tuple(args.objects[0]["at_m"]) == SPHERE_AT_M
        if layer.get("name") == "still_estimate":
            assert args.render and args.comp and args.out == str(tmp_path / "shots" / "still")
    depend = spec.find("depends/depend")
    assert depend.get("type") == "LAYER_ON_LAYER"
    assert [(c.tag, c.text) for c in depend] == [("depjob", "depthlight-sh010"), ("deplayer", "sh010_frames"),
                                                 ("onjob", "depthlight-sh010"), ("onlayer", "sh010_estimate")]


def test_batch_resumes_an_estimated_shot(plate, shot, tmp_path, capsys):
    """A batch over the shot already estimated runs no stage, renders its
    frames (serially here) and writes the Nuke script."""
    out = tmp_path / "sh010"
    shutil.copytree(shot, out)
    batch = _batch_file(tmp_path, plate, out, shot.parent)
    text = batch.read_text().split("[[shot]]")
    batch.write_text(text[0] + "[[shot]]" + text[1])  # the sequence shot only
    assert main(["batch", str(batch), "--workers", "0", "--chunk", "3"]) == 0
    printed = capsys.readouterr().out
    assert "sh010: stages run: none; frames rendered: 6" in printed
    assert f"[batch] frames {N_FRAMES}/{N_FRAMES} done" in printed
    assert (out / layout.NUKE_SEQUENCE).is_file()


@pytest.mark.parametrize("text, said", [
    ("[[shot]]\ninput = 'a.png'\n", "missing out"),
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nframez = '1-2'\n", "unknown key(s) framez"),
    ("[[shot]\n", "is not valid TOML"),
    ("[defaults]\nquality = 'draft'\n", "has no [[shot]] table"),
    # every key of an object table is checked: these were internal errors (KeyError, ValueError) or,
    # for floating = 'no', a floating object
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nobjects = [{ at = [0, 0, 2] }]\n", "object 1: path must be"),
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nobjects = [{ path = 'b.ply', scale = 'big' }]\n", "scale must be"),
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nobjects = [{ path = 'b.ply', floating = 'no' }]\n", "floating must be"),
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nobjects = [{ path = 'b.ply', at = [1, 2] }]\n", "at must be"),
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nobjects = ['b.ply']\n", "must be a table"),
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nobjects = [{ path = 'b.ply', colour = 1 }]\n", "unknown key(s) colour"),
    ("[[shot]]\ninput = 'a.png'\nout = 'x'\nobjects = 3\n", "objects must be a list"),
])
def test_bad_batch_file_is_one_line(tmp_path, capsys, text, said):
    batch = tmp_path / "b.toml"
    batch.write_text(text)
    assert main(["batch", str(batch), "--workers", "0"]) == 1
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1 and "Traceback" not in err
