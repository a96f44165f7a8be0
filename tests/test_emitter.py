"""Emitter mesh: budget, welded seam, no degenerate faces, culling, facing."""

import numpy as np
import pytest

from depthlight_usd.core import conventions
from depthlight_usd.core.presets import PRESETS
from depthlight_usd.stages import depth, emitter


def _room(width=256, height=128, h=1.2):
    return depth.layout_depth(np.full(width, 3.0), height, h, 2.7, 100.0)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_face_count_within_one_percent_of_budget(preset):
    budget = PRESETS[preset].mesh_faces
    mesh = emitter.build_mesh(_room(), 1.2, budget)
    cols, rings = mesh["grid"]
    # the module's tessellation: W_m = 2 H_m columns, H_m = round((1 + sqrt(1 + F)) / 2),
    # F = 2 W_m (H_m - 1) triangles; a plain room culls none
    assert rings == round((1 + np.sqrt(1 + budget)) / 2) and cols == 2 * rings
    assert mesh["culled"] == 0 and len(mesh["faces"]) == 2 * cols * (rings - 1)
    # "F lands within 1 % of the preset's budget" (emitter docstring): -0.6 % at 20k, +0.5 % at 100k
    assert abs(len(mesh["faces"]) - budget) <= 0.01 * budget


def test_no_nan_no_degenerate_faces_and_faces_look_at_the_camera():
    mesh = emitter.build_mesh(_room(), 1.2, 20_000)
    pts = mesh["points"].astype(np.float64)
    assert np.isfinite(pts).all() and np.isfinite(mesh["st"]).all()
    tri = pts[mesh["faces"]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.linalg.norm(n, axis=1) > 1e-9).all()
    assert (np.array([len(set(f)) for f in mesh["faces"]]) == 3).all()
    to_camera = conventions.camera_position_m(1.2) - tri.mean(axis=1)
    assert ((n * to_camera).sum(axis=1) > 0).all()


def test_texture_coordinates_look_where_the_vertices_are():
    # docs/conventions.md: "USD's st has v = 0 at the bottom of the image: st = (u, 1 - v)", and the
    # panorama is a UsdLux/OpenEXR lat-long map (longitude +pi at the left edge, 0 in the middle
    # along +Z, pi/2 along +X; latitude +pi/2, +Y, at the top). So a corner with texture coordinate
    # (s, t) must lie, seen from the camera, along lon = pi (1 - 2 s), lat = pi (t - 1/2).
    mesh = emitter.build_mesh(_room(), 1.2, 20_000)
    corners = mesh["points"].astype(np.float64)[mesh["faces"]].reshape(-1, 3)
    ray = corners - conventions.camera_position_m(1.2)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    s, t = mesh["st"].reshape(-1, 2).astype(np.float64).T
    lon, lat = np.pi * (1.0 - 2.0 * s), np.pi * (t - 0.5)
    expected = np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], axis=1)
    # float32 points and st: measured 2e-7; an st off by one grid cell (2 pi / 142 here) would be 4e-2 off
    np.testing.assert_allclose(ray, expected, atol=1e-5)


def test_seam_is_welded():
    mesh = emitter.build_mesh(_room(), 1.2, 20_000)
    cols, rings = mesh["grid"]
    faces = mesh["faces"]
    pts = mesh["points"]
    # no two vertices at the same place (the u = 0/1 column exists once)
    # to the micrometre: float32 points of a metres-sized room round at ~1e-7 m, while distinct grid
    # vertices of a 20k-face mesh are centimetres apart
    rounded = np.round(pts.astype(np.float64), 6)
    assert len(np.unique(rounded, axis=0)) == len(pts)
    # and faces connect the last column to the first: every edge is shared by two faces (closed surface)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()
    # texture coordinates still reach u = 1 on the seam faces (i / cols in float32: 0 and 1 exactly)
    assert mesh["st"][..., 0].max() == pytest.approx(1.0)
    assert mesh["st"][..., 0].min() == pytest.approx(0.0)


def test_faces_across_a_depth_step_are_culled():
    d = _room()
    d[40:80, 100:140] = 0.8  # a box standing close to the camera in front of the far wall
    mesh = emitter.build_mesh(d, 1.2, 20_000)
    pts = mesh["points"].astype(np.float64)
    tri = pts[mesh["faces"]]
    dist = np.linalg.norm(tri - conventions.camera_position_m(1.2), axis=2)
    stretched = dist.max(axis=1) / dist.min(axis=1) > 2.0
    assert mesh["culled"] > 0
    assert not stretched.any()
    plain = emitter.build_mesh(_room(), 1.2, 20_000)
    assert plain["culled"] == 0


def test_tiny_budget_is_refused():
    from depthlight_usd.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError):
        emitter.build_mesh(_room(), 1.2, 4)


def _solid_angle_sr(a, b, c):
    """Solid angle of the triangles (a, b, c) (rows: vectors from the apex), by Van Oosterom and
    Strackee's formula, tan(omega / 2) = |a . (b x c)| / (abc + (a.b)c + (a.c)b + (b.c)a),
    doi:10.1109/TBME.1983.325207."""
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c)))
    den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb
           + np.einsum("ij,ij->i", b, c) * la)
    return 2.0 * np.arctan2(num, den)


def test_holes_at_depth_edges_are_filled_behind_the_edge():
    # a box close to the camera: the triangles across its silhouette are culled; without a fill the
    # camera would see through the emitter there (black stripes in a DCC's camera view)
    d = _room()
    d[40:80, 100:140] = 0.8
    mesh = emitter.build_mesh(d, 1.2, 20_000)
    assert mesh["filled"] == mesh["culled"] > 0
    centre = conventions.camera_position_m(1.2)
    rays = mesh["points"].astype(np.float64)[mesh["faces"]] - centre
    # a closed emitter around the camera covers the whole sphere of directions, 4 pi sr, once;
    # float32 points: measured 3e-10 relative; one missing 20k-face-grid triangle is ~6e-5 of 4 pi
    total = _solid_angle_sr(rays[:, 0], rays[:, 1], rays[:, 2]).sum()
    assert total == pytest.approx(4.0 * np.pi, rel=1e-6)
    # each fill triangle lies at one depth, the farthest of the triangle it replaces: a box at 0.8 m
    # in a 3 m room puts it on the wall behind (beyond 2 m)
    fills = rays[-mesh["filled"]:]
    depth_m = np.linalg.norm(fills, axis=2)
    np.testing.assert_allclose(depth_m, np.repeat(depth_m.max(axis=1, keepdims=True), 3, axis=1), rtol=1e-5)  # float32
    assert (depth_m.min(axis=1) > 2.0).all()


def test_face_normals_are_unit_and_point_at_the_camera():
    d = _room()
    d[40:80, 100:140] = 0.8
    mesh = emitter.build_mesh(d, 1.2, 20_000)
    normals = mesh["normals"].astype(np.float64)
    assert normals.shape == mesh["faces"].shape
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)  # float32 unit vectors
    tri = mesh["points"].astype(np.float64)[mesh["faces"]]
    winding = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    # the normal is the winding's (right-handed), and that side faces the camera
    assert ((normals * winding).sum(axis=1) > 0).all()
    assert ((normals * (conventions.camera_position_m(1.2) - tri.mean(axis=1))).sum(axis=1) > 0).all()


def _adaptive(d, budget=100_000, radiance=None):
    if radiance is None:
        radiance = np.full(d.shape + (3,), 0.3, np.float32)
    return emitter.adaptive(d, 1.2, budget, radiance, np.array([[0.4, 0.0, 2.2], [0.4, 1.0, 2.2]]), np.inf)


def test_adaptive_mesh_is_welded_crack_free_and_within_its_budget():
    # a plain room with a bright window: the quadtree's leaves differ in size, and still every edge is
    # shared by exactly two faces (the uniform grid's closed surface: no crack at a T-junction, the seam
    # welded) and the u = 0/1 seam shares its vertices
    d = _room(512, 256)
    radiance = np.full((256, 512, 3), 0.3, np.float32)
    radiance[60:80, 300:330] = 30.0
    mesh = _adaptive(d, radiance=radiance)
    faces = mesh["faces"]
    assert 16 <= len(faces) <= 10_000  # a tenth of the 100k budget
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()
    rounded = np.round(mesh["points"].astype(np.float64), 6)
    assert len(np.unique(rounded, axis=0)) == len(mesh["points"])
    pts = mesh["points"].astype(np.float64)
    tri = pts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.linalg.norm(n, axis=1) > 1e-9).all() and (np.array([len(set(f)) for f in faces]) == 3).all()
    assert ((n * (conventions.camera_position_m(1.2) - tri.mean(axis=1))).sum(axis=1) > 0).all()
    assert mesh["st"][..., 0].min() == pytest.approx(0.0) and mesh["st"][..., 0].max() == pytest.approx(1.0)
    # leaves of several sizes: the window's faces are finer than the dim walls'
    area = np.linalg.norm(n, axis=1)
    assert area.max() / area.min() > 16


def test_adaptive_mesh_refines_depth_edges_and_closes_the_sphere():
    d = _room(512, 256)
    d[80:160, 200:280] = 0.8  # a box close to the camera
    mesh = _adaptive(d)
    assert mesh["filled"] == mesh["culled"] > 0
    rays = mesh["points"].astype(np.float64)[mesh["faces"]] - conventions.camera_position_m(1.2)
    assert _solid_angle_sr(rays[:, 0], rays[:, 1], rays[:, 2]).sum() == pytest.approx(4.0 * np.pi, rel=1e-6)
    dist = np.linalg.norm(rays, axis=2)
    assert not (dist.max(axis=1) / dist.min(axis=1) > 2.0).any()
    # texture coordinates look where the vertices are (as the uniform grid's)
    corners = rays.reshape(-1, 3) / np.linalg.norm(rays.reshape(-1, 3), axis=1, keepdims=True)
    s, t = mesh["st"].reshape(-1, 2).astype(np.float64).T
    lon, lat = np.pi * (1.0 - 2.0 * s), np.pi * (t - 0.5)
    expected = np.stack([np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)], axis=1)
    pole = np.abs(corners[:, 1]) > 1 - 1e-9  # a pole corner's s is its triangle's, any s looks at the pole
    np.testing.assert_allclose(corners[~pole], expected[~pole], atol=1e-5)


def test_adaptive_mesh_keeps_a_tight_budget():
    d = _room(512, 256)
    d[80:160, 200:280] = 0.8
    for budget in (5000, 20_000):
        mesh = _adaptive(d, budget)
        # culling puts faces back one for one, so the cap holds after it
        assert len(mesh["faces"]) <= 0.1 * budget
    # below the root grid (8 x 16 blocks of 22.5 degrees: 224 triangles, the poles' fans) nothing is cut
    assert len(_adaptive(d, 500)["faces"]) == 224
