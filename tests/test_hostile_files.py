"""What a TD's file system and DCC leave where a shot or an input should be:
FIFOs, ``..`` paths, control characters, a deleted current folder, an alpha
image, a camera edited in usdview, sublayer cycles and folders in a
texture's place. Each gives one line naming the problem and the fix, exit
status 1 and nothing changed, or works; none blocks or crashes."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import ROOT, one_error_line, shot_digest

from depthlight_usd.console.main import main
from depthlight_usd.core import image_io

#: a command that should refuse at once; a hang (the bug: a FIFO blocks open() with the GIL held) fails the test
HANG_S = 60


_digest, _one_line = shot_digest, one_error_line


def _command(*args, env=None, cwd=None):
    """The installed ``depthlight`` command (its launcher) in a child, bounded by ``HANG_S``."""
    return subprocess.run([sys.executable, str(ROOT / "depthlight_command.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=HANG_S, env={**os.environ, **(env or {})}, cwd=cwd)


def test_a_fifo_as_the_photo_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "photo.jpg"
    os.mkfifo(fifo)
    done = _command("run", fifo, "--camera-height", "1.2", "--quality", "draft", "--out", tmp_path / "shot")
    assert done.returncode == 1, done.stderr
    assert "photo.jpg is a FIFO (named pipe), not a regular file" in done.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "shot").exists()


@pytest.mark.parametrize("command", ["render", "package", "status"])
def test_a_fifo_in_a_textures_place_is_refused_by_every_command(shot_copy, command):
    texture = shot_copy / "textures" / "pano_emission.exr"
    texture.unlink()
    os.mkfifo(texture)
    before = _digest(shot_copy)
    done = _command(command, shot_copy)
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "pano_emission.exr is a FIFO (named pipe), not a regular file" in lines[0], lines
    assert _digest(shot_copy) == before and not list(shot_copy.parent.glob(".shot.tmp-*"))


def test_a_shot_named_from_inside_it_with_dotdot(shot_copy, capsys, monkeypatch):
    """`depthlight stage shot ..` from layers/: the shot itself (its work folder beside it, not inside)."""
    monkeypatch.chdir(shot_copy / "layers")
    assert main(["stage", "shot", "..", "--quiet"]) == 0
    assert not [p for p in shot_copy.rglob("*") if ".tmp-" in p.name]
    monkeypatch.chdir(shot_copy / "layers")  # the commit replaced the folder the old current folder was in
    assert main(["status", ".."]) == 0
    assert f"shot: {shot_copy / 'shot.usda'}" in capsys.readouterr().out


def test_the_current_folder_replaced_by_a_commit_is_said(shot_copy, tmp_path):
    gone = tmp_path / "gone"
    gone.mkdir()
    script = ("import os, sys, runpy; os.chdir(sys.argv[1]); os.rmdir(sys.argv[1]); "
              "sys.argv = [sys.argv[2], 'status', '.']; runpy.run_path(sys.argv[0], run_name='__main__')")
    done = subprocess.run([sys.executable, "-c", script, str(gone), str(ROOT / "depthlight_command.py")],
                          capture_output=True, text=True, timeout=HANG_S, env={**os.environ, "PWD": str(gone)})
    assert done.returncode == 1, done.stderr
    line = done.stderr.strip().splitlines()[-1]
    assert f"the current folder {gone} no longer exists" in line and f"cd {gone}" in line, line


def test_control_characters_in_a_shot_path_are_refused_up_front(photo_file, tmp_path, capsys):
    out = tmp_path / "nl\nshot"
    assert main(["run", str(photo_file), "--camera-height", "1.5", "--quality", "draft", "--out", str(out)]) == 1
    assert "has a control character ('\\n') in its name" in _one_line(capsys) and not out.exists()


def test_an_image_with_only_an_alpha_channel_is_no_photo(tmp_path, capsys):
    alpha = tmp_path / "alpha.exr"
    image_io.write_exr(alpha, np.ones((64, 128, 1), np.float32), channels=["A"])
    assert main(["run", str(alpha), "--camera-height", "1.5", "--quality", "draft", "--out", str(tmp_path / "s")]) == 1
    assert "has no colour channel (it holds A)" in _one_line(capsys)


def test_a_locale_that_cannot_show_the_path_prints_it_escaped(tmp_path):
    missing = tmp_path / "shöt_日本"
    done = _command("status", missing, env={"PYTHONIOENCODING": "ascii"})
    assert done.returncode == 1 and "internal error" not in done.stderr, done.stderr
    assert "is not a DepthLight shot" in done.stderr


@pytest.mark.parametrize("edit, expected", [
    (("focalLength", float("nan")), "focalLength = nan (authored in camera.usda) must be a positive number"),
    (("focalLength", float("inf")), "focalLength = inf (authored in camera.usda) must be a positive number"),
    (("projection", "orthographic"), "projection = orthographic (authored in camera.usda) must be perspective"),
    (("clippingRange", (5.0, 1.0)), "clippingRange = (5.0, 1.0) (authored in camera.usda) must be near >= 0"),
])
def test_a_camera_edited_out_of_range_in_a_dcc_is_named_with_its_layer(shot_copy, capsys, edit, expected):
    from pxr import Gf, Sdf

    layer = Sdf.Layer.FindOrOpen(str(shot_copy / "layers" / "camera.usda"))
    name, value = edit
    layer.GetAttributeAtPath(f"/World/Camera.{name}").default = Gf.Vec2f(*value) if name == "clippingRange" else value
    layer.Save()
    before = _digest(shot_copy)
    assert main(["render", str(shot_copy), "--force"]) == 1
    line = _one_line(capsys)
    assert expected in line and "fix it in that layer" in line, line
    assert _digest(shot_copy) == before


def test_package_refuses_a_sublayer_cycle_and_a_folder_for_a_texture(shot_copy, capsys):
    from pxr import Sdf

    shot = Sdf.Layer.FindOrOpen(str(shot_copy / "shot.usda"))
    shot.subLayerPaths.append("./shot.usda")
    shot.Save()
    assert main(["package", str(shot_copy)]) == 1
    assert "does not compose" in _one_line(capsys) and not (shot_copy / "shot.usdz").exists()
    shot.subLayerPaths.remove("./shot.usda")
    shot.Save()
    emitter = (shot_copy / "layers" / "emitter.usda")
    (shot_copy / "textures" / "dir.exr").mkdir()
    emitter.write_text(emitter.read_text().replace("pano_emission.exr", "dir.exr"))
    assert main(["package", str(shot_copy)]) == 1
    line = _one_line(capsys)
    assert "dir.exr (named in emitter.usda) is a folder" in line and not (shot_copy / "shot.usdz").exists(), line


def test_a_broken_usd_plugin_path_is_blamed_not_the_shot(shot_copy, tmp_path):
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "plugInfo.json").write_text("{ not json")
    done = _command("status", shot_copy, env={"PXR_PLUGINPATH_NAME": str(tmp_path / "plugins")})
    assert done.returncode == 1, done.stderr
    line = done.stderr.strip().splitlines()[-1]
    assert "USD cannot load its plugins" in line and "PXR_PLUGINPATH_NAME" in line, line
    assert "re-create the shot" not in line


def test_a_fifo_named_outside_the_shot_is_refused_not_composed(shot_copy, tmp_path):
    """A sublayer, or an object's reference, naming a FIFO outside the shot: USD would block opening
    it; every layer a layer names is checked first (without composing)."""
    fifo = tmp_path / "elsewhere.usda"
    os.mkfifo(fifo)
    root = shot_copy / "shot.usda"
    root.write_text(root.read_text().replace("subLayers = [", f"subLayers = [\n        @{fifo}@,", 1))
    for command in ("render", "package"):
        done = _command(command, shot_copy)
        assert done.returncode == 1 and "elsewhere.usda (named in shot.usda) is a FIFO" in done.stderr.strip().splitlines()[-1], done.stderr
    ball = tmp_path / "ball.usda"
    ball.write_text(f'#usda 1.0\n(\n    defaultPrim = "Ball"\n)\ndef Sphere "Ball" (\n    references = @{fifo}@\n)\n{{\n}}\n')
    done = _command("run", ROOT / "samples" / "classroom.jpg", "--fov", "90", "--camera-height", "1.2", "--quality",
                    "draft", "--object", ball, "--at", "0,0,2", "--out", tmp_path / "new_shot")
    assert done.returncode == 1 and "elsewhere.usda (named in ball.usda) is a FIFO" in done.stderr, done.stderr


def test_a_fifo_on_the_usd_plugin_path_is_refused(shot_copy, tmp_path):
    fifo = tmp_path / "plugInfo.json"
    os.mkfifo(fifo)
    done = _command("status", shot_copy, env={"PXR_PLUGINPATH_NAME": str(fifo)})
    assert done.returncode == 1 and "PXR_PLUGINPATH_NAME names" in done.stderr and "FIFO" in done.stderr


def test_a_plugin_whose_schema_fails_to_register_is_blamed_not_the_shot(shot_copy, tmp_path):
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "plugInfo.json").write_text(
        '{"Plugins": [{"Type": "python", "Name": "nonexist", "Info": {"Types": {"Foo": {"bases": ["UsdTyped"]}}},'
        ' "LibraryPath": "", "ResourcePath": ".", "Root": "."}]}')
    done = _command("render", shot_copy, "--force", env={"PXR_PLUGINPATH_NAME": str(tmp_path / "plugins")})
    if done.returncode == 0:
        pytest.skip("this USD build registers the broken schema without an error")
    line = done.stderr.strip().splitlines()[-1]
    assert "USD cannot load its plugins" in line and "internal error" not in line, line


@pytest.mark.parametrize("edit, expected", [
    ("string", "focalLength is authored as a string (in camera.usda), not a number"),
    ("inactive", "the camera /World/Camera is deactivated (active = false, in shot.usda)"),
])
def test_a_camera_usd_would_silently_replace_is_refused(shot_copy, capsys, edit, expected):
    from pxr import Usd

    if edit == "string":
        layer = shot_copy / "layers" / "camera.usda"
        text = layer.read_text()
        line = next(row for row in text.splitlines() if "float focalLength" in row)
        layer.write_text(text.replace(line, '        string focalLength = "a string"'))
    else:
        stage = Usd.Stage.Open(str(shot_copy / "shot.usda"))
        stage.GetPrimAtPath("/World/Camera").SetActive(False)
        stage.GetRootLayer().Save()
    assert main(["render", str(shot_copy), "--force"]) == 1
    assert expected in _one_line(capsys)


def test_comp_refuses_a_render_at_another_aspect_than_the_plate(shot_copy, capsys):
    from pxr import Gf, Sdf

    layer = Sdf.Layer.FindOrOpen(str(shot_copy / "layers" / "render.usda"))
    layer.GetAttributeAtPath("/Render/Settings.resolution").default = Gf.Vec2i(48, 48)
    layer.Save()
    assert main(["render", str(shot_copy), "--quiet"]) == 0  # the shot's own draft spp, at 48 x 48
    capsys.readouterr()
    assert main(["comp", str(shot_copy)]) == 1
    line = _one_line(capsys)
    assert "the render 48x48 (aspect 1)" in line and "must keep the plate's aspect" in line, line
    assert not (shot_copy / "comp").exists()


def test_package_takes_a_shot_not_one_of_its_layers(shot_copy, capsys):
    assert main(["package", str(shot_copy / "layers" / "camera.usda")]) == 1
    assert "no shot at" in _one_line(capsys) and not (shot_copy / "layers" / "shot.usdz").exists()


def test_a_fifo_config_is_said_as_one(tmp_path, photo_file, capsys):
    fifo = tmp_path / "studio.toml"
    os.mkfifo(fifo)
    assert main(["run", str(photo_file), "--camera-height", "1.5", "--config", str(fifo), "--out",
                 str(tmp_path / "s")]) == 1
    assert "config file" in (line := _one_line(capsys)) and "is a FIFO" in line, line
