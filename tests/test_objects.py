"""Objects stage: USD assets (units, up axis, dependencies) placed by their base; PLY / OBJ
meshes converted and cleaned (every point used, unit normals, manifold)."""

import numpy as np
import pytest
from helpers import SAMPLES, SHARED_DATA
from pxr import Gf, Usd, UsdGeom, UsdShade, UsdUtils

import depthlight_usd
from depthlight_usd.errors import InputFileError
from depthlight_usd.stages.objects import _unit_vertex_normals, mesh_to_usd


def _zup_cm_cube(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    root = UsdGeom.Xform.Define(stage, "/Box")
    cube = UsdGeom.Cube.Define(stage, "/Box/Geom")
    cube.CreateSizeAttr(20.0)  # 20 cm
    UsdGeom.Xformable(cube).AddTranslateOp().Set(Gf.Vec3d(0, 0, 30))  # floating 20..40 cm above its origin
    cube.CreateExtentAttr([(-10, -10, -10), (10, 10, 10)])
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().Save()
    return path


def _bounds(shot, name):
    stage = Usd.Stage.Open(str(shot / "shot.usda"))
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ["default", "render"])
    box = cache.ComputeWorldBound(stage.GetPrimAtPath(f"/World/Objects/{name}")).ComputeAlignedRange()
    return np.array(box.GetMin()), np.array(box.GetMax())


def test_zup_centimetre_asset_is_converted_and_rests_on_its_base(tmp_path, photo_file):
    asset = _zup_cm_cube(tmp_path / "box.usda")
    out = tmp_path / "shot"
    depthlight_usd.run_shot(photo_file, out=out, camera_height_m=1.2, quality="draft", log=lambda *_: None,
                            objects=[depthlight_usd.ObjectSpec(str(asset), (0.3, 0.0, 2.0), 2.0)])
    lo, hi = _bounds(out, "box")
    np.testing.assert_allclose(hi - lo, [0.4, 0.4, 0.4], atol=1e-6)  # 20 cm x scale 2, in metres
    np.testing.assert_allclose([(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2], [0.3, 0.0, 2.0], atol=1e-6)


def test_a_floating_object_is_marked_on_its_prim_and_its_shadow_goes_to_the_floor_catcher(tmp_path, photo_file):
    asset = _zup_cm_cube(tmp_path / "box.usda")
    out = tmp_path / "shot"
    depthlight_usd.run_shot(photo_file, out=out, camera_height_m=1.2, quality="draft", log=lambda *_: None,
                            objects=[depthlight_usd.ObjectSpec(str(asset), (0.3, 0.0, 2.0), 2.0, name="standing"),
                                     depthlight_usd.ObjectSpec(str(asset), (-0.3, 0.6, 2.0), 2.0, name="flying",
                                                               floating=True)])
    stage = Usd.Stage.Open(str(out / "shot.usda"))
    assert stage.GetPrimAtPath("/World/Objects/flying").GetAttribute("depthlight:floating").Get() is True
    assert not stage.GetPrimAtPath("/World/Objects/standing").GetAttribute("depthlight:floating")
    catchers = stage.GetPrimAtPath("/World/DepthLight/ShadowCatchers")
    meshes = {p.GetName(): p for p in catchers.GetChildren() if p.IsA(UsdGeom.Mesh)}
    assert list(meshes) == ["Floor"]                  # no placed catcher 0.6 m up under the flying box
    targets = meshes["Floor"].GetRelationship("depthlight:objects").GetTargets()
    assert sorted(str(t) for t in targets) == ["/World/Objects/flying", "/World/Objects/standing"]


@pytest.mark.skipif(not (SHARED_DATA / "usd" / "Teapot" / "Teapot.usd").exists(), reason="../shared/data absent")
def test_multi_layer_usd_asset_is_localized(tmp_path, photo_file):
    out = tmp_path / "shot"
    depthlight_usd.run_shot(photo_file, out=out, camera_height_m=1.2, quality="draft", log=lambda *_: None,
                            objects=[depthlight_usd.ObjectSpec(str(SHARED_DATA / "usd/Teapot/Teapot.usd"),
                                                               (0.0, 0.0, 2.5), 1.0)])
    _, _, unresolved = UsdUtils.ComputeAllDependencies(str(out / "shot.usda"))
    assert unresolved == []
    lo, _ = _bounds(out, "Teapot")
    assert lo[1] == pytest.approx(0.0, abs=1e-4)


# --- PLY / OBJ conversion: the mesh is cleaned, every point used, normals unit ---------------------

def _converted(src, tmp_path, name="obj"):
    stage = Usd.Stage.Open(str(mesh_to_usd(src, tmp_path / f"{name}.usda", name)))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/{name}/Geom"))
    assert mesh, "the converted layer has no Mesh at /<name>/Geom"
    points = np.array(mesh.GetPointsAttr().Get(), np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    assert (counts == 3).all()
    normals = mesh.GetNormalsAttr().Get()
    return stage, mesh, points, indices.reshape(-1, 3), None if normals is None else np.array(normals, np.float64)


def _assert_clean(points, faces, normals):
    unused = np.setdiff1d(np.arange(len(points)), faces.ravel())
    assert unused.size == 0, f"{unused.size} points no face uses"
    assert faces.min() >= 0 and faces.max() < len(points)
    assert normals is not None and normals.shape == points.shape
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    edges, vertices = _non_manifold(faces)
    assert edges == 0, f"{edges} edges shared by more than two faces"
    assert vertices == 0, f"{vertices} vertices whose faces form more than one fan"


def _non_manifold(faces):
    """(edges used by > 2 faces, vertices whose incident faces split into > 1
    edge-connected fan), computed here independently of pymeshlab."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    n = int(faces.max()) + 1
    # At corner v of face (v, b, c) the face joins v's neighbours b and c; v is manifold
    # when its neighbours form one connected chain or ring.
    v = faces.ravel()
    b = np.roll(faces, -1, axis=1).ravel()
    c = np.roll(faces, -2, axis=1).ravel()
    keys, inverse = np.unique(np.concatenate([v * n + b, v * n + c]), return_inverse=True)
    m = len(v)
    graph = coo_matrix((np.ones(m), (inverse[:m], inverse[m:])), shape=(len(keys), len(keys)))
    _, labels = connected_components(graph, directed=False)
    fans = np.unique(np.stack([keys // n, labels], axis=1), axis=0)[:, 0]
    return int((uses > 2).sum()), int((np.bincount(fans) > 1).sum())


def _triangles(points, faces):
    """The faces as sets of corner positions, order-free: the geometry itself."""
    tri = np.round(points[faces], 6)
    tri = np.array([sorted(map(tuple, t)) for t in tri])
    return tri[np.lexsort(tri.reshape(len(tri), -1).T[::-1])]


# A tetrahedron (faces wound outward) plus: point 4 duplicates point 0 and replaces it in
# one face, point 5 is used by nothing, point 6 sits on edge 0-1 and makes a zero-area face,
# the first face is repeated (rotated), and the file's normals are (3, 0, 0): not unit, wrong.
_TETRA_POINTS = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0), (5, 5, 5), (0.5, 0, 0)]
_TETRA_FACES = [(0, 2, 1), (4, 1, 3), (0, 3, 2), (1, 2, 3), (2, 1, 0), (0, 6, 1)]
_TETRA_VALID = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


def _write_ply(path, points, faces):
    lines = ["ply", "format ascii 1.0", f"element vertex {len(points)}",
             *[f"property float {p}" for p in ("x", "y", "z", "nx", "ny", "nz")],
             f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header",
             *[f"{x} {y} {z} 3 0 0" for x, y, z in points], *[f"3 {a} {b} {c}" for a, b, c in faces]]
    path.write_text("\n".join(lines) + "\n")
    return path


def _write_obj(path, points, faces):
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in points)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    return path


def test_ply_mesh_is_cleaned_with_every_point_used_and_unit_normals(tmp_path):
    src = _write_ply(tmp_path / "tetra.ply", _TETRA_POINTS, _TETRA_FACES)
    stage, mesh, points, faces, normals = _converted(src, tmp_path)
    _assert_clean(points, faces, normals)
    assert len(faces) == len(_TETRA_VALID)
    assert len(points) == 4
    np.testing.assert_array_equal(_triangles(points, faces),
                                  _triangles(np.array(_TETRA_POINTS, float), np.array(_TETRA_VALID)))
    centre = points.mean(axis=0)
    assert (np.einsum("ij,ij->i", normals, points - centre) > 0).all(), "vertex normals must point outward"
    np.testing.assert_allclose(mesh.GetExtentAttr().Get(), [(0, 0, 0), (1, 1, 1)])  # (5, 5, 5) is gone
    cleaning = mesh.GetPrim().GetCustomDataByKey("depthlight:cleaning")
    assert cleaning["pointsIn"] == 7 and cleaning["facesIn"] == 6
    assert cleaning["duplicatePointsMerged"] == 1
    assert cleaning["duplicateFacesRemoved"] == 1
    assert cleaning["nullFacesRemoved"] == 1
    assert cleaning["unreferencedPointsRemoved"] == 2  # point 5, and point 6 once its null face went
    assert cleaning["pointsOut"] == 4 and cleaning["facesOut"] == 4
    assert cleaning["normals"] == "vertex"
    looks = stage.GetPrimAtPath("/obj/Looks")
    assert looks.IsA(UsdGeom.Scope) and looks.GetTypeName() == "Scope"
    bound, _ = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()
    assert bound.GetPath() == "/obj/Looks/Default"


def test_obj_non_manifold_edges_and_vertices_are_split_without_moving_geometry(tmp_path):
    # Three faces on the edge 0-1 (a fin), and two faces meeting only at point 5 (a bow tie).
    pts = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, -1, 0),
           (3, 0, 0), (4, 0, 0), (4, 1, 0), (2, 0, 0), (2, -1, 0)]
    tris = [(0, 1, 2), (0, 1, 3), (0, 1, 4), (5, 6, 7), (5, 8, 9)]
    assert _non_manifold(np.array(tris)) == (1, 1)  # the checker sees the input's faults
    src = _write_obj(tmp_path / "fins.obj", pts, tris)
    _, mesh, points, faces, normals = _converted(src, tmp_path)
    _assert_clean(points, faces, normals)
    assert len(faces) == len(tris)
    np.testing.assert_array_equal(_triangles(points, faces), _triangles(np.array(pts, float), np.array(tris)))
    cleaning = mesh.GetPrim().GetCustomDataByKey("depthlight:cleaning")
    # At least two copies for the fin's edge and one for the bow tie's point (the edge
    # repair may already split the bow tie: only the total is pymeshlab's to choose).
    assert cleaning["nonManifoldEdgePointsAdded"] + cleaning["nonManifoldVertexPointsAdded"] >= 3
    assert cleaning["pointsOut"] == len(points) >= len(pts) + 3
    assert cleaning["nonManifoldEdgesLeft"] == 0 and cleaning["nonManifoldVerticesLeft"] == 0


def test_sample_bunny_converts_with_every_point_used_and_unit_normals(tmp_path):
    _, mesh, points, faces, normals = _converted(SAMPLES / "bunny.ply", tmp_path, "bunny")
    _assert_clean(points, faces, normals)
    assert len(faces) == 69451  # cleaning removes no face of the bunny
    cleaning = mesh.GetPrim().GetCustomDataByKey("depthlight:cleaning")
    assert cleaning["unreferencedPointsRemoved"] == 1113
    assert cleaning["pointsOut"] == len(points) == 35947 - 1113


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_nan_vertex_is_reported_as_nan_not_as_no_faces(tmp_path, suffix):
    # The only face uses the NaN point: pymeshlab drops both on load, which used to read "has no faces".
    pts, tris = [(0, 0, 0), (1, 0, 0), ("nan", 1, 0)], [(0, 1, 2)]
    src = (_write_obj if suffix == ".obj" else _write_ply)(tmp_path / f"bad{suffix}", pts, tris)
    with pytest.raises(InputFileError, match="NaN") as info:
        mesh_to_usd(src, tmp_path / "bad.usda", "bad")
    assert "no faces" not in str(info.value)


def test_nan_vertex_in_binary_ply_is_reported(tmp_path):
    import struct

    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
              "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n")
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, np.inf]], "<f4").tobytes()
    tris = b"".join(struct.pack("<B3i", 3, *t) for t in [(0, 1, 2), (0, 1, 3)])
    src = tmp_path / "bad.ply"
    src.write_bytes(header.encode() + verts + tris)
    with pytest.raises(InputFileError, match="NaN/Inf vertex positions; fix or re-export the mesh"):
        mesh_to_usd(src, tmp_path / "bad.usda", "bad")


def test_zero_vertex_normal_takes_its_largest_face_normal():
    points = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 2)], np.float32)
    faces = np.array([(0, 1, 2), (0, 3, 1)])  # areas 0.5 (normal +Z) and 1.0 (normal +Y)
    computed = np.array([(0, 0, 0), (0, 3, 0), (0, 0, np.nan), (0, 2, 0)], np.float64)
    normals, fixed = _unit_vertex_normals(points, faces, computed)
    assert fixed == 2
    np.testing.assert_allclose(normals, [(0, 1, 0), (0, 1, 0), (0, 0, 1), (0, 1, 0)], atol=1e-6)


def test_unreadable_mesh_is_one_line_input_error(tmp_path):
    src = tmp_path / "junk.ply"
    src.write_text("not a mesh\n")
    with pytest.raises(InputFileError, match="cannot be read as a mesh") as info:
        mesh_to_usd(src, tmp_path / "junk.usda", "junk")
    assert "\n" not in str(info.value)


def test_converted_mesh_keeps_its_arrays_in_a_crate_sublayer(tmp_path):
    from pxr import Sdf

    from depthlight_usd.core import layout

    src = tmp_path / "tri.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n")
    text, crate = (tmp_path / p.split("/", 1)[1] for p in layout.asset_layers("tetra"))  # assets/<name>/...
    stage, mesh, points, _faces, normals = _converted(src, text.parent, "tetra")
    assert crate.is_file() and len(points) == 4 and normals is not None
    assert list(stage.GetRootLayer().subLayerPaths) == [f"./{crate.name}"]
    for name in ("points", "faceVertexCounts", "faceVertexIndices", "normals"):
        stack = mesh.GetPrim().GetAttribute(name).GetPropertyStack()
        assert [spec.layer.GetFileFormat() for spec in stack] == [Sdf.FileFormat.FindByExtension("usdc")], name
    # the text layer keeps the prims, the material and the cleaning record, and no array
    assert "point3f[] points" not in text.read_text() and "dictionary cleaning" in text.read_text()
