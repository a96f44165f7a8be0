"""Light sampling of the emissive mesh: where next-event samples go.

A path tracer lights a point by sampling points on the emitters. Sampled by
*area*, a small bright window gets a share of samples equal to its share of
the mesh's area, not of the light, and the render is noisy. Methods:

``texture`` (default)
    One emitter whose radiance is the HDR texture; Mitsuba 3's ``area``
    emitter then importance-samples the *texture*: a texel is picked with
    probability proportional to its radiance (a 2-D discrete distribution
    over the bitmap, ``Texture::sample_position``) and mapped onto the mesh
    through its uv parameterization, ``pdf_area = pdf_uv / |dp/du x dp/dv|``.
    Since the texture is the camera's lat-long panorama, that is sampling
    proportional to radiance x solid angle seen from the camera, at the
    resolution of single texels: the few bright lights get the samples, the
    dim bulk few. (Splitting the mesh into shapes weighted by power, tried
    first, gains nothing over this and wastes the samples whose uv falls
    outside a shape; it is not shipped.)
``uniform``
    The same emitter and radiance, sampled uniformly by area (the radiance
    texture is wrapped so that Mitsuba sees it as not spatially varying):
    the baseline the benchmark compares against. Both are unbiased; they
    change the noise, never the expected image.
"""

from __future__ import annotations

from depthlight_usd.core.registry import Registry

METHODS = Registry("lights", default="texture")
_registered: dict = {}


def _register_area_sampled() -> None:
    import mitsuba as mi

    if _registered.get(mi.variant()):
        return

    class AreaSampledTexture(mi.Texture):
        """Evaluates ``inner`` but reports no spatial variation, so an area
        emitter samples its shape by area instead of by texture."""

        def __init__(self, props):
            super().__init__(props)
            self.inner = props["inner"]

        def eval(self, si, active=True):
            return self.inner.eval(si, active)

        def eval_1(self, si, active=True):
            return self.inner.eval_1(si, active)

        def mean(self):
            return self.inner.mean()

        def is_spatially_varying(self):
            return False

        def traverse(self, callback):
            pass

        def to_string(self):
            return "AreaSampledTexture[]"

    mi.register_texture("depthlight_area_sampled", lambda props: AreaSampledTexture(props))
    _registered[mi.variant()] = True


@METHODS.register("texture", "importance-sample the radiance texture per texel (default)")
def texture_sampled(bitmap_texture):
    return bitmap_texture


@METHODS.register("uniform", "sample the emitter uniformly by area (the baseline)")
def area_sampled(bitmap_texture):
    import mitsuba as mi

    _register_area_sampled()
    return mi.load_dict({"type": "depthlight_area_sampled", "inner": bitmap_texture})


def radiance_texture(bitmap_texture, method: str | None = None):
    """The emitter's radiance texture for light-sampling ``method``."""
    return METHODS.get(method).function(bitmap_texture)
