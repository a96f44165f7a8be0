"""The light stage: its transport against independent truth (the summation
relation of form factors, a Mitsuba render of the emissive mesh), and the fit
against rooms whose light is known."""

from __future__ import annotations

import numpy as np
import pytest
from render_helpers import make_shot

from depthlight_usd.bench.rooms import box_room_distance
from depthlight_usd.core import conventions
from depthlight_usd.core.colour import rec709_to_acescg, srgb_decode
from depthlight_usd.lightfit import clusters
from depthlight_usd.lightfit.transport import RoomGeometry, latlong_block_mean, latlong_block_mean_where
from depthlight_usd.render.variant import choose_variant
from depthlight_usd.stages import light
from depthlight_usd.stages.hdr import inverse_tone_map


def _box(width=128, camera_height_m=1.5):
    dirs = conventions.panorama_directions(width, width // 2)
    return box_room_distance(dirs, camera_height_m=camera_height_m), camera_height_m


def test_form_factors_of_a_closed_room_sum_to_one():
    """Summation relation: from any point of a closed room, the form factors
    to all of its surfaces sum to 1, so a room of radiance 1 gives E = pi."""
    depth, h = _box()
    room = RoomGeometry(depth, h)
    idx = np.arange(0, depth.size, 53)
    sums = room.transport(room.points_m.reshape(-1, 3)[idx], room.normals.reshape(-1, 3)[idx]).sum(axis=1) / np.pi
    # texel patches at 128 x 64: the median receiver sees 99.7 % of its hemisphere; receivers in a corner
    # (two planes within a texel) lose up to ~30 %, so only the bulk is held to 2 %
    assert np.median(sums) == pytest.approx(1.0, abs=0.01)
    assert np.mean(np.abs(sums - 1.0) < 0.02) > 0.75
    assert sums.max() < 1.01, "never more light than the hemisphere holds"


def test_a_wall_occludes_what_is_behind_it():
    """Visibility is the room's: a point on the floor does not see a texel
    hidden from it by a partition (a depth step toward the camera)."""
    depth, h = _box()
    room = RoomGeometry(depth, h)
    floor = np.array([[0.0, 0.0, 1.0]])
    up = np.array([[0.0, 1.0, 0.0]])
    ceiling_ahead = np.array([[0.0, 1.3 + h, 3.0]])
    assert room.visible(floor, ceiling_ahead)[0, 0]
    below_floor = np.array([[0.0, -2.0, 3.0]])
    assert not room.visible(floor, below_floor)[0, 0]
    assert room.transport(floor, up).shape == (1, depth.size)


def test_depth_lookup_hits_texel_centres_and_wraps_at_the_seam():
    """Bilinear depth at a texel's centre is that texel's depth, in float64
    and in the float32 of the visibility tests (to 2e-4 relative: float32
    puts the lookup up to 1e-5 texel off next to the poles, where this
    random depth changes by up to 8 m a texel), and across u = 0 / 1 it
    blends the first and last columns."""
    rng = np.random.default_rng(5)
    depth = rng.uniform(1.0, 9.0, size=(32, 64))
    room = RoomGeometry(depth, 1.5)
    dirs = conventions.panorama_directions(64, 32) * rng.uniform(0.5, 3.0, size=(32, 64, 1))  # not unit
    np.testing.assert_allclose(room.depth_along(dirs), depth, rtol=1e-9)
    np.testing.assert_allclose(room.depth_along(dirs.astype(np.float32)), depth, rtol=2e-4)
    seam = conventions.uv_to_direction(np.array([0.0]), np.array([(10 + 0.5) / 32]))
    assert room.depth_along(seam)[0] == pytest.approx(0.5 * (depth[10, 0] + depth[10, -1]), rel=1e-9)


def test_block_mean_keeps_each_blocks_power():
    """``latlong_block_mean`` against the definition: each block's
    ``sum L dOmega / sum dOmega``, one or three channels."""
    rng = np.random.default_rng(6)
    pano = rng.uniform(0.0, 5.0, size=(32, 64, 3))
    omega = np.broadcast_to(conventions.pixel_solid_angle_sr(64, 32), (32, 64))
    small = latlong_block_mean(pano, 8)
    assert small.shape == (4, 8, 3)
    block = (slice(8, 16), slice(40, 48))
    expected = (pano[block] * omega[block][..., None]).sum(axis=(0, 1)) / omega[block].sum()
    np.testing.assert_allclose(small[1, 5], expected, rtol=1e-12)
    np.testing.assert_allclose(latlong_block_mean(pano[..., 0], 8), small[..., 0], rtol=1e-12)
    small_omega = np.broadcast_to(conventions.pixel_solid_angle_sr(8, 4), (4, 8))
    assert (small * small_omega[..., None]).sum() == pytest.approx((pano * omega[..., None]).sum(), rel=1e-12)


def test_block_mean_of_a_masked_part_equals_the_whole_panoramas():
    """``latlong_block_mean_where`` (the rows a cluster touches only) is the
    block mean of the panorama zeroed outside the mask, to the last bit, for
    float32 radiance, a mask of a few rows, one that wraps at the seam, and
    none; and block means of float32 and bool inputs equal those of their
    float64 copies."""
    rng = np.random.default_rng(7)
    pano = rng.uniform(0.0, 5.0, size=(32, 64, 3)).astype(np.float32)
    empty = np.zeros((32, 64), bool)
    few_rows = empty.copy()
    few_rows[9:13, 20:30] = True
    seam = empty.copy()
    seam[20:22, :3] = seam[20:22, -2:] = True
    for mask in (few_rows, seam, empty):
        whole = latlong_block_mean(np.where(mask[..., None], pano, 0.0).astype(np.float64), 8)
        assert np.array_equal(latlong_block_mean_where(pano, mask, 8), whole)
    assert np.array_equal(latlong_block_mean(pano, 8), latlong_block_mean(pano.astype(np.float64), 8))
    assert np.array_equal(latlong_block_mean(few_rows, 8), latlong_block_mean(few_rows.astype(np.float64), 8))


def test_transport_is_the_same_on_one_thread_and_on_several(monkeypatch):
    """The transport's receiver chunks run on a thread pool: each writes its
    own rows, so the matrix does not depend on the thread count."""
    from depthlight_usd.lightfit import transport

    depth, h = _box(width=64)
    room = RoomGeometry(depth, h)
    idx = np.arange(0, depth.size, 7)   # 293 receivers: 10 chunks of 32, the last one short
    points, normals = room.points_m.reshape(-1, 3)[idx], room.normals.reshape(-1, 3)[idx]
    monkeypatch.setattr(transport, "cpu_threads", lambda: 1)
    one = room.transport(points, normals)
    monkeypatch.setattr(transport, "cpu_threads", lambda: 3)
    assert np.array_equal(room.transport(points, normals), one)
    assert room.transport(points[:0], normals[:0]).shape == (0, depth.size)


@pytest.mark.skipif(choose_variant(log=lambda *_: None) != "llvm_ad_rgb", reason="needs llvm_ad_rgb")
def test_transport_matches_a_mitsuba_render_of_the_emitter_mesh(tmp_path):
    """Irradiance from a lamp patch on the ceiling at floor points: the
    discretised form factors against Mitsuba's own next-event estimate on the
    triangulated emissive mesh (an independent geometry and integrator)."""
    import drjit as dr
    import mitsuba as mi

    from depthlight_usd.render import mitsuba_scene
    from depthlight_usd.usd.scene import describe_shot, open_shot

    depth, h = _box(128)
    tex = np.full(depth.shape + (3,), 0.0, np.float32)
    u, v = conventions.direction_to_uv(np.array([0.3, 1.0, 0.8]) / np.linalg.norm([0.3, 1.0, 0.8]))
    col, row = int(u * 128), int(v * 64)
    tex[row - 2:row + 3, col - 3:col + 4] = 10.0
    shot = make_shot(tmp_path, radiance_acescg=tex, depth_m=depth, camera_height_m=h, face_budget=40000)
    described = describe_shot(open_shot(shot))
    scene = mi.load_dict({"type": "scene", **mitsuba_scene.emitter_shapes(
        described, mitsuba_scene.occluder_shapes(described), "texture")})
    room = RoomGeometry(depth, h)
    points = np.array([[0.2, 0.0, 1.0], [-1.0, 0.0, 2.0], [1.5, 0.0, -1.0]])
    normal = np.array([0.0, 1.0, 0.0])
    ours = room.transport(points, np.tile(normal, (3, 1))) @ tex.reshape(-1, 3)[:, 0]
    count = 400_000
    for p, e_ours in zip(points, ours):
        it = dr.zeros(mi.SurfaceInteraction3f, count)
        it.p = mi.Point3f(*map(float, p + 1e-3 * normal))
        it.n = mi.Normal3f(*map(float, normal))
        rng = np.random.default_rng(1)
        ds, weight = scene.sample_emitter_direction(it, mi.Point2f(rng.random(count), rng.random(count)),
                                                    test_visibility=True)
        cos = np.maximum(np.array(dr.dot(ds.d, it.n)), 0.0)
        e_mitsuba = float(np.mean(np.array(weight)[0] * cos))  # Mitsuba works in Rec.709: grey stays grey
        # the lamp is 35 texels; texel patches against the mesh's triangles and its bilinear texture:
        # ~5 % apart where the lamp is 1-3 m away (4e5 samples: noise < 1 %)
        assert e_ours == pytest.approx(e_mitsuba, rel=0.08), (p, e_ours, e_mitsuba)


@pytest.fixture(scope="module")
def room_one():
    """Procedural room 1 (window, ceiling lamp, table): true panorama and
    depth at the camera, and what a phone records of it."""
    from depthlight_usd.eval import scenes

    r = scenes.room(1)
    frame = scenes.Frame.level(r.camera_height_m)
    hdr709, dist = scenes.render_panorama(scenes.room_shapes(r), frame, 256, 32, seed=1)
    exposure = scenes.phone_exposure(hdr709)
    ldr = rec709_to_acescg(srgb_decode(scenes.phone_ldr(hdr709, exposure))).astype(np.float32)
    return r, ldr, rec709_to_acescg(exposure * hdr709), dist


def _solid():
    return conventions.pixel_solid_angle_sr(256, 128)


def test_fit_recovers_the_window_and_the_floor_albedo(room_one):
    """A 360 LDR panorama of a room whose window radiance is known: the
    clipped window's radiance comes back within 15 % (itm alone: 23 %) and the
    floor albedo within 10 %."""
    r, ldr, truth, dist = room_one
    seen = np.ones(ldr.shape[:2], np.float32)
    estimate = inverse_tone_map(ldr)
    fit = light.fit_lights(ldr, estimate, seen, dist, r.camera_height_m, fill_copies=False)
    window = max(clusters.light_clusters(ldr, estimate, seen > 0.5), key=lambda c: float((truth[c[2]]).sum()))[2]
    true_w = float((truth[window].mean(-1) * np.broadcast_to(_solid(), window.shape)[window]).sum())
    fit_w = float((fit.radiance_acescg[window].mean(-1) * np.broadcast_to(_solid(), window.shape)[window]).sum())
    est_w = float((estimate[window].mean(-1) * np.broadcast_to(_solid(), window.shape)[window]).sum())
    print("window power: true", true_w, "itm", est_w, "fit", fit_w, fit.record["albedo"], fit.notes)
    assert est_w < 0.5 * true_w, "the clipped plate does not know the window (else this test proves nothing)"
    assert fit.record["trust"] == 1.0  # the true geometry re-renders the photo to the noise level
    # a closed room: no direction is sky, so no sun is searched for
    assert fit.record["sun"] == {"kept": False, "why": "no sky the photo did not see"}
    assert fit_w == pytest.approx(true_w, rel=0.15)
    floor_true = float(np.mean(rec709_to_acescg(r.colours["floor"])))
    assert float(np.mean(fit.record["albedo"]["floor"])) == pytest.approx(floor_true, rel=0.10)


def test_the_fit_trust_falls_with_the_residual():
    # full trust within the data sigma (10 %), none beyond twice it, linear between
    assert [light.fit_trust(r) for r in (0.0, 0.1, 0.15, 0.2, 0.5)] == pytest.approx([1.0, 1.0, 0.5, 0.0, 0.0])


def test_a_geometry_that_does_not_explain_the_photo_keeps_the_estimates_lights(room_one):
    """Room 1's photo over a wrong room (a sphere of 1.5 m): the fitted room
    re-renders the photo far worse than the true one does, and the seen
    lights' scales are drawn back toward the estimate's by the trust."""
    r, ldr, truth, dist = room_one
    seen = np.ones(ldr.shape[:2], np.float32)
    estimate = inverse_tone_map(ldr)
    fit = light.fit_lights(ldr, estimate, seen, np.full_like(dist, 1.5), r.camera_height_m, fill_copies=False)
    record = fit.record
    assert record["residual_rel_median"] > 0.15  # the true room: 5 %
    assert record["trust"] == pytest.approx(light.fit_trust(record["residual_rel_median"]))
    assert record["trust"] < 0.5
    for basis in record["bases"]:
        if basis["kind"] == "seen":
            assert basis["scale"] == pytest.approx(1.0 + record["trust"] * (basis["scale_fitted"] - 1.0), abs=1e-3)
    assert any("does not explain the photo" in n for n in fit.notes)


def test_a_mirrored_copy_is_not_counted_twice(room_one):
    """A 90-degree photo of the room, filled by mirroring: the copies of the
    window behind the camera are hypotheses, and the fit keeps the energy
    behind the camera near what the seen walls allow (the truth), not the
    fill's (4x)."""
    from depthlight_usd.core.sampling import sample_panorama_for_camera
    from depthlight_usd.stages.panorama import fill_classical, project_photo

    r, ldr, truth, dist = room_one
    photo = sample_panorama_for_camera(ldr, 90.0, 0.0, 480, 320)
    seen_pano, mask = project_photo(photo, 90.0, 0.0, 256)
    filled = fill_classical(photo, seen_pano, mask, 90.0, 0.0, 256)
    estimate = inverse_tone_map(filled)
    fit = light.fit_lights(filled, estimate, mask, dist, r.camera_height_m, fill_copies=True)
    back = conventions.panorama_directions(256, 128)[..., 2] < 0
    weight = np.broadcast_to(_solid(), back.shape) * back

    def power(x):
        return float((x.mean(-1) * weight).sum())

    print("behind the camera: true", power(truth), "estimate", power(estimate), "fit", power(fit.radiance_acescg))
    assert power(estimate) > 2.5 * power(truth), "the fill copies the window behind (else nothing is tested)"
    # the walls behind are lit by the fitted lights: within 30 % of the truth (measured 0.9x)
    assert power(fit.radiance_acescg) == pytest.approx(power(truth), rel=0.3)
    copies = [b for b in fit.record["bases"] if b["kind"] == "copy"]
    assert copies and all(b["scale"] < 0.5 for b in copies)


def test_a_light_the_plate_cannot_see_keeps_its_prior():
    """Camera looking down at the floor; a small lamp on the floor behind it,
    which a learned fill predicted (not a copy): it sends no light straight to
    anything the photo saw (coplanar with every receiver), so the data hardly
    constrain it and it is reported as set by the prior."""
    depth, h = _box(128)
    dirs = conventions.panorama_directions(128, 64)
    radiance = np.where((dirs[..., 1] < -0.3)[..., None], 0.2, 0.4) * np.ones(3)
    lamp = (dirs[..., 2] < -0.5) & (dirs[..., 1] < -0.75) & (np.abs(dirs[..., 0]) < 0.06)
    radiance[lamp] = 1.0
    seen = (dirs[..., 2] > 0.2) & (dirs[..., 1] < -0.5)
    ldr = radiance.astype(np.float32)
    fit = light.fit_lights(ldr, inverse_tone_map(ldr), seen.astype(np.float32), depth, h, fill_copies=False,
                           work_width_px=128)
    lamp_basis = [b for b in fit.record["bases"] if b["kind"] == "unseen"]
    assert lamp_basis, "the lamp behind the camera is a cluster of the unseen part"
    b = lamp_basis[0]
    mean, sigma = light.PRIORS["unseen"]
    assert b["set_by"] == "prior" and b["stderr"] > 0.5 * sigma, "the data hardly narrowed its prior"
    # only its light bounced off the unseen walls reaches the floor: the scale stays within the prior's width
    assert abs(b["scale"] - mean) < sigma


@pytest.mark.parametrize("plate", ["all clipped", "all black", "nothing seen"])
def test_degenerate_plates_keep_the_estimate_with_one_note(plate):
    depth, h = _box(64)
    value = {"all clipped": 1.0, "all black": 0.0, "nothing seen": 0.3}[plate]
    ldr = np.full(depth.shape + (3,), value, np.float32)
    seen = np.zeros(depth.shape, np.float32) if plate == "nothing seen" else np.ones(depth.shape, np.float32)
    estimate = inverse_tone_map(ldr)
    fit = light.fit_lights(ldr, estimate, seen, depth, h)
    assert np.isfinite(fit.radiance_acescg).all()
    np.testing.assert_array_equal(fit.radiance_acescg, estimate)
    assert len(fit.notes) == 1 and "light fit skipped" in fit.notes[0]
    assert fit.record["skipped"] is True


@pytest.mark.parametrize("option, value", [("work_width_px", 0), ("work_width_px", 4096), ("max_receivers", 3)])
def test_out_of_range_options_are_one_clear_error(option, value):
    from depthlight_usd.errors import InvalidParameterError

    depth, h = _box(64)
    ldr = np.full(depth.shape + (3,), 0.3, np.float32)
    with pytest.raises(InvalidParameterError, match=f"light.{option} must be"):
        light.fit_lights(ldr, ldr, np.ones(depth.shape), depth, h, **{"work_width_px": 64, option: value})


def test_the_unseen_room_takes_each_surface_class_albedo_from_its_seen_regions():
    from depthlight_usd.stages import light

    names = ["ceiling", "floor/0", "floor/1", "wall-front"]
    albedo = np.array([[0.8] * 3, [0.2] * 3, [0.3] * 3, [0.5] * 3])
    region = np.array([0] * 10 + [1] * 30 + [2] * 10 + [3] * 50)
    by_class = light._albedo_by_class(albedo, region, names)
    floor, wall, ceiling = (light.SURFACE_CLASSES.index(c) for c in ("floor", "wall", "ceiling"))
    np.testing.assert_allclose(by_class[floor], 0.225)           # (30 x 0.2 + 10 x 0.3) / 40
    np.testing.assert_allclose(by_class[wall], 0.5)
    np.testing.assert_allclose(by_class[ceiling], light.UNSEEN_ALBEDO[1])   # 0.8, kept under the cap
    # a class the photo never saw takes the mean of all regions
    unseen_ceiling = light._albedo_by_class(albedo[1:], region[10:] - 1, names[1:])
    np.testing.assert_allclose(unseen_ceiling[ceiling], (30 * 0.2 + 10 * 0.3 + 50 * 0.5) / 90)
    points = np.array([[0, 0.0, 1], [0, 2.5, 1], [1, 1.0, 1], [0, 0.75, 1]])
    normals = np.array([[0, 1.0, 0], [0, -1.0, 0], [-1, 0.0, 0], [0, 1.0, 0]])   # the last: a table top
    assert list(light.surface_class(points, normals)) == [floor, ceiling, wall, wall]


def test_a_narrow_lens_takes_its_receivers_from_a_finer_grid(room_one):
    """A 25-degree photo covers about 80 texels of the 128 x 64 fit grid:
    too few receivers there, so they come from the panorama's own 256 x 128
    grid and the fit runs (it was skipped before)."""
    from depthlight_usd.core.sampling import sample_panorama_for_camera
    from depthlight_usd.stages.panorama import fill_classical, project_photo

    r, ldr, _truth, dist = room_one
    photo = sample_panorama_for_camera(ldr, 25.0, 0.0, 320, 240)
    seen_pano, mask = project_photo(photo, 25.0, 0.0, 256)
    filled = fill_classical(photo, seen_pano, mask, 25.0, 0.0, 256)
    fit = light.fit_lights(filled, inverse_tone_map(filled), mask, dist, r.camera_height_m, fill_copies=True)
    assert not fit.record["skipped"], fit.notes
    assert fit.record["work_px"] == [128, 64] and fit.record["receiver_px"] == [256, 128]
    assert fit.record["receivers"] >= light.MIN_RECEIVERS_AT_128


def _synthetic_fit(scale_true: float, log_prior: bool, with_data: bool = True):
    """Two albedo regions lit by a fixed background and one light at unit
    irradiance 1 (0 where ``with_data`` is false); the photo is exactly
    ``rho / pi (E0 + scale_true E1)``."""
    from depthlight_usd.lightfit import solve

    rng = np.random.default_rng(3)
    n = 400
    region = np.repeat([0, 1], n // 2)
    e0 = np.repeat(rng.uniform(0.5, 2.0, (n, 1)), 3, axis=1)
    e1 = np.repeat(rng.uniform(0.0, 3.0, (n, 1)), 3, axis=1) * (1.0 if with_data else 0.0)
    albedo = np.array([[0.3, 0.3, 0.3], [0.6, 0.5, 0.4]])
    observed = albedo[region] / np.pi * (e0 + scale_true * e1)
    basis = solve.Basis("seen-1", "seen", 1.0, float(np.log(3.0)), e1, log_prior=log_prior)
    return solve.fit(observed, region, 2, e0, [basis])


def test_a_log_prior_yields_to_clear_evidence_and_holds_without_any():
    """The seen lights' log-normal prior (a factor of 3): exact data that
    say 0.25x or 4x are followed (within 5 %, the prior's pull), and a light
    that lights no receiver keeps 1, set by the prior."""
    for truth in (0.25, 4.0):
        result = _synthetic_fit(truth, log_prior=True)
        assert result.scales[0] == pytest.approx(truth, rel=0.05)
        assert result.set_by == ["data"]
    alone = _synthetic_fit(0.25, log_prior=True, with_data=False)
    assert alone.scales[0] == pytest.approx(1.0, abs=1e-6) and alone.set_by == ["prior"]


def _shadowed_fit(shadowed_share: float, monkeypatch=None, huber_only: bool = False):
    """The photo of two albedo regions under a fixed background and one light
    at 2.5x the estimate, with 5 % noise; on ``shadowed_share`` of the
    receivers, those the light reaches most, something the geometry lacks (a
    table) blocks 70 % of that light."""
    from depthlight_usd.lightfit import solve

    if huber_only:
        monkeypatch.setattr(solve, "OUTLIER_GAIN", 0.0)
    rng = np.random.default_rng(5)
    n = 600
    region = np.repeat([0, 1], n // 2)
    e0 = np.repeat(rng.uniform(0.5, 2.0, (n, 1)), 3, axis=1)
    e1 = np.repeat(rng.uniform(0.0, 3.0, (n, 1)), 3, axis=1)
    albedo = np.array([[0.25, 0.2, 0.15], [0.6, 0.55, 0.45]])
    lit = np.ones(n)
    if shadowed_share:
        floor = np.flatnonzero(region == 0)
        lit[floor[np.argsort(-e1[floor, 0])[: int(shadowed_share * n)]]] = 0.3
    observed = albedo[region] / np.pi * (e0 + 2.5 * lit[:, None] * e1) * rng.normal(1.0, 0.05, (n, 1))
    basis = solve.Basis("seen-1", "seen", 1.0, float(np.log(2.0)), e1, log_prior=True)
    return solve.fit(observed, region, 2, e0, [basis])


def test_a_shadow_the_geometry_lacks_is_left_out_of_the_fit(monkeypatch):
    """Eval room 2's failure in small: a table the box room lacks shadows the
    floor in front of the window (here a tenth of the receivers). Huber's
    loss still lets them pull the light down (below 2, the truth 2.5); the
    redescending rounds (Tukey's biweight from the Huber fit) drop them, the
    rest fit to the noise (the median residual falls below 0.7x), and that
    fit is kept: within 5 % of the truth (the 5 % noise and the prior's
    pull), the floor's albedo within 5 %."""
    mm = _shadowed_fit(0.1)
    assert mm.estimator == "biweight" and mm.residual_rel < 0.7 * mm.residual_rel_huber
    assert mm.scales[0] == pytest.approx(2.5, rel=0.05)
    assert mm.albedo[0] == pytest.approx([0.25, 0.2, 0.15], rel=0.05)
    huber = _shadowed_fit(0.1, monkeypatch, huber_only=True)
    assert huber.estimator == "huber" and huber.scales[0] < 2.0


def test_without_outliers_the_huber_fit_is_kept():
    """Noise alone: the biweight fit re-renders the photo no better, so the
    Huber fit (more efficient at such errors) stays, and finds the light."""
    clean = _shadowed_fit(0.0)
    assert clean.estimator == "huber" and clean.residual_rel_huber == pytest.approx(clean.residual_rel, rel=1e-6)
    assert clean.scales[0] == pytest.approx(2.5, rel=0.05)
