"""What a TD's file system and DCC leave where a shot or an input should be:
FIFOs, ``..`` paths, control characters, a deleted current folder, an alpha
image, a camera edited in usdview, sublayer cycles and folders in a
texture's place. Each gives one line naming the problem and the fix, exit
status 1 and nothing changed, or works; none blocks or crashes."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import ROOT

from depthlight_usd.console.main import main
from depthlight_usd.core import image_io

#: a command that should refuse at once; a hang (the bug: a FIFO blocks open() with the GIL held) fails the test
HANG_S = 60


def _digest(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and ".depthlight" not in p.parts}


def _one_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("depthlight: error:"), err
    return err[0]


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
    assert "dir.exr, which is a folder, not a file" in line and not (shot_copy / "shot.usdz").exists(), line


def test_a_broken_usd_plugin_path_is_blamed_not_the_shot(shot_copy, tmp_path):
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "plugInfo.json").write_text("{ not json")
    done = _command("status", shot_copy, env={"PXR_PLUGINPATH_NAME": str(tmp_path / "plugins")})
    assert done.returncode == 1, done.stderr
    line = done.stderr.strip().splitlines()[-1]
    assert "USD cannot load its plugins" in line and "PXR_PLUGINPATH_NAME" in line, line
    assert "re-create the shot" not in line
