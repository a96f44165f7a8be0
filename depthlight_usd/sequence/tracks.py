"""Camera tracks: a camera pose and lens per frame, read from a USD camera
with time samples, a Nuke ``.chan`` file or a CSV, and anchored into the
shot's world.

A :class:`Track` holds, per frame, the camera-to-world rotation ``R`` (3x3,
column vectors: the camera's right, up and back axes; a camera looks down
its local -Z with +Y up, as in USD and Nuke), its position in metres and
its horizontal field of view (None where the file has no lens: ``--fov``
then holds for every frame).

Formats (docs/sequences.md has examples):

USD (``.usd``, ``.usda``, ``.usdc``)
    The first ``UsdGeom.Camera`` of the stage; its local-to-world transform,
    ``focalLength`` and ``horizontalAperture`` at time code = frame number.
    ``metersPerUnit`` scales positions; ``upAxis`` must be Y.
Nuke ``.chan``
    One line per frame, whitespace-separated:
    ``frame tx ty tz rx ry rz [vfov_deg]`` (metres, degrees), rotation order
    ZXY (Nuke's default: ``R = Ry(ry) Rx(rx) Rz(rz)``); the vertical field of
    view becomes horizontal through the plate's aspect
    ``tan(hfov/2) = tan(vfov/2) W / H``.
CSV (``.csv``)
    A header row and one row per frame with the columns ``frame, tx_m, ty_m,
    tz_m, rx_deg, ry_deg, rz_deg`` and optionally ``focal_mm`` (with
    ``haperture_mm``, default 36) or ``hfov_deg``; rotation order ZXY as
    ``.chan``.

Anchoring (:func:`anchor`): the shot's world puts the reference frame's
camera at ``(0, h, 0)`` looking toward +Z (docs/conventions.md). With
``psi`` the reference camera's heading (``atan2(f_x, f_z)`` of its forward
``f = -R[:, 2]``), ``A = Ry(-psi)``, every frame becomes
``R' = A R``, ``p' = A (p - p_ref) + (0, h, 0)``: rigid, so the track's
relative motion is kept exactly; the reference frame's pitch is the shot's
tilt.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from depthlight_usd.errors import InputFileError

USD_EXTENSIONS = (".usd", ".usda", ".usdc")
TRACK_EXTENSIONS = (*USD_EXTENSIONS, ".chan", ".csv")
#: the filmback assumed where a track gives a focal length without one (full frame, mm)
DEFAULT_HAPERTURE_MM = 36.0
CSV_REQUIRED = ("frame", "tx_m", "ty_m", "tz_m", "rx_deg", "ry_deg", "rz_deg")


@dataclass
class Track:
    """Per-frame camera poses; see the module docstring."""

    path: str
    frames: np.ndarray          # (N,) int
    rotation: np.ndarray        # (N, 3, 3) camera-to-world, column vectors
    position_m: np.ndarray      # (N, 3)
    fov_x_deg: np.ndarray | None  # (N,) horizontal field of view, or None

    def index(self, frame: int) -> int:
        hits = np.flatnonzero(self.frames == int(frame))
        if hits.size == 0:
            raise InputFileError(f"camera track {self.path} has no frame {frame}")
        return int(hits[0])

    def forward(self, frame: int) -> np.ndarray:
        """The world direction the camera looks at ``frame`` (``-R[:, 2]``)."""
        return -self.rotation[self.index(frame)][:, 2]

    def fov_deg(self, frame: int, default: float) -> float:
        return float(self.fov_x_deg[self.index(frame)]) if self.fov_x_deg is not None else float(default)

    def usd_matrix(self, frame: int) -> np.ndarray:
        """The camera's local-to-world matrix in USD's row-vector form
        (rows: right, up, back axes, then the position)."""
        i = self.index(frame)
        m = np.eye(4)
        m[:3, :3] = self.rotation[i].T
        m[3, :3] = self.position_m[i]
        return m

    def subset(self, frames) -> Track:
        idx = [self.index(f) for f in frames]
        return Track(self.path, self.frames[idx], self.rotation[idx], self.position_m[idx],
                     None if self.fov_x_deg is None else self.fov_x_deg[idx])


def euler_zxy_deg(rx_deg, ry_deg, rz_deg) -> np.ndarray:
    """Rotation matrices ``Ry(ry) @ Rx(rx) @ Rz(rz)`` (Nuke's ZXY order: Z is
    applied first), ``(N, 3, 3)`` for arrays of angles in degrees."""
    rx, ry, rz = (np.radians(np.atleast_1d(np.asarray(a, dtype=np.float64))) for a in (rx_deg, ry_deg, rz_deg))
    n = rx.size
    out = np.empty((n, 3, 3))
    for i in range(n):
        cx, sx, cy, sy, cz, sz = math.cos(rx[i]), math.sin(rx[i]), math.cos(ry[i]), math.sin(ry[i]), \
            math.cos(rz[i]), math.sin(rz[i])
        mx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        my = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        mz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        out[i] = my @ mx @ mz
    return out


def _malformed(path, where: str, problem: str, fix: str) -> InputFileError:
    return InputFileError(f"camera track {path} {where}: {problem} ({fix})")


def read_chan(path, plate_aspect: float) -> Track:
    """A Nuke ``.chan`` file (module docstring); ``plate_aspect`` is W / H."""
    rows = []
    text = Path(path).read_text(errors="replace")
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) not in (7, 8):
            raise _malformed(path, f"line {number}", f"{len(fields)} columns",
                             "a .chan line is: frame tx ty tz rx ry rz [vfov]")
        try:
            values = [float(x) for x in fields]
        except ValueError:
            raise _malformed(path, f"line {number}", f"{line.strip()!r} is not numbers",
                             "a .chan line is: frame tx ty tz rx ry rz [vfov]") from None
        if not all(math.isfinite(v) for v in values) or values[0] != int(values[0]):
            raise _malformed(path, f"line {number}", "a NaN, an infinity or a fractional frame number",
                             "export the track again")
        rows.append(values)
    if not rows:
        raise _malformed(path, "", "no frames", "a .chan line is: frame tx ty tz rx ry rz [vfov]")
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        raise _malformed(path, "", "some lines have a field of view and some do not", "export the track again")
    data = np.array(rows)
    fov = None
    if data.shape[1] == 8:
        vfov = np.radians(data[:, 7])
        if ((vfov <= 0) | (vfov >= np.pi)).any():
            raise _malformed(path, "", "a vertical field of view outside 0..180 degrees", "export the track again")
        fov = np.degrees(2.0 * np.arctan(np.tan(vfov / 2.0) * plate_aspect))
    return _checked(Track(str(path), data[:, 0].astype(int), euler_zxy_deg(data[:, 4], data[:, 5], data[:, 6]),
                          data[:, 1:4].copy(), fov))


def read_csv(path) -> Track:
    """A CSV track (module docstring)."""
    with open(path, newline="", errors="replace") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in CSV_REQUIRED if c not in header]
        if missing:
            raise _malformed(path, "header", f"missing column(s) {', '.join(missing)}",
                             f"the header needs {','.join(CSV_REQUIRED)}[,focal_mm[,haperture_mm]|,hfov_deg]")
        rows = []
        for number, row in enumerate(reader, start=2):
            row = {k.strip(): (v or "").strip() for k, v in row.items() if k}
            try:
                values = {k: float(v) for k, v in row.items() if v != ""}
            except ValueError:
                raise _malformed(path, f"line {number}", "a value that is not a number", "fix that row") from None
            if any(c not in values for c in CSV_REQUIRED):
                raise _malformed(path, f"line {number}", "an empty required column", "fill every column of that row")
            if not all(math.isfinite(v) for v in values.values()) or values["frame"] != int(values["frame"]):
                raise _malformed(path, f"line {number}", "a NaN, an infinity or a fractional frame number",
                                 "fix that row")
            rows.append(values)
    if not rows:
        raise _malformed(path, "", "no frames", "add one row per frame under the header")
    frames = np.array([int(r["frame"]) for r in rows])
    rotation = euler_zxy_deg([r["rx_deg"] for r in rows], [r["ry_deg"] for r in rows], [r["rz_deg"] for r in rows])
    position = np.array([[r["tx_m"], r["ty_m"], r["tz_m"]] for r in rows])
    fov = None
    if all("hfov_deg" in r for r in rows):
        fov = np.array([r["hfov_deg"] for r in rows])
    elif all("focal_mm" in r for r in rows):
        focal = np.array([r["focal_mm"] for r in rows])
        aperture = np.array([r.get("haperture_mm", DEFAULT_HAPERTURE_MM) for r in rows])
        if (focal <= 0).any() or (aperture <= 0).any():
            raise _malformed(path, "", "a focal length or aperture that is not positive", "fix those rows")
        fov = np.degrees(2.0 * np.arctan(aperture / (2.0 * focal)))
    if fov is not None and ((fov <= 0) | (fov >= 180)).any():
        raise _malformed(path, "", "a field of view outside 0..180 degrees", "fix those rows")
    return _checked(Track(str(path), frames, rotation, position, fov))


def read_usd(path) -> Track:
    """The first camera of a USD file, at every time sample of its transform
    (module docstring)."""
    from pxr import Tf, Usd, UsdGeom

    from depthlight_usd.usd.authoring import lens_units_to_mm

    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException:
        stage = None
    if stage is None:
        raise InputFileError(f"camera track {path} cannot be opened as USD (export it again)")
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.y:
        raise InputFileError(f"camera track {path} is Z-up; export it Y-up (DepthLight's world is Y-up)")
    camera = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)), None)
    if camera is None:
        raise InputFileError(f"camera track {path} holds no UsdGeom.Camera (export the tracked camera)")
    xformable = UsdGeom.Xformable(camera)
    times = sorted(set(xformable.GetTimeSamples()))
    if not times:
        raise InputFileError(f"camera {camera.GetPath()} in {path} has no time samples on its transform "
                             f"(export the track with one sample per frame)")
    first, last = math.ceil(times[0]), math.floor(times[-1])
    frames = np.arange(first, last + 1)
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    usd_camera = UsdGeom.Camera(camera)
    rotation, position, fov = [], [], []
    for frame in frames:
        time = Usd.TimeCode(float(frame))
        m = np.array(xformable.ComputeLocalToWorldTransform(time), dtype=np.float64).reshape(4, 4)
        r = m[:3, :3].T
        r = r / np.linalg.norm(r, axis=0, keepdims=True)
        rotation.append(r)
        position.append(m[3, :3] * mpu)
        focal = lens_units_to_mm(usd_camera.GetFocalLengthAttr().Get(time), mpu)
        aperture = lens_units_to_mm(usd_camera.GetHorizontalApertureAttr().Get(time), mpu)
        if focal <= 0 or aperture <= 0:
            raise InputFileError(f"camera {camera.GetPath()} in {path} has focal length {focal:g} mm / aperture "
                                 f"{aperture:g} mm at frame {frame}; both must be positive")
        fov.append(math.degrees(2.0 * math.atan(aperture / (2.0 * focal))))
    return _checked(Track(str(path), frames, np.array(rotation), np.array(position), np.array(fov)))


def _checked(track: Track) -> Track:
    if len(np.unique(track.frames)) != len(track.frames):
        raise _malformed(track.path, "", "a frame appears twice", "keep one row per frame")
    det = np.linalg.det(track.rotation)
    if not np.allclose(det, 1.0, atol=1e-6):
        raise _malformed(track.path, "", "a rotation that is not a rotation (scaled or mirrored)",
                         "export the camera without scale")
    order = np.argsort(track.frames)
    return Track(track.path, track.frames[order], track.rotation[order], track.position_m[order],
                 None if track.fov_x_deg is None else track.fov_x_deg[order])


def read_track(path, plate_aspect: float = 1.5) -> Track:
    """A track of any supported format, by extension (module docstring)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise InputFileError(f"camera track not found: {path} (give --camera a .usda, .chan or .csv file)")
    suffix = path.suffix.lower()
    if suffix in USD_EXTENSIONS:
        return read_usd(path)
    if suffix == ".chan":
        return read_chan(path, plate_aspect)
    if suffix == ".csv":
        return read_csv(path)
    raise InputFileError(f"camera track {path} is not USD, .chan or .csv (give one of {', '.join(TRACK_EXTENSIONS)})")


def require_frames(track: Track, frames) -> None:
    """One line when the track lacks any of ``frames``, naming them and the fix."""
    have = {int(f) for f in track.frames}
    missing = [f for f in frames if f not in have]
    if missing:
        span = f"{missing[0]}" if len(missing) == 1 else f"{missing[0]}..{missing[-1]} ({len(missing)} frames)"
        raise InputFileError(f"camera track {track.path} covers frames {int(track.frames[0])}-{int(track.frames[-1])} "
                             f"({len(track.frames)} frames) but --frames needs {span} too; export the track over "
                             f"the whole range or narrow --frames")


def heading_deg(forward) -> float:
    """Heading of a direction about +Y: ``atan2(f_x, f_z)`` in degrees (0 = +Z, 90 = +X)."""
    return math.degrees(math.atan2(float(forward[0]), float(forward[2])))


def rotation_y(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])


def anchor(track: Track, reference_frame: int, camera_height_m: float) -> Track:
    """The track in the shot's world (module docstring)."""
    i = track.index(reference_frame)
    a = rotation_y(-heading_deg(-track.rotation[i][:, 2]))
    rotation = np.einsum("ij,njk->nik", a, track.rotation)
    position = (track.position_m - track.position_m[i]) @ a.T + np.array([0.0, camera_height_m, 0.0])
    return Track(track.path, track.frames.copy(), rotation, position,
                 None if track.fov_x_deg is None else track.fov_x_deg.copy())


def pitch_roll_deg(rotation: np.ndarray) -> tuple:
    """``(pitch, roll)`` in degrees of a camera-to-world rotation: pitch the
    forward's elevation (positive up), roll the angle of the camera's right
    axis out of the horizontal plane."""
    forward = -rotation[:, 2]
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, float(forward[1])))))
    roll = math.degrees(math.asin(max(-1.0, min(1.0, float(rotation[1, 0])))))
    return pitch, roll


def shot_track(sequence: dict, camera_height_m: float, plate_aspect: float) -> Track:
    """A shot's track (``ShotParams.sequence``) read, checked to cover the
    frame range, anchored at its reference frame and cut to the range."""
    track = read_track(sequence["track"], plate_aspect)
    frames = list(range(int(sequence["first"]), int(sequence["last"]) + 1))
    require_frames(track, frames)
    return anchor(track, int(sequence["reference"]), camera_height_m).subset(frames)
