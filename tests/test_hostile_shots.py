"""Shots tampered with between stages, and stage options a careless user
gives: one line naming the file or option and the fix, exit status 1,
nothing written; or, where the request is honoured otherwise, a note."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import one_error_line, shot_digest

from depthlight_usd.console.main import main
from depthlight_usd.core import image_io

_digest, _one_line = shot_digest, one_error_line


@pytest.mark.parametrize("tamper, expected", [
    ("small", "textures/depth.exr is 100x50, the shot's panorama"),
    ("nan", "textures/depth.exr has 100 NaN/Inf values"),
])
def test_light_stage_refuses_a_depth_replaced_by_hand(shot_copy, capsys, tamper, expected):
    depth_path = shot_copy / "textures" / "depth.exr"
    depth = image_io.read_image(depth_path)[..., 0]
    if tamper == "small":
        depth = np.full((50, 100), 3.0, np.float32)
    else:
        depth[10:20, 10:20] = np.nan
    image_io.write_exr(depth_path, depth, force_float=True)
    before = _digest(shot_copy)
    assert main(["stage", "light", str(shot_copy), "--force-overwrite"]) == 1
    line = _one_line(capsys)
    assert expected in line and f"depthlight stage depth {shot_copy}" in line, line
    assert _digest(shot_copy) == before


def test_switching_method_drops_the_old_methods_options(shot_copy, capsys):
    assert main(["stage", "light", str(shot_copy), "--set", "light.find_sun=false", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["stage", "light", str(shot_copy), "--method", "none"]) == 0
    assert "light.find_sun dropped: method 'none' does not take it" in capsys.readouterr().out
    assert main(["stage", "light", str(shot_copy), "--method", "fit", "--quiet"]) == 0


def test_a_fit_width_the_panorama_cannot_tile_is_rounded_down_and_said(shot_copy, capsys):
    # draft's 512 x 256 panorama: 200 texels wide cannot tile it; the widest grid not above 200 is 128
    assert main(["stage", "light", str(shot_copy), "--set", "light.work_width_px=200"]) == 0
    assert "light fit at 128x64: the widest grid not above light.work_width_px=200" in capsys.readouterr().out
    before = _digest(shot_copy)
    assert main(["stage", "light", str(shot_copy), "--set", "light.work_width_px=300"]) == 1  # 2 GB at 256
    assert "light.work_width_px must be 16..256" in _one_line(capsys) and _digest(shot_copy) == before


@pytest.mark.parametrize("flag, expected", [
    ("catcher.min_half_size_m=NaN", "must be a finite number"),
    ("catcher.support_gap_m=-1", "catcher.support_gap_m must be 0..10 metres"),
    ("depth.max_wall_m=0", "depth option max_wall_m must be a positive"),
    ("depth.edge_contrast=1e300", "edge_contrast must be 1..100"),
    ("hdr.size_exponent=1e300", "size_exponent must be in 0..4"),
    ("hdr.ramp=-1", "hdr option ramp must be in 0.001..10"),
])
def test_bad_stage_numbers_are_refused(shot_copy, capsys, flag, expected):
    stage = flag.split(".")[0]
    before = _digest(shot_copy)
    assert main(["stage", stage, str(shot_copy), "--set", flag]) == 1
    assert expected in _one_line(capsys)
    assert _digest(shot_copy) == before


def test_debug_log_level_shows_the_traceback_of_an_internal_error(shot_copy, capsys, monkeypatch):
    from depthlight_usd.console import main as console

    def broken(args):
        raise ZeroDivisionError("planted")

    monkeypatch.setitem(console.__dict__, "_cmd_status", broken)
    assert main(["status", str(shot_copy)]) == 1
    assert "Traceback" not in capsys.readouterr().err
    assert main(["--log-level", "debug", "status", str(shot_copy)]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "ZeroDivisionError: planted" in err
    assert err.strip().splitlines()[-1].startswith("depthlight: error: internal error ZeroDivisionError")


def test_a_damaged_manifest_protects_hand_edits_until_force_overwrite(shot_copy, capsys):
    """The manifest tells hand edits from the stages' files: damaged, it can no longer, so a
    stage that would replace outputs stops (one line) until --force-overwrite writes it again."""
    manifest = shot_copy / ".depthlight" / "outputs.json"
    manifest.write_text("{bad")
    before = _digest(shot_copy)
    assert main(["stage", "light", str(shot_copy)]) == 1
    assert "outputs.json is damaged" in _one_line(capsys) and _digest(shot_copy) == before
    assert main(["stage", "light", str(shot_copy), "--force-overwrite", "--quiet"]) == 0
    assert "textures/pano_hdr.exr" in manifest.read_text()
    # written again from every stage's files: a later hand edit of another stage's layer is caught
    layer = shot_copy / "layers" / "emitter.usda"
    layer.write_text(layer.read_text() + "\n# hand edit\n")
    capsys.readouterr()
    assert main(["stage", "emitter", str(shot_copy), "--set", "emitter.face_budget=4000"]) == 1
    assert "emitter.usda was edited since the emitter stage wrote it" in _one_line(capsys)
    assert "# hand edit" in layer.read_text()


@pytest.mark.parametrize("tamper, expected", [
    ("one channel", "textures/pano_ldr.exr has 1 channel(s), 3 expected"),
    ("truncated", "depthlight stage panorama"),
    ("deleted", "textures/pano_ldr.exr is missing in"),
])
def test_a_texture_broken_by_hand_names_the_stage_that_writes_it(shot_copy, capsys, tamper, expected):
    path = shot_copy / "textures" / "pano_ldr.exr"
    if tamper == "one channel":
        image_io.write_exr(path, image_io.read_image(path)[..., 0])
    elif tamper == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:
        path.unlink()
    before = _digest(shot_copy)
    assert main(["stage", "light", str(shot_copy), "--force-overwrite"]) == 1
    line = _one_line(capsys)
    assert expected in line and "depthlight stage panorama" in line and "re-export" not in line, line
    assert f"{shot_copy} run" not in line, "the separator after the shot's path is kept"
    assert _digest(shot_copy) == before


def test_a_texture_of_the_wrong_size_is_the_one_named(shot_copy, capsys):
    """The shot's size is its preset's: the replaced file is named, whichever the stage reads first."""
    path = shot_copy / "textures" / "pano_hdr.exr"
    image_io.write_exr(path, image_io.read_image(path)[::2, ::2, :3], force_float=True)
    assert main(["stage", "emitter", str(shot_copy), "--force-overwrite"]) == 1
    line = _one_line(capsys)
    assert "textures/pano_hdr.exr is 256x128, the shot's panorama 512x256" in line and "stage light" in line, line


def test_a_layer_damaged_by_hand_is_not_composed_into_the_shot(shot_copy, capsys):
    layer = shot_copy / "layers" / "emitter.usda"
    layer.write_bytes(layer.read_bytes()[: layer.stat().st_size // 2])
    before = _digest(shot_copy)
    assert main(["stage", "light", str(shot_copy), "--quiet"]) == 1
    line = _one_line(capsys)
    assert "layers/emitter.usda cannot be read" in line and "depthlight stage emitter" in line, line
    assert _digest(shot_copy) == before, "the light stage's output was not committed either"


@pytest.mark.parametrize("args, expected", [
    (["render", "{shot}", "--seed", "-1"], "render seed (--seed) must be 0..4294967295"),
    (["render", "{shot}", "--spp", "100000000000"], "render spp (--spp) must be 1..1000000"),
    (["render", "{shot}", "--workers", "2"], "--workers goes with --frames"),
    (["eval", "--seeds=-1", "--out", "{tmp}/ev"], "give each room's seed once, 0 or more"),
    (["eval", "--seeds", "1,1", "--out", "{tmp}/ev"], "give each room's seed once"),
    (["eval", "--suite", "hdri", "--seeds", "1", "--out", "{tmp}/ev"], "--seeds and --scene go with --suite scenes"),
    (["bench", "--stages", "--repeats", "0"], "--repeats must be 1..100"),
    (["package", "{tmp}/garbage"], "cannot be read as a USD layer"),
    (["eval", "--config", "{tmp}/garbage/bad.toml", "--out", "{tmp}/ev"], "is not valid TOML"),
])
def test_other_commands_refuse_bad_values_in_one_line(shot_copy, tmp_path, capsys, args, expected):
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "shot.usda").write_bytes(b"garbage\0")
    (garbage / "bad.toml").write_text("this is [not toml\n")
    before = _digest(shot_copy)
    assert main([a.format(shot=shot_copy, tmp=tmp_path) for a in args]) == 1
    assert expected in _one_line(capsys)
    assert _digest(shot_copy) == before and not (tmp_path / "ev").exists()


def test_a_bad_render_table_in_a_config_is_refused_before_any_stage(photo_file, tmp_path, capsys):
    config = tmp_path / "studio.toml"
    config.write_text("[render]\nspp = -3\n")
    out = tmp_path / "shot"
    assert main(["run", str(photo_file), "--camera-height", "1.2", "--quality", "draft", "--config", str(config),
                 "--out", str(out)]) == 1
    assert "render spp (--spp) must be 1..1000000, got -3" in _one_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("table, expected", [
    ('camera_height_m = "tall"', "camera_height_m must be a number, got 'tall'"),
    ("camera_height_m = 1.2\nframes = 5", 'frames must be a string'),
])
def test_batch_values_of_the_wrong_type_are_named(tmp_path, capsys, table, expected):
    from helpers import SAMPLES

    batch = tmp_path / "b.toml"
    batch.write_text(f'[[shot]]\ninput = "{SAMPLES / "classroom.jpg"}"\nout = "x"\n{table}\n')
    assert main(["batch", str(batch), "--workers", "0"]) == 1
    assert expected in _one_line(capsys)
    assert main(["batch", str(batch), "--scheduler", "notaurl"]) == 1
    capsys.readouterr()


def test_the_opencue_job_is_not_written_over_a_file_or_into_a_missing_folder(tmp_path, capsys):
    from helpers import SAMPLES

    batch = tmp_path / "b.toml"
    batch.write_text(f'[[shot]]\ninput = "{SAMPLES / "classroom.jpg"}"\nout = "x"\ncamera_height_m = 1.2\n')
    assert main(["batch", str(batch), "--export-opencue", str(tmp_path / "nope" / "job.xml")]) == 1
    assert "does not exist" in _one_line(capsys) and not (tmp_path / "nope").exists()
    job = tmp_path / "job.xml"
    job.write_text("keep")
    assert main(["batch", str(batch), "--export-opencue", str(job)]) == 1
    assert "add --force to replace it" in _one_line(capsys) and job.read_text() == "keep"
    assert main(["batch", str(batch), "--export-opencue", str(job), "--force"]) == 0
    assert "<job" in job.read_text()


def test_an_edit_of_pano_hdr_in_place_is_the_light_stages_file_alone(shot_copy, capsys):
    """pano_emission.exr is the emitter's own file (it was a hard link to pano_hdr.exr, so an edit
    of one in place showed as an edit of both): the light stage's output reads edited, the
    emitter's stale."""
    from depthlight_usd.pipeline import shot_status

    assert main(["stage", "emitter", str(shot_copy), "--quiet"]) == 0  # writes pano_emission.exr anew
    hdr = shot_copy / "textures" / "pano_hdr.exr"
    pixels = image_io.read_image(hdr) * 1.5
    edited = shot_copy / "edited.exr"
    image_io.write_exr(edited, pixels, force_float=True)
    with open(hdr, "r+b") as f:  # in place: the same inode, as an editor saving over a file does
        f.write(edited.read_bytes())
        f.truncate()
    edited.unlink()
    rows = {row["stage"]: row for row in shot_status(shot_copy)["stages"]}
    assert rows["light"]["state"] == "edited" and rows["light"]["files"] == ["textures/pano_hdr.exr"]
    assert rows["emitter"]["state"] == "stale" and "textures/pano_hdr.exr" in rows["emitter"]["files"]


def _author_render_setting(shot, name, value):
    from pxr import Gf, Sdf

    layer = Sdf.Layer.FindOrOpen(str(shot / "layers" / "render.usda"))
    attr = layer.GetAttributeAtPath(f"/Render/Settings.{name}")
    attr.default = Gf.Vec2i(*value) if name == "resolution" else value
    layer.Save()


def test_render_settings_a_dcc_user_edits_are_used_and_checked(shot_copy, capsys):
    """/Render/Settings as a usdview or Houdini user leaves it: its spp and resolution drive a
    render without flags; out of range, one line naming the attribute and its layer, nothing
    written; --quality (a preset) overrides what is authored."""
    _author_render_setting(shot_copy, "depthlight:spp", 3)
    _author_render_setting(shot_copy, "resolution", (48, 32))
    assert main(["render", str(shot_copy), "--quiet"]) == 0
    aovs = shot_copy / "render" / "aovs.exr"
    assert image_io.image_size(aovs) == (48, 32)
    import OpenImageIO as oiio

    assert oiio.ImageInput.open(str(aovs)).spec().get_int_attribute("depthlight:spp") == 3
    _author_render_setting(shot_copy, "resolution", (1_000_000_000, 1_000_000_000))
    before = _digest(shot_copy)
    capsys.readouterr()
    assert main(["render", str(shot_copy), "--force"]) == 1
    line = _one_line(capsys)
    assert "/Render/Settings resolution = (1000000000, 1000000000) (authored in render.usda)" in line, line
    assert "fix it in that layer: the render's aspect comes from it" in line and _digest(shot_copy) == before
    _author_render_setting(shot_copy, "depthlight:spp", -4)
    _author_render_setting(shot_copy, "resolution", (48, 32))
    assert main(["render", str(shot_copy), "--force"]) == 1
    assert "depthlight:spp = -4 (authored in render.usda)" in (line := _one_line(capsys)) and "--spp" in line, line
    # a flag replaces the value it names, unread; a preset replaces spp and depth, keeping the authored aspect
    # (a flag would also re-run the shot stage, which keeps a hand-edited render.usda unless --force-overwrite)
    from dataclasses import replace

    from depthlight_usd.pipeline import load_params
    from depthlight_usd.render.stage import render_settings
    from depthlight_usd.usd.scene import open_shot

    stage, params = open_shot(shot_copy / "shot.usda"), load_params(shot_copy)
    assert render_settings(replace(params, options={"render": {"spp": 2}}), stage)["spp"] == 2
    draft = render_settings(replace(params, options={"render": {"quality": "draft"}}), stage)
    assert draft["spp"] == 16 and draft["resolution"][0] / draft["resolution"][1] == pytest.approx(1.5, abs=0.01)


def test_package_refuses_a_usd_file_that_is_not_a_shot(tmp_path, capsys):
    from pxr import Usd, UsdGeom

    plain = tmp_path / "plain" / "shot.usda"
    plain.parent.mkdir()
    stage = Usd.Stage.CreateNew(str(plain))
    UsdGeom.Sphere.Define(stage, "/Ball")
    stage.Save()
    assert main(["package", str(plain)]) == 1
    line = _one_line(capsys)
    assert "is not a shot: it has no camera at /World/Camera" in line, line
    assert sorted(p.name for p in plain.parent.iterdir()) == ["shot.usda"]


@pytest.mark.parametrize("suite", ["hdri", "hdr"])
def test_eval_refuses_a_panorama_that_is_not_radiance_before_making_its_folder(tmp_path, capsys, suite):
    photo = tmp_path / "pano.png"
    image_io.write_png(photo, np.zeros((32, 64, 3), np.float32))
    out = tmp_path / "report"
    assert main(["eval", "--suite", suite, "--panorama", str(photo), "--out", str(out)]) == 1
    assert "holds display values, not radiance" in _one_line(capsys) and not out.exists()


def test_render_settings_of_the_wrong_type_are_named(shot_copy, capsys):
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(shot_copy / "layers" / "render.usda"))
    prim = layer.GetPrimAtPath("/Render/Settings")
    prim.RemoveProperty(prim.properties["depthlight:spp"])
    Sdf.AttributeSpec(prim, "depthlight:spp", Sdf.ValueTypeNames.String, Sdf.VariabilityVarying, True).default = "many"
    layer.Save()
    before = _digest(shot_copy)
    assert main(["render", str(shot_copy), "--force"]) == 1
    line = _one_line(capsys)
    assert "depthlight:spp = 'many' (authored in render.usda) is not a whole number" in line, line
    assert _digest(shot_copy) == before


def test_a_dcc_edit_of_shot_usda_is_rendered_and_kept(shot_copy, capsys):
    """The root layer is what usdview and Houdini edit: an edit there makes the render stale (status
    says so), a render renders it, and a re-run of the shot stage (new render flags re-record the
    shot's parameters) carries the edit over instead of refusing or dropping it."""
    from pxr import Usd, UsdGeom

    from depthlight_usd.pipeline import shot_status

    assert main(["render", str(shot_copy), "--width", "32", "--spp", "1", "--quiet"]) == 0
    stage = Usd.Stage.Open(str(shot_copy / "shot.usda"))
    UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetFocalLengthAttr().Set(0.5)
    UsdGeom.Xform.Define(stage, "/World/Extra")
    stage.GetRootLayer().Save()
    rows = {row["stage"]: row for row in shot_status(shot_copy)["stages"]}
    assert rows["render"] == {"stage": "render", "state": "stale", "files": ["shot.usda"]}, rows["render"]
    assert rows["shot"]["state"] == "edited"
    capsys.readouterr()
    assert main(["render", str(shot_copy), "--width", "40", "--spp", "1"]) == 0
    out = capsys.readouterr().out
    assert "shot.usda was edited by hand: its opinions kept (prims /World)" in out, out
    assert out.index("[     shot]") < out.index("[   render]")  # recorded first: the render reads what it kept
    stage = Usd.Stage.Open(str(shot_copy / "shot.usda"))
    assert UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetFocalLengthAttr().Get() == pytest.approx(0.5)
    assert stage.GetPrimAtPath("/World/Extra") and stage.GetPrimAtPath("/World/DepthLight/Emitter")
    import OpenImageIO as oiio

    header = oiio.ImageInput.open(str(shot_copy / "render" / "aovs.exr")).spec()
    # the AOVs' camera matrix is the edited lens's: 0.5 focal over 0.36 aperture, x scale 2 f / h_ap
    assert abs(np.array(header.getattribute("worldToNDC")).reshape(4, 4)[0, 0]) == pytest.approx(2 * 0.5 / 0.36, rel=1e-3)
    rows = {row["stage"]: row["state"] for row in shot_status(shot_copy)["stages"]}
    assert rows["render"] == "ok" and rows["shot"] == "ok"


def test_render_usda_holds_the_recorded_render_options_and_an_overridden_edit_is_said(shot_copy, capsys):
    """render.usda says what renders: the shot stage writes the shot's render options (here --spp 2)
    there; an edit of depthlight:spp that those options override is said, not ignored."""
    from pxr import Sdf, Usd, UsdRender

    assert main(["render", str(shot_copy), "--spp", "2", "--width", "40", "--quiet"]) == 0
    stage = Usd.Stage.Open(str(shot_copy / "shot.usda"))
    settings = UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings"))
    assert settings.GetPrim().GetAttribute("depthlight:spp").Get() == 2
    assert tuple(settings.GetResolutionAttr().Get()) == (480, 320)  # the preset's width: its aspect is exact
    layer = Sdf.Layer.FindOrOpen(str(shot_copy / "layers" / "render.usda"))
    layer.Reload(force=True)
    layer.GetAttributeAtPath("/Render/Settings.depthlight:spp").default = 64
    layer.Save()
    capsys.readouterr()
    assert main(["render", str(shot_copy)]) == 0
    out = capsys.readouterr().out
    assert "/Render/Settings spp = 64 (in render.usda) is overridden by the shot's render option 2 (--spp" in out, out
