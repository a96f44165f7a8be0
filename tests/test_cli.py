"""The CLI: help, methods, and every bad input giving one line and exit 1
with the inputs untouched and no half-written shot."""

import hashlib

import numpy as np
import pytest
from helpers import SAMPLES, synthetic_photo, write_photo

from depthlight_usd.console.main import main


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_help_and_methods(capsys):
    assert main(["--help"]) == 0
    assert "run" in capsys.readouterr().out
    assert main(["run", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--camera-height" in out and "--fov" in out
    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    for name in ("classical", "mirror", "itm", "room-prior", "file"):
        assert name in out


def _run(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


@pytest.fixture
def photo(tmp_path):
    return write_photo(tmp_path / "photo.png", synthetic_photo())


def _cases(tmp_path, photo):
    from depthlight_usd.core import image_io

    not_image = tmp_path / "notes.txt"
    not_image.write_text("hello")
    a_file = tmp_path / "taken"
    a_file.write_text("x")
    wide = tmp_path / "wide.exr"
    image_io.write_exr(wide, np.full((100, 300, 3), 0.5, np.float32))   # 3:1, radiance
    pano_png = write_photo(tmp_path / "pano.png", np.full((128, 256, 3), 0.5))
    pano_exr = tmp_path / "pano.exr"
    image_io.write_exr(pano_exr, np.full((128, 256, 3), 0.5, np.float32))
    depth = tmp_path / "depth.exr"
    image_io.write_exr(depth, np.full((64, 100), 3.0, np.float32))    # not 2:1
    return {
        "missing input": ([str(tmp_path / "nope.jpg"), "--camera-height", "1.2"], "not found"),
        "not an image": ([str(not_image), "--camera-height", "1.2"], "cannot be read"),
        "fov too big": ([str(photo), "--camera-height", "1.2", "--fov", "180"], "--fov"),
        "fov zero": ([str(photo), "--camera-height", "1.2", "--fov", "0"], "--fov"),
        "negative height": ([str(photo), "--camera-height", "-1"], "--camera-height"),
        "tilt out of range": ([str(photo), "--camera-height", "1.2", "--tilt", "95"], "--tilt"),
        "missing object": ([str(photo), "--camera-height", "1.2", "--object", str(tmp_path / "no.ply")], "object"),
        "unknown method": ([str(photo), "--camera-height", "1.2", "--depth-method", "magic"], "known methods"),
        "output is a file": ([str(photo), "--camera-height", "1.2"], "is a file", a_file),
        # a panorama input is 2:1, an HDR one radiance, an LDR one display values; a depth file is 2:1
        "photo as pano-ldr": ([str(photo), "--camera-height", "1.2", "--input-kind", "pano-ldr"], "is 2:1"),
        "3:1 pano-hdr": ([str(wide), "--camera-height", "1.2", "--input-kind", "pano-hdr"], "is 2:1"),
        "png as pano-hdr": ([str(pano_png), "--camera-height", "1.2", "--input-kind", "pano-hdr"], "8/16-bit"),
        "exr as pano-ldr": ([str(pano_exr), "--camera-height", "1.2", "--input-kind", "pano-ldr"],
                            "--input-kind pano-hdr"),
        "depth not 2:1": ([str(photo), "--camera-height", "1.2", "--depth-file", str(depth)], "is 2:1"),
        "NaN option": ([str(photo), "--camera-height", "1.2", "--set", "hdr.size_exponent=NaN"], "finite number"),
        "zero reference_sr": ([str(photo), "--camera-height", "1.2", "--quality", "draft", "--set",
                               "hdr.reference_sr=0"], "reference_sr must be in 1e-06..12.5664"),
        "zero lowres width": ([str(photo), "--camera-height", "1.2", "--quality", "draft", "--set",
                               "panorama.lowres_width_px=0"], "lowres_width_px must be 8..4096"),
        "spp zero unrendered": ([str(photo), "--camera-height", "1.2", "--spp", "0"], "spp"),
    }


@pytest.mark.parametrize("case", ["missing input", "not an image", "fov too big", "fov zero", "negative height",
                                  "tilt out of range", "missing object", "unknown method", "output is a file",
                                  "photo as pano-ldr", "3:1 pano-hdr", "png as pano-hdr", "exr as pano-ldr",
                                  "depth not 2:1", "NaN option", "zero reference_sr", "zero lowres width",
                                  "spp zero unrendered"])
def test_bad_input_one_line_exit_1_nothing_written(case, tmp_path, photo, capsys):
    spec = _cases(tmp_path, photo)[case]
    args, expected = spec[0], spec[1]
    out = spec[2] if len(spec) > 2 else tmp_path / "shot"
    before = _digest(photo)
    code, err = _run(["run", *args, "--out", str(out)], capsys)
    assert code == 1
    assert len(err) == 1 and err[0].startswith("depthlight: error:") and expected in err[0], err
    assert _digest(photo) == before
    if case != "output is a file":
        assert not out.exists()
    leftovers = [p for p in tmp_path.iterdir() if p.name.startswith(".shot")]
    assert leftovers == []


def test_existing_shot_is_refused_without_force(tmp_path, photo, capsys):
    out = tmp_path / "shot"
    args = ["run", str(photo), "--camera-height", "1.2", "--quality", "draft", "--out", str(out), "--quiet"]
    assert main(args) == 0
    capsys.readouterr()
    before = {p: _digest(p) for p in out.rglob("*") if p.is_file()}
    code, err = _run(args, capsys)
    assert code == 1 and "--force" in err[0]
    assert {p: _digest(p) for p in out.rglob("*") if p.is_file()} == before
    assert main(args + ["--force"]) == 0


def test_failure_midway_leaves_no_half_written_shot(tmp_path, capsys):
    # a NaN EXR panorama passes validation (it is an image) and fails inside a stage
    from depthlight_usd.core import image_io

    pano = np.ones((32, 64, 3), np.float32)
    pano[3, 4, 1] = np.nan
    bad = tmp_path / "bad.exr"
    image_io.write_exr(bad, pano, force_float=True)
    out = tmp_path / "shot"
    code, err = _run(["run", str(bad), "--camera-height", "1.6", "--out", str(out), "--quiet"], capsys)
    assert code == 1 and "NaN" in err[0]
    assert not out.exists()
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".shot")] == []


def test_stage_command_and_pano_hdr_input(tmp_path, capsys):
    from depthlight_usd.core import image_io

    sky = np.ones((64, 128, 3), np.float32) * 0.5
    sky[5:10, 60:66] = 500.0  # a small sun
    hdr = tmp_path / "pano.exr"
    image_io.write_exr(hdr, sky, force_float=True)
    out = tmp_path / "x"
    assert main(["run", str(hdr), "--input-kind", "pano-hdr", "--camera-height", "1.6", "--quality", "draft",
                 "--out", str(out), "--quiet"]) == 0
    radiance = image_io.read_image(out / "textures" / "pano_hdr.exr")
    assert radiance.max() > 100  # the HDR input's sun survives (converted to ACEScg, resized)
    capsys.readouterr()
    assert main(["stage", "depth", str(out), "--method", "room-prior"]) == 0  # the default again
    assert "out of date" not in capsys.readouterr().out  # same depth, same bytes: nothing stale
    assert main(["stage", "depth", str(out), "--set", "depth.ceiling_height_m=3.2"]) == 0
    assert "out of date now: light, emitter" in capsys.readouterr().out
    assert main(["stage", "depth", str(out), "--method", "nope"]) == 1


def test_sample_commands_from_the_readme(tmp_path, capsys):
    out = tmp_path / "classroom"
    assert main(["run", str(SAMPLES / "classroom.jpg"), "--fov", "90", "--camera-height", "1.2", "--object",
                 str(SAMPLES / "bunny.ply"), "--at", "0.4,0.76,2.2", "--scale", "0.15", "--quality", "draft",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "shot.usda" in printed and (out / "preview" / "contact.png").is_file()


@pytest.mark.parametrize("flag, message", [
    ("emiter.dome=true", "unknown stage 'emiter'"),
    ("emitter.dom=true", "unknown option emitter.dom"),
    ("emitter.face_budget=many", "option emitter.face_budget must be a whole number"),
    ("hdr.light_gain=bright", "option hdr.light_gain must be a number"),
    ("depth.ceiling_height=3", "unknown option depth.ceiling_height for stage 'depth' method 'room-prior'"),
    ("render.spp=1.5", "option render.spp must be a whole number"),
])
def test_options_are_checked_before_anything_runs(photo_file, tmp_path, capsys, flag, message):
    out = tmp_path / "shot"
    code = main(["run", str(photo_file), "--camera-height", "1.5", "--out", str(out), "--set", flag])
    err = capsys.readouterr().err
    assert code == 1
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob(".shot.tmp-*")), "nothing ran, nothing was written"


def test_config_run_values_are_type_checked(photo_file, tmp_path, capsys):
    config = tmp_path / "studio.toml"
    config.write_text('[run]\ncamera_height_m = "tall"\n')
    assert main(["run", str(photo_file), "--config", str(config), "--out", str(tmp_path / "s")]) == 1
    assert "camera_height_m must be a number" in capsys.readouterr().err
