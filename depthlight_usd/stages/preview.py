"""Stage ``preview``: ``preview/contact.png``, a contact sheet a person
glances at to catch a bad estimate without opening a DCC.

Panels: the plate; the LDR panorama with the seen region outlined; the HDR
panorama at two exposures (0 EV and -6 EV, so light sources show their
shape); depth as a colour map (log scale, metres); normals of the
triangulated depth (the emitter's shape, RGB = 0.5 XYZ + 0.5). Its title
is the emitter's representation (near field, far field, sun: the emitter
record's ``result``).
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import image_io, layout
from depthlight_usd.core.colour import acescg_to_display_srgb
from depthlight_usd.framework.stage import StageSpec

HDR_EXPOSURES_EV = (0.0, -6.0)


def render_sheet(plate_rgb, pano_ldr, mask, radiance, depth_m, normals, title: str = "") -> np.ndarray:
    """The contact sheet as an sRGB-encoded ``(H, W, 3)`` array."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(14, 11), dpi=90)
    panels = [
        ("plate (photo)", plate_rgb),
        ("LDR panorama, seen region outlined", acescg_to_display_srgb(pano_ldr)),
        (f"HDR panorama {HDR_EXPOSURES_EV[0]:+.0f} EV (peak {float(radiance.max()):.3g})",
         acescg_to_display_srgb(radiance, HDR_EXPOSURES_EV[0])),
        (f"HDR panorama {HDR_EXPOSURES_EV[1]:+.0f} EV", acescg_to_display_srgb(radiance, HDR_EXPOSURES_EV[1])),
    ]
    for ax, (title, img) in zip(axes.flat, panels):
        ax.imshow(np.clip(img, 0, 1), interpolation="bilinear")
        ax.set_title(title, fontsize=10)
    axes.flat[1].contour(mask, levels=[0.5], colors="yellow", linewidths=1.0)
    im = axes.flat[4].imshow(np.log10(np.maximum(depth_m, 1e-3)), cmap="turbo")
    axes.flat[4].set_title(f"depth, log10 metres ({float(depth_m.min()):.2f} .. {float(depth_m.max()):.2f} m)", fontsize=10)
    fig.colorbar(im, ax=axes.flat[4], fraction=0.025)
    axes.flat[5].imshow(np.clip(normals * 0.5 + 0.5, 0, 1))
    axes.flat[5].set_title("emitter surface normals (RGB = XYZ)", fontsize=10)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.canvas.draw()
    sheet = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].astype(np.float32) / 255.0
    plt.close(fig)
    return sheet


def load_plate_display(path) -> np.ndarray:
    """The plate as display sRGB values."""
    pixels = image_io.to_rgb(image_io.read_image(path, what="plate"))
    if path.suffix.lower() in image_io.HDR_EXTENSIONS:
        return acescg_to_display_srgb(pixels)
    return np.clip(pixels, 0, 1)


def _inputs(params, shot_dir):
    return [params.plate_relpath, layout.PANO_LDR, layout.PANO_MASK, layout.PANO_HDR, layout.DEPTH,
            layout.EMITTER_LAYER]


def _compute(ctx):
    from depthlight_usd.core.records import read_layer_record
    from depthlight_usd.core.sampling import point_cloud
    from depthlight_usd.emission.analysis import summary_line

    depth = ctx.read_texture(layout.DEPTH, 1)[:, :, 0]
    _, normals = point_cloud(depth, ctx.params.camera_height_m)
    plate = load_plate_display(ctx.path(ctx.params.plate_relpath))
    if plate.shape[1] > 1600:
        plate = image_io.resize_area(plate, 1600, max(1, round(plate.shape[0] * 1600 / plate.shape[1])))
    sheet = render_sheet(
        plate,
        ctx.read_texture(layout.PANO_LDR, 3),
        ctx.read_texture(layout.PANO_MASK, 1)[:, :, 0],
        ctx.read_texture(layout.PANO_HDR, 3),
        depth,
        normals,
        title=summary_line(result) if (result := (read_layer_record(ctx.path(layout.EMITTER_LAYER)) or {}).get("result"))
        else "",
    )
    ctx.write_png(layout.CONTACT_SHEET, sheet)
    return []


SPEC = StageSpec(
    name="preview",
    version=2,
    outputs=(layout.CONTACT_SHEET,),
    inputs=_inputs,
    parameters=lambda params, preset: {"camera_height_m": params.camera_height_m},
    compute=_compute,
    description="contact sheet PNG to check the estimates at a glance",
)
