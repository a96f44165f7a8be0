"""Stage ``render``: the Mitsuba delegate renders the shot's AOVs.

Reads the composed ``shot.usda`` (never the layer files one by one), renders
the passes of :mod:`depthlight_usd.render.passes` and writes
``render/aovs.exr`` (channels of DESIGN.md, ACEScg chromaticities, the
camera's ``worldToCamera`` / ``worldToNDC``, 32-bit float) and two previews,
``render/objects.png`` (objects over black) and ``render/shadow.png``.

Options (``--set render.KEY=VALUE`` or ``depthlight render`` flags):
``quality`` (spp, path depth and width of that preset instead of the
shot's), ``spp``, ``max_depth``, ``width_px`` (height follows the plate),
``variant`` (``llvm_ad_rgb`` / ``scalar_rgb``; default: the best that works),
``sampling`` (light sampling method, :mod:`depthlight_usd.render.lights`),
``sampler`` (pixel sampler, ``multijitter`` or ``independent``), ``light``
(``mesh``, the emissive mesh, or ``envmap``: the same panorama infinitely far,
the regular HDRI baseline), ``seed``, ``crop`` (render only where objects and catchers are; default true).

Header matrices follow OpenEXR / Imath: row vectors, ``p_camera = p_world @
worldToCamera`` with the USD camera space (looking down -Z, +Y up);
``worldToNDC`` maps to the screen window [-1, 1]^2 after the divide by w
(+x right, +y up).
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import colour
from depthlight_usd.core.presets import get_preset
from depthlight_usd.core.stage import StageSpec, stage_runner
from depthlight_usd.errors import InvalidParameterError

AOVS = "render/aovs.exr"
OBJECTS_PREVIEW = "render/objects.png"
SHADOW_PREVIEW = "render/shadow.png"
OPTIONS = {"quality", "spp", "max_depth", "width_px", "variant", "sampling", "sampler", "seed", "crop", "light"}


def render_options(params) -> dict:
    options = params.stage_options("render")
    unknown = set(options) - OPTIONS
    if unknown:
        raise InvalidParameterError(f"unknown render options {sorted(unknown)}; known: {sorted(OPTIONS)}")
    return options


def render_settings(params, plate_size_px) -> dict:
    """spp, max_depth and resolution this render uses."""
    options = render_options(params)
    preset = get_preset(options.get("quality", params.quality))
    width = int(options.get("width_px", preset.render_width_px))
    spp = int(options.get("spp", preset.spp))
    max_depth = int(options.get("max_depth", preset.max_depth))
    if not (1 <= width <= 16384):
        raise InvalidParameterError(f"render width must be 1..16384 pixels, got {width}")
    if spp < 1 or max_depth < 1:
        raise InvalidParameterError(f"render spp and max_depth must be at least 1, got {spp} and {max_depth}")
    pw, ph = plate_size_px
    return {"quality": preset.name, "spp": spp, "max_depth": max_depth,
            "resolution": (width, max(1, round(width * ph / pw)))}


def _inputs(params):
    from depthlight_usd.stages.hdr import HDR
    from depthlight_usd.stages.shot import SUBLAYERS

    return [*SUBLAYERS, HDR]


def _parameters(params, preset):
    return {"options": render_options(params), "quality": params.quality}


def _compute(ctx):
    from depthlight_usd.comp.composite import aov_channel_names, display_srgb, pack_aovs
    from depthlight_usd.render.passes import render_passes
    from depthlight_usd.render.scene import describe_shot, open_shot
    from depthlight_usd.render.variant import choose_variant
    from depthlight_usd.stages.camera import plate_size_px

    options = render_options(ctx.params)
    settings = render_settings(ctx.params, plate_size_px(ctx.params, ctx.shot_dir))
    variant = choose_variant(options.get("variant"), log=ctx.log)
    shot = describe_shot(open_shot(ctx.path("shot.usda")), resolution=settings["resolution"], spp=settings["spp"],
                         max_depth=settings["max_depth"])
    result = render_passes(shot, sampling=options.get("sampling"), sampler=options.get("sampler"),
                           representation=options.get("light", "mesh"),
                           seed=int(options.get("seed", 0)),
                           crop=bool(options.get("crop", True)), log=ctx.log)
    cam = shot.camera
    attributes = {"worldToCamera": cam.world_to_camera.astype(np.float32).ravel(),
                  "worldToNDC": cam.world_to_ndc.astype(np.float32).ravel(),
                  "depthlight:variant": variant, "depthlight:spp": settings["spp"],
                  "depthlight:maxDepth": settings["max_depth"], "depthlight:quality": settings["quality"],
                  "depthlight:lightSampling": result.sampling, "depthlight:pixelSampler": result.sampler}
    ctx.write_exr(AOVS, pack_aovs(result.aovs), channels=aov_channel_names(), force_float=True, attributes=attributes)
    ctx.write_png(OBJECTS_PREVIEW, display_srgb(result.aovs["objects"][..., :3]))
    ctx.write_png(SHADOW_PREVIEW, colour.srgb_encode(np.clip(result.aovs["shadow"], 0.0, 1.0)))
    w, h = settings["resolution"]
    crop = "full frame" if result.crop is None or result.crop == (0, 0, w, h) else f"crop {result.crop}"
    seconds = ", ".join(f"{k} {v:.1f} s" for k, v in result.seconds.items() if k != "total")
    return [f"{w}x{h}, {settings['spp']} spp, depth {settings['max_depth']}, {variant}, {result.sampling} light sampling, "
            f"{result.sampler} pixel samples, "
            f"{crop}", seconds, *result.notes]


SPEC = StageSpec(
    name="render",
    version=1,
    outputs=(AOVS, OBJECTS_PREVIEW, SHADOW_PREVIEW),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    description="Mitsuba delegate: lighting, shadow, catcher, mask and depth AOVs",
)

run = stage_runner(SPEC.name)
