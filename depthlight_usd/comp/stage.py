"""Stage ``comp``: the AOVs composited into the plate.

Writes ``comp/comp.exr`` (ACEScg, 32-bit float), ``comp/comp.png`` (sRGB
display through OpenImageIO's OCIO config), ``comp/plate.exr`` (the plate as
composited: ACEScg at render resolution) and ``comp/comp.nk`` (the same
composite as a Nuke script). Options: ``bleeding`` (additive form with the
catcher term, see :mod:`depthlight_usd.comp.composite`), ``view`` (OCIO view
of ``sRGB - Display`` for the PNG, default ``Un-tone-mapped``).
"""

from __future__ import annotations

from pathlib import Path

from depthlight_usd.core import image_io, layout
from depthlight_usd.core.records import edited_files
from depthlight_usd.errors import InvalidParameterError, RenderError
from depthlight_usd.framework.stage import StageSpec

#: the options ``--set comp.KEY=VALUE`` (or ``depthlight comp`` flags) may set, with their types
OPTIONS = {"bleeding": bool, "view": str}


def _options(params) -> dict:
    options = params.stage_options("comp")
    SPEC.check_options(params, options)
    return options


def _inputs(params, shot_dir):
    return [layout.AOVS, *([params.plate_relpath] if params.input_path else [])]


def _parameters(params, preset):
    return {"options": _options(params)}


def composite_shot(shot_dir, params, aovs_rel: str, frame=None) -> tuple:
    """``(comp, plate)`` (ACEScg, render resolution) of the AOVs
    ``aovs_rel`` over the camera's plate at ``frame`` (None: a still)."""
    from depthlight_usd.comp.composite import composite, plate_acescg, read_aovs
    from depthlight_usd.usd.scene import describe_camera, open_shot, shot_aspect

    aovs = read_aovs(Path(shot_dir) / aovs_rel)
    height, width = aovs["objects"].shape[:2]
    stage = open_shot(Path(shot_dir) / layout.SHOT)
    aspect = shot_aspect(stage)
    if abs(width / aspect - height) > 1.0:  # the render's height is round(width / aspect): within a pixel
        raise RenderError(f"{aovs_rel} is {width}x{height} (aspect {width / height:.4g}) but the shot renders at "
                          f"aspect {aspect:.4g}: it was resized by hand or rendered for another camera; run "
                          f"'depthlight render' again")
    camera = describe_camera(stage, layout.CAMERA_PATH, (width, height), frame)
    if camera.plate is None:
        raise InvalidParameterError("the camera has no depthlight:plate; re-run 'depthlight stage camera'")
    plate_w, plate_h = image_io.image_size(camera.plate)
    if abs(height * plate_w / plate_h - width) > 1.0:  # resized to the render's size, the plate would be stretched
        raise RenderError(f"the plate is {plate_w}x{plate_h} (aspect {plate_w / plate_h:.4g}), the render {width}x{height} "
                          f"(aspect {width / height:.4g}): /Render/Settings resolution must keep the plate's aspect; "
                          f"fix it in layers/render.usda (or 'depthlight stage shot --force-overwrite') and render again")
    plate = plate_acescg(camera.plate, width, height)
    return composite(aovs, plate, bleeding=bool(_options(params).get("bleeding", False))), plate


def comp_frame(shot_dir, params, frame: int, record: dict) -> str:
    """Frame ``frame`` of a plate sequence: ``comp/comp.####.exr`` and the
    plate as composited, ``comp/plate.####.exr`` (each written to a hidden
    temporary name and renamed), from ``render/aovs.####.exr``; ``record``
    in the comp's header. Returns the comp's shot-relative path."""
    comp, plate = composite_shot(shot_dir, params, layout.frame_relpath(layout.AOVS_FRAMES, frame), frame)
    image_io.write_exr(Path(shot_dir) / layout.frame_relpath(layout.COMP_PLATE_FRAMES, frame), plate, force_float=True)
    rel = layout.frame_relpath(layout.COMP_FRAMES, frame)
    image_io.write_exr(Path(shot_dir) / rel, comp, force_float=True, record=record,
                       attributes={"depthlight:frame": int(frame)})
    return rel


def _compute(ctx):
    from depthlight_usd.comp.nuke import write_nuke_script

    options = _options(ctx.params)
    comp, plate = composite_shot(ctx.shot_dir, ctx.params, layout.AOVS)
    height, width = comp.shape[:2]
    bleeding = bool(options.get("bleeding", False))
    ctx.write_exr(layout.COMP, comp, force_float=True)
    ctx.write_exr(layout.COMP_PLATE, plate, force_float=True)
    ctx.write_png(layout.COMP_PNG, image_io.display_srgb(comp, options.get("view", "Un-tone-mapped")))
    write_nuke_script(ctx.path(layout.NUKE), width, height, bleeding=bleeding)
    form = "additive (plate + catcher)" if bleeding else "ratio (plate x shadow)"
    edited = [f"{layout.AOVS} is not the file 'depthlight render' wrote (edited by hand or by another tool): "
              f"composited as it is"] if edited_files(ctx.shot_dir, [layout.AOVS]) else []
    return [f"{width}x{height}, {form}", *edited]


SPEC = StageSpec(
    name="comp",
    version=1,
    outputs=(layout.COMP, layout.COMP_PNG, layout.NUKE, layout.COMP_PLATE),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    options=OPTIONS,
    description="differential composite into the plate: EXR, PNG and a Nuke script",
)
