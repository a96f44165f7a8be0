"""Stage ``hdr``: the LDR panorama becomes an HDR radiance panorama.

Writes ``textures/pano_hdr_estimate.exr``: linear ACEScg radiance, 32-bit
float, AP1 chromaticities; a valid UsdLux DomeLight texture as it stands. The
``light`` stage fits its light intensities to the photo and writes the
emission texture ``textures/pano_hdr.exr`` from it.

Method ``itm`` (default): inverse tone mapping with light-source boosting.
Unsaturated pixels keep their linear value, so renders lit by the panorama
match the plate. Clipped pixels (any Rec.709 channel of the sRGB-encoded
value at or above ``clip_threshold``) are grouped into connected regions
(8-connected, wrapping at u = 0/1); each region k is a light source (lamp,
window, sun) whose peak gain is set by its solid angle Omega_k::

    g_k = clip(light_gain * (reference_sr / Omega_k) ** size_exponent, 1, max_gain)

so small bright regions (lamps) get more than large ones (windows), as
their clipped energy is more concentrated. Inside a region the gain ramps
from 1 at its border to g_k at its core with the distance to the border
``s``: ``b(x) = 1 + (g_k - 1) * smoothstep(min(1, s / (ramp * r_k)))`` with
``r_k`` the region's equivalent radius in pixels, and the radiance is
``L = L_lin * b``. This is the expand-map idea of Banterle et al. 2006
("Inverse tone mapping", doi:10.1145/1174429.1174489) with the bright-region
classification of Didyk et al. 2008 ("Enhancement of bright video features
for HDR displays", doi:10.1111/j.1467-8659.2008.01265.x), simplified to one
gain law per region.

Method ``file``: an HDR panorama you supply for the photo (``--set
hdr.path=FILE``: a lat-long .hdr/.exr, linear Rec.709, e.g. captured on set
with the plate, in the plate's exposure), converted to ACEScg and resized to
the panorama; NaN/Inf are refused.

For ``pano-hdr`` inputs the input radiance is used as it is (converted from
linear Rec.709 to ACEScg), resized to the preset's panorama size.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import ndimage

from depthlight_usd.core import conventions, image_io, layout
from depthlight_usd.core.colour import acescg_to_rec709, rec709_to_acescg, srgb_encode
from depthlight_usd.core.registry import Registry
from depthlight_usd.core.sampling import label_wrapped
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.framework.stage import StageSpec, model_inputs

METHODS = Registry("hdr", default="itm")


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@METHODS.register("itm", "inverse tone mapping: linear where unclipped, clipped regions boosted by size")
def inverse_tone_map(pano_ldr_acescg: np.ndarray, *, clip_threshold: float = 0.98, light_gain: float = 20.0,
                     reference_sr: float = 0.01, size_exponent: float = 0.5, max_gain: float = 1.0e4,
                     ramp: float = 0.5) -> np.ndarray:
    """LDR panorama (linear ACEScg, in [0, 1]) -> HDR radiance (linear ACEScg).

    Parameters
    ----------
    clip_threshold : float
        sRGB-encoded level from which a channel counts as clipped.
    light_gain : float
        Peak gain of a region of solid angle ``reference_sr`` steradians.
        Calibrated (``depthlight eval --suite hdr --size full --calibrate``,
        docs/eval.md) on the 10 CC0 panoramas of ../shared/data/hdri at 1024
        px, exposed like a phone: the fit of every clipped region's energy
        (log ratio, weighted by true energy) gives light_gain 45 with
        size_exponent 0, which leave-one-out worsens the sphere's energy
        (RMS log ratio 0.24 -> 1.11; 9 -> 2 of 10 panoramas in range); a fit
        of each panorama's clipped energy gives 19 and 0.44 (0.24 -> 0.34;
        9 -> 7 of 10). Neither beats 20 and 0.5, which are kept.
    size_exponent : float
        How fast the gain falls with region size (0: same gain for all);
        0.5, see ``light_gain``.
    max_gain : float
        Upper bound of any gain (keeps a one-pixel region finite).
    ramp : float
        Fraction of the region radius over which the gain rises from 1.
    """
    for name, value in (("clip_threshold", clip_threshold), ("light_gain", light_gain), ("max_gain", max_gain)):
        if not (np.isfinite(value) and value > 0):
            raise InvalidParameterError(f"hdr option {name} must be positive, got {value}")
    # the gain law's own range: a region's solid angle is 1e-6..4 pi sr, the ramp a share of its radius
    for name, value, lo, hi in (("reference_sr", reference_sr, 1e-6, 4 * np.pi), ("ramp", ramp, 1e-3, 10.0),
                                ("size_exponent", size_exponent, 0.0, 4.0)):
        if not (np.isfinite(value) and lo <= value <= hi and (value > 0 or name == "size_exponent")):
            raise InvalidParameterError(f"hdr option {name} must be in {lo:g}..{hi:g}, got {value}")
    rgb709 = acescg_to_rec709(pano_ldr_acescg)
    encoded_max = srgb_encode(rgb709).max(axis=-1)
    clipped = encoded_max >= clip_threshold
    labels, count = label_wrapped(clipped)
    gain_map = np.ones(clipped.shape, np.float64)
    if count:
        height, width = clipped.shape
        row_sr = conventions.pixel_solid_angle_sr(width, height)
        solid_angle = ndimage.sum_labels(np.broadcast_to(row_sr, clipped.shape), labels, np.arange(1, count + 1))
        area_px = ndimage.sum_labels(np.ones_like(gain_map), labels, np.arange(1, count + 1))
        gains = np.clip(light_gain * (reference_sr / np.maximum(solid_angle, 1e-12)) ** size_exponent, 1.0, max_gain)
        radius_px = np.sqrt(area_px / np.pi)
        # distance to the region border, with wrap: pad by a quarter width each side
        pad = width // 4
        padded = np.concatenate([clipped[:, -pad:], clipped, clipped[:, :pad]], axis=1) if pad else clipped
        dist = ndimage.distance_transform_edt(padded)[:, pad:pad + width] if pad else ndimage.distance_transform_edt(padded)
        inside = labels > 0
        k = labels[inside] - 1
        t = dist[inside] / np.maximum(ramp * radius_px[k], 1.0)
        gain_map[inside] = 1.0 + (gains[k] - 1.0) * _smoothstep(t)
    return (np.asarray(pano_ldr_acescg, np.float64) * gain_map[:, :, None]).astype(np.float32)


@METHODS.register("onnx", "LDR -> HDR network (LANet-style ONNX), rescaled to the unsaturated input")
def hdr_onnx(pano_ldr_acescg: np.ndarray, *, model=None, input_encoding: str | None = None,
             saturation: float = 0.95):
    """See :mod:`depthlight_usd.models.hdr`; returns ``(radiance, notes)``."""
    from depthlight_usd.models import hdr, runtime

    network = runtime.load_model(model, "hdr", "onnx")
    return hdr.ldr_to_hdr(pano_ldr_acescg, network, encoding=input_encoding, saturation=float(saturation))


@METHODS.register("file", "an HDR panorama you supply for the photo (lat-long, linear Rec.709)")
def hdr_file(pano_ldr_acescg: np.ndarray, *, path=None):
    if not path:
        raise InvalidParameterError("hdr method 'file' needs --set hdr.path=FILE (a lat-long .hdr/.exr panorama)")
    return hdr_from_file(path, pano_ldr_acescg.shape[1])


def hdr_from_file(path, pano_width_px: int, notes: list | None = None) -> np.ndarray:
    """An HDR panorama file (linear Rec.709) as ACEScg at the preset size;
    negative values (out-of-gamut colour from a conversion) are clamped to
    0, said in ``notes`` when given."""
    pixels = image_io.to_rgb(image_io.require_finite(image_io.read_image(path, what="HDR panorama"), path))
    negative = int((pixels < 0).any(axis=-1).sum())
    if negative and notes is not None:
        notes.append(f"{negative} texels of {Path(path).name} had negative values (out-of-gamut colour?): clamped "
                     f"to 0, {100 * negative / (pixels.shape[0] * pixels.shape[1]):.2g} % of the panorama")
    pixels = image_io.resize_area(np.maximum(pixels, 0.0), pano_width_px, pano_width_px // 2)
    return rec709_to_acescg(pixels).astype(np.float32)


def _inputs(params, shot_dir):
    return [params.source_relpath] if params.input_kind == "pano-hdr" else [layout.PANO_LDR, *model_inputs(params, "hdr")]


def _parameters(params, preset):
    return {"input_kind": params.input_kind, "pano_width_px": preset.pano_width_px,
            "options": params.stage_options("hdr")}


def _compute(ctx):

    params = ctx.params
    if params.input_kind == "pano-hdr":
        notes = ["HDR input used as radiance"]
        radiance = hdr_from_file(ctx.path(params.source_relpath), ctx.preset.pano_width_px, notes)
    else:
        ldr = ctx.read_texture(layout.PANO_LDR, 3)
        method = METHODS.get(params.method("hdr"))
        radiance = method.function(ldr, **params.stage_options("hdr"))
        notes = []
        if isinstance(radiance, tuple):  # (radiance, notes) from methods that have something to say
            radiance, notes = radiance
        notes = [*notes, f"peak radiance {float(radiance.max()):.3g}"]
    radiance = np.nan_to_num(radiance, nan=0.0, posinf=0.0, neginf=0.0)
    ctx.write_exr(layout.PANO_HDR_ESTIMATE, radiance, force_float=True)
    return notes


SPEC = StageSpec(
    name="hdr",
    version=1,
    outputs=(layout.PANO_HDR_ESTIMATE,),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    methods=METHODS,
    method_of=lambda params: params.method("hdr") if params.input_kind != "pano-hdr" else "itm",
    description="LDR panorama -> HDR radiance panorama (ACEScg, float)",
)
