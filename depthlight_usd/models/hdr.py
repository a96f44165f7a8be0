"""LDR -> HDR panorama with a network (LANet-style contract).

Contract: input the LDR panorama ``1x3xHxW`` float32 RGB in [0, 1],
Rec.709 primaries, either sRGB-encoded or linear; output linear HDR
``1x3xHxW`` (Rec.709 primaries). The input encoding is, in order: the
``input_encoding`` option (``--hdr-input-encoding``), the model's metadata
key ``input_encoding`` (``srgb`` / ``linear``), else ``srgb``. A model with
a fixed input size gets the panorama resized to it (OIIO filtered resize)
and its output is resized back; a dynamic one gets the panorama as it is.

Scale: a network's HDR is known up to a factor, so the output is rescaled
so that *unsaturated* pixels match the linear input (the LANet training
convention, which keeps the plate and the light consistent):
``k = median(Y_in / Y_out)`` over pixels whose input channels are all in
``[0.02, saturation]``, then ``HDR = k * out``. Negative outputs are
clamped to 0; NaN/Inf is refused.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.models import runtime

ENCODINGS = ("srgb", "linear")
MIN_UNSATURATED = 0.02


def input_encoding(model: runtime.Model, requested: str | None) -> tuple:
    """``(encoding, where it came from)``."""
    if requested:
        source = "option"
        value = str(requested).lower()
    elif "input_encoding" in model.metadata:
        source = "model metadata"
        value = model.metadata["input_encoding"].lower()
    else:
        return "srgb", "default"
    if value not in ENCODINGS:
        raise model.fail(f"input encoding {value!r} (from the {source}) is not one of {', '.join(ENCODINGS)}",
                         "give --hdr-input-encoding srgb or linear")
    return value, source


def ldr_to_hdr(pano_ldr_acescg: np.ndarray, model: runtime.Model, *, encoding: str | None = None,
               saturation: float = 0.95) -> tuple:
    """``(radiance_acescg (H, W, 3), notes)`` (module docstring)."""
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import acescg_to_rec709, luminance_rec709, rec709_to_acescg, srgb_encode

    height, width = pano_ldr_acescg.shape[:2]
    name, size = model.image_input(0, 3)
    chosen, source = input_encoding(model, encoding)
    linear = np.clip(acescg_to_rec709(pano_ldr_acescg), 0.0, 1.0).astype(np.float32)
    x = srgb_encode(linear).astype(np.float32) if chosen == "srgb" else linear
    model_h, model_w = (size[0] or height), (size[1] or width)
    if (model_h, model_w) != (height, width):
        x = image_io.resize_area(x, model_w, model_h)
    out = runtime.hwc(model.run({name: runtime.nchw(x)})[0], 3, model, f"output {model.outputs[0].name!r}")
    if out.shape[:2] != (height, width):
        out = image_io.resize_area(out, width, height)
    out = np.maximum(out, 0.0)
    y_in, y_out = luminance_rec709(linear), luminance_rec709(out)
    unsaturated = (linear.max(axis=-1) <= saturation) & (linear.min(axis=-1) >= MIN_UNSATURATED) & (y_out > 1e-8)
    if unsaturated.sum() < 16:
        raise model.fail("fewer than 16 unsaturated pixels to set the HDR scale",
                         "the panorama is almost all black or clipped; use --hdr-method itm")
    scale = float(np.median(y_in[unsaturated] / y_out[unsaturated]))
    notes = [f"input {chosen} ({source}), {model_w}x{model_h}, scale {scale:.4g} from "
             f"{int(unsaturated.sum())} unsaturated pixels, providers {', '.join(model.providers)}"]
    return rec709_to_acescg(out * scale).astype(np.float32), notes
