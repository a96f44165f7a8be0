r"""Light sampling of the emissive mesh: where next-event samples go.

A path tracer lights a point by sampling points on the emitters. Sampled by
*area*, a small bright window gets a share of samples equal to its share of
the mesh's area, not of the light, and the render is noisy. Every method
keeps one ``area`` emitter with the HDR texture as radiance and changes only
the distribution Mitsuba 3 samples it by: the area light draws a uv from its
radiance texture (``Texture::sample_position``) and maps it onto the mesh
through the uv parameterization, ``pdf_A = pdf_uv / |dp/du x dp/dv|``
(then ``pdf_omega = pdf_A d^2 / |cos theta_e|``). All are unbiased; they
change the noise, never the expected image. Methods:

``objects`` (default)
    Sample texels by the light they send to the objects. For focus points
    ``o_k``, the centre and eight corners of the objects' bounding box (the
    corners moved a tenth of the way in, off the surface the objects rest
    on), the probability of the uv cell ``c`` between four texel centres is

    .. math::

        P_c = \frac{1-\alpha}{K} \sum_k
              \frac{Y_c\,\Omega_c(o_k)}{\sum_{c'} Y_{c'}\,\Omega_{c'}(o_k)}
              + \alpha \frac{Y_c}{\sum_{c'} Y_{c'}},
        \qquad
        \Omega_c(o) = V_c(o)\,\frac{|J_c|\,|\cos\theta_c(o)|}{|p_c - o|^2 + s^2}

    the mean over focus points of each point's distribution of radiance x
    visible solid angle, with ``Y_c`` the mean luminance of the bilinear
    texture over the cell (inside it, points are drawn in proportion to the
    bilinear luminance, as Mitsuba's own bitmap sampling does; u wraps round
    the panorama), ``p_c``, ``|J_c| = |dp/du x dp/dv|`` and ``theta_c`` the
    emitter point, area element and obliquity (from Mitsuba's own
    ``eval_parameterization``, on a coarser grid of cells), ``V_c(o)`` 1 when
    the emitter point is seen from ``o`` past the rest of the emitter mesh
    (a shadow ray: the floor under a table is hidden from a cup on it),
    ``s`` a softening length (0.1 x the box's half diagonal) for emitter
    points touching the objects, and a defensive share ``alpha = 0.2`` of
    the ``texture`` distribution so that no emitting texel has probability 0
    (T. Hesterberg, "Weighted average importance sampling and defensive
    mixture distributions", Technometrics 37(2), 1995). The texture
    distribution is the camera's view of the light; objects a metre or two
    away see the room from elsewhere: a lamp beside the object matters more,
    and the floor under the camera less, than the panorama says. The cosine
    at the object is not modelled: weighting by it at camera-visible object
    points was tried and was noisier on the sample shot (RMSE 0.026 against
    0.019 at 16 spp). Without objects it is ``texture``.
``texture``
    Mitsuba's bitmap importance sampling: a texel is drawn with probability
    proportional to its luminance (a 2-D discrete distribution over the
    bitmap): radiance x uv area, the camera's panorama as it is.
``uniform``
    The same emitter sampled uniformly by area (the texture is wrapped so
    that Mitsuba sees it as not spatially varying): the baseline the
    benchmark compares against.

Reference: M. Pharr, W. Jakob, G. Humphreys, *Physically Based Rendering*,
4th ed., section 12.5 (image infinite lights: sampling a piecewise-constant
2-D distribution over the image) and 12.6 (light sampling by contribution).
"""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import colour
from depthlight_usd.core.registry import Registry

METHODS = Registry("lights", default="objects")

#: share of the camera-view (texture) distribution kept in ``objects``: the defensive mixture
DEFENSIVE_SHARE = 0.2
#: uv cells (cols, rows) at which the emitter geometry is evaluated
GEOMETRY_GRID = (256, 128)
#: softening length of 1/d^2 as a share of the objects' half diagonal
SOFTENING_SHARE = 0.1
_classes: dict = {}


def _texture_classes() -> dict:
    """The Python ``mi.Texture`` subclasses of this variant (defined once per variant)."""
    import drjit as dr
    import mitsuba as mi

    if mi.variant() in _classes:
        return _classes[mi.variant()]

    class AreaSampledTexture(mi.Texture):
        """Evaluates ``inner`` but reports no spatial variation, so an area
        emitter samples its shape by area instead of by texture."""

        def __init__(self, inner):
            super().__init__(mi.Properties())
            self.inner = inner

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

    class DistributionSampledTexture(AreaSampledTexture):
        """Evaluates ``inner`` (bilinear); positions are drawn like Mitsuba's
        bilinear bitmap sampling, with other cell weights: a cell between four
        texel centres is picked from ``cell_weights`` ``(H-1, W)`` (u wraps
        round the panorama: cell ``j`` spans texel columns ``j`` and
        ``j+1 mod W``), then a point inside it with density proportional to the
        bilinear interpolant of the corner luminances ``luminance`` ``(H, W)``.
        ``pdf_uv = P_cell * f(x, y) / mean(corners) * W * H`` with ``f`` the
        interpolant; 0 in the half texel rows at the poles."""

        def __init__(self, inner, luminance, cell_weights):
            super().__init__(inner)
            height, width = luminance.shape
            self.res = (width, height)
            corners = np.asarray(luminance, dtype=np.float64)
            corners = corners + 1e-9 * max(float(corners.max()), 1e-30)  # a zero cell keeps a finite density
            corners = np.concatenate([corners, corners[:, :1]], axis=1)  # column W = column 0: u wraps
            self.corners = mi.Float(corners.ravel())
            self.distribution = mi.DiscreteDistribution2D(np.ascontiguousarray(cell_weights, dtype=np.float32))

        def is_spatially_varying(self):
            return True

        def _corners(self, cell, active):
            stride = self.res[0] + 1
            index = cell.y * stride + cell.x
            return [dr.gather(mi.Float, self.corners, index + k, active) for k in (0, 1, stride, stride + 1)]

        def sample_position(self, sample, active=True):
            cell, probability, remapped = self.distribution.sample(sample, active)
            v00, v10, v01, v11 = self._corners(cell, active)
            # Mitsuba's warp returns the interpolant's value f; the density is f / mean of the corners
            offset, value = mi.warp.square_to_bilinear(v00, v10, v01, v11, remapped)
            width, height = self.res
            uv = (mi.Point2f(cell) + offset + 0.5) / mi.Vector2f(width, height)
            uv.x = dr.select(uv.x >= 1.0, uv.x - 1.0, uv.x)
            return uv, probability * value / (0.25 * (v00 + v10 + v01 + v11)) * (width * height)

        def pdf_position(self, uv, active=True):
            width, height = self.res
            x = uv * mi.Vector2f(width, height) - 0.5
            cell = mi.Point2i(dr.floor(x))
            frac = x - mi.Point2f(cell)
            cell.x = dr.select(cell.x < 0, cell.x + width, dr.minimum(cell.x, width - 1))
            inside = active & (cell.y >= 0) & (cell.y < height - 1)
            cell = mi.Point2u(dr.clip(cell, 0, mi.Point2i(width - 1, height - 2)))
            v00, v10, v01, v11 = self._corners(cell, inside)
            value = mi.warp.square_to_bilinear_pdf(v00, v10, v01, v11, frac)
            pdf = self.distribution.pdf(cell, inside) * value / (0.25 * (v00 + v10 + v01 + v11)) * (width * height)
            return dr.select(inside, pdf, 0.0)

        def to_string(self):
            return f"DistributionSampledTexture[res={self.res}]"

    _classes[mi.variant()] = {"area": AreaSampledTexture, "distribution": DistributionSampledTexture}
    return _classes[mi.variant()]


def distribution_texture(bitmap_texture, luminance: np.ndarray, cell_weights: np.ndarray):
    """``bitmap_texture`` sampled by ``cell_weights`` over the cells between texel
    centres, bilinearly inside each (see ``DistributionSampledTexture``)."""
    return _texture_classes()["distribution"](bitmap_texture, luminance, cell_weights)


def resolve(method: str | None) -> tuple:
    """The method that will run for ``method`` in this Mitsuba variant, and a note
    when it differs: ``objects`` is Python code Mitsuba calls per sample, fast
    in the vectorised llvm variants only; ``scalar_rgb`` uses ``texture``."""
    import mitsuba as mi

    name = METHODS.get(method).name
    if name == "objects" and mi.variant().startswith("scalar"):
        return "texture", ("objects light sampling needs llvm_ad_rgb (per-sample Python in scalar_rgb): "
                           "used texture")
    return name, None


def cell_luminance(luminance: np.ndarray) -> np.ndarray:
    """Integral (mean) of the bilinear interpolant of ``luminance`` ``(H, W)``
    over each cell between four texel centres, u wrapping: the mean of its
    corners, ``(H-1, W)``."""
    right = np.roll(luminance, -1, axis=1)
    return 0.25 * (luminance[:-1] + right[:-1] + luminance[1:] + right[1:])


def emitter_geometry(mesh, grid: tuple) -> dict:
    """Emitter point, normal, area element ``|dp/du x dp/dv|`` and validity at
    the centres of a ``grid = (cols, rows)`` of uv cells of the Mitsuba mesh
    ``mesh`` (one vectorised ``eval_parameterization``; llvm variants)."""
    import drjit as dr
    import mitsuba as mi

    cols, rows = grid
    u, v = np.meshgrid((np.arange(cols) + 0.5) / cols, (np.arange(rows) + 0.5) / rows)
    si = mesh.eval_parameterization(mi.Point2f(u.ravel(), v.ravel()))
    valid = np.array(si.is_valid(), dtype=bool)
    area = np.array(dr.norm(dr.cross(si.dp_du, si.dp_dv)), dtype=np.float64)
    return {"p": np.array(si.p, dtype=np.float64).T, "n": np.array(si.n, dtype=np.float64).T,
            "area": np.where(valid, area, 0.0), "valid": valid}


def focus_weights(luminance: np.ndarray, geometry: dict, grid: tuple, points: np.ndarray, soft_m2: float,
                  visible: np.ndarray | None = None, defensive_share: float = DEFENSIVE_SHARE) -> np.ndarray:
    """Probabilities ``P_c`` of the ``objects`` method (module docstring) for
    the cells between texel centres of ``luminance`` ``(H, W)``; ``(H-1, W)``, sum 1.

    Solid angles are evaluated on the coarser geometry ``grid`` of uv cells:
    each focus point's distribution ``Y Omega(o_k) / sum(Y Omega(o_k))``
    is formed per geometry cell, the mean over points is spread over the
    texel cells inside in proportion to their ``Y``, and the defensive share
    is added.
    """
    cols, rows = grid
    height, width = luminance.shape
    lum = cell_luminance(luminance)
    if lum.sum() <= 0:
        return np.full(lum.shape, 1.0 / lum.size)
    texture = lum / lum.sum()
    cell_row = np.minimum(((np.arange(height - 1) + 1) * rows) // height, rows - 1)
    cell_col = (((np.arange(width) + 1) % width) * cols) // width
    lum_cell = np.zeros((rows, cols))
    np.add.at(lum_cell, (cell_row[:, None], cell_col[None, :]), lum)
    lum_cell = lum_cell.ravel()
    mixture = np.zeros(cols * rows)
    for k, point in enumerate(points):
        to_point = point - geometry["p"]
        dist2 = np.sum(to_point * to_point, axis=1)
        cos_emitter = np.abs(np.sum(geometry["n"] * to_point, axis=1)) / np.sqrt(np.maximum(dist2, 1e-12))
        seen = geometry["valid"] if visible is None else geometry["valid"] & visible[k]
        power = np.where(seen, lum_cell * geometry["area"] * cos_emitter / (dist2 + soft_m2), 0.0)
        if power.sum() > 0:
            mixture += power / power.sum()
    if mixture.sum() <= 0:
        return texture
    per_lum = np.divide(mixture, lum_cell, out=np.zeros_like(mixture), where=lum_cell > 0).reshape(rows, cols)
    towards = lum * per_lum[cell_row][:, cell_col]
    return (1 - defensive_share) * towards / towards.sum() + defensive_share * texture


def bounding_box_points(bounds: np.ndarray, inset: float = 0.1) -> np.ndarray:
    """The focus points: centre and eight corners of a ``(2, 3)`` box, the corners
    moved ``inset`` of the way to the centre (off the surface the objects rest on), ``(9, 3)``."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    centre = (lo + hi) / 2
    corners = [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    return np.array([centre] + [np.array(c) + inset * (centre - np.array(c)) for c in corners])


def emitter_visibility(emitter_mesh, points: np.ndarray, geometry: dict) -> np.ndarray:
    """``(K, cells)``: whether each geometry cell's emitter point is seen from each
    focus point past the rest of the emitter mesh (the room hides parts of
    itself: the floor under a table from a cup on it). One vectorised
    ``ray_test`` per point, stopping just short of the target."""
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "room": emitter_mesh})
    targets = geometry["p"]
    visible = np.zeros((len(points), len(targets)), bool)
    for k, point in enumerate(points):
        offset = targets - point
        dist = np.linalg.norm(offset, axis=1)
        dirs = offset / np.maximum(dist, 1e-12)[:, None]
        ray = mi.Ray3f(mi.Point3f(*[np.full(len(targets), c) for c in point]),
                       mi.Vector3f(dirs[:, 0], dirs[:, 1], dirs[:, 2]))
        ray.maxt = mi.Float(np.maximum(dist * (1 - 1e-3) - 1e-4, 0.0))
        visible[k] = ~np.array(scene.ray_test(ray), dtype=bool)
    return visible


@METHODS.register("objects", "importance-sample radiance x solid angle seen from the objects (default)")
def object_sampled(bitmap_texture, shot, uv_mesh):
    bounds = shot.object_bounds()
    if bounds is None:
        return bitmap_texture
    emitter_mesh = uv_mesh  # the emitter's triangles with their uv: its parameterization
    half_diagonal2_m2 = float(np.sum((bounds[1] - bounds[0]) ** 2)) / 4.0
    grid = GEOMETRY_GRID
    luminance = np.nan_to_num(np.maximum(colour.luminance_rec709(shot.emitter.radiance_rec709), 0.0))
    geometry = emitter_geometry(emitter_mesh, grid)
    points = bounding_box_points(bounds)
    weights = focus_weights(luminance, geometry, grid, points, soft_m2=SOFTENING_SHARE ** 2 * half_diagonal2_m2 + 1e-8,
                            visible=emitter_visibility(emitter_mesh, points, geometry))
    return distribution_texture(bitmap_texture, luminance, weights)


@METHODS.register("texture", "importance-sample the radiance texture per texel (the camera's view)")
def texture_sampled(bitmap_texture, shot, uv_mesh):
    return bitmap_texture


@METHODS.register("uniform", "sample the emitter uniformly by area (the baseline)")
def area_sampled(bitmap_texture, shot, uv_mesh):
    return _texture_classes()["area"](bitmap_texture)


def radiance_texture(bitmap_texture, shot, uv_mesh, method: str | None = None):
    """The emitter's radiance texture for light-sampling ``method`` in ``shot``;
    ``uv_mesh``: the emitter's triangles with their uv as an ``mi.Mesh`` (the
    occluder the passes build anyway), for methods that need its geometry."""
    return METHODS.get(resolve(method)[0]).function(bitmap_texture, shot, uv_mesh)
