"""Stage ``render``: the Mitsuba delegate renders the shot's AOVs.

Reads the composed ``shot.usda`` (never the layer files one by one), renders
the passes of :mod:`depthlight_usd.render.passes` and writes
``render/aovs.exr`` (channels of docs/conventions.md, ACEScg chromaticities, the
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

from pathlib import Path

import numpy as np

from depthlight_usd.core import colour, image_io, layout
from depthlight_usd.core.presets import get_preset
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.scene import (
    authored_render_settings,
    describe_shot,
    open_shot,
    shot_aspect,
    shot_dependencies,
)

#: the options ``--set render.KEY=VALUE`` (or ``depthlight render`` flags) may set, with their types
OPTIONS = {"quality": str, "spp": int, "max_depth": int, "width_px": int, "variant": str, "sampling": str,
           "sampler": str, "seed": int, "crop": bool, "light": str}


#: bounds of the render's numbers: Mitsuba's sampler seed is an unsigned 32-bit integer; a million spp
#: is weeks at preview on this kind of machine, a path depth of 1024 far beyond what converges
SEED_RANGE, MAX_SPP, MAX_PATH_DEPTH, MAX_WIDTH_PX = (0, 2 ** 32 - 1), 1_000_000, 1024, 16384
#: an authored resolution's width / height bound (16: far beyond any film back, 2.39:1 scope or 360 strip)
MAX_ASPECT = 16


def check_render_options(options: dict) -> None:
    """The render options' values (their types are the stage's check): one
    line naming the option and its range, before anything runs."""
    from depthlight_usd.core.presets import get_preset
    from depthlight_usd.render import lights
    from depthlight_usd.render.mitsuba_scene import LIGHT_REPRESENTATIONS
    from depthlight_usd.render.variant import VARIANTS

    if "quality" in options:
        get_preset(options["quality"])
    ranges = {"spp": (1, MAX_SPP), "max_depth": (1, MAX_PATH_DEPTH), "width_px": (1, MAX_WIDTH_PX), "seed": SEED_RANGE}
    for key, (lo, hi) in ranges.items():
        if key in options and not lo <= int(options[key]) <= hi:
            flag = {"width_px": "width", "max_depth": "max-depth"}.get(key, key)
            raise InvalidParameterError(f"render {key} (--{flag}) must be {lo}..{hi}, got {options[key]}")
    if options.get("variant") is not None and options["variant"] not in VARIANTS:
        raise InvalidParameterError(f"unknown --variant {options['variant']!r}; choose one of {', '.join(VARIANTS)}")
    if options.get("sampling") is not None:
        lights.METHODS.get(options["sampling"])
    if options.get("sampler") not in (None, "multijitter", "independent"):
        raise InvalidParameterError(f"unknown --sampler {options['sampler']!r}; choose multijitter or independent")
    if options.get("light") not in (None, *LIGHT_REPRESENTATIONS):
        raise InvalidParameterError(f"unknown --light {options['light']!r}; choose one of "
                                    f"{', '.join(LIGHT_REPRESENTATIONS)}")


def render_options(params) -> dict:
    options = params.stage_options("render")
    SPEC.check_options(params, options)
    check_render_options(options)
    return options


def pack_aovs(aovs: dict) -> np.ndarray:
    """``(H, W, 14)`` array in :func:`~depthlight_usd.core.layout.aov_channel_names` order."""
    return np.concatenate([np.asarray(aovs[name], np.float32).reshape(*aovs[name].shape[:2], -1)
                           for name in layout.AOV_CHANNELS], axis=-1)


def _checked_authored(raw: dict, overridden) -> dict:
    """The shot's ``/Render/Settings`` values (``raw``: :func:`authored_render_settings`), each in the range a flag
    would be (a hand edit in usdview or Houdini is read, not trusted), but
    those in ``overridden`` (a flag or ``--quality`` replaces them): one
    line naming the attribute, the layer that authors it and the fix. The
    resolution is always checked: the render's aspect comes from it."""
    ranges = {"spp": (1, MAX_SPP), "max_depth": (1, MAX_PATH_DEPTH)}
    names = {"resolution": ("resolution", "--width"), "spp": ("depthlight:spp", "--spp"),
             "max_depth": ("depthlight:maxDepth", "--max-depth")}
    out = {}
    for key, authored in raw.items():
        if key == "camera" or key in overridden:
            continue
        value, layer = authored
        name, flag = names[key]
        if key == "resolution":
            bad = not all(1 <= v <= MAX_WIDTH_PX for v in value) or not 1 / MAX_ASPECT <= value[0] / value[1] <= MAX_ASPECT
            allowed, fix = (f"1..{MAX_WIDTH_PX} px a side, width / height within 1/{MAX_ASPECT}..{MAX_ASPECT}",
                            "fix it in that layer: the render's aspect comes from it")
        else:
            bad = not ranges[key][0] <= value <= ranges[key][1]
            allowed, fix = f"{ranges[key][0]}..{ranges[key][1]}", f"fix it in that layer, or override it with {flag}"
        if bad:
            raise InvalidParameterError(f"/Render/Settings {name} = {value} (authored in {layer}) is out of "
                                        f"range ({allowed}); {fix}")
        out[key] = value
    return out


def render_settings(params, shot) -> dict:
    """spp, max_depth and resolution this render uses: the options (a
    ``quality`` option: that preset's), else what the shot's
    ``/Render/Settings`` authors (``resolution``, ``depthlight:spp``,
    ``depthlight:maxDepth``: the shot stage writes the run's preset and the
    shot's render options there, a DCC user may change them), else the
    shot's preset. A width option
    or a preset keeps the authored aspect (else the camera apertures')."""
    options = render_options(params)
    preset = get_preset(options.get("quality", params.quality))
    overridden = {"spp", "max_depth"} if "quality" in options else {k for k in ("spp", "max_depth") if k in options}
    raw = authored_render_settings(shot)
    authored = _checked_authored(raw, overridden)
    spp = int(options.get("spp", authored.get("spp", preset.spp)))
    max_depth = int(options.get("max_depth", authored.get("max_depth", preset.max_depth)))  # options: checked
    if "width_px" not in options and "quality" not in options and "resolution" in authored:
        resolution = authored["resolution"]
    else:
        width = int(options.get("width_px", preset.render_width_px))
        resolution = (width, max(1, round(width / shot_aspect(shot))))
    notes = []  # an authored value the shot's render options (flags given now or recorded before) override: said
    for key, value, flag in (("spp", spp, "--spp"), ("max_depth", max_depth, "--max-depth")):
        if key in raw and key in overridden and raw[key][0] != value:
            notes.append(f"/Render/Settings {key} = {raw[key][0]} (in {raw[key][1]}) is overridden by the shot's render option "
                         f"{value} ({flag}, given now or by an earlier command); give {flag} to change it")
    return {"quality": preset.name, "spp": spp, "max_depth": max_depth, "resolution": tuple(resolution),
            "notes": notes}


def _inputs(params, shot_dir):
    """Every file the composed shot reads (layers, textures, assets, the
    plate), found by USD's own dependency walk, so a shot written by any tool
    re-renders when one of them changes."""
    return shot_dependencies(shot_dir / layout.SHOT, shot_dir, with_root=True)


def _parameters(params, preset):
    return {"options": render_options(params), "quality": params.quality}


def render_aovs(shot_usda, params, log, frame=None):
    """The passes of the shot ``shot_usda`` at ``frame`` (None: a still):
    ``(packed AOVs (H, W, 14), EXR header attributes, the passes' result,
    settings, variant)``."""
    from depthlight_usd.render.passes import render_passes
    from depthlight_usd.render.variant import choose_variant

    options = render_options(params)
    stage = open_shot(shot_usda)
    settings = render_settings(params, stage)
    variant = choose_variant(options.get("variant"), log=log)
    shot = describe_shot(stage, resolution=settings["resolution"], spp=settings["spp"],
                         max_depth=settings["max_depth"], frame=frame)
    result = render_passes(shot, sampling=options.get("sampling"), sampler=options.get("sampler"),
                           representation=options.get("light", "mesh"),
                           seed=int(options.get("seed", 0)),
                           crop=bool(options.get("crop", True)), log=log)
    cam = shot.camera
    attributes = {"worldToCamera": cam.world_to_camera.astype(np.float32).ravel(),
                  "worldToNDC": cam.world_to_ndc.astype(np.float32).ravel(),
                  "depthlight:variant": variant, "depthlight:spp": settings["spp"],
                  "depthlight:maxDepth": settings["max_depth"], "depthlight:quality": settings["quality"],
                  "depthlight:lightSampling": result.sampling, "depthlight:pixelSampler": result.sampler}
    if frame is not None:
        attributes["depthlight:frame"] = int(frame)
    return pack_aovs(result.aovs), attributes, result, settings, variant


def render_frame(shot_dir, params, frame: int, record: dict, log) -> str:
    """Frame ``frame`` of a plate sequence into ``render/aovs.####.exr``
    (:data:`~depthlight_usd.core.layout.AOVS_FRAMES`), written to a hidden
    temporary name and renamed (a killed render leaves no half-written
    frame), ``record`` in its header. Returns the shot-relative path."""
    packed, attributes, _result, _settings, _variant = render_aovs(Path(shot_dir) / layout.SHOT, params, log, frame)
    rel = layout.frame_relpath(layout.AOVS_FRAMES, frame)
    image_io.write_exr(Path(shot_dir) / rel, packed, channels=layout.aov_channel_names(), force_float=True,
                       attributes=attributes, record=record)
    return rel


def _compute(ctx):
    packed, attributes, result, settings, variant = render_aovs(ctx.path(layout.SHOT), ctx.params, ctx.log)
    ctx.write_exr(layout.AOVS, packed, channels=layout.aov_channel_names(), force_float=True,
                  attributes=attributes)
    ctx.write_png(layout.OBJECTS_PREVIEW, image_io.display_srgb(result.aovs["objects"][..., :3]))
    ctx.write_png(layout.SHADOW_PREVIEW, colour.srgb_encode(np.clip(result.aovs["shadow"], 0.0, 1.0)))
    w, h = settings["resolution"]
    crop = ", ".join(f"{part} passes {'full frame' if window == (0, 0, w, h) else f'crop {window}'}"
                     for part, window in result.windows.items() if window is not None) or "no object: depth only"
    seconds = ", ".join(f"{k} {v:.1f} s" for k, v in result.seconds.items() if k != "total")
    return [f"{w}x{h}, {settings['spp']} spp, depth {settings['max_depth']}, {variant}, {result.sampling} light sampling, "
            f"{result.sampler} pixel samples, "
            f"{crop}", seconds, *settings["notes"], *result.notes]


SPEC = StageSpec(
    name="render",
    version=2,
    outputs=(layout.AOVS, layout.OBJECTS_PREVIEW, layout.SHADOW_PREVIEW),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    options=OPTIONS,
    description="Mitsuba delegate: lighting, shadow, catcher, mask and depth AOVs",
)
