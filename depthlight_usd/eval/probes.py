"""Lighting probes and photo crops of panoramas, for the real-panorama suite.

``probe_spheres``: the StyleLight / DiffusionLight protocol renders spheres
at the camera under an environment and compares them between the true and
the estimated panorama. Three unit spheres are rendered with Mitsuba under
the panorama as an infinitely distant ``envmap`` (our lat-long mapping, see
:mod:`depthlight_usd.render.mitsuba_scene`), seen by an orthographic camera
looking along +Z (the photo's forward, u = 0.5) as the photo's camera sees a
sphere in front of it, world +X on the image's left as in the photo; the disc
fills the frame:
``diffuse`` (white Lambertian), ``matte_silver`` (rough conductor,
reflectance 1, alpha 0.25) and ``mirror`` (smooth conductor, reflectance 1).
Pixels off the sphere are 0 and excluded by the returned mask.

``panorama_crop``: the perspective photo a camera of ``fov_deg`` at
``heading_deg`` (yaw, positive to the left, +X) sees of a panorama, the way
the estimation stages see a photo; its heading is applied by rolling the
panorama by whole pixels (exact), so crops re-project onto the panorama.
"""

from __future__ import annotations

import numpy as np

PROBE_MATERIALS = {
    "diffuse": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
    "matte_silver": {"type": "roughconductor", "material": "none", "alpha": 0.25,
                     "specular_reflectance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
    "mirror": {"type": "conductor", "material": "none",
               "specular_reflectance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
}


def probe_spheres(pano_rec709: np.ndarray, size_px: int = 64, spp: int = 64, seed: int = 0) -> tuple:
    """``({material: (S, S, 3) linear Rec.709}, mask (S, S))`` (module docstring)."""
    import mitsuba as mi

    from depthlight_usd.render.variant import choose_variant

    choose_variant(log=lambda *_: None)
    bitmap = mi.Bitmap(np.ascontiguousarray(pano_rec709, dtype=np.float32))
    sensor = {"type": "orthographic",
              "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, -3], target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": size_px, "height": size_px, "rfilter": {"type": "box"},
                       "pixel_format": "rgb"},
              "sampler": {"type": "multijitter", "sample_count": spp}}
    images = {}
    for name, bsdf in PROBE_MATERIALS.items():
        scene = mi.load_dict({"type": "scene", "sensor": sensor, "env": {"type": "envmap", "bitmap": bitmap},
                              "probe": {"type": "sphere", "radius": 1.0, "bsdf": bsdf},
                              "integrator": {"type": "path", "max_depth": 3, "hide_emitters": True}})
        images[name] = np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)[..., :3]
    centres = (np.arange(size_px) + 0.5) / size_px * 2 - 1
    x, y = np.meshgrid(centres, centres)
    mask = x ** 2 + y ** 2 < (1 - 2.0 / size_px) ** 2  # pixels wholly inside the disc
    return images, mask


def panorama_crop(pano: np.ndarray, fov_deg: float, heading_deg: float, width_px: int, height_px: int,
                  tilt_deg: float = 0.0) -> np.ndarray:
    """The perspective view (module docstring); ``pano`` rolled by
    ``round(heading / 360 * W)`` columns first (so the heading used is that
    rounded one: :func:`crop_shift_px`)."""
    from depthlight_usd.core.sampling import sample_panorama_for_camera

    shift = crop_shift_px(pano.shape[1], heading_deg)
    return sample_panorama_for_camera(np.roll(pano, shift, axis=1), fov_deg, tilt_deg, width_px, height_px)


def crop_shift_px(width_px: int, heading_deg: float) -> int:
    """The columns :func:`panorama_crop` rolls a ``width_px`` wide panorama by
    for ``heading_deg`` (whole pixels: the heading really used is
    ``shift * 360 / width_px``)."""
    # u = (1 - lon / pi) / 2: turning the camera left by h (towards +X) is u decreasing by h / 360,
    # i.e. rolling the panorama right by h / 360 W columns brings that direction to u = 0.5
    return int(round(heading_deg / 360.0 * width_px))
