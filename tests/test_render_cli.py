"""depthlight render / comp on the sample shot: files, EXR channels and header,
the composite formula, the Nuke script (parsed and evaluated), bad input."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from depthlight_usd.console.main import main
from depthlight_usd.core import image_io


@pytest.fixture(scope="module")
def rendered_shot(sample_shot, tmp_path_factory):
    import shutil

    shot = tmp_path_factory.mktemp("rendered") / "shot"
    shutil.copytree(sample_shot, shot)
    assert main(["render", str(shot / "shot.usda"), "--width", "160", "--spp", "8"]) == 0
    assert main(["comp", str(shot)]) == 0
    return shot


def _exr_channels(path):
    """Header (read by the OpenEXR module) and each channel by its full name (OIIO)."""
    import OpenEXR
    import OpenImageIO as oiio

    with OpenEXR.File(str(path)) as f:
        header = {k: (np.array(v) if not isinstance(v, (str, int, float)) else v) for k, v in f.header().items()}
    buf = oiio.ImageBuf(str(path))
    pixels = buf.get_pixels(oiio.FLOAT)
    return header, {name: pixels[..., i] for i, name in enumerate(buf.spec().channelnames)}


def test_aovs_exr_channels_and_header(rendered_shot):
    header, channels = _exr_channels(rendered_shot / "render" / "aovs.exr")
    expected = {"objects.R", "objects.G", "objects.B", "objects.A", "shadow.R", "shadow.G", "shadow.B",
                "catcher.R", "catcher.G", "catcher.B", "mask.A", "depth.Z"}
    assert expected <= set(channels)
    assert np.allclose(np.ravel(header["chromaticities"]),
                       (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767), atol=1e-5)
    w2c = np.asarray(header["worldToCamera"], dtype=np.float64).reshape(4, 4)
    w2ndc = np.asarray(header["worldToNDC"], dtype=np.float64).reshape(4, 4)
    # the camera sits at (0, 1.2, 0): worldToCamera takes it to the origin (row vectors, Imath)
    assert np.allclose(np.array([0.0, 1.2, 0.0, 1.0]) @ w2c, [0, 0, 0, 1], atol=1e-5)
    # the bunny's base (0.4, 0.76, 2.2) projects where the mask says the bunny is
    p = np.array([0.4, 0.76 + 0.08, 2.2, 1.0]) @ w2ndc
    x_ndc, y_ndc = p[:2] / p[3]
    mask = channels["mask.A"]
    h, w = mask.shape
    ys, xs = np.nonzero(mask > 0.5)
    assert mask.max() == pytest.approx(1.0)
    x_px, y_px = (x_ndc + 1) / 2 * w, (1 - y_ndc) / 2 * h
    assert xs.min() - 2 <= x_px <= xs.max() + 2 and ys.min() - 2 <= y_px <= ys.max() + 2
    assert np.array_equal(channels["objects.A"], mask)
    for name in expected:
        assert np.isfinite(channels[name]).all(), name
    assert channels["depth.Z"].min() > 0  # every pixel sees the emitter mesh (a closed room)


def test_comp_is_the_formula_and_png_is_display(rendered_shot):
    from depthlight_usd.comp.composite import read_aovs

    aovs = read_aovs(rendered_shot / "render" / "aovs.exr")
    plate = image_io.read_image(rendered_shot / "comp" / "plate.exr")[..., :3]
    comp = image_io.read_image(rendered_shot / "comp" / "comp.exr")[..., :3]
    expected = aovs["objects"][..., :3] + (1 - aovs["objects"][..., 3:]) * plate * aovs["shadow"]
    assert np.allclose(comp, expected, atol=1e-6)
    png = image_io.read_image(rendered_shot / "comp" / "comp.png")
    assert png.shape[:2] == comp.shape[:2]
    # away from the object the composite is the plate: the PNG reproduces the photo there
    photo = image_io.read_image(next((rendered_shot / "source").iterdir()))
    small = image_io.resize_area(photo[..., :3], comp.shape[1], comp.shape[0])
    alpha = aovs["objects"][..., 3]
    far = (alpha == 0) & (np.abs(aovs["shadow"] - 1).max(axis=-1) < 1e-6)
    assert far.mean() > 0.5
    # 8-bit encode/decode plus the area resize: 2/255
    assert np.abs(png[..., :3][far] - small[far]).mean() < 2 / 255


# --- a tiny .nk interpreter: enough of Nuke's stack semantics to run comp.nk ----------------------

def _parse_nk(text):
    ops = []
    for m in re.finditer(r"^(\w+) \{\n(.*?)^\}|^set (\w+) \[stack 0\]|^push \$(\w+)", text, re.M | re.S):
        if m.group(1):
            knobs = {}
            for line in m.group(2).splitlines():
                key, _, value = line.strip().partition(" ")
                knobs[key] = value.strip('"').replace('\\"', '"')
            ops.append(("node", m.group(1), knobs))
        elif m.group(3):
            ops.append(("set", m.group(3)))
        else:
            ops.append(("push", m.group(4)))
    return ops


def _run_nk(path: Path):
    from depthlight_usd.comp.nuke import SCRIPT_DIR

    ops = _parse_nk(path.read_text())
    stack, variables, names, written = [], {}, set(), {}
    for op in ops:
        if op[0] == "set":
            variables[op[1]] = stack[-1]
            continue
        if op[0] == "push":
            assert op[1] in variables, f"push of undefined ${op[1]}"
            stack.append(variables[op[1]])
            continue
        _, kind, knobs = op
        if "name" in knobs:
            assert knobs["name"] not in names, f"duplicate node name {knobs['name']}"
            names.add(knobs["name"])
        n_inputs = int(knobs.get("inputs", 1))
        inputs = [stack.pop() for _ in range(n_inputs)] if kind not in ("Root",) else []  # top = input 0
        if kind == "Root":
            continue
        if kind == "Read":
            assert knobs["file"].startswith(SCRIPT_DIR) and knobs.get("raw") == "true"
            file = (path.parent / knobs["file"][len(SCRIPT_DIR) + 1:]).resolve()
            assert file.is_file(), file
            _header, channels = _exr_channels(file)
            layers = {}
            for name, px in channels.items():
                layer, _, chan = name.rpartition(".")
                layers.setdefault(layer or "rgba", {})[chan] = px
            stack.append(layers)
        elif kind == "Shuffle":
            layer = inputs[0][knobs["in"]]
            fill = 1.0 if knobs.get("alpha") == "white" else 0.0
            a = layer.get("A", np.full_like(layer["R"], fill))
            stack.append({"rgba": {"R": layer["R"], "G": layer["G"], "B": layer["B"], "A": a}})
        elif kind == "Merge2":
            b, a = inputs[0]["rgba"], inputs[1]["rgba"]
            op_name = knobs["operation"]
            out = {}
            for c in "RGB":
                out[c] = {"multiply": a[c] * b[c], "plus": a[c] + b[c], "over": a[c] + b[c] * (1 - a["A"])}[op_name]
            out["A"] = b.get("A", np.zeros_like(b["R"])) if knobs.get("output") == "rgb" else a["A"] + b.get(
                "A", 0) * (1 - a["A"])
            stack.append({"rgba": out})
        elif kind == "Write":
            assert knobs["file"].startswith(SCRIPT_DIR)
            rgba = inputs[0]["rgba"]
            written[knobs["file"]] = np.stack([rgba[c] for c in "RGB"], axis=-1)
        else:
            raise AssertionError(f"unexpected node {kind}")
    return written


def test_nuke_script_references_resolve_and_reproduce_the_comp(rendered_shot):
    written = _run_nk(rendered_shot / "comp" / "comp.nk")
    assert len(written) == 1
    ours = image_io.read_image(rendered_shot / "comp" / "comp.exr")[..., :3]
    (nuke,) = written.values()
    assert np.allclose(nuke, ours, atol=1e-6)


def test_bleeding_script_is_additive(rendered_shot, tmp_path):
    import shutil

    shot = tmp_path / "bleed"
    shutil.copytree(rendered_shot, shot)
    assert main(["comp", str(shot), "--bleeding"]) == 0
    from depthlight_usd.comp.composite import read_aovs

    aovs = read_aovs(shot / "render" / "aovs.exr")
    plate = image_io.read_image(shot / "comp" / "plate.exr")[..., :3]
    comp = image_io.read_image(shot / "comp" / "comp.exr")[..., :3]
    assert np.allclose(comp, aovs["objects"][..., :3] + (1 - aovs["objects"][..., 3:]) * (plate + aovs["catcher"]),
                       atol=1e-6)
    (nuke,) = _run_nk(shot / "comp" / "comp.nk").values()
    assert np.allclose(nuke, comp, atol=1e-6)


def test_render_again_is_skipped_unless_something_changed(rendered_shot, capsys):
    capsys.readouterr()
    assert main(["render", str(rendered_shot), "--width", "160", "--spp", "8"]) == 0
    assert "[   render] skipped (unchanged)" in capsys.readouterr().out
    assert main(["render", str(rendered_shot), "--width", "160", "--spp", "8", "--force"]) == 0
    assert "[   render] skipped" not in capsys.readouterr().out


def test_comp_before_render_and_bad_shot_fail_cleanly(shot_copy, tmp_path, capsys):
    assert main(["comp", str(shot_copy)]) == 1
    err = capsys.readouterr().err
    assert "run 'depthlight render" in err and err.count("\n") == 1
    assert main(["render", str(tmp_path / "nope")]) == 1
    assert "not a DepthLight shot" in capsys.readouterr().err
    assert main(["render", str(shot_copy), "--spp", "0"]) == 1
    assert "spp" in capsys.readouterr().err
    assert not (shot_copy / "render").exists()


@pytest.mark.parametrize("damage, expected", [("truncate", "damaged or truncated"), ("nan", "NaN/Inf values (shadow)")])
def test_comp_refuses_damaged_aovs_and_keeps_its_comp(rendered_shot, tmp_path, capsys, damage, expected):
    """Half an aovs.exr (its missing chunks would read as 0) or NaN in it: one line, exit 1, the
    comp as it was."""
    import shutil

    shot = tmp_path / "shot"
    shutil.copytree(rendered_shot, shot)
    aovs = shot / "render" / "aovs.exr"
    if damage == "truncate":
        aovs.write_bytes(aovs.read_bytes()[: aovs.stat().st_size // 2])
    else:
        import OpenImageIO as oiio

        buf = oiio.ImageBuf(str(aovs))
        spec = buf.spec()
        pixels = buf.get_pixels(oiio.FLOAT)
        pixels[2:4, 2:4, list(spec.channelnames).index("shadow.R")] = np.nan
        out = oiio.ImageOutput.create(str(aovs))
        out.open(str(aovs), spec)
        out.write_image(pixels)
        out.close()
    comp = (shot / "comp" / "comp.exr").read_bytes()
    capsys.readouterr()
    assert main(["comp", str(shot), "--force"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and "run 'depthlight render' again" in err[0], err
    assert (shot / "comp" / "comp.exr").read_bytes() == comp


def test_comp_of_aovs_resized_by_hand(rendered_shot, tmp_path, capsys):
    """AOVs resized to another aspect would stretch the plate: one line, exit 1, the comp kept. At
    the shot's aspect they are composited as they are, and the comp says they are not the render's."""
    import shutil

    import OpenImageIO as oiio

    shot = tmp_path / "shot"
    shutil.copytree(rendered_shot, shot)
    aovs = shot / "render" / "aovs.exr"
    width, height = image_io.image_size(aovs)
    comp = (shot / "comp" / "comp.exr").read_bytes()

    def resize(w, h):
        src = oiio.ImageBuf(str(aovs))
        out = oiio.ImageBufAlgo.resize(src, roi=oiio.ROI(0, w, 0, h, 0, 1, 0, src.nchannels))
        assert out.write(str(tmp_path / "resized.exr")), out.geterror()
        shutil.move(tmp_path / "resized.exr", aovs)

    resize(width, height // 2)
    capsys.readouterr()
    assert main(["comp", str(shot), "--force"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the shot renders at aspect" in err[0] and "depthlight render" in err[0], err
    assert (shot / "comp" / "comp.exr").read_bytes() == comp
    resize(width // 2, round(width // 2 * height / width))
    assert main(["comp", str(shot), "--force"]) == 0
    assert "is not the file 'depthlight render' wrote" in capsys.readouterr().out
    assert image_io.image_size(shot / "comp" / "comp.exr") == (width // 2, round(width // 2 * height / width))


def test_a_plain_comp_keeps_the_shots_comp_choices(rendered_shot, tmp_path, capsys):
    """`comp` without flags changes nothing of a composited shot (it passed bleeding=false every time,
    so the shot's parameters and shot.usda were rewritten); --bleeding sticks until --no-bleeding."""
    import shutil

    from depthlight_usd.core.records import read_layer_record

    shot = tmp_path / "shot"
    shutil.copytree(rendered_shot, shot)
    root = (shot / "shot.usda").read_bytes()
    capsys.readouterr()
    assert main(["comp", str(shot)]) == 0
    assert "[     comp] skipped" in capsys.readouterr().out and (shot / "shot.usda").read_bytes() == root
    assert main(["comp", str(shot), "--bleeding"]) == 0
    bleeding = (shot / "comp" / "comp.exr").read_bytes()
    assert main(["comp", str(shot)]) == 0
    assert (shot / "comp" / "comp.exr").read_bytes() == bleeding
    assert read_layer_record(shot / "shot.usda") is not None
    assert main(["comp", str(shot), "--no-bleeding"]) == 0
    assert (shot / "comp" / "comp.exr").read_bytes() != bleeding
