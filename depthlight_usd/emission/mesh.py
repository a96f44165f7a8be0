"""What every emitter tessellation shares: dropping the triangles stretched
across a depth edge and putting each back behind the edge, and the faces of
far cells left out of the mesh.

Discontinuity culling and hole filling
    A triangle stretched across a depth discontinuity (a table edge in front
    of a far wall) is seen almost edge-on from the camera. Triangles whose
    normal makes more than ``max_incidence_deg`` degrees with the ray to
    their centroid are dropped, except horizontal ones (normal within
    :data:`HORIZONTAL_KEEP_DEG` of vertical: a floor seen at grazing angles
    is real). Each dropped triangle is replaced by the same triangle pushed
    back along its rays to its farthest vertex, ``q_k = c + d_k max_k r_k``
    (c the camera, d_k and r_k the direction and depth of vertex k): it
    covers the same solid angle with the same texture coordinates, on the
    surface behind the edge, and faces the camera like the rest (scaling
    about c keeps the winding seen from c).
"""

from __future__ import annotations

import numpy as np

HORIZONTAL_KEEP_DEG = 5.0


def face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised normals ``(b - a) x (c - a)`` of triangles ``faces`` ``(F, 3)``."""
    tri = points[faces]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def cull_and_fill(points: np.ndarray, faces: np.ndarray, st_idx: np.ndarray, centre_m: np.ndarray,
                  max_incidence_deg: float) -> dict:
    """Drop the triangles stretched across depth edges and put each back
    behind the edge (module docstring).

    Returns
    -------
    dict with ``points`` (the input points, then the new ones), ``faces``,
    ``st_idx`` (the culled faces keep their texture coordinates),
    ``culled`` (faces dropped: degenerate or stretched) and ``filled``
    (stretched faces put back behind the edge).
    """
    normal = face_normals(points, faces)
    area2 = np.linalg.norm(normal, axis=1)
    ray = points[faces].mean(axis=1) - centre_m
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
    unit_n = normal / np.maximum(area2[:, None], 1e-30)
    facing = np.abs((unit_n * ray).sum(axis=1))
    horizontal = np.abs(unit_n[:, 1]) > np.cos(np.radians(HORIZONTAL_KEEP_DEG))
    keep = (area2 > 1e-12) & (horizontal | (facing >= np.cos(np.radians(max_incidence_deg))))
    culled = (area2 > 1e-12) & ~keep
    fill_faces, fill_points = _fill_holes(points, faces[culled], centre_m, len(points))
    return {"points": np.concatenate([points, fill_points]), "faces": np.concatenate([faces[keep], fill_faces]),
            "st_idx": np.concatenate([st_idx[keep], st_idx[culled]]), "culled": int((~keep).sum()),
            "filled": int(culled.sum())}


def _fill_holes(points, culled_faces, centre, first_index):
    """The culled triangles pushed back along their rays to their farthest
    vertex: ``(faces (K, 3) indices into points + new points, new points
    (N, 3))``; the vertex already at that depth is reused, the others are new
    points (one per (vertex, depth) pair), numbered from ``first_index``; a vertex within 1e-6 of
    the farthest depth is taken as at it."""
    if len(culled_faces) == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), points.dtype)
    rays = points[culled_faces] - centre
    depth = np.linalg.norm(rays, axis=2)
    # the far depth quantised to 1e-6 relative (1 mm at 1 km): two culled triangles that share a vertex and
    # reach the same surface share its pushed copy instead of making two a float32 rounding apart
    far = np.exp(np.round(np.log(depth.max(axis=1, keepdims=True)), 6))
    # the farthest vertex keeps its own index, and so does one within float32 rounding of it (a sky's
    # vertices at 1000 m sampled as 999.9999 m): a pushed copy there would be a co-located point
    pushed = depth < far * (1.0 - 1e-6)
    keys = np.stack([culled_faces[pushed], np.broadcast_to(far, depth.shape)[pushed]], axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    vertex = unique[:, 0].astype(np.int64)
    ray = points[vertex] - centre
    new_points = centre + ray / np.linalg.norm(ray, axis=1, keepdims=True) * unique[:, 1:2]
    faces = culled_faces.astype(np.int64).copy()
    faces[pushed] = first_index + inverse.ravel()
    return faces, new_points


def finish(points, faces, st_values, st_idx, centre_m, max_incidence_deg, grid, **extra) -> dict:
    """Cull and fill (:func:`cull_and_fill`), drop unused points, and return
    the mesh dict of the emitter stage: ``points`` (V, 3) float32 metres,
    ``faces`` (F, 3) int32, ``normals`` (F, 3) unit, toward the camera,
    ``st`` (F, 3, 2) face-varying (USD: t = 1 - v), ``st_values`` /
    ``st_indices`` (the indexed form), ``culled``, ``filled``, ``grid``, and
    ``extra``; points and st values no face uses are dropped."""
    out = cull_and_fill(points, faces, st_idx, centre_m, max_incidence_deg)
    used, local = np.unique(out["faces"], return_inverse=True)
    faces = local.reshape(-1, 3)
    points = out["points"][used]
    normal = face_normals(points, faces)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    used_st, st_local = np.unique(out["st_idx"], return_inverse=True)  # only the st values the faces use
    st_values, st_idx = st_values[used_st], st_local.reshape(-1, 3)
    return {"points": points.astype(np.float32), "faces": faces.astype(np.int32),
            "normals": normal.astype(np.float32), "st": st_values[st_idx].astype(np.float32),
            "st_values": st_values.astype(np.float32), "st_indices": st_idx.astype(np.int32),
            "culled": out["culled"], "filled": out["filled"], "grid": grid, **extra}
