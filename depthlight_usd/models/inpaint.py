"""Filling the unseen panorama with an inpainting network (LaMa-style contract).

Contract: inputs ``image`` ``1x3xHxW`` float32 sRGB-encoded RGB in [0, 1]
and ``mask`` ``1x1xHxW`` (1 = fill, 0 = keep), told apart by their channel
count (names are read from the model); output the image ``1x3xHxW`` in
[0, 1]. Dynamic sizes get the padded panorama rounded up to a multiple of 8
(edge-replicated); a fixed size gets it resized (OIIO filtered resize).

The panorama wraps at u = 0/1, an image does not: the panorama is padded by
``pad_frac`` of its width on each side with the columns from the other side
(wrap padding), filled, and cropped back. It is filled twice, once as it is
and once rolled by half a turn, and the two are blended with
``w(u) = sin^2(pi u)`` (the unrolled fill away from the seam, the rolled one,
whose middle the seam is, at it), so the seam is as continuous as the rest
even for a network with global layers. Seen pixels stay the photo exactly.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.models import runtime

MULTIPLE_PX = 8


def _inputs(model: runtime.Model) -> tuple:
    if len(model.inputs) != 2:
        raise model.fail(f"model has {len(model.inputs)} inputs, expected 2 (image, mask)",
                         "export the inpainting model with separate image and mask inputs")
    by_channels = {}
    for index, arg in enumerate(model.inputs):
        channels = arg.shape[1] if len(arg.shape) == 4 else None
        by_channels[channels] = index
    if 3 not in by_channels or 1 not in by_channels:
        raise model.fail("model inputs are not a 3-channel image and a 1-channel mask",
                         "see the inpainting contract in docs/models.md")
    image = model.image_input(by_channels[3], 3)
    mask = model.image_input(by_channels[1], 1)
    return image, mask


def _fill_once(model, srgb, hole, pad_px):
    from depthlight_usd.core import image_io

    (image_name, size), (mask_name, _) = _inputs(model)
    height, width = hole.shape
    padded = np.concatenate([srgb[:, -pad_px:], srgb, srgb[:, :pad_px]], axis=1) if pad_px else srgb
    padded_hole = np.concatenate([hole[:, -pad_px:], hole, hole[:, :pad_px]], axis=1) if pad_px else hole
    ph, pw = padded_hole.shape
    if size[0] and size[1]:
        model_h, model_w = size
        image = image_io.resize_area(padded, model_w, model_h)
        mask = (image_io.resize_area(padded_hole[:, :, None], model_w, model_h)[:, :, 0] > 0.01).astype(np.float32)
    else:
        model_h, model_w = -(-ph // MULTIPLE_PX) * MULTIPLE_PX, -(-pw // MULTIPLE_PX) * MULTIPLE_PX
        image = np.pad(padded, ((0, model_h - ph), (0, model_w - pw), (0, 0)), mode="edge")
        mask = np.pad(padded_hole, ((0, model_h - ph), (0, model_w - pw)), mode="edge")
    out = model.run({image_name: runtime.nchw(image * (1 - mask[:, :, None])),
                     mask_name: runtime.nchw(mask[:, :, None])})[0]
    out = runtime.hwc(out, 3, model, f"output {model.outputs[0].name!r}")
    out = image_io.resize_area(out, pw, ph) if size[0] and size[1] else out[:ph, :pw]
    return out[:, pad_px:pad_px + width]


def inpaint_panorama(seen_pano_acescg: np.ndarray, mask_seen: np.ndarray, model: runtime.Model, *,
                     pad_frac: float = 0.125) -> np.ndarray:
    """The panorama (ACEScg) with its unseen part filled by ``model`` (module docstring)."""
    from depthlight_usd.core.colour import acescg_to_rec709, rec709_to_acescg, srgb_decode, srgb_encode

    if not 0.0 <= pad_frac <= 0.5:
        raise model.fail(f"pad_frac {pad_frac} is outside 0..0.5", "give the wrap padding as a share of the width")
    height, width = mask_seen.shape
    srgb = srgb_encode(np.clip(acescg_to_rec709(seen_pano_acescg), 0.0, 1.0)).astype(np.float32)
    hole = (mask_seen <= 0).astype(np.float32)
    pad_px = int(round(pad_frac * width))
    half = width // 2
    direct = _fill_once(model, srgb, hole, pad_px)
    rolled = np.roll(_fill_once(model, np.roll(srgb, half, axis=1), np.roll(hole, half, axis=1), pad_px),
                     -half, axis=1)
    u = (np.arange(width) + 0.5) / width
    w = np.sin(np.pi * u)[None, :, None] ** 2
    fill = w * direct + (1 - w) * rolled
    lo, hi = float(fill.min()), float(fill.max())
    if lo < -0.01 or hi > 1.01:
        raise model.fail(f"model output is outside [0, 1] ({lo:.3g} .. {hi:.3g})",
                         "the inpainting contract expects sRGB values in [0, 1]")
    fill_acescg = rec709_to_acescg(srgb_decode(np.clip(fill, 0.0, 1.0))).astype(np.float32)
    return np.where(mask_seen[:, :, None] > 0, seen_pano_acescg, fill_acescg).astype(np.float32)
