"""Stage ``comp``: the AOVs composited into the plate.

Writes ``comp/comp.exr`` (ACEScg, 32-bit float), ``comp/comp.png`` (sRGB
display through OpenImageIO's OCIO config), ``comp/plate.exr`` (the plate as
composited: ACEScg at render resolution) and ``comp/comp.nk`` (the same
composite as a Nuke script). Options: ``bleeding`` (additive form with the
catcher term, see :mod:`depthlight_usd.comp.composite`), ``view`` (OCIO view
of ``sRGB - Display`` for the PNG, default ``Un-tone-mapped``).
"""

from __future__ import annotations

from depthlight_usd.core.stage import StageSpec, stage_runner
from depthlight_usd.errors import InvalidParameterError

COMP = "comp/comp.exr"
COMP_PNG = "comp/comp.png"
NUKE = "comp/comp.nk"
PLATE = "comp/plate.exr"
OPTIONS = {"bleeding", "view"}


def _options(params) -> dict:
    options = params.stage_options("comp")
    if set(options) - OPTIONS:
        raise InvalidParameterError(f"unknown comp options {sorted(set(options) - OPTIONS)}; known: {sorted(OPTIONS)}")
    return options


def _inputs(params):
    from depthlight_usd.render.stage import AOVS
    from depthlight_usd.stages.camera import plate_relpath

    return [AOVS, plate_relpath(params)]


def _parameters(params, preset):
    return {"options": _options(params)}


def _compute(ctx):
    from depthlight_usd.comp.composite import composite, display_srgb, plate_acescg, read_aovs
    from depthlight_usd.comp.nuke import write_nuke_script
    from depthlight_usd.render.scene import describe_camera, open_shot
    from depthlight_usd.render.stage import AOVS

    options = _options(ctx.params)
    aovs = read_aovs(ctx.path(AOVS))
    height, width = aovs["objects"].shape[:2]
    camera = describe_camera(open_shot(ctx.path("shot.usda")), "/World/Camera", (width, height))
    if camera.plate is None:
        raise InvalidParameterError("the camera has no depthlight:plate; re-run 'depthlight stage camera'")
    plate = plate_acescg(camera.plate, width, height)
    bleeding = bool(options.get("bleeding", False))
    comp = composite(aovs, plate, bleeding=bleeding)
    ctx.write_exr(COMP, comp, force_float=True)
    ctx.write_exr(PLATE, plate, force_float=True)
    ctx.write_png(COMP_PNG, display_srgb(comp, options.get("view", "Un-tone-mapped")))
    write_nuke_script(ctx.path(NUKE), width, height, bleeding=bleeding)
    form = "additive (plate + catcher)" if bleeding else "ratio (plate x shadow)"
    return [f"{width}x{height}, {form}"]


SPEC = StageSpec(
    name="comp",
    version=1,
    outputs=(COMP, COMP_PNG, NUKE, PLATE),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    description="differential composite into the plate: EXR, PNG and a Nuke script",
)

run = stage_runner(SPEC.name)
