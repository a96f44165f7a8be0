"""Learned backends through onnxruntime, with tiny ONNX graphs built here
(tests/onnx_models.py) whose outputs are known functions of their inputs."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("onnx")

import onnx_models as om  # noqa: E402

from depthlight_usd.bench.rooms import box_room_distance, box_room_panorama  # noqa: E402
from depthlight_usd.core import conventions  # noqa: E402
from depthlight_usd.core.colour import acescg_to_rec709, rec709_to_acescg, srgb_encode  # noqa: E402
from depthlight_usd.errors import ModelError  # noqa: E402
from depthlight_usd.models import depth, hdr, inpaint, runtime  # noqa: E402
from depthlight_usd.models.command import run_outpainter  # noqa: E402

CAMERA_HEIGHT_M = 1.5


@pytest.fixture
def box_room():
    """A panorama whose red channel (sRGB) is 1/r of a box room and whose green
    is a pattern (the test model's per-tile shift); its true distance r."""
    return box_room_panorama(512, CAMERA_HEIGHT_M)


def _load(path, stage="depth"):
    return runtime.load_model(path, stage, "onnx")


# --------------------------------------------------------------- runtime
def test_sessions_are_created_once_and_cpu_is_always_there(tmp_path):
    path = om.depth_model(tmp_path / "d.onnx")
    first, second = _load(path), _load(path)
    assert first.session is second.session
    assert first.providers[-1] == "CPUExecutionProvider"
    assert runtime.providers()[-1] == "CPUExecutionProvider"
    assert runtime.cpu_threads() >= 1


@pytest.mark.parametrize("make, problem", [
    (lambda p: p / "missing.onnx", "model file not found"),
    (lambda p: (p / "text.onnx").write_text("not a model") and p / "text.onnx", "not a valid ONNX model"),
])
def test_unusable_model_files(tmp_path, make, problem):
    with pytest.raises(ModelError) as err:
        _load(make(tmp_path))
    message = str(err.value)
    assert message.startswith("depth onnx: ") and problem in message and "\n" not in message
    assert "--depth-model" in message


def test_no_model_given_names_the_flag():
    with pytest.raises(ModelError, match=r"hdr onnx: no model file given \(give --hdr-model PATH"):
        runtime.load_model(None, "hdr", "onnx")


def test_wrong_input_rank_and_channels(tmp_path, box_room):
    pano, _ = box_room
    with pytest.raises(ModelError, match=r"expected 1x3xHxW"):
        depth.panorama_distance(pano, CAMERA_HEIGHT_M, _load(om.rank3_input_model(tmp_path / "r3.onnx")))
    with pytest.raises(ModelError, match=r"has 1 channels, expected 3"):
        depth.panorama_distance(pano, CAMERA_HEIGHT_M, _load(om.one_channel_model(tmp_path / "grey.onnx")))


def test_nan_output_is_refused(tmp_path, box_room):
    pano, _ = box_room
    with pytest.raises(ModelError, match=r"NaN/Inf values"):
        depth.panorama_distance(pano, CAMERA_HEIGHT_M, _load(om.depth_model(tmp_path / "nan.onnx", nan=True)))


# ----------------------------------------------------------------- depth
@pytest.mark.parametrize("tiles", ["cube", "dense"])
def test_tiles_recover_the_metric_distance_of_a_box_room(tmp_path, box_room, tiles):
    """disparity = 2 R + 0.7 mean(G): each tile is off by its own shift; after
    alignment and the floor prior the box room's distance comes back."""
    pano, truth = box_room
    model = _load(om.depth_model(tmp_path / "d.onnx"))
    est = depth.panorama_distance(pano, CAMERA_HEIGHT_M, model, tiles=tiles, input_size_px=126)
    rel = np.abs(est / truth - 1)
    # measured: median 2e-5, 99th percentile 0.3 %, max 1.6 % (at the room's corner edges, where
    # 1/r has a kink the bilinear tile sampling rounds off)
    assert np.median(rel) < 1e-3
    assert np.percentile(rel, 99) < 0.01
    assert rel.max() < 0.05
    # no seam: the step across u = 0/1 is no larger than steps between neighbouring columns
    seam = np.abs(est[:, 0] - est[:, -1])
    inner = np.abs(np.diff(est, axis=1))
    assert seam.max() <= np.percentile(inner, 99) + 1e-6
    # the poles are as right as the rest (one ring of pixels round each pole)
    assert rel[[0, -1]].max() < 0.01
    # no step where a tile ends: across any tile's border, neighbouring pixels differ from
    # the true distance's own step no more than anywhere else (the largest such excess is at
    # the room's corner edges, ~1 %, wherever tiles are)
    height, width = est.shape
    u, v = conventions.pixel_centres_uv(width, height)
    dirs = conventions.uv_to_direction(u, v).reshape(-1, 3)
    fov = depth.LAYOUT_FOV_DEG[tiles]
    crossing = np.zeros((height, width - 1), bool)
    for rotation in depth.tile_rotations(tiles):
        inside = depth.project_to_tile(dirs, rotation, fov)[2].reshape(height, width)
        crossing |= inside[:, 1:] != inside[:, :-1]
    assert crossing.sum() > 100
    excess = np.abs(np.diff(est, axis=1) - np.diff(truth, axis=1)) / truth[:, 1:]
    print("largest excess step: across tile borders", excess[crossing].max(), "elsewhere", excess[~crossing].max())
    assert excess[crossing].max() <= excess[~crossing].max()
    assert np.percentile(excess[crossing], 99) < 0.005  # measured 0.2-0.3 %


def test_alignment_undoes_random_scales_and_shifts():
    """Tiles that see D(w) through s_k D + t_k come back to one affine copy of D."""
    rng = np.random.default_rng(4)
    width = 256
    u, v = conventions.pixel_centres_uv(width, width // 2)
    dirs = conventions.uv_to_direction(u, v).reshape(-1, 3)
    truth = 1.0 / box_room_distance(dirs)
    rotations = depth.tile_rotations("cube")
    values, weights = np.zeros((6, dirs.shape[0])), np.zeros((6, dirs.shape[0]))
    for k, rotation in enumerate(rotations):
        x, y, inside = depth.project_to_tile(dirs, rotation, 110.0)
        s, t = rng.uniform(0.5, 2.0), rng.uniform(-1.0, 1.0)
        values[k, inside] = s * truth[inside] + t
        weights[k, inside] = ((1 - x[inside] ** 2) * (1 - y[inside] ** 2)) ** 2
    scales, shifts = depth.align_tiles(values, weights)
    aligned = scales[:, None] * values + shifts[:, None]
    blended = (weights * aligned).sum(0) / weights.sum(0)
    a, b = np.polyfit(truth, blended, 1)
    # exact data: the only error left is the weak pull towards s = 1, t = 0 (weight 1e-3)
    assert np.abs(a * truth + b - blended).max() < 1e-3 * np.ptp(blended)


def test_output_shapes_names_and_sizes(tmp_path, box_room):
    pano, truth = box_room
    rank4 = _load(om.depth_model(tmp_path / "r4.onnx", output_rank=4, input_name="image", output_name="depth"))
    fixed = _load(om.depth_model(tmp_path / "fixed.onnx", size=140))
    for model in (rank4, fixed):
        est = depth.panorama_distance(pano, CAMERA_HEIGHT_M, model, input_size_px=126)
        assert np.median(np.abs(est / truth - 1)) < 1e-3
    assert depth.model_input_size(rank4, (None, None), 500) == 504  # nearest multiple of 14
    assert depth.model_input_size(fixed, (140, 140), 500) == 140    # a fixed model keeps its size


def test_depth_that_is_not_disparity_is_refused(tmp_path, box_room):
    pano, _ = box_room
    inverted = _load(om.depth_model(tmp_path / "inv.onnx", gain=-2.0))
    with pytest.raises(ModelError, match="does not grow towards the floor"):
        depth.panorama_distance(pano, CAMERA_HEIGHT_M, inverted)


# ------------------------------------------------------------------- hdr
def test_hdr_rescaled_to_the_unsaturated_input_and_bright_pixels_boosted(tmp_path):
    rng = np.random.default_rng(1)
    linear = rng.uniform(0.05, 0.8, (64, 128, 3)).astype(np.float32)
    linear[10:14, 20:26] = 1.0  # a clipped window
    pano = rec709_to_acescg(linear).astype(np.float32)
    model = _load(om.hdr_model(tmp_path / "h.onnx", metadata={"input_encoding": "linear"}), "hdr")
    radiance, notes = hdr.ldr_to_hdr(pano, model)
    out = acescg_to_rec709(radiance)
    unsaturated = linear.max(axis=-1) < 0.9
    # the model halves everything: the rescale must undo it exactly (linear input declared)
    assert np.allclose(out[unsaturated], linear[unsaturated], rtol=1e-4, atol=1e-5)
    assert out[10:14, 20:26].min() > 4.0  # 1 + 8 boost: the window is HDR now
    assert "linear (model metadata)" in notes[0]


def test_hdr_input_encoding_option_beats_metadata_and_fixed_sizes_work(tmp_path):
    model = _load(om.hdr_model(tmp_path / "h.onnx", metadata={"input_encoding": "linear"}), "hdr")
    assert hdr.input_encoding(model, "srgb") == ("srgb", "option")
    plain = _load(om.hdr_model(tmp_path / "plain.onnx"), "hdr")
    assert hdr.input_encoding(plain, None) == ("srgb", "default")
    with pytest.raises(ModelError, match="not one of srgb, linear"):
        hdr.input_encoding(plain, "log")
    pano = rec709_to_acescg(np.full((32, 64, 3), 0.3, np.float32)).astype(np.float32)
    radiance, notes = hdr.ldr_to_hdr(pano, plain)  # srgb in, model output in srgb units: rescaled anyway
    assert np.allclose(acescg_to_rec709(radiance), 0.3, rtol=1e-3)
    assert "srgb (default)" in notes[0]


# ------------------------------------------------------------- panorama
def _half_seen(width=128):
    rng = np.random.default_rng(2)
    linear = rng.uniform(0.1, 0.6, (width // 2, width, 3)).astype(np.float32)
    mask = np.zeros((width // 2, width), np.float32)
    mask[:, width // 4: width // 2] = 1.0  # the photo covers a quarter turn
    return rec709_to_acescg(linear).astype(np.float32) * mask[:, :, None], mask


@pytest.mark.parametrize("blur_px, size", [(0, None), (3, None), (0, 32)])
def test_inpainting_keeps_the_photo_and_the_seam(tmp_path, blur_px, size):
    seen, mask = _half_seen()
    model = _load(om.inpaint_model(tmp_path / "i.onnx", blur_px=blur_px, size=size), "panorama")
    filled = inpaint.inpaint_panorama(seen, mask, model)
    assert np.array_equal(filled[mask > 0], seen[mask > 0])  # seen pixels are the photo, bit for bit
    unseen = filled[mask <= 0]
    assert np.isfinite(unseen).all() and unseen.min() > 0
    seam = np.abs(filled[:, 0] - filled[:, -1]).max()
    inner = np.abs(np.diff(filled[:, 70:120], axis=1)).max()  # steps inside the filled part, away from the photo
    assert seam <= inner + 1e-6


def test_inpainting_model_with_wrong_inputs(tmp_path):
    seen, mask = _half_seen()
    with pytest.raises(ModelError, match="panorama onnx: model has 1 inputs, expected 2"):
        inpaint.inpaint_panorama(seen, mask, _load(om.depth_model(tmp_path / "d.onnx"), "panorama"))


OUTPAINTER = """
import sys
import numpy as np
import OpenImageIO as oiio
args = dict(zip(sys.argv[1::2], sys.argv[2::2]))
mode = args.get("--mode", "mean")
if mode == "fail":
    print("CUDA out of memory", file=sys.stderr); sys.exit(3)
if mode == "sleep":
    import time; time.sleep(30)
if float(args["--fov"]) != 75.0:
    sys.exit(9)
img = oiio.ImageInput.open(args["--in"]).read_image(oiio.FLOAT)
hole = oiio.ImageInput.open(args["--mask"]).read_image(oiio.FLOAT)[..., 0] > 0.5
out = img.copy()
out[hole] = img[~hole].mean(axis=0)
if mode == "small":
    out = out[:, :-2]
if mode == "nan":
    out[0, 0, 0] = np.nan
spec = oiio.ImageSpec(out.shape[1], out.shape[0], 3, oiio.FLOAT)
# float EXR content (NaN survives) at the path given, whatever its extension says
o = oiio.ImageOutput.create("exr"); o.open(args["--out"], spec); o.write_image(out); o.close()
"""


@pytest.fixture
def outpainter(tmp_path):
    script = tmp_path / "outpaint.py"
    script.write_text(OUTPAINTER)
    return lambda mode="mean": [sys.executable, str(script), "--in", "{input}", "--mask", "{mask}", "--out",
                                "{output}", "--fov", "{fov}", "--mode", mode]


def test_command_outpainter_fills_the_unseen_part(outpainter):
    seen, mask = _half_seen()
    filled = run_outpainter(seen, mask, 75.0, outpainter())
    assert np.array_equal(filled[mask > 0], seen[mask > 0])
    # the mean of the seen sRGB pixels, through 8-bit PNG: within 1/255 in sRGB, ~1 % in linear
    assert np.ptp(filled[mask <= 0], axis=0).max() < 1e-6
    fill_srgb = srgb_encode(acescg_to_rec709(filled[mask <= 0]))
    seen_srgb_mean = srgb_encode(acescg_to_rec709(seen[mask > 0])).mean(axis=0)
    assert np.abs(fill_srgb - seen_srgb_mean).max() <= 1 / 255
    assert np.isfinite(filled).all()


@pytest.mark.parametrize("mode, problem", [
    ("fail", "exited with status 3: CUDA out of memory"),
    ("small", "its output is 126x64, the input 128x64"),
    ("nan", "NaN/Inf values"),
])
def test_command_failures_are_one_clear_line(outpainter, mode, problem):
    seen, mask = _half_seen()
    with pytest.raises(ModelError) as err:
        run_outpainter(seen, mask, 75.0, outpainter(mode))
    assert str(err.value).startswith("panorama command: ") and problem in str(err.value)


def test_command_timeout_and_missing_program(outpainter):
    seen, mask = _half_seen()
    with pytest.raises(ModelError, match="did not finish within 1 s"):
        run_outpainter(seen, mask, 75.0, outpainter("sleep"), timeout_s=1)
    with pytest.raises(ModelError, match="program not found: /no/such/outpainter"):
        run_outpainter(seen, mask, 75.0, "/no/such/outpainter {input} {output}")
    with pytest.raises(ModelError, match=r"no \{output\} placeholder"):
        run_outpainter(seen, mask, 75.0, ["true", "{input}"])
