"""Stage ``panorama``: the photo projected into a 360 panorama, and a fill
of what the camera did not see.

Writes ``textures/pano_ldr.exr`` (linear ACEScg, display-referred values in
[0, 1]) and ``textures/pano_mask.exr`` (1 where the photo was seen).

The projection F_proj is exact: for every panorama pixel centre with world
direction d, ``c = R^T d`` in camera space (R from
:func:`~depthlight_usd.core.conventions.camera_rotation`) lands on the photo
at ``x = c_x / (-c_z tan(hfov/2))``, ``y = c_y / (-c_z tan(vfov/2))`` (NDC,
seen when ``-c_z > 0`` and ``|x|, |y| <= 1``), sampled bilinearly from the
photo after an area prefilter to the panorama's angular resolution. Seen
pixels are exactly that projection whatever the fill method.

A plate sequence (``ShotParams.sequence``) projects every ``step``-th frame
through its tracked pose and fuses the views by a per-texel median
(:mod:`depthlight_usd.sequence.fusion`); the fill then starts from the
reference frame (its mirror) and the fused seen part.

Methods (``--panorama-method``):

``classical`` (default)
    Mirrored initialisation made continuous with the photo by gradient-domain
    (Poisson) blending: the fill keeps the mirror's structure and takes the
    photo's values at the boundary. The residual ``r = photo - mirror`` on seen
    pixels is extended harmonically (``laplacian(r) = 0``) over the unseen
    sphere at low resolution (Perez, Gangnet, Blake 2003, "Poisson image
    editing", doi:10.1145/882262.882269), upsampled, and added to the mirror.
    The neighbourhood wraps at u = 0/1 and crosses the poles, and near each
    pole the fill fades to the pole's mean so it is single-valued there.
``mirror``
    Khan et al. 2006 ("Image-based material editing", doi:10.1145/1141911.1141937):
    the photo is stretched over the front hemisphere (camera azimuth and
    elevation map linearly to the image) and mirrored onto the back one. The
    baseline of the DepthLight paper's tables.
``onnx``
    An inpainting network (LaMa-style contract) on the wrap-padded
    equirectangular panorama: :mod:`depthlight_usd.models.inpaint`. Options
    ``model`` (``--panorama-model``), ``pad_frac``.
``command``
    A studio's own outpainter run as an argument list with ``{input}``,
    ``{mask}``, ``{output}``, ``{fov}`` placeholders, no shell, with a
    timeout: :mod:`depthlight_usd.models.command`. Options ``command``
    (``--panorama-command``), ``timeout_s``.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from depthlight_usd.core import conventions, image_io, layout
from depthlight_usd.core.colour import rec709_to_acescg, srgb_decode
from depthlight_usd.core.registry import Registry
from depthlight_usd.core.sampling import (
    photo_coordinates,
    sample_bilinear,
    sample_panorama,
)
from depthlight_usd.errors import InvalidParameterError
from depthlight_usd.framework.stage import StageSpec, model_inputs

METHODS = Registry("panorama", default="classical")
#: a sequence's camera moving further than this from the reference frame (metres) is noted: parallax is ignored
PARALLAX_NOTE_M = 0.05
#: a reference frame rolled more than this (degrees) is noted
ROLL_NOTE_DEG = 1.0


def prefilter_photo(photo: np.ndarray, fov_deg: float, pano_width_px: int) -> np.ndarray:
    """Area-downscale a photo to about 1.5x the panorama's angular resolution
    (at the image centre a photo pixel spans ``2 tan(hfov/2) / W`` radians,
    a panorama pixel ``2 pi / W_pano``), so the projection does not alias."""
    height, width = photo.shape[:2]
    tx = np.tan(np.radians(fov_deg) / 2.0)
    target_w = int(np.ceil(1.5 * pano_width_px * tx / np.pi))
    if target_w >= width or target_w < 8:
        return photo
    target_h = max(2, int(round(height * target_w / width)))
    return image_io.resize_area(photo, target_w, target_h)


def project_photo(photo: np.ndarray, fov_deg: float, tilt_deg: float, pano_width_px: int,
                  camera_to_world: np.ndarray | None = None, rows: tuple | None = None):
    """F_proj: the photo (linear, ``(H, W, 3)``) in a ``W x W/2`` panorama.

    ``camera_to_world`` (3x3) is a tracked frame's rotation instead of the
    shot camera's tilt; ``rows = (row0, row1)`` projects only those rows.

    Returns
    -------
    pano : ``(H_p, W_p, 3)`` float32, zero where unseen
    mask : ``(H_p, W_p)`` float32, 1 where seen
    """
    photo = prefilter_photo(photo, fov_deg, pano_width_px)
    height_px, width_px = photo.shape[:2]
    dirs = conventions.panorama_directions(pano_width_px, pano_width_px // 2)
    if rows is not None:
        dirs = dirs[rows[0]:rows[1]]
    col, row, seen = photo_coordinates(dirs, fov_deg, tilt_deg, width_px, height_px, camera_to_world)
    pano = np.zeros(dirs.shape[:2] + (3,), np.float32)
    pano[seen] = sample_bilinear(photo, col[seen], row[seen])
    return pano, seen.astype(np.float32)


# -------------------------------------------------------------------- fills
def mirror_fill(photo: np.ndarray, fov_deg: float, tilt_deg: float, pano_width_px: int) -> np.ndarray:
    """Khan et al. 2006: the photo stretched over the front hemisphere and
    mirrored to the back. Camera-space azimuth ``phi = atan2(c_x, |c_z|)``
    and elevation ``theta = atan2(c_y, hypot(c_x, c_z))`` map to NDC
    ``x = phi / (pi/2)``, ``y = theta / (pi/2)``."""
    photo = prefilter_photo(photo, 90.0, pano_width_px)
    height_px, width_px = photo.shape[:2]
    dirs = conventions.panorama_directions(pano_width_px, pano_width_px // 2)
    cam = dirs @ conventions.camera_rotation(tilt_deg)
    depth = np.abs(cam[..., 2])
    x_ndc = np.arctan2(cam[..., 0], depth) / (np.pi / 2)
    y_ndc = np.arctan2(cam[..., 1], np.hypot(cam[..., 0], depth)) / (np.pi / 2)
    col = (x_ndc + 1.0) * 0.5 * width_px - 0.5
    row = (1.0 - y_ndc) * 0.5 * height_px - 0.5
    return sample_bilinear(photo, col, row)


def _sphere_grid_laplacian(width: int, height: int):
    """Neighbour index arrays of a lat-long grid: 4-neighbours wrapping in u;
    the neighbour above the top row is the same row shifted by W/2 (across
    the pole), likewise below the bottom row."""
    idx = np.arange(width * height).reshape(height, width)
    left = np.roll(idx, 1, axis=1)
    right = np.roll(idx, -1, axis=1)
    shifted = np.roll(idx, width // 2, axis=1)
    up = np.vstack([shifted[:1], idx[:-1]])
    down = np.vstack([idx[1:], shifted[-1:]])
    return idx, (left, right, up, down)


def harmonic_extend(values: np.ndarray, known: np.ndarray, screening: float = 0.0) -> np.ndarray:
    """Solve ``laplacian(x) - screening * x = 0`` on the unknown pixels of a
    lat-long grid with ``x = values`` on the known ones (Dirichlet); channels
    solved together. ``screening = 1 / l**2`` makes the extension fade to 0
    over about ``l`` pixels (screened Poisson); 0 gives the harmonic one."""
    height, width = known.shape
    if not known.any():
        return np.zeros_like(values)
    if known.all():
        return values.copy()
    idx, neighbours = _sphere_grid_laplacian(width, height)
    unknown = ~known
    n_unknown = int(unknown.sum())
    order = -np.ones(width * height, np.int64)
    order[idx[unknown]] = np.arange(n_unknown)
    flat_values = values.reshape(-1, values.shape[-1]).astype(np.float64)
    flat_known = known.ravel()
    rows, cols = [], []
    rhs = np.zeros((n_unknown, values.shape[-1]))
    centre = order[idx[unknown]]
    for nb in neighbours:
        nb_u = nb[unknown]
        is_known = flat_known[nb_u]
        rows.append(centre[~is_known])
        cols.append(order[nb_u[~is_known]])
        np.add.at(rhs, centre[is_known], flat_values[nb_u[is_known]])
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    # the screening term (at least 1e-9) also keeps regions cut off from every known pixel solvable
    diag = sparse.identity(n_unknown, format="csr") * (4.0 + max(screening, 1e-9))
    lap = diag - sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n_unknown, n_unknown))
    solution = spsolve(lap.tocsc(), rhs)
    out = flat_values.copy()
    out[idx[unknown]] = solution.reshape(n_unknown, -1)
    return out.reshape(values.shape).astype(values.dtype)


def _pole_blend(pano: np.ndarray, replace: np.ndarray, start_deg: float = 75.0) -> np.ndarray:
    """Fade pixels (where ``replace``) toward the solid-angle weighted mean of
    the polar cap above ``start_deg``, reaching it at the pole."""
    height, width = pano.shape[:2]
    lat = np.degrees(np.pi * (0.5 - (np.arange(height) + 0.5) / height))
    weight_row = conventions.pixel_solid_angle_sr(width, height)[:, 0]
    out = pano.copy()
    for sign in (1.0, -1.0):
        cap = sign * lat > start_deg
        if not cap.any():
            continue
        mean = (pano[cap] * weight_row[cap, None, None]).sum(axis=(0, 1)) / (weight_row[cap].sum() * width)
        t = np.clip((sign * lat - start_deg) / (90.0 - start_deg), 0.0, 1.0)
        w = (t * t * (3.0 - 2.0 * t))[:, None, None] * replace[:, :, None]
        out = out * (1.0 - w) + mean * w
    return out.astype(np.float32)


@METHODS.register("mirror", "Khan et al. 2006: photo stretched over the front hemisphere, mirrored behind")
def fill_mirror(photo, seen_pano, mask, fov_deg, tilt_deg, pano_width_px):
    mirror = mirror_fill(photo, fov_deg, tilt_deg, pano_width_px)
    return np.where(mask[:, :, None] > 0, seen_pano, mirror)


@METHODS.register("classical", "mirrored initialisation + Poisson blending with the photo, seam/pole continuous")
def fill_classical(photo, seen_pano, mask, fov_deg, tilt_deg, pano_width_px, lowres_width_px: int = 128,
                   blend_deg: float = 25.0):
    """See the module docstring; ``lowres_width_px`` is the width at which the
    residual is solved (128 -> 8192 unknowns, a few tens of ms); the residual
    fades over about ``blend_deg`` degrees from the seen region (screened
    Poisson), so far from the photo the fill is the mirror itself."""
    if not 8 <= int(lowres_width_px) <= 4096:
        raise InvalidParameterError(f"panorama.lowres_width_px must be 8..4096 (default 128), got {lowres_width_px}")
    if not (np.isfinite(blend_deg) and 0 < blend_deg <= 180):
        raise InvalidParameterError(f"panorama.blend_deg must be in (0, 180] degrees (default 25), got {blend_deg}")
    mirror = mirror_fill(photo, fov_deg, tilt_deg, pano_width_px)
    height, width = mask.shape
    low_w = min(int(lowres_width_px), width)
    low_h = max(2, low_w // 2)
    residual = (seen_pano - mirror) * mask[:, :, None]
    res_low = image_io.resize_area(residual, low_w, low_h)
    mask_low = image_io.resize_area(mask[:, :, None], low_w, low_h)[:, :, 0]
    known = mask_low > 0.5
    res_low = np.where(known[:, :, None], res_low / np.maximum(mask_low, 1e-6)[:, :, None], 0.0)
    fade_px = max(1.0, blend_deg / 360.0 * low_w)
    filled_low = harmonic_extend(res_low, known, screening=1.0 / fade_px**2)
    u, v = conventions.pixel_centres_uv(width, height)
    res_full = sample_panorama(filled_low.astype(np.float32), u, v)
    fill = np.maximum(mirror + res_full, 0.0)
    unseen = mask <= 0
    fill = _pole_blend(fill, unseen.astype(np.float32))
    return np.where(unseen[:, :, None], fill, seen_pano).astype(np.float32)


@METHODS.register("onnx", "inpainting network (LaMa-style ONNX) on the wrap-padded panorama")
def fill_onnx(photo, seen_pano, mask, fov_deg, tilt_deg, pano_width_px, *, model=None, pad_frac: float = 0.125):
    from depthlight_usd.models import inpaint, runtime

    network = runtime.load_model(model, "panorama", "onnx")
    return inpaint.inpaint_panorama(seen_pano, mask, network, pad_frac=float(pad_frac))


@METHODS.register("command", "a studio's own outpainter, run as a command with {input} {mask} {output} {fov}")
def fill_command(photo, seen_pano, mask, fov_deg, tilt_deg, pano_width_px, *, command=None,
                 timeout_s: float = 600.0):
    from depthlight_usd.models.command import run_outpainter

    return run_outpainter(seen_pano, mask, fov_deg, command, timeout_s=float(timeout_s))


# -------------------------------------------------------------------- stage
def photo_acescg(path) -> np.ndarray:
    """A photo file as linear ACEScg (sRGB-decoded, Rec.709 -> AP1); an EXR
    or HDR plate frame is already linear ACEScg (the plate convention of
    :mod:`depthlight_usd.comp.composite`), clipped to [0, 1] as an LDR photo
    holds it (the hdr stage brings back what clipped)."""
    pixels = image_io.to_rgb(image_io.require_finite(image_io.read_image(path, what="photo"), path, what="photo"))
    if str(path).lower().endswith(image_io.HDR_EXTENSIONS):
        return np.clip(pixels, 0.0, 1.0).astype(np.float32)
    return rec709_to_acescg(srgb_decode(pixels)).astype(np.float32)


def fused_sequence(params, pano_width_px):
    """(seen_pano, mask, frames used) of a plate sequence: every ``step``-th
    frame through its tracked pose, fused (module docstring)."""
    from depthlight_usd.sequence import fusion
    from depthlight_usd.sequence.frames import frame_path, plate_aspect
    from depthlight_usd.sequence.tracks import shot_track

    seq = params.sequence
    track = shot_track(seq, params.camera_height_m, plate_aspect(params.input_path))
    used = fusion.frames_used(params.frames, seq.get("step", 1), seq["reference"])
    fovs = [track.fov_deg(f, params.fov_deg) for f in used]
    photos = [prefilter_photo(photo_acescg(frame_path(seq["pattern"], f)), fov, pano_width_px)
              for f, fov in zip(used, fovs)]

    def sample(view, row0, row1):
        pano, seen = project_photo(photos[view], fovs[view], 0.0, pano_width_px,
                                   track.rotation[track.index(used[view])], rows=(row0, row1))
        return pano, seen > 0

    seen_pano, mask = fusion.fuse_views(len(used), pano_width_px // 2, pano_width_px, sample)
    return seen_pano, mask, used


def _sequence_notes(params) -> list:
    """What the fusion assumed and the track does otherwise: a camera that
    moves (parallax is ignored: views are fused as seen from the reference
    camera) or a rolled reference frame (the fill's mirror ignores roll)."""
    from depthlight_usd.sequence.frames import plate_aspect
    from depthlight_usd.sequence.tracks import pitch_roll_deg, shot_track

    track = shot_track(params.sequence, params.camera_height_m, plate_aspect(params.input_path))
    reference = track.index(params.sequence["reference"])
    moved_m = float(np.linalg.norm(track.position_m - track.position_m[reference], axis=1).max())
    notes = []
    if moved_m > PARALLAX_NOTE_M:
        notes.append(f"the camera moves up to {moved_m:.2f} m from the reference frame: views are fused as seen "
                     f"from it (a surface at distance r is off by about {moved_m:.2f} m / r radians)")
    _pitch, roll = pitch_roll_deg(track.rotation[reference])
    if abs(roll) > ROLL_NOTE_DEG:
        notes.append(f"the reference frame is rolled {roll:.1f} deg: the frames project with it, the fill's "
                     f"mirror and the light fit ignore it")
    return notes


def panorama_from_inputs(params, source, pano_width_px):
    """(pano_ldr_acescg, mask) for any input kind."""
    if params.input_kind == "photo":
        photo = photo_acescg(source)
        if params.sequence:
            seen_pano, mask, _used = fused_sequence(params, pano_width_px)
        else:
            seen_pano, mask = project_photo(photo, params.fov_deg, params.tilt_deg, pano_width_px)
        method = METHODS.get(params.method("panorama"))
        options = params.stage_options("panorama")
        pano = method.function(photo, seen_pano, mask, params.fov_deg, params.tilt_deg, pano_width_px, **options)
        return pano, mask
    pixels = image_io.to_rgb(image_io.require_finite(image_io.read_image(source, what="panorama"), source))
    pixels = image_io.resize_area(pixels, pano_width_px, pano_width_px // 2)
    linear = srgb_decode(pixels) if params.input_kind == "pano-ldr" else np.clip(pixels, 0.0, 1.0)
    return rec709_to_acescg(linear).astype(np.float32), np.ones(pixels.shape[:2], np.float32)


def _inputs(params, shot_dir):
    return [params.source_relpath, *model_inputs(params, "panorama"), *_sequence_inputs(params)]


def _sequence_inputs(params) -> list:
    """The track and the frames the fusion reads (absolute: the user's files)."""
    if not params.sequence:
        return []
    from depthlight_usd.sequence.frames import frame_path
    from depthlight_usd.sequence.fusion import frames_used

    seq = params.sequence
    used = frames_used(params.frames, seq.get("step", 1), seq["reference"])
    return [seq["track"], *(str(frame_path(seq["pattern"], f)) for f in used)]


def _parameters(params, preset):
    return {
        "pano_width_px": preset.pano_width_px,
        "fov_deg": params.fov_deg,
        "tilt_deg": params.tilt_deg,
        "input_kind": params.input_kind,
        "options": params.stage_options("panorama"),
        **({"sequence": params.sequence} if params.sequence else {}),
    }


def _compute(ctx):
    params = ctx.params
    pano, mask = panorama_from_inputs(params, ctx.path(params.source_relpath), ctx.preset.pano_width_px)
    ctx.write_exr(layout.PANO_LDR, pano)
    ctx.write_exr(layout.PANO_MASK, mask)
    seen = float(mask.mean())
    if params.sequence:
        return [f"{_frames_fused(params)} frames fused: they cover {100 * seen:.1f} % of the sphere",
                *_sequence_notes(params)]
    return [f"photo covers {100 * seen:.1f} % of the sphere"] if params.input_kind == "photo" else []


def _frames_fused(params) -> int:
    from depthlight_usd.sequence.fusion import frames_used

    return len(frames_used(params.frames, params.sequence.get("step", 1), params.sequence["reference"]))


SPEC = StageSpec(
    name="panorama",
    version=1,
    outputs=(layout.PANO_LDR, layout.PANO_MASK),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    methods=METHODS,
    method_of=lambda params: params.method("panorama") if params.input_kind == "photo" else "classical",
    description="photo -> 360 LDR panorama with a seen mask and a fill of the unseen part",
)
