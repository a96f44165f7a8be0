"""Reading the *composed* shot stage into a renderer-neutral description.

Nothing here imports Mitsuba: :func:`describe_shot` turns a ``Usd.Stage``
(the shot as every layer composes it) into plain numpy data, which
:mod:`depthlight_usd.render.mitsuba_scene` turns into Mitsuba objects.

What is read
    * ``/Render/Settings`` (resolution, ``depthlight:spp``, ``depthlight:maxDepth``)
      and the camera it targets (``/World/Camera`` if none).
    * the emitter: the mesh with ``customData["depthlight:role"] = "emitter"``
      (``/World/DepthLight/Emitter``), its ``UsdPreviewSurface`` ``emissiveColor``
      texture (``UsdUVTexture`` of ``pano_emission.exr``, ACEScg).
    * lights at infinity: the first active ``UsdLux.DomeLight`` (its latlong
      ``inputs:texture:file`` x ``intensity`` x ``2^exposure`` x ``color``, its
      rotation) and every active ``UsdLux.DistantLight`` (direction: its
      local +Z in the world; irradiance ``intensity 2^exposure color`` with
      ``inputs:normalize`` or ``angle = 0``, else that radiance times the
      disc's solid angle ``2 pi (1 - cos(angle / 2))``).
    * shadow catchers: meshes with ``DepthLightShadowCatcherAPI``
      (``depthlight:albedo``, ACEScg).
    * objects: every visible, renderable gprim under ``/World/Objects``
      (instance proxies included): ``Mesh`` (any polygon counts, fan
      triangulated; ``leftHanded`` orientation honoured; ``normals`` and
      ``primvars:st``), ``Sphere`` and ``Cube``; the material bound to each
      (``ComputeBoundMaterial``) when its surface is a ``UsdPreviewSurface``.
      Other prim types are skipped with a note.

Colour
    Colour values in the shot are ACEScg (the working space, docs/conventions.md)
    unless an attribute's ``colorSpace`` says otherwise. Textures are decoded
    by their colour space (``sRGB`` / ``srgb_rec709_scene`` decoded to linear
    Rec.709, ``lin_ap1_scene`` converted from ACEScg, ``raw`` kept), and every
    colour is handed on in **linear Rec.709**, what Mitsuba's ``*_rgb``
    variants assume. Reflectances are clipped to [0, 1] there; emitted
    radiance is *not* clipped (a saturated ACEScg red is negative in green and
    blue in Rec.709; the renderer is linear, so the round trip back to ACEScg
    is exact).

Transforms
    USD matrices act on row vectors (``p_world = p_local @ M``); points and
    normals are baked into world space here (``n_world = n @ inv(M3).T``),
    spheres keep a 4x4 column-vector ``to_world``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthlight_usd.core import colour, image_io, layout
from depthlight_usd.errors import RenderError, ShotStateError

OBJECTS_ROOT = layout.OBJECTS_PATH
CAMERA_PATH = layout.CAMERA_PATH
SETTINGS_PATH = layout.RENDER_SETTINGS_PATH
REC709_SPACES = ("lin_rec709_scene", "lin_rec709", "linear rec.709 (srgb)", "lin_srgb")


@dataclass
class Camera:
    """``to_world_usd``: 4x4 USD local-to-world (row vectors; the camera looks
    down its local -Z). ``fov_x_deg``: horizontal field of view.
    ``aperture_mm`` (horizontal, vertical as authored) and ``focal_length_mm``
    are millimetres: USD authors them in tenths of a scene unit, so
    ``mm = value * 100 * metersPerUnit``."""

    path: str
    to_world_usd: np.ndarray
    fov_x_deg: float
    near_m: float
    far_m: float
    aperture_mm: tuple
    focal_length_mm: float
    plate: str | None
    world_to_camera: np.ndarray
    world_to_ndc: np.ndarray


@dataclass
class Material:
    """A UsdPreviewSurface in renderer terms; colours linear Rec.709.

    ``base`` (``diffuseColor``) is an RGB triple or an ``(H, W, 3)`` texture
    array (image row 0 = top, Mitsuba's v = 0). ``specular_f0`` is
    ``specularColor`` on the specular workflow (``useSpecularWorkflow = 1``),
    the coat's reflectance at normal incidence; ``None`` on the metallic
    workflow, where ``metallic`` in [0, 1] blends a dielectric coat of
    ``ior`` over the base (0) with a metal of F0 = base (1). ``opacity`` is
    the presence in [0, 1] after ``opacityThreshold``. The default is a
    grey Lambertian (specular workflow, black specular)."""

    base: object = (0.5, 0.5, 0.5)
    roughness: float = 0.5
    metallic: float = 0.0
    specular_f0: tuple | None = (0.0, 0.0, 0.0)
    ior: float = 1.5
    opacity: float = 1.0
    emission: tuple | None = None
    source: str = "default"

    @property
    def is_lambertian(self) -> bool:
        """No specular lobe at all: the specular workflow with a black ``specularColor``."""
        return self.specular_f0 is not None and not any(float(c) > 0.0 for c in self.specular_f0)


@dataclass
class MeshData:
    """Triangles in world space, per-vertex ``uv`` (Mitsuba convention,
    v = 1 - t) and ``normals`` when the USD mesh had them."""

    path: str
    points: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    normals: np.ndarray | None = None
    material: Material = field(default_factory=Material)


@dataclass
class SphereData:
    path: str
    centre: np.ndarray
    radius: float
    material: Material = field(default_factory=Material)


@dataclass
class Emitter:
    """The emissive mesh: triangles, per-vertex uv (Mitsuba convention) and
    the radiance texture in linear Rec.709 ``(H, W, 3)``."""

    path: str
    mesh: MeshData
    radiance_rec709: np.ndarray
    texture_path: str


@dataclass
class Dome:
    """A dome light: its lat-long radiance ``(H, W, 3)`` linear Rec.709 (intensity, exposure and
    colour applied) and ``rotation`` (3x3, column vectors: dome-local direction to world)."""

    path: str
    radiance_rec709: np.ndarray
    rotation: np.ndarray
    texture_path: str


@dataclass
class DistantLight:
    """A distant light: unit ``direction`` toward it (world), ``irradiance_rec709`` on a surface
    facing it, ``angle_deg`` its angular diameter."""

    path: str
    direction: np.ndarray
    irradiance_rec709: np.ndarray
    angle_deg: float


@dataclass
class ShotScene:
    camera: Camera
    resolution: tuple
    spp: int
    max_depth: int
    emitter: Emitter | None
    objects: list
    catchers: list
    notes: list = field(default_factory=list)
    dome: Dome | None = None
    distant_lights: list = field(default_factory=list)

    def object_bounds(self) -> np.ndarray | None:
        """World-space (2, 3) bounds of every object, or None."""
        boxes = []
        for obj in self.objects:
            if isinstance(obj, SphereData):
                boxes += [obj.centre - obj.radius, obj.centre + obj.radius]
            else:
                boxes += [obj.points.min(axis=0), obj.points.max(axis=0)]
        return None if not boxes else np.array([np.min(boxes, axis=0), np.max(boxes, axis=0)])


def open_shot(shot_path):
    """Open a shot stage (``shot.usda`` or its folder) composed."""
    from pxr import Usd

    path = Path(shot_path).expanduser()
    if path.is_dir():
        path = path / layout.SHOT
    if not path.is_file():
        raise RenderError(f"shot not found: {path} (give shot.usda or the shot folder made by 'depthlight run')")
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise RenderError(f"{path} cannot be opened as a USD stage")
    return stage


def shot_dependencies(shot_path, shot_dir, *, with_root: bool = False) -> list:
    """Every file a shot's composition reads below its root layer (the
    sublayers, the layers they reference, the textures and assets they name,
    the plate), by ``UsdUtils.ComputeAllDependencies``: shot-relative paths
    for files inside ``shot_dir``, absolute ones outside. The root layer
    itself is in it with ``with_root`` (the render's inputs: a hand edit of
    ``shot.usda`` in a DCC re-renders; stages record its digest by its
    opinions, :func:`~depthlight_usd.usd.layers.input_digest`, so the
    records DepthLight rewrites in it do not)."""
    from pxr import Tf, UsdUtils

    from depthlight_usd.core.stderr import native_stderr_silenced
    from depthlight_usd.usd.layers import check_layer_files, composition_problem

    shot_dir = Path(shot_dir).resolve()
    root = Path(shot_path).resolve()
    check_layer_files(root)  # a FIFO named outside the shot would block the walk below
    try:
        with native_stderr_silenced():  # USD's warning for each layer it cannot open: said below, in one line
            layers, assets, _unresolved = UsdUtils.ComputeAllDependencies(str(shot_path))
    except Tf.ErrorException:
        raise ShotStateError(f"{shot_path} does not compose ({composition_problem(root) or 'a layer cannot be read'}); "
                             f"fix the layer it names, or re-run the stage that writes it with --force-overwrite") from None
    files = {Path(layer.realPath) for layer in layers if layer.realPath} | {Path(a) for a in assets if a}
    if not with_root:
        files.discard(root)
    out = []
    for path in sorted(files):
        path = path.resolve()
        out.append(str(path.relative_to(shot_dir)) if path.is_relative_to(shot_dir) else str(path))
    return out


def _active_in(prim) -> str:
    """The file name of the strongest layer that authors ``prim``'s ``active``."""
    for spec in prim.GetPrimStack():
        if spec.HasInfo("active"):
            return Path(spec.layer.identifier).name
    return "?"


def authored_in(attr) -> str:
    """The file name of the strongest layer that authors ``attr`` (where a
    hand edit is to be fixed), ``?`` when nothing authors it."""
    stack = attr.GetPropertyStack()
    return Path(stack[0].layer.identifier).name if stack else "?"


def authored_render_settings(stage) -> dict:
    """What ``/Render/Settings`` authors, as ``{key: (value, layer)}`` for
    ``resolution`` ``(w, h)``, ``spp`` (``depthlight:spp``) and
    ``max_depth`` (``depthlight:maxDepth``), ``layer`` the file name
    of the strongest layer that authors it (a hand edit is named where it
    is); plus ``camera``, the settings' camera path. Unauthored keys are
    absent; nothing is range-checked here."""
    from pxr import UsdRender

    settings = UsdRender.Settings(stage.GetPrimAtPath(SETTINGS_PATH))
    if not settings:
        return {}
    out = {}
    targets = settings.GetCameraRel().GetTargets()
    if targets:
        out["camera"] = str(targets[0])
    prim = settings.GetPrim()
    for key, attr in (("resolution", settings.GetResolutionAttr()), ("spp", prim.GetAttribute("depthlight:spp")),
                      ("max_depth", prim.GetAttribute("depthlight:maxDepth"))):
        value = attr.Get() if attr else None
        if value is None:
            continue
        layer = authored_in(attr)
        try:
            number = (int(value[0]), int(value[1])) if key == "resolution" else int(value)
            if key == "resolution" and len(value) != 2:
                raise ValueError
        except (TypeError, ValueError, IndexError, OverflowError):
            raise RenderError(f"/Render/Settings {attr.GetName()} = {value!r} (authored in {layer}) is not "
                              f"{'two whole numbers' if key == 'resolution' else 'a whole number'}; fix it in that "
                              f"layer") from None
        out[key] = (number, layer)
    return out


def shot_aspect(stage) -> float:
    """Width over height of the shot's image: the ``/Render/Settings``
    resolution when authored, else the camera's apertures."""
    from pxr import UsdGeom

    authored = authored_render_settings(stage)
    if "resolution" in authored and min(authored["resolution"][0]) > 0:
        width, height = authored["resolution"][0]
        return float(width) / float(height)
    camera = UsdGeom.Camera(stage.GetPrimAtPath(authored.get("camera", CAMERA_PATH)))
    if camera:
        h_ap, v_ap = camera.GetHorizontalApertureAttr().Get(), camera.GetVerticalApertureAttr().Get()
        if h_ap and v_ap and h_ap > 0 and v_ap > 0:
            return float(h_ap) / float(v_ap)
    return 1.5


def _matrix(gf_matrix) -> np.ndarray:
    return np.array(gf_matrix, dtype=np.float64).reshape(4, 4)


def _transform_points(points, m):
    return points @ m[:3, :3] + m[3, :3]


def _transform_normals(normals, m):
    n = normals @ np.linalg.inv(m[:3, :3]).T
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def time_code(frame=None):
    """``Usd.TimeCode(frame)``, or the default time for a still (``None``)."""
    from pxr import Usd

    return Usd.TimeCode.Default() if frame is None else Usd.TimeCode(float(frame))


def describe_camera(stage, camera_path: str, resolution, frame=None) -> Camera:
    """The camera at ``frame`` (time code = frame number; None: the default
    values, a still's)."""
    from pxr import UsdGeom

    from depthlight_usd.usd.authoring import lens_units_to_mm

    prim = stage.GetPrimAtPath(camera_path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        what = "no prim" if not prim else f"a {prim.GetTypeName() or 'typeless'} prim"
        fix = ("re-run 'depthlight stage camera --force-overwrite' (it writes the camera layer again)"
               if camera_path == CAMERA_PATH else
               f"point /Render/Settings' camera relationship at the camera ({CAMERA_PATH})")
        raise RenderError(f"the shot has {what} at {camera_path}, where its camera should be; {fix}")
    if not prim.IsActive():
        raise RenderError(f"the camera {camera_path} is deactivated (active = false, in {_active_in(prim)}); "
                          f"activate it there")
    camera = UsdGeom.Camera(prim)
    for attr in (camera.GetFocalLengthAttr(), camera.GetHorizontalApertureAttr()):
        for spec in attr.GetPropertyStack():  # a `string focalLength`: USD skips it and falls back to 50 mm
            if str(spec.typeName) not in ("float", "double", "half"):
                raise RenderError(f"camera {camera_path} {attr.GetName()} is authored as a {spec.typeName} (in "
                                  f"{Path(spec.layer.identifier).name}), not a number; fix it in that layer or re-run "
                                  f"'depthlight stage camera --force-overwrite'")
    gf_cam = camera.GetCamera(time_code(frame))
    h_ap, v_ap, focal = gf_cam.horizontalAperture, gf_cam.verticalAperture, gf_cam.focalLength
    near, far = gf_cam.clippingRange.min, gf_cam.clippingRange.max
    to_world = _matrix(gf_cam.transform)
    checks = ((camera.GetFocalLengthAttr(), focal, np.isfinite(focal) and focal > 0, "a positive number"),
              (camera.GetHorizontalApertureAttr(), h_ap, np.isfinite(h_ap) and h_ap > 0, "a positive number"),
              (camera.GetProjectionAttr(), camera.GetProjectionAttr().Get(time_code(frame)),
               gf_cam.projection == gf_cam.Perspective, "perspective (the delegate renders a pinhole camera)"),
              (camera.GetClippingRangeAttr(), (near, far), np.isfinite([near, far]).all() and 0 <= near < far,
               "near >= 0 below a finite far"))
    for attr, value, ok, wanted in checks:
        if not ok:
            raise RenderError(f"camera {camera_path} {attr.GetName()} = {value} (authored in {authored_in(attr)}) "
                              f"must be {wanted}; fix it in that layer or re-run 'depthlight stage camera "
                              f"--force-overwrite'")
    if not np.isfinite(to_world).all() or abs(np.linalg.det(to_world[:3, :3])) < 1e-12:
        raise RenderError(f"camera {camera_path}'s transform is not finite and invertible ({to_world[3, :3].tolist()} "
                          f"...); fix its xformOps or re-run 'depthlight stage camera --force-overwrite'")
    # the film's aspect is the render's: fit the vertical aperture to it
    width, height = resolution
    gf_cam.verticalAperture = h_ap * height / width
    world_to_camera = np.linalg.inv(to_world)
    projection = _matrix(gf_cam.frustum.ComputeProjectionMatrix())
    plate = None
    attr = prim.GetAttribute("depthlight:plate")
    if attr and attr.Get(time_code(frame)) is not None:
        plate = attr.Get(time_code(frame)).resolvedPath or None
    meters_per_unit = UsdGeom.GetStageMetersPerUnit(stage)
    aperture_mm = (lens_units_to_mm(h_ap, meters_per_unit), lens_units_to_mm(v_ap, meters_per_unit))
    return Camera(camera_path, to_world, float(np.degrees(2 * np.arctan(h_ap / (2 * focal)))), float(near), float(far),
                  aperture_mm, lens_units_to_mm(focal, meters_per_unit), plate, world_to_camera,
                  world_to_camera @ projection)


def _space_of(attr) -> str:
    space = attr.GetColorSpace() if attr and attr.HasColorSpace() else ""
    return str(space)


def _colour_to_rec709(value, space: str) -> np.ndarray:
    rgb = np.asarray(value, dtype=np.float64).reshape(3)
    if space.lower() in REC709_SPACES:
        return rgb
    if space.lower() in ("srgb", "srgb_rec709_scene", "srgb_texture"):
        return colour.srgb_decode(rgb).astype(np.float64)
    return colour.acescg_to_rec709(rgb)


def read_texture_rec709(shader, what: str):
    """A ``UsdUVTexture``'s image as linear Rec.709 ``(H, W, C)`` float32 and
    its path, decoded by its colour space (see module docstring)."""
    file_input = shader.GetInput("file")
    if not file_input or file_input.Get() is None:
        raise RenderError(f"{what}: texture {shader.GetPath()} has no inputs:file")
    asset = file_input.Get()
    path = asset.resolvedPath
    if not path:
        raise RenderError(f"{what}: texture {asset.path} not found (from {shader.GetPath()}); check the shot's textures/")
    pixels = image_io.require_finite(image_io.read_image(path, what=f"{what} texture"), path, what=f"{what} texture")
    space = _space_of(file_input.GetAttr()).lower()
    source = shader.GetInput("sourceColorSpace")
    source_space = str(source.Get()) if source and source.Get() else "auto"
    rgb = pixels[..., :3] if pixels.shape[-1] >= 3 else np.repeat(pixels[..., :1], 3, axis=-1)
    is_8bit = Path(path).suffix.lower() in (".png", ".jpg", ".jpeg", ".tga", ".bmp")
    if space in ("lin_ap1_scene", "acescg"):
        rgb = colour.acescg_to_rec709(rgb)
    elif space in ("srgb", "srgb_rec709_scene", "srgb_texture") or (source_space == "sRGB") or (
            source_space == "auto" and not space and is_8bit):
        rgb = colour.srgb_decode(rgb)
    return np.ascontiguousarray(rgb, dtype=np.float32), path


def _connected_texture(shader_input):
    """The UsdUVTexture shader feeding an input, or None."""
    from pxr import UsdShade

    if not shader_input or not shader_input.HasConnectedSource():
        return None
    source, _name, _kind = shader_input.GetConnectedSource()
    shader = UsdShade.Shader(source.GetPrim())
    return shader if shader and shader.GetIdAttr().Get() == "UsdUVTexture" else None


def _input_value(shader, name, default):
    inp = shader.GetInput(name)
    if not inp:
        return default
    value = inp.Get()
    return default if value is None else value


def describe_material(prim, notes: list) -> Material:
    """The bound UsdPreviewSurface as a :class:`Material`.

    Read as the UsdPreviewSurface specification (OpenUSD, "UsdPreviewSurface
    Specification", v2.5) defines its inputs: ``diffuseColor`` (value, or a
    directly connected ``UsdUVTexture``), ``roughness``, ``useSpecularWorkflow``
    with ``specularColor`` (F0, edge white) or else ``metallic`` (continuous,
    clipped to [0, 1]) with ``ior`` (F0 = ((ior - 1) / (ior + 1))^2 of the
    dielectric part), ``opacity`` and ``opacityThreshold`` (above 0, opacity is
    a cut-out: 1 where ``opacity >= opacityThreshold``, else 0), a constant
    ``emissiveColor``; fallbacks are the specification's. Textured roughness,
    metallic, specularColor and opacity use their authored value, with a note.
    """
    from pxr import UsdShade

    material, _rel = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not material:
        return Material(base=(0.5, 0.5, 0.5), source="no material bound: grey diffuse")
    shader = material.ComputeSurfaceSource()[0]
    if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
        notes.append(f"{prim.GetPath()}: surface of {material.GetPath()} is not a UsdPreviewSurface; grey diffuse used")
        return Material(base=(0.5, 0.5, 0.5), source="unsupported surface: grey diffuse")
    diffuse = shader.GetInput("diffuseColor")
    texture = _connected_texture(diffuse)
    if texture is not None:
        base, _path = read_texture_rec709(texture, str(prim.GetPath()))
        base = np.clip(base, 0.0, 1.0)
    else:
        value = _input_value(shader, "diffuseColor", (0.18, 0.18, 0.18))
        base = tuple(np.clip(_colour_to_rec709(value, _space_of(diffuse.GetAttr()) if diffuse else ""), 0.0, 1.0))
    roughness = float(_input_value(shader, "roughness", 0.5))
    metallic = float(np.clip(_input_value(shader, "metallic", 0.0), 0.0, 1.0))
    for name in ("roughness", "metallic", "specularColor", "opacity"):
        if _connected_texture(shader.GetInput(name)) is not None:
            notes.append(f"{prim.GetPath()}: textured {name} is not supported; its authored value is used")
    specular_f0 = None
    if int(_input_value(shader, "useSpecularWorkflow", 0)):
        specular = shader.GetInput("specularColor")
        value = _input_value(shader, "specularColor", (0.0, 0.0, 0.0))
        specular_f0 = tuple(np.clip(_colour_to_rec709(value, _space_of(specular.GetAttr()) if specular else ""),
                                    0.0, 1.0))
    opacity = float(np.clip(_input_value(shader, "opacity", 1.0), 0.0, 1.0))
    threshold = float(_input_value(shader, "opacityThreshold", 0.0))
    if threshold > 0.0:
        opacity = 1.0 if opacity >= threshold else 0.0
    emissive_in = shader.GetInput("emissiveColor")
    emission = None
    if emissive_in and _connected_texture(emissive_in) is None:
        value = _input_value(shader, "emissiveColor", (0.0, 0.0, 0.0))
        if np.any(np.asarray(value) != 0):
            emission = tuple(_colour_to_rec709(value, _space_of(emissive_in.GetAttr())))
    return Material(base=base, roughness=float(np.clip(roughness, 0.0, 1.0)), metallic=metallic,
                    specular_f0=specular_f0, ior=float(_input_value(shader, "ior", 1.5)), opacity=opacity,
                    emission=emission, source=str(material.GetPath()))


def _primvar(geom, names):
    from pxr import UsdGeom

    api = UsdGeom.PrimvarsAPI(geom.GetPrim())
    for name in names:
        pv = api.GetPrimvar(name)
        if pv and pv.HasValue():
            return pv
    return None


def _corner_values(pv, counts, indices, n_points):
    """Per face-corner values ``(N_corners, k)`` of a primvar or None."""
    from pxr import UsdGeom

    values = pv.ComputeFlattened()
    if values is None:
        return None
    values = np.asarray(values, dtype=np.float64)
    interp = pv.GetInterpolation()
    if interp == UsdGeom.Tokens.faceVarying and len(values) == len(indices):
        return values
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(values) == n_points:
        return values[indices]
    if interp == UsdGeom.Tokens.uniform and len(values) == len(counts):
        return np.repeat(values, counts, axis=0)
    if interp == UsdGeom.Tokens.constant and len(values) >= 1:
        return np.repeat(values[:1], len(indices), axis=0)
    return None


def triangulate(counts, indices):
    """Fan triangulation: corner index triples ``(T, 3)`` into the
    face-vertex list."""
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = []
    for k in range(3, int(counts.max(initial=3)) + 1):
        polys = np.nonzero(counts >= k)[0]
        if len(polys) == 0:
            continue
        s = starts[polys]
        tris.append(np.stack([s, s + k - 2, s + k - 1], axis=1))
    return np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)


def mesh_data(geom, to_world, *, uv_names=("st", "st0", "UVMap", "uv"), material=None, frame=None) -> MeshData:
    """A UsdGeom.Mesh as world-space triangles; vertices are split where a
    face-varying st or normal differs (unique (point, st, normal) corners).
    ``frame``: the points at that time code (a deforming mesh)."""
    from pxr import UsdGeom

    points = np.asarray(geom.GetPointsAttr().Get(time_code(frame)) or [], dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(geom.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    indices = np.asarray(geom.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
    path = str(geom.GetPath())
    where = f"authored in {authored_in(geom.GetPointsAttr())}"
    if len(points) == 0 or len(counts) == 0 or counts.sum() != len(indices) or (indices >= len(points)).any():
        raise RenderError(f"mesh {path} ({where}) has no faces or inconsistent face lists; fix or remove it there, "
                          f"or re-run the stage that writes it with --force-overwrite")
    if not np.isfinite(points).all():
        raise RenderError(f"mesh {path} ({where}) has NaN/Inf points; fix them there, or re-run the stage that "
                          f"writes it with --force-overwrite")
    corners = triangulate(counts, indices)
    if geom.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        corners = corners[:, [0, 2, 1]]
    keys = [indices]
    st_pv = _primvar(geom, uv_names)
    st = _corner_values(st_pv, counts, indices, len(points)) if st_pv is not None else None
    normals = None
    n_attr = geom.GetNormalsAttr()
    n_pv = _primvar(geom, ("normals",))
    if n_pv is not None:
        normals = _corner_values(n_pv, counts, indices, len(points))
    elif n_attr and n_attr.HasValue():
        values = np.asarray(n_attr.Get(), dtype=np.float64)
        interp = geom.GetNormalsInterpolation()
        if interp == UsdGeom.Tokens.faceVarying and len(values) == len(indices):
            normals = values
        elif len(values) == len(points):
            normals = values[indices]
    if st is not None:
        keys.append(st[:, 0])
        keys.append(st[:, 1])
    if normals is not None:
        keys += [normals[:, 0], normals[:, 1], normals[:, 2]]
    _unique, first, inverse = np.unique(np.stack(keys, axis=1), axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    faces = inverse[corners]
    verts = _transform_points(points[indices[first]], to_world)
    uv = None if st is None else np.stack([st[first, 0], 1.0 - st[first, 1]], axis=1)
    nrm = None if normals is None else _transform_normals(normals[first], to_world)
    if nrm is not None and geom.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        nrm = -nrm
    return MeshData(path, verts, faces.astype(np.int64), uv, nrm, material or Material())


def cube_mesh(size: float):
    """Triangles of an axis-aligned cube of edge ``size`` centred at 0
    (outward winding)."""
    h = size / 2.0
    p = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], dtype=np.float64)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))]
    return p, np.array(faces, dtype=np.int64)


def _is_similarity(m3) -> bool:
    s = np.linalg.svd(m3, compute_uv=False)
    return bool(s.max() - s.min() <= 1e-6 * s.max())


def describe_objects(stage, notes: list, frame=None) -> list:
    from pxr import Usd, UsdGeom

    root = stage.GetPrimAtPath(OBJECTS_ROOT)
    if not root:
        return []
    cache = UsdGeom.XformCache(time_code(frame))
    out = []
    for prim in Usd.PrimRange(root, Usd.TraverseInstanceProxies()):
        if not prim.IsA(UsdGeom.Gprim):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility() == UsdGeom.Tokens.invisible or img.ComputePurpose() in (
                UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
            continue
        to_world = _matrix(cache.GetLocalToWorldTransform(prim))
        material = describe_material(prim, notes)
        if prim.IsA(UsdGeom.Mesh):
            out.append(mesh_data(UsdGeom.Mesh(prim), to_world, material=material, frame=frame))
        elif prim.IsA(UsdGeom.Sphere):
            radius = float(UsdGeom.Sphere(prim).GetRadiusAttr().Get())
            if _is_similarity(to_world[:3, :3]):
                scale = float(np.linalg.svd(to_world[:3, :3], compute_uv=False)[0])
                out.append(SphereData(str(prim.GetPath()), to_world[3, :3].copy(), radius * scale, material))
            else:
                notes.append(f"{prim.GetPath()}: sphere with a non-uniform scale skipped (Mitsuba spheres are round)")
        elif prim.IsA(UsdGeom.Cube):
            pts, faces = cube_mesh(float(UsdGeom.Cube(prim).GetSizeAttr().Get()))
            out.append(MeshData(str(prim.GetPath()), _transform_points(pts, to_world), faces, None, None, material))
        else:
            notes.append(f"{prim.GetPath()}: {prim.GetTypeName()} is not rendered (Mesh, Sphere and Cube are)")
    return out


def describe_emitter(stage, notes: list) -> Emitter | None:
    from pxr import Usd, UsdGeom, UsdShade

    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    prim = stage.GetPrimAtPath(layout.EMITTER_PATH)
    if not (prim and prim.IsA(UsdGeom.Mesh)):
        prim = next((p for p in stage.Traverse()
                     if p.IsA(UsdGeom.Mesh) and p.GetCustomDataByKey("depthlight:role") == "emitter"), None)
    if prim is None:
        notes.append("the shot has no emitter mesh: only the objects' own emission lights them")
        return None
    material, _rel = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    shader = material.ComputeSurfaceSource()[0] if material else None
    texture = _connected_texture(shader.GetInput("emissiveColor")) if shader else None
    if texture is None:
        raise RenderError(f"emitter {prim.GetPath()} has no emissiveColor texture; re-run 'depthlight stage emitter'")
    radiance, path = read_texture_rec709(texture, "emitter")
    mesh = mesh_data(UsdGeom.Mesh(prim), _matrix(cache.GetLocalToWorldTransform(prim)))
    # the emitter is flat: its triangles are its shape, and face_camera turns them (not authored
    # normals) toward the camera, so shading normals would only disagree with the emitting side
    mesh.normals = None
    if mesh.uv is None:
        raise RenderError(f"emitter {prim.GetPath()} has no primvars:st; re-run 'depthlight stage emitter'")
    return Emitter(str(prim.GetPath()), mesh, radiance, path)


def _light_scale(light) -> float:
    """``intensity * 2^exposure`` of a UsdLux light."""
    intensity = light.GetIntensityAttr().Get()
    exposure = light.GetExposureAttr().Get()
    return float(1.0 if intensity is None else intensity) * 2.0 ** float(exposure or 0.0)


def _light_colour_rec709(light) -> np.ndarray:
    attr = light.GetColorAttr()
    value = attr.Get() if attr else None
    return _colour_to_rec709((1.0, 1.0, 1.0) if value is None else value, _space_of(attr))


def describe_lights(stage, notes: list) -> tuple:
    """``(Dome or None, [DistantLight])`` of the active UsdLux lights (module docstring)."""
    from pxr import Usd, UsdGeom, UsdLux

    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    dome, distant = None, []
    for prim in stage.Traverse():
        if prim.IsA(UsdLux.DomeLight):
            if dome is not None:
                notes.append(f"{prim.GetPath()}: a second DomeLight is not rendered (the first is {dome.path})")
                continue
            light = UsdLux.DomeLight(prim)
            file_attr = light.GetTextureFileAttr()
            asset = file_attr.Get() if file_attr else None
            if asset is None or not asset.resolvedPath:
                notes.append(f"{prim.GetPath()}: DomeLight without a texture found is not rendered")
                continue
            path = asset.resolvedPath
            pixels = image_io.require_finite(image_io.read_image(path, what="dome texture"), path, what="dome texture")
            rgb = pixels[..., :3] if pixels.shape[-1] >= 3 else np.repeat(pixels[..., :1], 3, axis=-1)
            space = _space_of(file_attr).lower()
            if space in ("lin_ap1_scene", "acescg"):
                rgb = colour.acescg_to_rec709(rgb)
            elif space in ("srgb", "srgb_rec709_scene", "srgb_texture"):
                rgb = colour.srgb_decode(rgb)
            radiance = rgb * (_light_scale(light) * _light_colour_rec709(light))[None, None, :]
            rotation = _matrix(cache.GetLocalToWorldTransform(prim))[:3, :3].T
            dome = Dome(str(prim.GetPath()), np.ascontiguousarray(radiance, np.float32), rotation, path)
        elif prim.IsA(UsdLux.DistantLight):
            light = UsdLux.DistantLight(prim)
            toward = _matrix(cache.GetLocalToWorldTransform(prim))[2, :3]
            angle = float(light.GetAngleAttr().Get() or 0.0)
            irradiance = _light_scale(light) * _light_colour_rec709(light)
            if not light.GetNormalizeAttr().Get() and angle > 0:
                irradiance = irradiance * 2.0 * np.pi * (1.0 - np.cos(np.radians(angle) / 2.0))
            distant.append(DistantLight(str(prim.GetPath()), toward / np.linalg.norm(toward), irradiance, angle))
    return dome, distant


def describe_catchers(stage) -> list:
    from pxr import Usd, UsdGeom

    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or "DepthLightShadowCatcherAPI" not in prim.GetAppliedSchemas():
            continue
        attr = prim.GetAttribute("depthlight:albedo")
        albedo = attr.Get() if attr and attr.Get() is not None else (0.5, 0.5, 0.5)
        base = tuple(np.clip(colour.acescg_to_rec709(np.asarray(albedo, dtype=np.float64)), 0.0, 1.0))
        out.append(mesh_data(UsdGeom.Mesh(prim), _matrix(cache.GetLocalToWorldTransform(prim)),
                             material=Material(base=base, source="depthlight:albedo")))
    return out


def describe_shot(stage, *, resolution=None, spp=None, max_depth=None, frame=None) -> ShotScene:
    """Everything the delegate renders, from the composed stage.

    ``resolution`` / ``spp`` / ``max_depth`` override ``/Render/Settings``;
    ``frame``: the camera and the objects at that time code (a plate
    sequence, animated objects; None: the default values).
    """
    notes: list = []
    authored = authored_render_settings(stage)
    camera_path = authored.get("camera", CAMERA_PATH)
    res = authored.get("resolution", ((960, 640), None))[0]
    s_spp = authored.get("spp", (64, None))[0] or 64
    s_depth = authored.get("max_depth", (4, None))[0] or 4
    res = tuple(int(x) for x in (resolution or res))
    if min(res) < 1:
        raise RenderError(f"render resolution {res} must be at least 1x1")
    camera = describe_camera(stage, camera_path, res, frame)
    emitter = describe_emitter(stage, notes)
    if emitter is not None:
        face_camera(emitter.mesh, camera.to_world_usd[3, :3])
    dome, distant = describe_lights(stage, notes)
    return ShotScene(camera=camera, resolution=res, spp=int(spp or s_spp), max_depth=int(max_depth or s_depth),
                     emitter=emitter, objects=describe_objects(stage, notes, frame),
                     catchers=describe_catchers(stage), notes=notes, dome=dome, distant_lights=distant)


def face_camera(mesh: MeshData, camera_m: np.ndarray) -> int:
    """Turn the emitter's triangles to face the camera, in place: an area
    light emits from its front side, and the room's surfaces light what is
    inside the room, so whatever winding a writer chose, the emitting side
    is the one toward the camera. Returns how many triangles were flipped."""
    tri = mesh.points[mesh.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    away = (normal * (camera_m - tri.mean(axis=1))).sum(axis=1) < 0
    mesh.faces[away] = mesh.faces[away][:, [0, 2, 1]]
    return int(away.sum())
