"""The learned backends from the command line, the Python API and a TOML
config: choosing them, the records, and the one-line failures."""

from __future__ import annotations

import sys

import pytest

pytest.importorskip("onnx")

import onnx_models as om  # noqa: E402
from helpers import synthetic_photo, write_photo  # noqa: E402

from depthlight_usd.console.main import main  # noqa: E402
from depthlight_usd.pipeline import load_params, run_shot  # noqa: E402

FILL_MEAN = """
import sys
import OpenImageIO as oiio
inp, mask, out = sys.argv[1:4]
img = oiio.ImageInput.open(inp).read_image(oiio.FLOAT)
hole = oiio.ImageInput.open(mask).read_image(oiio.FLOAT)[..., 0] > 0.5
img[hole] = img[~hole].mean(axis=0)
o = oiio.ImageOutput.create(out); o.open(out, oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.UINT8))
o.write_image(img); o.close()
"""


@pytest.fixture
def models(tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    script = folder / "fill.py"
    script.write_text(FILL_MEAN)
    return {"depth": om.depth_model(folder / "depth.onnx"), "hdr": om.hdr_model(folder / "hdr.onnx"),
            "inpaint": om.inpaint_model(folder / "inpaint.onnx"), "script": script, "folder": folder}


@pytest.fixture
def photo(tmp_path):
    return write_photo(tmp_path / "photo.png", synthetic_photo(128, 80))


def test_every_learned_method_from_the_command_line(tmp_path, photo, models, capsys):
    out = tmp_path / "shot"
    command = f"{sys.executable} {models['script']} {{input}} {{mask}} {{output}}"
    assert main(["run", str(photo), "--camera-height", "1.4", "--quality", "draft", "--out", str(out),
                 "--panorama-command", command, "--hdr-model", str(models["hdr"]),
                 "--depth-model", str(models["depth"]), "--set", "depth.tiles=dense"]) == 0
    text = capsys.readouterr().out
    assert "input srgb (default)" in text  # the HDR model's note
    params = load_params(out)
    assert params.methods == {"panorama": "command", "hdr": "onnx", "depth": "onnx"}
    assert params.options["depth"] == {"model": str(models["depth"]), "tiles": "dense"}
    # a model is an input of its stage: unchanged -> skipped, changed -> re-run
    assert main(["run", str(photo), "--camera-height", "1.4", "--quality", "draft", "--out", str(out), "--force",
                 "--panorama-command", command, "--hdr-model", str(models["hdr"]),
                 "--depth-model", str(models["depth"]), "--set", "depth.tiles=dense"]) == 0
    assert "[    depth] skipped" in capsys.readouterr().out
    om.depth_model(models["depth"], gain=3.0)
    assert main(["run", str(photo), "--camera-height", "1.4", "--quality", "draft", "--out", str(out), "--force",
                 "--panorama-command", command, "--hdr-model", str(models["hdr"]),
                 "--depth-model", str(models["depth"]), "--set", "depth.tiles=dense"]) == 0
    text = capsys.readouterr().out
    assert "[    depth] skipped" not in text and "[      hdr] skipped" in text


def test_stage_command_switches_one_stage_to_a_model(tmp_path, photo, models, capsys):
    out = tmp_path / "shot"
    assert main(["run", str(photo), "--camera-height", "1.4", "--quality", "draft", "--out", str(out),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["stage", "depth", str(out), "--model", str(models["depth"])]) == 0
    assert "out of date now: light, emitter" in capsys.readouterr().out
    assert load_params(out).methods["depth"] == "onnx"
    assert main(["stage", "panorama", str(out), "--model", str(models["inpaint"])]) == 0
    assert load_params(out).methods["panorama"] == "onnx"


def test_config_file_with_relative_model_paths_and_flags_winning(tmp_path, photo, models, capsys):
    config = models["folder"] / "studio.toml"
    config.write_text('[run]\ncamera_height_m = 1.4\nquality = "preview"\n\n'
                      '[depth]\nmethod = "onnx"\nmodel = "depth.onnx"\ntiles = "cube"\n\n'
                      '[hdr]\nmethod = "onnx"\nmodel = "hdr.onnx"\ninput_encoding = "linear"\n')
    out = tmp_path / "shot"
    assert main(["run", str(photo), "--config", str(config), "--quality", "draft", "--out", str(out),
                 "--quiet"]) == 0
    params = load_params(out)
    assert params.quality == "draft" and params.camera_height_m == 1.4
    assert params.methods == {"depth": "onnx", "hdr": "onnx"}
    assert params.options["depth"]["model"] == str(models["depth"].resolve())
    assert params.options["hdr"]["input_encoding"] == "linear"
    # the Python API takes the same file; explicit arguments win over it
    api = run_shot(photo, out=tmp_path / "api", config=config, quality="draft", methods={"hdr": "itm"},
                   log=lambda *_: None)  # hdr switched to itm: the config's hdr options are dropped
    assert load_params(api["shot"].parent).methods == {"depth": "onnx", "hdr": "itm"}


@pytest.mark.parametrize("args, message", [
    (["--depth-model", "{tmp}/missing.onnx"], "depth onnx: model file not found"),
    (["--depth-method", "onnx"], "depth onnx: no model file given (give --depth-model PATH"),
    (["--panorama-command", "/no/such/outpainter {{input}} {{output}}"], "panorama command: program not found"),
    (["--config", "{tmp}/missing.toml"], "config file not found"),
    (["--config", "{tmp}/bad.toml"], "unknown table [dept]"),
])
def test_bad_model_inputs_are_one_line_and_leave_nothing(tmp_path, photo, capsys, args, message):
    (tmp_path / "bad.toml").write_text("[dept]\nmethod = 'onnx'\n")
    out = tmp_path / "shot"
    args = [a.replace("{tmp}", str(tmp_path)).replace("{{", "{").replace("}}", "}") for a in args]
    code = main(["run", str(photo), "--camera-height", "1.4", "--quality", "draft", "--out", str(out), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and message in err[0], err
    assert not out.exists()
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".shot")] == []


def test_camera_height_from_nowhere_is_refused(tmp_path, photo, capsys):
    code = main(["run", str(photo), "--out", str(tmp_path / "shot")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and "camera height is needed" in err[0]
