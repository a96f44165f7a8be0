"""Differential compositing of the render passes into the plate.

Default (ratio form, the DepthLight paper's shadow pass)::

    comp = objects.rgb + (1 - objects.A) * plate_acescg * shadow

``bleeding=True`` (additive form, Debevec 1998, "Rendering synthetic objects
into real scenes", doi:10.1145/280814.280864)::

    comp = objects.rgb + (1 - objects.A) * (plate_acescg + catcher)

``catcher = with - without`` holds the objects' shadows *and* the light they
bounce onto the real surfaces (colour bleeding), in absolute radiance; it
replaces the ratio rather than multiplying on top of it, which would count
the shadow twice. The ratio form is robust to a wrong catcher albedo (only
relative change is applied); the additive one brings colour bleeding and
can brighten a dark plate.

The plate is read from the camera's ``depthlight:plate``: an sRGB photo is
decoded to linear Rec.709 and converted to ACEScg, an EXR plate is already
ACEScg; it is resized (area filter) to the render resolution and written as
``comp/plate.exr`` so the Nuke script reads exactly what was composited.
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import colour, image_io, layout
from depthlight_usd.errors import InputFileError, RenderError


def read_aovs(path) -> dict:
    """The AOVs of ``render/aovs.exr`` by layer name, from the channel names;
    a damaged, truncated or non-finite file is refused in one line (its
    missing chunks would read as 0, a NaN would reach the comp)."""
    try:
        names = list(image_io.channel_names(path))
        pixels = image_io.read_image(path, what="render AOVs")
    except InputFileError as err:
        raise RenderError(f"{err}; run 'depthlight render' again") from None
    bad = ~np.isfinite(pixels)
    if bad.any():
        layers = sorted({names[c].split(".")[0] for c in np.flatnonzero(bad.any(axis=(0, 1)))})
        raise RenderError(f"{path} has {int(bad.sum())} NaN/Inf values ({', '.join(layers)}); "
                          "run 'depthlight render' again")
    out = {}
    for layer, chans in layout.AOV_CHANNELS.items():
        try:
            idx = [names.index(f"{layer}.{c}") for c in chans]
        except ValueError:
            raise RenderError(f"{path} lacks the {layer} channels ({', '.join(chans)}); re-run 'depthlight render'") from None
        out[layer] = pixels[..., idx]
    return out


def plate_acescg(plate_path, width: int, height: int) -> np.ndarray:
    """The plate in linear ACEScg at the render resolution."""
    pixels = image_io.to_rgb(image_io.require_finite(image_io.read_image(plate_path, what="plate"), plate_path,
                                                     what="plate"))
    if str(plate_path).lower().endswith((".exr", ".hdr")):
        linear = pixels
    else:
        linear = colour.rec709_to_acescg(colour.srgb_decode(pixels))
    if linear.shape[:2] != (height, width):
        linear = image_io.resize_area(linear, width, height)
    return linear.astype(np.float32)


def composite(aovs: dict, plate: np.ndarray, *, bleeding: bool = False) -> np.ndarray:
    """The composite, ACEScg ``(H, W, 3)``; see the module docstring."""
    rgb, alpha = aovs["objects"][..., :3], aovs["objects"][..., 3:4]
    background = plate + aovs["catcher"] if bleeding else plate * aovs["shadow"]
    return (rgb + (1.0 - alpha) * background).astype(np.float32)


