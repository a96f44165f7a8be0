"""Physics of the Mitsuba delegate, against analytic truth (not snapshots)."""

from __future__ import annotations

import numpy as np
import pytest
from render_helpers import make_shot, render, sphere_pixels

from depthlight_usd.core import colour
from depthlight_usd.render.variant import choose_variant

L_GREY = 0.5


def _uniform(value, h=32, w=64):
    return np.broadcast_to(np.asarray(value, np.float32), (h, w, 3)).copy()


@pytest.mark.parametrize("variant", ["llvm_ad_rgb", "scalar_rgb"])
def test_furnace_white_sphere_in_uniform_emitter_reads_L(tmp_path, variant):
    if variant == "llvm_ad_rgb" and choose_variant(log=lambda *_: None) != "llvm_ad_rgb":
        pytest.skip("no LLVM >= 17 here: llvm_ad_rgb unavailable")
    shot = make_shot(tmp_path, radiance_acescg=_uniform(L_GREY), spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6}],
                     resolution=(32, 32), fov_deg=40.0, max_depth=4)
    result = render(shot, variant=variant, spp=128)
    inside = sphere_pixels(result)
    assert inside.sum() > 100
    rgb = result.aovs["objects"][..., :3][inside]
    # a convex white Lambertian sphere under uniform radiance L reflects exactly L; 2 % allows
    # for the Monte Carlo noise of 128 spp averaged over >100 pixels (measured std ~0.3 %)
    assert np.allclose(rgb.mean(axis=0), L_GREY, rtol=0.02)
    assert result.aovs["objects"][..., 3][inside].min() == pytest.approx(1.0)


def _irradiance_from_emitter(shot_scene, points, normals):
    """E(x, n) = sum_f L_f A_f cos(theta_f) max(n . w, 0) / r^2 over the emitter's
    triangles (radiance: bilinear texture at the centroid, luminance only)."""
    em = shot_scene.emitter
    tri = em.mesh.points[em.mesh.faces]
    centre = tri.mean(axis=1)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    n_f = cross / np.maximum(2 * area[:, None], 1e-30)
    uv = em.mesh.uv[em.mesh.faces].mean(axis=1)
    from depthlight_usd.core.sampling import sample_panorama

    radiance = sample_panorama(em.radiance_rec709, uv[:, 0], uv[:, 1]) @ np.array([0.2126, 0.7152, 0.0722])
    bright = radiance > 0
    out = []
    for p, n in zip(points, normals):
        d = centre[bright] - p
        r2 = (d * d).sum(axis=1)
        w = d / np.sqrt(r2)[:, None]
        cos_f = np.maximum(-(w * n_f[bright]).sum(axis=1), 0.0)
        out.append((radiance[bright] * area[bright] * cos_f * np.maximum(w @ n, 0.0) / r2).sum())
    return np.array(out)


def _sphere_truth(scene, inside, centre, radius, res, sub=3):
    """Mean over covered pixels of E/pi at the sphere point each sub-pixel ray hits."""
    cam = scene.camera
    ys, xs = np.nonzero(inside)
    offsets = (np.arange(sub) + 0.5) / sub
    inv = np.linalg.inv(cam.world_to_ndc)
    origin = cam.to_world_usd[3, :3]
    values = np.zeros(len(xs))
    for ox in offsets:
        for oy in offsets:
            ndc = np.stack([(xs + ox) / res * 2 - 1, 1 - (ys + oy) / res * 2, np.ones(len(xs)), np.ones(len(xs))], 1)
            far = ndc @ inv
            ray = far[:, :3] / far[:, 3:] - origin
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            oc = origin - centre
            b = ray @ oc
            t = -b - np.sqrt(np.maximum(b * b - oc @ oc + radius * radius, 0.0))
            hit = origin + ray * t[:, None]
            values += _irradiance_from_emitter(scene, hit, (hit - centre) / radius) / np.pi
    return values.mean() / sub**2


def test_distance_matters_inverse_square(tmp_path):
    """A small bright patch on the wall 0.5 m behind the camera lights a sphere
    1 m from it about four times more than one 2 m from it: what an infinitely
    distant HDRI cannot do. The camera, between them, sees the lit sides whole."""
    from depthlight_usd.core import conventions
    from depthlight_usd.usd.scene import describe_shot, open_shot

    h, w = 64, 128
    dirs = conventions.panorama_directions(w, h)
    behind = dirs[..., 2] < 0
    depth = np.full((h, w), 3.0, np.float32)
    depth[behind] = np.minimum(0.5 / np.maximum(-dirs[..., 2][behind], 1e-6), 3.0)  # back wall at z = -0.5
    tex = np.zeros((h, w, 3), np.float32)
    tex[30:34, :2] = tex[30:34, -2:] = 1000.0   # straight behind (u = 0/1, the seam): a ~5 cm square
    res, radius = 64, 0.12
    results = {}
    for d in (1.0, 2.0):
        centre = np.array([0.0, 1.2, d - 0.5])
        shot = make_shot(tmp_path / f"d{d}", radiance_acescg=tex, depth_m=depth, resolution=(res, res),
                         fov_deg=40.0, face_budget=30000, max_depth=2,
                         spheres=[{"centre": tuple(centre), "radius": radius}])
        result = render(shot, spp=64)
        inside = sphere_pixels(result)
        truth = _sphere_truth(describe_shot(open_shot(shot)), inside, centre, radius, res)
        rendered = colour.luminance_acescg(result.aovs["objects"][..., :3][inside]).mean()
        results[d] = (float(rendered), float(truth))
    print("inverse square: (rendered, truth)", results)
    for d, (got, want) in results.items():
        # 5 %: Monte Carlo noise at 64 spp, and the truth integrates the emitter per face (centroid radiance)
        assert got == pytest.approx(want, rel=0.05), d
    # inverse square from the patch to the lit face of each sphere (distance d - r): (1.88 / 0.88)^2 = 4.56;
    # 10 % for the spread of sphere points and the patch's size
    expected = ((2.0 - radius) / (1.0 - radius)) ** 2
    assert results[1.0][0] / results[2.0][0] == pytest.approx(expected, rel=0.1)


def test_shadow_under_a_resting_sphere(tmp_path):
    tex = np.full((32, 64, 3), 0.2, np.float32)
    tex[6:11, 28:37] = 20.0  # a light right above the sphere (~(0, 3.2, 2.2)): its shadow falls at its foot
    shot = make_shot(tmp_path, radiance_acescg=tex, resolution=(64, 48), fov_deg=80.0, tilt_deg=-30.0,
                     spheres=[{"centre": (0.0, 0.3, 2.0), "radius": 0.3}],
                     catchers=[{"y": 0.0, "centre_xz": (0.0, 2.0), "half_size": 1.5, "albedo": (0.5, 0.5, 0.5)}])
    result = render(shot, spp=128)
    shadow = colour.luminance_acescg(result.aovs["shadow"])
    assert np.isfinite(result.aovs["shadow"]).all()
    from depthlight_usd.render.passes import project_points
    from depthlight_usd.usd.scene import describe_shot, open_shot

    cam = describe_shot(open_shot(shot)).camera
    (under, far), _ = project_points(cam, np.array([[0.0, 0.0, 1.75], [0.8, 0.0, 1.3]]), (64, 48))
    # 0.25 m in front of the sphere's foot the sphere hides most of the light
    x, y = int(under[0]), int(under[1])
    assert shadow[y, x] < 0.5
    x, y = int(far[0]), int(far[1])
    # 1 m away nothing blocks the light; 5 % is the noise of a 128 spp ratio
    assert shadow[y, x] == pytest.approx(1.0, abs=0.05)
    # pixels that see no catcher (without = 0) are exactly 1, never NaN
    top = result.aovs["shadow"][:3]
    assert np.array_equal(top, np.ones_like(top))


def test_object_behind_real_geometry_is_masked(tmp_path):
    """The emitter mesh is real geometry: a pillar 1 m ahead hides a sphere 3 m ahead."""
    h, w = 64, 128
    depth = np.full((h, w), 5.0, np.float32)
    depth[20:44, 56:72] = 1.0   # pillar straight ahead (u ~ 0.5)
    shot = make_shot(tmp_path, radiance_acescg=_uniform(1.0, h, w), depth_m=depth, resolution=(48, 32),
                     fov_deg=60.0, spheres=[{"centre": (0.0, 1.2, 3.0), "radius": 0.4}], face_budget=20000)
    result = render(shot, spp=16)
    mask = result.aovs["mask"][..., 0]
    assert mask[14:18, 22:26].max() == 0.0
    assert result.aovs["objects"][14:18, 22:26].max() == 0.0   # no radiance through the pillar either
    assert np.array_equal(result.aovs["objects"][..., 3], mask)
    assert result.aovs["depth"][16, 24, 0] == pytest.approx(1.0, abs=0.1)  # the pillar, not the sphere


def test_acescg_red_emitter_gives_acescg_red(tmp_path):
    shot = make_shot(tmp_path, radiance_acescg=_uniform((1.0, 0.0, 0.0)), resolution=(32, 32), fov_deg=40.0,
                     spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6}], max_depth=4)
    result = render(shot, spp=64)
    rgb = result.aovs["objects"][..., :3][sphere_pixels(result)].mean(axis=0)
    # AP1 red is outside Rec.709 (negative G, B there); the linear render keeps that sign, so the
    # round trip returns AP1 red: 2 % on R for noise, 0.01 absolute on G and B
    assert rgb[0] == pytest.approx(1.0, rel=0.02)
    assert abs(rgb[1]) < 0.01 and abs(rgb[2]) < 0.01


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_extreme_radiance_scales_linearly(tmp_path, scale):
    kwargs = dict(resolution=(24, 24), fov_deg=40.0, spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6}])
    base = render(make_shot(tmp_path / "one", radiance_acescg=_uniform(1.0), **kwargs), spp=16, seed=3)
    scaled = render(make_shot(tmp_path / "s", radiance_acescg=_uniform(scale), **kwargs), spp=16, seed=3)
    for aov in scaled.aovs.values():
        assert np.isfinite(aov).all()
    # same seed, same paths: the render is linear in radiance to float32 precision
    assert np.allclose(scaled.aovs["objects"][..., :3], base.aovs["objects"][..., :3] * scale, rtol=1e-3,
                       atol=1e-7 * scale)


def test_one_pixel_wide_light_is_found_and_finite(tmp_path):
    """One texel of 1e5 at the horizon on the camera's left (+X), 3 m away, in a
    dim room: it lights the sphere's left side (the image's left half) far above
    the ambient. Its power: ``L A cos / r^2`` with the texel's 0.0217 m2 at 3 m
    gives ~200 at the sphere point facing it, radiance ~64 for a white sphere."""
    tex = np.full((64, 128, 3), 0.01, np.float32)
    tex[31, 32] = 1e5  # u = 0.25: world +X, the camera's left
    shot = make_shot(tmp_path, radiance_acescg=tex, resolution=(24, 24), fov_deg=40.0, face_budget=20000,
                     spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6}])
    result = render(shot, spp=64)
    assert all(np.isfinite(a).all() for a in result.aovs.values())
    inside = sphere_pixels(result)
    lum = result.aovs["objects"][..., :3].mean(axis=-1)
    left, right = lum[:, :8][inside[:, :8]], lum[:, 16:][inside[:, 16:]]
    # found: the lit side is thousands of times the 0.01 ambient (a missed texel leaves ~0.01)
    assert left.max() > 10.0
    # on the right side of the sphere, the one facing it: the image's left third (+X is image left);
    # the right third is past the terminator (measured 0.01-0.4 there against ~50)
    assert left.mean() > 50 * right.mean()
    # the analytic peak ~64 (measured 65; 64 spp and the texel's bilinear spread: within 2x)
    assert 32.0 < left.max() < 128.0


def test_object_touching_the_camera_and_empty_objects(tmp_path):
    touching = make_shot(tmp_path / "t", radiance_acescg=_uniform(1.0), resolution=(16, 16),
                         spheres=[{"centre": (0, 1.2, 0.2), "radius": 0.3}])  # the camera is inside it
    result = render(touching, spp=4)
    assert all(np.isfinite(a).all() for a in result.aovs.values())
    empty = make_shot(tmp_path / "e", radiance_acescg=_uniform(1.0), resolution=(16, 16))
    result = render(empty, spp=4)
    assert result.aovs["objects"].max() == 0.0 and (result.aovs["shadow"] == 1.0).all()
    assert any("no objects" in n for n in result.notes)


def test_without_objects_no_pass_but_depth_runs_even_with_a_catcher(tmp_path):
    shot = make_shot(tmp_path, radiance_acescg=_uniform(1.0), resolution=(16, 16),
                     catchers=[{"y": 0.0, "centre_xz": (0.0, 2.0), "half_size": 1.0}])
    for crop in (True, False):
        result = render(shot, spp=4, crop=crop)
        assert set(result.seconds) == {"scene", "depth", "total"}, result.seconds
        assert result.windows == {"objects": None, "catchers": None}
        assert (result.aovs["shadow"] == 1.0).all() and (result.aovs["catcher"] == 0.0).all()


def test_each_pass_runs_only_where_its_aovs_can_differ_from_their_fill(tmp_path):
    """The lighting and coverage passes run in the objects' window, the shadow passes in the
    catchers'; rendered over the full frame, the objects AOV is exactly 0 outside the first and
    shadow / catcher exactly 1 / 0 outside the second."""
    shot = make_shot(tmp_path, radiance_acescg=_uniform(1.0), resolution=(64, 64), fov_deg=70.0,
                     spheres=[{"centre": (0.0, 0.35, 2.0), "radius": 0.15}],
                     catchers=[{"y": 0.0, "centre_xz": (0.0, 2.0), "half_size": 0.8}])
    cropped = render(shot, spp=4)
    (ox0, oy0, ox1, oy1), (cx0, cy0, cx1, cy1) = cropped.windows["objects"], cropped.windows["catchers"]
    assert (ox1 - ox0) * (oy1 - oy0) < 0.6 * (cx1 - cx0) * (cy1 - cy0)   # the sphere's window is the smaller
    assert {"lighting", "coverage", "without", "with"} <= set(cropped.seconds)
    full = render(shot, spp=4, crop=False)
    assert full.windows == {"objects": (0, 0, 64, 64), "catchers": (0, 0, 64, 64)}
    outside_objects = np.ones((64, 64), bool)
    outside_objects[oy0:oy1, ox0:ox1] = False
    outside_catchers = np.ones((64, 64), bool)
    outside_catchers[cy0:cy1, cx0:cx1] = False
    assert full.aovs["objects"][outside_objects].max() == 0.0 and full.aovs["objects"][~outside_objects].max() > 0
    assert (full.aovs["shadow"][outside_catchers] == 1.0).all() and (full.aovs["catcher"][outside_catchers] == 0).all()
    assert (full.aovs["shadow"][~outside_catchers] < 0.99).any()          # the sphere's shadow is inside


def test_spp_per_call_fills_the_lane_budget_on_jit_variants_only():
    """A small window renders its spp in one call; a full frame keeps
    CHUNK_SPP a call; the scalar variant always CHUNK_SPP; never above spp."""
    from depthlight_usd.render import passes

    assert passes.chunk_spp((0, 0, 75, 74), 256, jit=True) == 256              # the demo's objects window
    assert passes.chunk_spp((0, 0, 1920, 1280), 256, jit=True) == passes.CHUNK_SPP
    assert passes.chunk_spp((0, 0, 500, 400), 256, jit=True) == passes.LANES_PER_CALL // (500 * 400)
    assert passes.chunk_spp((0, 0, 75, 74), 256, jit=False) == passes.CHUNK_SPP
    assert passes.chunk_spp((0, 0, 75, 74), 4, jit=True) == passes.chunk_spp((0, 0, 75, 74), 4, jit=False) == 4


def test_one_call_and_many_calls_render_the_same_image(tmp_path, monkeypatch):
    """The same spp in one mi.render call or in calls of CHUNK_SPP: the
    objects' mean agrees within the renders' noise (a furnace: every pixel
    of the white sphere reads L, so only noise can differ)."""
    from depthlight_usd.render import passes

    shot = make_shot(tmp_path, radiance_acescg=_uniform(L_GREY), resolution=(48, 48),
                     spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6}])
    one = render(shot, spp=64)
    monkeypatch.setattr(passes, "LANES_PER_CALL", 0)          # CHUNK_SPP a call: 4 calls
    many = render(shot, spp=64)
    pixels = one.aovs["objects"][..., 3] > 0.999
    a, b = one.aovs["objects"][pixels, :3], many.aovs["objects"][pixels, :3]
    assert pixels.sum() > 100 and not np.array_equal(a, b)     # other random numbers, so two renders
    # both are the furnace's L; their pixel noise at 64 spp is ~2 %, the means' far below 1 %
    assert a.mean() == pytest.approx(L_GREY, rel=0.01) and b.mean() == pytest.approx(L_GREY, rel=0.01)


def llvm_available() -> bool:
    return choose_variant(log=lambda *_: None) == "llvm_ad_rgb"


def test_light_sampling_is_unbiased_and_less_noisy(tmp_path):
    """Against a 1024 spp reference, sampling the emitter by texture radiance or by
    what reaches the objects beats one emitter sampled uniformly by area at equal spp
    by at least 3x RMSE over the sphere's interior (a small bright window in a dim
    room), with the same mean."""
    tex = np.full((64, 128, 3), 0.05, np.float32)
    tex[24:28, 40:44] = 400.0
    shot = make_shot(tmp_path, radiance_acescg=tex, resolution=(32, 24), fov_deg=60.0, face_budget=20000,
                     spheres=[{"centre": (0.3, 1.0, 2.0), "radius": 0.5}], max_depth=2)
    ref = render(shot, spp=1024, seed=99, sampling="texture", sampler="independent")
    reference = ref.aovs["objects"][..., :3]
    inside = sphere_pixels(ref)
    errors, means = {}, {}
    for method in ("objects", "texture", "uniform"):
        img = render(shot, spp=16, sampling=method, seed=1).aovs["objects"][..., :3]
        errors[method] = float(np.sqrt(np.mean((img - reference)[inside] ** 2)))
        means[method] = float(render(shot, spp=256, sampling=method, seed=2).aovs["objects"][..., :3][inside].mean())
    print("sampling RMSE at 16 spp", errors, "means at 256 spp", means)
    assert errors["uniform"] >= 3.0 * errors["texture"], errors
    assert errors["uniform"] >= 3.0 * errors["objects"], errors
    # unbiased: at 256 spp the means agree with the reference; 3 % is the importance-sampled
    # methods' noise there, 10 % the uniform baseline's (it finds the window by chance:
    # ~5 % spread measured over seeds)
    assert means["objects"] == pytest.approx(float(reference[inside].mean()), rel=0.03)
    assert means["texture"] == pytest.approx(float(reference[inside].mean()), rel=0.03)
    assert means["uniform"] == pytest.approx(float(reference[inside].mean()), rel=0.10)


def _lamp_room(tmp_path):
    """A dim room (3 m sphere) with a 3x3-texel lamp on the wall beside a sphere."""
    from depthlight_usd.core import conventions

    tex = np.full((64, 128, 3), 0.02, np.float32)
    u, v = conventions.direction_to_uv(np.array([1.0, 0.0, 0.9]))
    x, y = int(u * 128), int(v * 64)
    tex[y - 1:y + 2, x - 1:x + 2] = 200.0
    return make_shot(tmp_path, radiance_acescg=tex, resolution=(32, 24), fov_deg=60.0, face_budget=20000,
                     spheres=[{"centre": (0.8, 1.0, 1.6), "radius": 0.4}], max_depth=2)


def _direct_light_estimates(shot_usda, method, point, normal, count=100_000):
    """Next-event estimates ``L cos / (pi p)`` of a white diffuse point's direct light."""
    import drjit as dr
    import mitsuba as mi

    from depthlight_usd.render import mitsuba_scene
    from depthlight_usd.usd.scene import describe_shot, open_shot

    choose_variant("llvm_ad_rgb", log=lambda *_: None)
    shot = describe_shot(open_shot(shot_usda))
    scene = mi.load_dict({"type": "scene", **mitsuba_scene.emitter_shapes(shot, mitsuba_scene.occluder_shapes(shot), method)})
    it = dr.zeros(mi.SurfaceInteraction3f, count)
    it.p = mi.Point3f(*map(float, point))
    it.n = mi.Normal3f(*map(float, normal))
    rng = np.random.default_rng(3)
    ds, weight = scene.sample_emitter_direction(it, mi.Point2f(rng.random(count), rng.random(count)),
                                                test_visibility=False)
    cos = np.maximum(np.array(dr.dot(ds.d, it.n)), 0.0)
    return np.array(weight)[1] * cos / np.pi


@pytest.mark.skipif(not llvm_available(), reason="the objects light sampling needs llvm_ad_rgb")
def test_object_sampling_favours_the_lamp_beside_the_object(tmp_path):
    """At a point facing a small lamp 1.5 m away (3 m from the camera, so small in
    the panorama), sampling by what reaches the objects has a lower relative spread
    than the camera's texture distribution, and the same mean (both unbiased)."""
    shot = _lamp_room(tmp_path)
    normal = np.array([1.0, 0.0, 0.3]) / np.linalg.norm([1.0, 0.0, 0.3])
    point = np.array([0.8, 1.0, 1.6]) + 0.4 * normal
    objects = _direct_light_estimates(shot, "objects", point, normal)
    texture = _direct_light_estimates(shot, "texture", point, normal)
    # a few samples come back NaN from Mitsuba's emitter sampling on some CPUs: on an AMD EPYC 2-27 in
    # 10^5 (texture) and 0-4 (objects), varying from run to run; none on the Xeon this was written on.
    # Mitsuba's film drops a non-finite sample, and so does this estimate; more than 1 in 10^3 would be
    # a sampling bug, not noise
    for estimates in (objects, texture):
        assert np.mean(~np.isfinite(estimates)) < 1e-3
    objects, texture = objects[np.isfinite(objects)], texture[np.isfinite(texture)]
    print("mean, relative std: objects", objects.mean(), objects.std() / objects.mean(),
          "texture", texture.mean(), texture.std() / texture.mean())
    # 1e5 samples: each mean's standard error is < 0.5 %; 2 % allows for both
    assert objects.mean() == pytest.approx(texture.mean(), rel=0.02)
    # measured 0.19 against 0.34 (fixed seeds: deterministic); 1.5x keeps most of that gain
    assert objects.std() / objects.mean() * 1.5 <= texture.std() / texture.mean()


@pytest.mark.skipif(not llvm_available(), reason="the objects light sampling needs llvm_ad_rgb")
def test_object_sampling_density_matches_its_samples():
    """The ``objects`` texture's ``pdf_position`` is the density of its own
    ``sample_position`` (histogram of 2e6 samples against the pdf integrated on a
    fine grid, per bin) and integrates to 1, across the u seam as well."""
    import mitsuba as mi

    from depthlight_usd.render import lights

    choose_variant("llvm_ad_rgb", log=lambda *_: None)
    rng = np.random.default_rng(0)
    height, width = 16, 32
    lum = np.full((height, width), 0.02)
    lum[7:10, 20:23] = 200.0
    lum[5:12, :2] = 200.0      # a lamp across the u = 0 / 1 seam
    lum[5:12, -1] = 200.0
    weights = rng.random((height - 1, width)) * lights.cell_luminance(lum)
    bitmap = mi.load_dict({"type": "bitmap", "raw": True,
                           "bitmap": mi.Bitmap(np.repeat(lum[..., None], 3, axis=2).astype(np.float32))})
    texture = lights.distribution_texture(bitmap, lum, weights / weights.sum())
    count = 2_000_000
    uv, pdf = texture.sample_position(mi.Point2f(rng.random(count), rng.random(count)))
    uv_np = np.array(uv).T
    assert np.all((uv_np >= 0) & (uv_np <= 1))
    bins = (64, 32)
    hist, _, _ = np.histogram2d(uv_np[:, 0], uv_np[:, 1], bins=bins, range=[[0, 1], [0, 1]])
    gu, gv = np.meshgrid((np.arange(2048) + 0.5) / 2048, (np.arange(1024) + 0.5) / 1024)
    density = np.array(texture.pdf_position(mi.Point2f(gu.ravel(), gv.ravel())))
    integral, _, _ = np.histogram2d(gu.ravel(), gv.ravel(), bins=bins, range=[[0, 1], [0, 1]], weights=density)
    integral /= gu.size
    # midpoint rule, 64x32 points per bin of a piecewise-bilinear density: close to exact
    assert integral.sum() == pytest.approx(1.0, abs=1e-3)
    frequent = integral > 1e-3  # >= 2000 samples expected per bin: binomial spread <= 2.2 %
    assert np.max(np.abs(hist[frequent] / count - integral[frequent]) / integral[frequent]) < 0.08
    # the density returned with each sample is the one pdf_position gives there (but on
    # cell edges, where floor() may pick the neighbouring cell)
    again = np.array(texture.pdf_position(uv))
    assert np.median(np.abs(again - np.array(pdf)) / np.array(pdf)) < 1e-5


def test_objects_sampling_falls_back_to_texture_in_scalar(tmp_path):
    """scalar_rgb would call the Python sampling texture once per sample: the
    native texture sampling is used there instead, and the result says so."""
    shot = _lamp_room(tmp_path)
    result = render(shot, variant="scalar_rgb", spp=1, max_depth=1)
    assert result.sampling == "texture"
    assert any("objects light sampling" in note for note in result.notes)


@pytest.mark.skipif(not llvm_available(), reason="the objects light sampling needs llvm_ad_rgb")
def test_emitter_points_hidden_by_the_room_get_no_focus_weight():
    """A panel between the object and part of the room hides that part: its
    cells are invisible from the focus point, the rest visible."""
    from depthlight_usd.render import lights, mitsuba_scene

    choose_variant("llvm_ad_rgb", log=lambda *_: None)
    panel = mitsuba_scene.make_mesh("panel", np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.5, 0.5, 1.0],
                                                       [-0.5, 0.5, 1.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    targets = {"p": np.array([[0.0, 0.0, 2.0], [0.2, -0.1, 3.0], [3.0, 0.0, 2.0], [0.0, 0.0, 0.5]])}
    visible = lights.emitter_visibility(panel, np.zeros((1, 3)), targets)
    assert visible.tolist() == [[False, False, True, True]]
    # the panel's own points are seen (the shadow ray stops just short of its target)
    on_panel = {"p": np.array([[0.1, 0.1, 1.0]])}
    assert lights.emitter_visibility(panel, np.zeros((1, 3)), on_panel).tolist() == [[True]]


def test_envmap_is_the_emissive_mesh_at_infinity(tmp_path):
    """The same HDR panorama as an emissive mesh 1 km away and as an infinitely
    distant envmap lights a sphere the same (a bright patch to one side, so the
    orientation of the two mappings is checked too); under a constant
    environment L a white sphere reads L."""
    from depthlight_usd.core import conventions

    tex = np.full((32, 64, 3), 0.2, np.float32)
    u, v = conventions.direction_to_uv(np.array([1.0, 0.6, 0.3]))
    tex[int(v * 32) - 3:int(v * 32) + 3, int(u * 64) - 3:int(u * 64) + 3] = [30.0, 20.0, 10.0]
    shot = make_shot(tmp_path / "far", radiance_acescg=tex, depth_m=1000.0, resolution=(32, 24), fov_deg=60.0,
                     spheres=[{"centre": (0.0, 1.2, 2.0), "radius": 0.5}], max_depth=2)
    mesh = render(shot, spp=256, seed=3)
    env = render(shot, spp=256, seed=4, representation="envmap")
    inside = sphere_pixels(mesh)
    a, b = mesh.aovs["objects"][..., :3][inside], env.aovs["objects"][..., :3][inside]
    assert any("infinitely distant" in n for n in env.notes)
    # same light: the means agree within 3 % (Monte Carlo at 256 spp), per pixel within 10 % RMS
    assert np.allclose(a.mean(axis=0), b.mean(axis=0), rtol=0.03)
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.1 * float(a.mean())
    # and the lit side is where the patch is: +X (the image's left, USD camera looking down +Z)
    rgb = mesh.aovs["objects"][..., 0]
    cols = np.where(inside.any(axis=0))[0]
    left, right = rgb[:, cols[: len(cols) // 2]], rgb[:, cols[len(cols) // 2:]]
    assert left[inside[:, cols[: len(cols) // 2]]].mean() > 1.5 * right[inside[:, cols[len(cols) // 2:]]].mean()
    furnace = make_shot(tmp_path / "furnace", radiance_acescg=_uniform(L_GREY), resolution=(32, 32), fov_deg=40.0,
                        spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6}], max_depth=4)
    lit = render(furnace, spp=128, representation="envmap")
    # a white Lambertian sphere under uniform radiance L reflects L; 2 % as in the mesh furnace test
    assert np.allclose(lit.aovs["objects"][..., :3][sphere_pixels(lit)].mean(axis=0), L_GREY, rtol=0.02)


def _floor_room(h, w, camera_height_m=1.2, far_m=4.0):
    """Depth panorama of a floor at y = 0 under a camera at ``camera_height_m``, a
    sphere of ``far_m`` elsewhere, and each texel's floor point (NaN off the floor)."""
    from depthlight_usd.core import conventions

    dirs = conventions.panorama_directions(w, h)
    down = dirs[..., 1] < -1e-3
    depth = np.where(down, np.minimum(camera_height_m / np.where(down, -dirs[..., 1], 1.0), far_m), far_m)
    floor = conventions.camera_position_m(camera_height_m) + dirs * depth[..., None]
    floor[~(down & (np.abs(floor[..., 1]) < 1e-6))] = np.nan
    return depth.astype(np.float32), dirs, floor


def test_floor_catcher_on_the_room_mesh_changes_nothing(tmp_path):
    """A catcher lying on the emitter mesh's floor is the same surface sending the
    same radiance: the objects pass is the one without it (same seeds)."""
    h, w = 64, 128
    depth, dirs, floor = _floor_room(h, w)
    tex = np.full((h, w, 3), 0.3, np.float32)
    tex[np.nan_to_num(np.abs(floor[..., 0] - 0.3)) < 0.2] = (3.0, 2.0, 1.0)   # a warm stripe on the floor
    tex[(dirs[..., 1] > 0.5) & (dirs[..., 0] > 0.3)] = 8.0                     # a light up on the left
    kwargs = {"radiance_acescg": tex, "depth_m": depth, "resolution": (32, 32), "fov_deg": 30.0, "tilt_deg": -15.0,
              "face_budget": 30000, "spheres": [{"centre": (0.0, 0.25, 2.0), "radius": 0.25}]}
    bare = render(make_shot(tmp_path / "bare", **kwargs), spp=64, seed=2)
    floor_catcher = {"y": 0.0, "centre_xz": (0.0, 2.0), "half_size": 1.0, "albedo": (0.5, 0.5, 0.5)}
    caught = render(make_shot(tmp_path / "caught", catchers=[floor_catcher], **kwargs), spp=64, seed=2)
    inside = sphere_pixels(bare)
    assert inside.sum() > 100 and np.array_equal(sphere_pixels(caught), inside)
    a, b = bare.aovs["objects"][..., :3][inside], caught.aovs["objects"][..., :3][inside]
    # 3 %: the same paths but for the surface they meet below (the catcher's and the mesh's triangles
    # interpolate the panorama's uv differently) and the light samples the catcher draws
    assert np.allclose(b.mean(axis=0), a.mean(axis=0), rtol=0.03)


@pytest.mark.parametrize("table, floor_patch", [(0.2, 20.0), (5.0, 0.2)])
def test_table_catcher_blocks_the_floor_and_sends_what_the_camera_sees(tmp_path, table, floor_patch):
    """The depth knows only the floor; a catcher at table height (0.7 m) under a
    sphere is the table. Its underside no longer sees the floor under the
    table (a bright patch there stops lighting it) and sees the table instead,
    with the radiance the camera sees on the table (a bright table lights it).
    The camera never sees the table in the objects pass."""
    h, w = 96, 192
    depth, dirs, floor = _floor_room(h, w)
    tex = np.full((h, w, 3), 0.2, np.float32)
    tex[np.nan_to_num(np.hypot(floor[..., 0], floor[..., 2] - 2.0), nan=9.0) < 0.6] = floor_patch  # floor under it
    top = 0.7
    along = np.where(dirs[..., 1] < -1e-3, (top - 1.2) / np.where(dirs[..., 1] < -1e-3, dirs[..., 1], -1.0), -1.0)
    hit = np.array([0.0, 1.2, 0.0]) + dirs * along[..., None]
    on_table = (along > 0) & (np.abs(hit[..., 0]) <= 0.6) & (np.abs(hit[..., 2] - 2.0) <= 0.6)
    tex[on_table] = table                                                    # what the camera sees of the table
    kwargs = {"radiance_acescg": tex, "depth_m": depth, "resolution": (32, 32), "fov_deg": 30.0, "tilt_deg": -12.0,
              "face_budget": 30000, "max_depth": 2, "spheres": [{"centre": (0.0, top + 0.2, 2.0), "radius": 0.2}]}
    bare = render(make_shot(tmp_path / "bare", **kwargs), spp=64)
    table_catcher = {"y": top, "centre_xz": (0.0, 2.0), "half_size": 0.6, "albedo": (0.5, 0.5, 0.5)}
    caught = render(make_shot(tmp_path / "caught", catchers=[table_catcher], **kwargs), spp=64)
    inside = sphere_pixels(caught)
    rows = np.nonzero(inside)[0]
    lower = inside & (np.arange(32)[:, None] > np.median(rows))
    with_table = caught.aovs["objects"][..., 0][lower].mean()
    without = bare.aovs["objects"][..., 0][lower].mean()
    # the underside's light from below is 100x (or 1/25) different with the table: 3x either way is
    # far outside the noise of 64 spp and leaves room for the light from above, which is the same
    if floor_patch > table:
        assert with_table < without / 3
    else:
        assert with_table > 3 * without
    mask = caught.aovs["mask"][..., 0]
    assert (caught.aovs["objects"][mask == 0] == 0).all()   # the table itself is not in the objects pass


def test_catcher_parts_hidden_from_the_camera_are_found():
    """What the camera does not see of a catcher (behind a panel of the room's
    mesh) has no panorama radiance of its own: those points are the hidden ones."""
    from depthlight_usd.render import mitsuba_scene

    choose_variant(log=lambda *_: None)
    panel = mitsuba_scene.make_mesh("panel", np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.5, 0.5, 1.0],
                                                       [-0.5, 0.5, 1.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    targets = np.array([[0.0, 0.0, 2.0], [0.2, -0.1, 3.0], [3.0, 0.0, 2.0], [0.0, 0.0, 0.5], [0.1, 0.1, 1.0]])
    # behind the panel: hidden; beside it, in front of it and on it (the ray stops just short): seen
    assert mitsuba_scene.seen_from(np.zeros(3), targets, panel).tolist() == [False, False, True, True, True]


def test_catcher_in_a_uniform_room_sends_what_it_hides(tmp_path):
    """In a room of uniform radiance L the table top sends L too (the camera sees
    L on it), whatever its albedo: a white sphere on it reads L."""
    shot = make_shot(tmp_path, radiance_acescg=_uniform(L_GREY), resolution=(32, 32), fov_deg=40.0, max_depth=4,
                     spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.3}],
                     catchers=[{"y": 0.9, "centre_xz": (0.0, 2.0), "half_size": 1.0, "albedo": (0.1, 0.1, 0.1)}])
    result = render(shot, spp=128)
    rgb = result.aovs["objects"][..., :3][sphere_pixels(result)]
    # 2 % as in the furnace test without a catcher (128 spp over > 100 pixels)
    assert np.allclose(rgb.mean(axis=0), L_GREY, rtol=0.02)


def test_object_under_a_catcher_is_hidden_by_it(tmp_path):
    """The catcher is real geometry: a sphere under the table, seen through the
    table top from above, has no coverage and no radiance; the depth is the table's."""
    shot = make_shot(tmp_path, radiance_acescg=_uniform(1.0), resolution=(32, 32), fov_deg=30.0, tilt_deg=-20.0,
                     spheres=[{"centre": (0.0, 0.5, 2.0), "radius": 0.15}],
                     catchers=[{"y": 0.9, "centre_xz": (0.0, 2.0), "half_size": 1.5, "albedo": (0.5, 0.5, 0.5)}])
    result = render(shot, spp=16)
    assert result.aovs["mask"].max() == 0.0 and result.aovs["objects"].max() == 0.0
    from depthlight_usd.render.passes import project_points
    from depthlight_usd.usd.scene import describe_shot, open_shot

    camera = describe_shot(open_shot(shot)).camera
    (px,), _ = project_points(camera, np.array([[0.0, 0.5, 2.0]]), (32, 32))
    x, y = int(px[0]), int(px[1])
    # the ray through that pixel's centre meets the table top (y = 0.9) first: its distance there
    far = np.array([(x + 0.5) / 16 - 1, 1 - (y + 0.5) / 16, 1.0, 1.0]) @ np.linalg.inv(camera.world_to_ndc)
    origin = camera.to_world_usd[3, :3]
    ray = far[:3] / far[3] - origin
    ray /= np.linalg.norm(ray)
    # 2 %: 4 depth spp spread over the pixel's footprint on the plane
    assert result.aovs["depth"][y, x, 0] == pytest.approx((0.9 - origin[1]) / ray[1], rel=0.02)


def test_glossy_specular_albedo_matches_mitsuba_sampling():
    """The coat albedo the layered BSDF takes out of its base (numpy quadrature)
    is the one Mitsuba's own importance sampling of the same GGX lobe gives."""
    import drjit as dr
    import mitsuba as mi

    from depthlight_usd.render.mitsuba_scene import dielectric_specular_albedo

    choose_variant(log=lambda *_: None)
    rng = np.random.default_rng(0)
    nodes, weights = np.polynomial.legendre.leggauss(16)
    for alpha, ior in [(0.04, 1.5), (0.36, 1.5), (1.0, 1.33)]:
        lobe = mi.load_dict({"type": "roughconductor", "distribution": "ggx", "alpha": alpha, "eta": ior, "k": 0.0})
        mean = 0.0
        for x, w in zip(nodes, weights):
            mu, n = 0.5 * (x + 1.0), 1 << 16
            si = dr.zeros(mi.SurfaceInteraction3f, n)
            si.wi = mi.Vector3f(float(np.sqrt(1 - mu * mu)), 0.0, float(mu))
            si.sh_frame = mi.Frame3f(mi.Normal3f(0, 0, 1))
            _, value = lobe.sample(mi.BSDFContext(), si, mi.Float(rng.random(n)),
                                   mi.Point2f(rng.random(n), rng.random(n)))
            mean += 0.5 * w * float(np.mean(np.array(value)[0])) * 2 * mu
        # 2 %: 2^16 samples per direction (std of the mean ~0.5 %) and 16 quadrature nodes
        assert dielectric_specular_albedo(alpha, ior) == pytest.approx(mean, rel=0.02), (alpha, ior)


def test_white_glossy_sphere_conserves_energy_in_a_furnace(tmp_path):
    """A white base under a GGX dielectric coat (UsdPreviewSurface roughness 0.6,
    ior 1.5) reflects all the light it gets: the base takes what the coat does
    not reflect, so over the sphere's disc (cosine-weighted view angles, whose
    mean coat albedo is the one taken out) it reads L like a white Lambertian."""
    shot = make_shot(tmp_path, radiance_acescg=_uniform(L_GREY), resolution=(32, 32), fov_deg=40.0, max_depth=4,
                     spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6, "roughness": 0.6, "diffuse": False}])
    result = render(shot, spp=128)
    rgb = result.aovs["objects"][..., :3][sphere_pixels(result)]
    # 2 %: noise as in the Lambertian furnace test, and the perspective view's slight departure from
    # cosine-weighted view angles (fov 40)
    assert np.allclose(rgb.mean(axis=0), L_GREY, rtol=0.02)


def test_coloured_specular_workflow_conserves_energy_per_channel_in_a_furnace(tmp_path):
    """A white base under a coat of a coloured specularColor (F0 differs per channel, so the
    light the coat takes out of the base does too) reflects all it gets in every channel."""
    shot = make_shot(tmp_path, radiance_acescg=_uniform(L_GREY), resolution=(32, 32), fov_deg=40.0, max_depth=4,
                     spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6, "roughness": 0.4, "diffuse": False,
                               "specular": (0.6, 0.25, 0.05)}])
    result = render(shot, spp=128)
    rgb = result.aovs["objects"][..., :3][sphere_pixels(result)]
    # 2 % as in the white glossy furnace test above
    assert np.allclose(rgb.mean(axis=0), L_GREY, rtol=0.02), rgb.mean(axis=0)


@pytest.mark.parametrize("metallic", [1.0, 0.5])
def test_rough_white_metal_conserves_energy_in_a_furnace(tmp_path, metallic):
    """A white metal at roughness 0.6 reflects all it gets, as Cycles' multiscatter GGX does:
    single scattering alone reads 20 % dark (0.80 L), the compensation puts it back; half metal,
    half coat over a white base likewise."""
    shot = make_shot(tmp_path, radiance_acescg=_uniform(L_GREY), resolution=(32, 32), fov_deg=40.0, max_depth=4,
                     spheres=[{"centre": (0, 1.2, 2.0), "radius": 0.6, "roughness": 0.6, "metallic": metallic,
                               "diffuse": False}])
    result = render(shot, spp=128)
    rgb = result.aovs["objects"][..., :3][sphere_pixels(result)]
    # 2 % as in the white glossy furnace test above
    assert np.allclose(rgb.mean(axis=0), L_GREY, rtol=0.02), rgb.mean(axis=0)
