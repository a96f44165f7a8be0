"""The shot in a real DCC: Blender (bpy 5.0.1) imports a DepthLight shot and
Cycles renders its objects pass, against the Mitsuba delegate.

The shot is built here: the bundled classroom photo at draft quality with
the bunny (UsdPreviewSurface grey 0.8, roughness 0.6: a glossy dielectric),
a diffuse sphere (Lambertian grey 0.5) and a glossy metal sphere (metallic
1, roughness 0.3, a gold-like ``diffuseColor``) and a brushed half-metal
(metallic 0.5, roughness 0.6) on the table, on a placed
catcher, imported by Blender as it stands: the catcher's default look is
the plate it stands for (docs/usd.md), nothing is rebuilt in Blender. Blender's own Python runs ``tests/bpy_interop_script.py`` in a
subprocess (``.venv-bpy``, made by ``make bpy-venv``, or the interpreter
``DEPTHLIGHT_BPY_PYTHON`` names); without one the tests skip, unless
``DEPTHLIGHT_REQUIRE_BPY=1`` (CI) makes that a failure.

What is checked reads the *meaning* of what was authored, as Blender
reports it: the camera's horizontal angle, focal length and film width in
millimetres, position and forward direction; the emitter's texture feeding
Emission Color through the ``st`` UV map, in the colour space its pixels are
in, and the catchers' the same way through their own ``st``; and the objects pass, per object and ACEScg channel, and the ratio of
the brightness of each object's left and right halves (where the light
comes from).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, SAMPLES
from render_helpers import sphere_asset

import depthlight_usd
from depthlight_usd.core import colour, image_io

SCRIPT = Path(__file__).with_name("bpy_interop_script.py")
FOV_DEG = 90.0
CAMERA_HEIGHT_M = 1.2
BALL_RADIUS_M = 0.07
#: the glossy sphere's UsdPreviewSurface: a metal (F0 = diffuseColor), GGX alpha = 0.09; its colour says it
#: is linear Rec.709, what Blender takes every colour value to be (unauthored, the delegate reads ACEScg)
GLOSSY = {"colour": (0.9, 0.65, 0.3), "roughness": 0.3, "metallic": 1.0, "colour_space": "lin_rec709_scene"}
#: a sphere half metal, half dielectric (metallic is continuous), rough: a brushed blue-grey, where a
#: single-scattering GGX metal would lose a fifth of its light (Cycles' multiscatter GGX keeps it)
BRUSHED = {"colour": (0.3, 0.45, 0.7), "roughness": 0.6, "metallic": 0.5, "colour_space": "lin_rec709_scene"}
#: render size and samples of both renderers: 480 x 320 (draft width), 256 spp over >= 150 fully covered
#: pixels per object. The glossy metal's highlight of the sample's light-fitted lamp is the noisiest term:
#: at 64 spp its left/right ratio read 1.765 in Mitsuba against 1.500 in Cycles (and its mean 0.92x), at
#: 256 spp 1.656 against 1.555 (mean 0.98-0.99x); the diffuse ball and the bunny moved by 1-3 %
RESOLUTION = (480, 320)
SPP = 256
#: the issue's bound for a real renderer against ours, per object and channel
AGREEMENT_REL = 0.10
#: Blender colour spaces by the primaries of the pixels they mean (EXR ``chromaticities``, red x first)
BLENDER_SPACE_PRIMARIES = {"ACEScg": (0.713, 0.293), "Linear Rec.709": (0.64, 0.33)}


def _bpy_python() -> str:
    """The Python that has ``bpy``, or skip (fail when DEPTHLIGHT_REQUIRE_BPY=1)."""
    python = os.environ.get("DEPTHLIGHT_BPY_PYTHON") or str(ROOT / ".venv-bpy" / "bin" / "python")
    reason = None
    if not Path(python).exists():
        reason = f"no Blender Python at {python}: run 'make bpy-venv' (python3.11 and pip install bpy==5.0.1)"
    else:
        probe = subprocess.run([python, "-c", "import bpy"], capture_output=True, text=True, timeout=120, check=False)
        if probe.returncode != 0:
            reason = f"{python} cannot import bpy: {probe.stderr.strip().splitlines()[-1:]}"
    if reason:
        if os.environ.get("DEPTHLIGHT_REQUIRE_BPY") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    return python


@pytest.fixture(scope="module")
def interop(tmp_path_factory):
    """The shot, the Mitsuba render and what Blender made of it."""
    from depthlight_usd.render.passes import render_passes
    from depthlight_usd.render.variant import choose_variant
    from depthlight_usd.usd.scene import describe_shot, open_shot

    python = _bpy_python()
    folder = tmp_path_factory.mktemp("interop")
    ball = sphere_asset(folder / "ball.usda", radius_m=BALL_RADIUS_M, colour=(0.5, 0.5, 0.5))
    glossy = sphere_asset(folder / "glossy.usda", radius_m=BALL_RADIUS_M, diffuse=False, **GLOSSY)
    brushed = sphere_asset(folder / "brushed.usda", radius_m=BALL_RADIUS_M, diffuse=False, **BRUSHED)
    out = folder / "shot"
    depthlight_usd.run_shot(SAMPLES / "classroom.jpg", out=out, camera_height_m=CAMERA_HEIGHT_M, fov_deg=FOV_DEG,
                            quality="draft", log=lambda *_: None,
                            objects=[depthlight_usd.ObjectSpec(str(SAMPLES / "bunny.ply"), (0.4, 0.76, 2.2), 1.5),
                                     depthlight_usd.ObjectSpec(str(ball), (0.02, 0.76, 2.1), 1.0),
                                     depthlight_usd.ObjectSpec(str(glossy), (-0.3, 0.76, 2.15), 1.0),
                                     depthlight_usd.ObjectSpec(str(brushed), (0.7, 0.76, 2.0), 1.0)])
    choose_variant(log=lambda *_: None)
    shot = describe_shot(open_shot(out), resolution=RESOLUTION)
    mitsuba = render_passes(shot, spp=SPP, seed=0, log=lambda *_: None)
    args = {"usd": str(out / "shot.usda"), "out_exr": str(folder / "cycles.exr"), "out_json": str(folder / "bl.json"),
            "resolution": list(RESOLUTION), "window": list(mitsuba.crop), "spp": SPP,
            "bounces": max(shot.max_depth - 2, 0), "threads": 2}
    run = subprocess.run([python, str(SCRIPT), "--", json.dumps(args)], capture_output=True, text=True, timeout=900,
                         check=False)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    cycles = image_io.read_image(folder / "cycles.exr")
    facts = json.loads((folder / "bl.json").read_text())
    return {"shot": shot, "dir": out, "mitsuba": mitsuba, "cycles": cycles, "facts": facts}


def test_camera_comes_through(interop):
    facts = interop["facts"]
    assert facts["cameras"] == 1
    cam = facts["camera"]
    # float32 attributes: 1e-4 relative
    assert np.degrees(cam["angle_x_rad"]) == pytest.approx(FOV_DEG, rel=1e-4)
    assert cam["sensor_fit"] in ("AUTO", "HORIZONTAL")
    assert cam["sensor_width_mm"] == pytest.approx(36.0, rel=1e-4)   # full-frame film back
    assert cam["lens_mm"] == pytest.approx(18.0, rel=1e-4)           # 90 degrees over 36 mm
    assert cam["position_m"] == pytest.approx([0.0, CAMERA_HEIGHT_M, 0.0], abs=1e-6)
    assert cam["forward"] == pytest.approx([0.0, 0.0, 1.0], abs=1e-6)  # world +Z (docs/conventions.md)
    assert cam["up"] == pytest.approx([0.0, 1.0, 0.0], abs=1e-6)


def test_emitter_texture_feeds_emission_through_st(interop):
    wiring = interop["facts"]["emitter"]
    assert wiring["emission_from"] == "TEX_IMAGE"
    assert wiring["uv_from"] == "UVMAP" and wiring["uv_map"] == "st" and "st" in wiring["mesh_uv_layers"]
    assert os.path.samefile(wiring["image"], interop["shot"].emitter.texture_path)


def test_catchers_come_in_as_the_plate_they_stand_for(interop):
    """A plain import gives each catcher the emitter's texture on Emission Color through its own
    ``st``, a black base and emission strength 1: what the delegate renders it as."""
    catchers = interop["facts"]["catchers"]
    assert set(catchers) == {c.path.rsplit("/", 1)[1] for c in interop["shot"].catchers}
    for name, wiring in catchers.items():
        assert wiring["emission_from"] == "TEX_IMAGE", name
        assert wiring["uv_from"] == "UVMAP" and wiring["uv_map"] == "st" and "st" in wiring["mesh_uv_layers"], name
        assert os.path.samefile(wiring["image"], interop["shot"].emitter.texture_path), name
        assert wiring["colorspace"] == interop["facts"]["emitter"]["colorspace"], name
        assert wiring["base_color"] == pytest.approx([0.0, 0.0, 0.0]) and wiring["emission_strength"] == 1.0, name


def test_emitter_texture_colour_space_is_its_pixels(interop):
    """Blender reads the texture in the colour space its pixels are in (the EXR's own primaries)."""
    wiring = interop["facts"]["emitter"]
    oiio = image_io._oiio()
    chromaticities = oiio.ImageInput.open(wiring["image"]).spec().getattribute("chromaticities")
    assert chromaticities is not None, "the emission texture has no chromaticities"
    assert wiring["colorspace"] in BLENDER_SPACE_PRIMARIES, (
        f"Blender reads the emission texture as {wiring['colorspace']!r}, not as colour")
    # chromaticities are stored as float32: 1e-3
    assert tuple(chromaticities[:2]) == pytest.approx(BLENDER_SPACE_PRIMARIES[wiring["colorspace"]], abs=1e-3)


def _object_pixels(interop) -> dict:
    """Fully covered pixels (Mitsuba's ``mask.A`` = 1) of each object, by the bounding box of its projection."""
    from depthlight_usd.render.passes import project_points

    shot, mask = interop["shot"], interop["mitsuba"].aovs["mask"][..., 0]
    out = {}
    for obj in shot.objects:
        px, _ = project_points(shot.camera, obj.points, shot.resolution)
        (x0, y0), (x1, y1) = np.floor(px.min(axis=0)).astype(int), np.ceil(px.max(axis=0)).astype(int)
        box = np.zeros_like(mask, dtype=bool)
        box[max(y0, 0):y1 + 1, max(x0, 0):x1 + 1] = True
        out[obj.path.split("/")[3]] = box & (mask >= 1.0 - 1e-6)   # /World/Objects/<name>/...
    assert sum(inside.astype(int) for inside in out.values()).max() == 1, "objects overlap on screen; move them"
    return out


def test_objects_pass_agrees_with_cycles(interop):
    """Mean radiance per object and ACEScg channel, and the left/right ratio of
    each object's brightness, within 10 % of Cycles."""
    mitsuba_acescg = interop["mitsuba"].aovs["objects"][..., :3]
    space = interop["facts"]["working_space"]
    assert space == "Linear Rec.709", f"Blender's working space is {space}; convert it here first"
    cycles_acescg = colour.rec709_to_acescg(interop["cycles"][..., :3])
    pixels = _object_pixels(interop)
    report = {}
    for name, inside in pixels.items():
        assert inside.sum() >= 150, (name, int(inside.sum()))
        ours, theirs = mitsuba_acescg[inside].mean(axis=0), cycles_acescg[inside].mean(axis=0)
        cols = np.nonzero(inside)[1]
        left = inside & (np.arange(inside.shape[1])[None, :] < np.median(cols))
        right = inside & ~left
        lum_ours, lum_theirs = colour.luminance_acescg(mitsuba_acescg), colour.luminance_acescg(cycles_acescg)
        ratio_ours = lum_ours[left].mean() / lum_ours[right].mean()
        ratio_theirs = lum_theirs[left].mean() / lum_theirs[right].mean()
        report[name] = {"cycles_over_mitsuba": (theirs / ours).round(3).tolist(),
                        "left_right": [round(float(ratio_ours), 3), round(float(ratio_theirs), 3)]}
    print("Cycles vs Mitsuba objects pass:", report)
    for name, r in report.items():
        assert np.allclose(r["cycles_over_mitsuba"], 1.0, atol=AGREEMENT_REL), (name, r)
        assert r["left_right"][1] / r["left_right"][0] == pytest.approx(1.0, abs=AGREEMENT_REL), (name, r)
    # the silhouettes agree: Cycles' alpha over the fully covered pixels is 1 (0.02 for edge-adjacent noise)
    alpha = interop["cycles"][..., 3]
    for name, inside in pixels.items():
        assert alpha[inside].mean() == pytest.approx(1.0, abs=0.02), name


#: run by Blender's Python: import the layer given and print each catcher's Principled Base Color and
#: whether its Emission Color is fed, as JSON
_LOOK_PROBE = """
import bpy, json, sys
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.usd_import(filepath=sys.argv[-1])
out = {}
for ob in bpy.context.scene.objects:
    if ob.type == "MESH" and ob.parent is not None and ob.parent.name == "ShadowCatchers":
        nodes = ob.material_slots[0].material.node_tree.nodes
        p = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
        out[ob.name] = [list(p.inputs["Base Color"].default_value)[:3], p.inputs["Emission Color"].is_linked]
print("LOOKS" + json.dumps(out))
"""


def test_albedo_look_is_one_variant_selection_away(interop, tmp_path):
    """A layer over the shot that selects ``catcherLook = albedo`` gives Blender's importer the
    Lambertian card of ``depthlight:albedo`` (linear Rec.709) instead of the plate."""
    from pxr import Sdf, Usd

    from depthlight_usd.core.colour import acescg_to_rec709
    from depthlight_usd.usd.scene import open_shot

    catchers = {c.path.rsplit("/", 1)[1]: c for c in interop["shot"].catchers}
    layer = Sdf.Layer.CreateNew(str(tmp_path / "albedo_look.usda"))
    layer.subLayerPaths.append(str(interop["dir"] / "shot.usda"))
    over = Usd.Stage.Open(layer)
    for catcher in catchers.values():   # authored in the new layer, over the shot
        assert over.GetPrimAtPath(catcher.path).GetVariantSet("catcherLook").SetVariantSelection("albedo")
    layer.Save()
    run = subprocess.run([_bpy_python(), "-c", _LOOK_PROBE, "--", layer.realPath], capture_output=True, text=True,
                         timeout=300, check=False)
    line = next((x for x in run.stdout.splitlines() if x.startswith("LOOKS")), None)
    assert line is not None, run.stdout[-2000:] + run.stderr[-2000:]
    looks = json.loads(line[len("LOOKS"):])
    assert set(looks) == set(catchers)
    stage = open_shot(interop["dir"])
    for name, (base_colour, emission_fed) in looks.items():
        albedo = np.array(stage.GetPrimAtPath(catchers[name].path).GetAttribute("depthlight:albedo").Get())
        assert base_colour == pytest.approx(np.clip(acescg_to_rec709(albedo), 0, 1).tolist(), abs=1e-6), name
        assert not emission_fed, name


LIGHTS_SCRIPT = Path(__file__).with_name("bpy_lights_script.py")


def _blender_lights(python, layer, folder, **args) -> dict:
    """What ``bpy_lights_script.py`` reports of ``layer`` (see its docstring for ``args``)."""
    args = {"usd": str(layer), "out_json": str(folder / "lights.json"), "workdir": str(folder), **args}
    run = subprocess.run([python, str(LIGHTS_SCRIPT), "--", json.dumps(args)], capture_output=True, text=True,
                         timeout=600, check=False)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return json.loads((folder / "lights.json").read_text())


def _y_up_layer(path):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    return stage


def test_the_far_field_dome_comes_in_as_the_world_the_right_way_round(tmp_path):
    """The hybrid's far field, a ``UsdLux.DomeLight`` authored as the emitter stage does
    (``_author_dome``: lat-long ACEScg EXR, identity transform): Blender 5.0.1 makes it the
    World's Environment Texture, read as ACEScg, and the World seen along +X, +Z, +Y and -X
    (USD frame) is the radiance the delegate reads from the dome in those directions, so its
    orientation (a 90-degree turn about the up axis would swap the patches), colour space and
    strength come through. Into a scene without a World the importer puts nothing."""
    from depthlight_usd.core import conventions
    from depthlight_usd.stages import emitter
    from depthlight_usd.usd.scene import describe_lights

    python = _bpy_python()
    width, height = 256, 128
    dirs = conventions.panorama_directions(width, height)
    patches = {(1, 0, 0): (4.0, 0.2, 0.2), (0, 0, 1): (0.2, 4.0, 0.2), (0, 1, 0): (0.2, 0.2, 4.0),
               (-1, 0, 0): (3.0, 3.0, 0.2)}
    pano = np.full((height, width, 3), 0.1, np.float32)
    for axis, rgb in patches.items():
        pano[dirs @ np.array(axis, float) > np.cos(np.radians(12.0))] = rgb   # 24-degree discs
    image_io.write_exr(tmp_path / "far.exr", pano)
    stage = _y_up_layer(tmp_path / "dome.usda")
    emitter._author_dome(stage, "/World/DepthLight/FarField", "./far.exr")
    stage.GetRootLayer().Save()
    dome, _distant = describe_lights(stage, [])
    views = [list(axis) for axis in patches]
    facts = _blender_lights(python, tmp_path / "dome.usda", tmp_path, world=True, views=views)
    assert facts["world"] == {"exists": True, "texture_colorspace": "ACEScg"}
    assert facts["working_space"] == "Linear Rec.709"
    for axis, seen in zip(patches, facts["views"]):
        u, v = conventions.direction_to_uv(np.array(axis, float))
        expected = dome.radiance_rec709[int(v * height), int(u * width) % width]
        # a 5-degree view inside a 24-degree disc of one colour, 64 spp: only Cycles' colour
        # management (its OCIO ACEScg -> Rec.709 matrix against colour-science's) differs, ~1 %
        np.testing.assert_allclose(seen, expected, rtol=0.03, atol=0.02, err_msg=str(axis))
    bare = tmp_path / "bare"
    bare.mkdir()
    assert _blender_lights(python, tmp_path / "dome.usda", bare, world=False)["world"]["exists"] is False


def test_the_sun_comes_in_as_a_sun_lamp_and_cycles_lights_a_floor_with_its_irradiance(tmp_path):
    """A saturated sun authored as the emitter stage does (``author_sun``), imported by Blender:
    a Sun lamp pointing the same way with the authored colour; Blender's importer gives it 4x the
    Strength and 2x the Angle (its rule, ``usd_reader_light.cc``: ``energy = intensity * 4``,
    "approximately matches Karma"; ``sun_angle = 2 * angle``; docs/usd.md), and set as docs/usd.md
    says, Cycles lights a white Lambertian floor with ``E cos(theta) / pi``, ``E`` the irradiance
    the delegate reads from the layer."""
    from depthlight_usd.stages import emitter
    from depthlight_usd.usd.scene import describe_lights

    python = _bpy_python()
    toward = np.array([0.5, 0.6, -0.3]) / np.linalg.norm([0.5, 0.6, -0.3])
    sun = {"irradiance_acescg": [9.0, 5.0, 2.0], "angle_deg": 0.53, "direction": toward}
    layer = tmp_path / "sun.usda"
    stage = _y_up_layer(layer)
    light = emitter.author_sun(stage, sun)
    stage.GetRootLayer().Save()
    _dome, (read,) = describe_lights(stage, [])
    intensity, exposure = light.GetIntensityAttr().Get(), light.GetExposureAttr().Get()
    facts = _blender_lights(python, layer, tmp_path, intensity=intensity, exposure=exposure,
                            angle_deg=sun["angle_deg"])
    (lamp,) = facts["lights"]
    # float32 attributes and Blender's float matrices: 1e-5 per component (0.001 degrees)
    np.testing.assert_allclose(lamp["toward_usd"], toward, atol=1e-5)
    assert facts["working_space"] == "Linear Rec.709"
    np.testing.assert_allclose(np.array(lamp["colour"]) * intensity, read.irradiance_rec709, rtol=1e-5)
    assert lamp["strength"] == pytest.approx(4.0 * intensity * 2.0 ** exposure, rel=1e-5)   # Blender's rule
    assert lamp["angle_deg"] == pytest.approx(2.0 * sun["angle_deg"], rel=1e-4)              # Blender's rule
    # a 0.53-degree sun on a flat floor, 64 spp: the noise is the disc's sampling, well under 1 %
    expected = read.irradiance_rec709 * toward[1] / np.pi
    np.testing.assert_allclose(facts["as_documented"], expected, rtol=0.02)
    np.testing.assert_allclose(facts["as_imported"], 4.0 * expected, rtol=0.02)
