"""Running stages: the whole shot (:func:`run_shot`) or one stage
(:func:`run_stage`), always into a work folder that is committed into place
under the shot's lock (:mod:`depthlight_usd.core.commit`,
:mod:`depthlight_usd.core.lock`), so a failure or an interrupt never leaves
a half-written shot, never touches an input, and never loses a file a user
put in the shot meanwhile; :func:`shot_status` reports stale, hand-edited
and missing files (docs/failures.md)."""

from __future__ import annotations

import errno
import math
import os
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from depthlight_usd.comp import stage as comp_stage
from depthlight_usd.core import arguments, interrupts, layout, logs
from depthlight_usd.core.commit import WorkFolder, detach, needs_recovery, recover
from depthlight_usd.core.conventions import camera_position_m
from depthlight_usd.core.files import absolute_path, check_path_name, check_shot_files, require_regular_file
from depthlight_usd.core.image_io import (
    HDR_EXTENSIONS,
    channel_names,
    check_view,
    holds_radiance,
    image_orientation,
    image_size,
)
from depthlight_usd.core.layout import ALL_STAGES, ORDER, RENDER_ORDER
from depthlight_usd.core.lock import ShotLock
from depthlight_usd.core.params import ObjectSpec, ShotParams
from depthlight_usd.core.presets import DEFAULT_QUALITY, get_preset
from depthlight_usd.core.records import (
    edited_files,
    file_digest,
    make_record,
    read_manifest,
    write_manifest,
)
from depthlight_usd.core.stderr import native_stderr_silenced
from depthlight_usd.errors import (
    DepthLightError,
    InputFileError,
    InvalidParameterError,
    OutputPathError,
    ShotStateError,
)
from depthlight_usd.framework.stage import StageContext, stored_record
from depthlight_usd.render import stage as render_stage
from depthlight_usd.sequence.frames import is_pattern
from depthlight_usd.stages import SPECS
from depthlight_usd.stages import emitter as emitter_stage
from depthlight_usd.usd.layers import composition_problem, input_digest, open_shot_layer

#: every stage by name: the estimation stages, then the render delegate and the compositor
STAGES = {**SPECS, "render": render_stage.SPEC, "comp": comp_stage.SPEC}
INPUT_KINDS = ("auto", "photo", "pano-ldr", "pano-hdr")
OBJECT_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz", ".ply", ".obj")
SHOT_LAYER = layout.SHOT
#: the smallest side of an input image, pixels: below it nothing of a room is seen (a 1x1 "photo"); 8x6 still works
MIN_IMAGE_SIDE_PX = 4
#: the most elongated photo accepted (long side over short side): beyond it the render is a sliver (480x3)
MAX_PHOTO_ASPECT = 8.0
#: objects larger than this (metres, largest extent) are a unit mistake, not a prop in a room
MAX_OBJECT_SIZE_M = 1000.0
#: objects smaller than this (metres) are a unit mistake too: a tenth of a millimetre covers no pixel
MIN_OBJECT_SIZE_M = 1e-4
#: how far below the floor (metres) an object may reach before a warning: rounding of an asset's base
FLOOR_SLACK_M = 0.01


def resolve_input_kind(path: Path, kind: str) -> str:
    """``auto``: .hdr/.exr files are HDR panoramas, 2:1 images LDR panoramas,
    anything else a photo."""
    if kind not in INPUT_KINDS:
        raise InvalidParameterError(f"unknown --input-kind {kind!r}; choose one of {', '.join(INPUT_KINDS)}")
    if kind != "auto":
        return kind
    if path.suffix.lower() in HDR_EXTENSIONS:
        return "pano-hdr"
    width, height = image_size(path)
    return "pano-ldr" if is_latlong(width, height) else "photo"


def plate_sequence(pattern, frames, camera_track, *, step: int = 1, fps: float = 24.0, reference_frame=None,
                   fov_deg: float = 90.0) -> tuple:
    """A plate sequence's ``ShotParams`` fields from ``depthlight run``'s
    arguments: ``(reference frame's file, sequence dict, fov_deg, tilt_deg)``,
    the field of view and tilt being the track's at the reference frame
    (``fov_deg`` where the track has no lens). One line for a bad range, a
    missing frame, a track that is short or malformed (docs/sequences.md)."""
    from depthlight_usd.sequence.frames import (
        parse_frame_range,
        plate_aspect,
        sequence_files,
    )
    from depthlight_usd.sequence.tracks import pitch_roll_deg, shot_track

    if not is_pattern(pattern):
        raise InvalidParameterError(f"--frames needs a frame pattern as the input, got {pattern}; name the frames "
                                    f"with #### or %04d, e.g. plate.####.exr")
    if frames is None:
        raise InvalidParameterError(f"{pattern} is a sequence: give its frame range, e.g. --frames 1001-1096")
    if camera_track is None:
        raise InvalidParameterError(f"{pattern} is a sequence: give its camera track, --camera track.usda "
                                    f"(or .chan / .csv, docs/sequences.md)")
    frame_range = parse_frame_range(frames) if isinstance(frames, str) else frames
    reference = frame_range.first if reference_frame is None else int(reference_frame)
    if not frame_range.first <= reference <= frame_range.last:
        raise InvalidParameterError(f"--reference-frame {reference} is outside --frames {frame_range.text()}")
    if not (isinstance(step, int) and step >= 1):
        raise InvalidParameterError(f"--frame-step must be a whole number >= 1, got {step}")
    if not (math.isfinite(fps) and fps > 0):
        raise InvalidParameterError(f"--fps must be positive, got {fps}")
    files = sequence_files(Path(pattern).expanduser(), frame_range)
    track_path = Path(camera_track).expanduser()
    sequence = {"pattern": str(Path(pattern).expanduser().absolute()), "first": frame_range.first,
                "last": frame_range.last, "reference": reference, "track": str(track_path.absolute()),
                "step": int(step), "fps": float(fps)}
    reference_file = files[reference - frame_range.first]
    track = shot_track(sequence, 1.0, plate_aspect(reference_file))
    pitch, _roll = pitch_roll_deg(track.rotation[track.index(reference)])
    return str(reference_file), sequence, track.fov_deg(reference, fov_deg), pitch


def _check_sequence(params: ShotParams) -> None:
    """A sequence's frames and track are still there and cover the range."""
    from depthlight_usd.sequence.frames import FrameRange, plate_aspect, sequence_files
    from depthlight_usd.sequence.tracks import shot_track

    seq = params.sequence
    sequence_files(seq["pattern"], FrameRange(seq["first"], seq["last"]))
    shot_track(seq, params.camera_height_m, plate_aspect(params.input_path))
    if params.input_kind != "photo":
        raise InvalidParameterError(f"a plate sequence is photos, not panoramas: --input-kind photo "
                                    f"(got {params.input_kind})")


def validate(params: ShotParams) -> ShotParams:
    """Check every parameter before anything is written; returns the params
    with absolute paths and the input kind resolved."""
    if params.sequence and params.input_kind == "auto":
        params = replace(params, input_kind="photo")  # an EXR frame is a plate, not a panorama
    path = Path(params.input_path).expanduser()
    if not path.exists():
        raise InputFileError(f"input not found: {path} (check the path)")
    if path.is_dir():
        raise InputFileError(f"input is a folder, not an image: {path}")
    require_regular_file(path, "input")
    check_path_name(path, "input")
    path = path.resolve()
    try:
        kind = resolve_input_kind(path, params.input_kind)
    except InputFileError:
        raise InputFileError(
            f"input cannot be read as an image: {path} (give a JPEG, PNG, TIFF, EXR or HDR file)"
        ) from None
    names = channel_names(path)
    if not {n.split(".")[-1].upper() for n in names} & {"R", "G", "B", "Y"}:  # an alpha, depth or ID image
        raise InputFileError(f"input {path} has no colour channel (it holds {', '.join(names)}): give an RGB or grey "
                             f"image")
    _check_image_size(path, kind)
    if not (isinstance(params.fov_deg, (int, float)) and math.isfinite(params.fov_deg) and 0.0 < params.fov_deg < 180.0):
        raise InvalidParameterError(f"--fov must be between 0 and 180 degrees (exclusive), got {params.fov_deg}")
    if not (math.isfinite(params.tilt_deg) and -90.0 < params.tilt_deg < 90.0):
        raise InvalidParameterError(f"--tilt must be between -90 and 90 degrees (exclusive), got {params.tilt_deg}")
    if not (math.isfinite(params.camera_height_m) and params.camera_height_m > 0.0):
        raise InvalidParameterError(
            f"--camera-height must be a positive number of metres (the lens above the floor), got {params.camera_height_m}"
        )
    if params.camera_height_m > 1000.0:
        raise InvalidParameterError(f"--camera-height {params.camera_height_m} m is beyond 1000 m; give metres, not millimetres")
    get_preset(params.quality)
    objects = []
    for i, obj in enumerate(params.objects):
        opath = Path(obj.path).expanduser()
        require_regular_file(opath, "object")
        check_path_name(opath, "object")
        if not opath.is_file():
            raise InputFileError(f"object file not found: {opath} (check the --object path)")
        if opath.suffix.lower() not in OBJECT_EXTENSIONS:
            raise InputFileError(f"object {opath} is not USD, PLY or OBJ (use one of {', '.join(OBJECT_EXTENSIONS)})")
        if opath.suffix.lower() == ".obj":
            line = _non_finite_obj_vertex(opath)
            if line:
                raise InputFileError(f"object {opath} has a vertex with NaN or infinite coordinates at line {line}; "
                                     f"fix it in your DCC and export it again")
        if opath.suffix.lower() in (".usd", ".usda", ".usdc", ".usdz"):
            problem = composition_problem(opath.resolve())
            if problem:
                raise InputFileError(f"object {opath} does not compose in USD: {problem} (fix the asset in your DCC "
                                     f"and export it again)")
        at = tuple(float(x) for x in obj.at_m)
        if len(at) != 3 or not all(math.isfinite(x) for x in at):
            raise InvalidParameterError(f"--at must be three finite numbers x,y,z in metres, got {obj.at_m}")
        if not (math.isfinite(obj.scale) and obj.scale > 0):
            raise InvalidParameterError(f"--scale must be positive, got {obj.scale}")
        if not math.isfinite(obj.rotate_y_deg):
            raise InvalidParameterError(f"--rotate-y must be finite, got {obj.rotate_y_deg}")
        if obj.name and not _is_prim_name(obj.name):
            raise InvalidParameterError(f"object name {obj.name!r} is not a USD prim name (letters, digits and _, not "
                                        f"starting with a digit), e.g. {_prim_name(obj.name)!r}")
        name = obj.name or _prim_name(opath.stem)
        if any(o.name == name for o in objects):
            name = f"{name}_{i + 1}"
        objects.append(ObjectSpec(str(opath.resolve()), at, float(obj.scale), float(obj.rotate_y_deg), name,
                                  bool(obj.floating)))
    depth_file = None
    if params.depth_file:
        dpath = Path(params.depth_file).expanduser()
        require_regular_file(dpath, "depth file")
        check_path_name(dpath, "depth file")
        if not dpath.is_file():
            raise InputFileError(f"depth file not found: {dpath} (give a depth EXR in metres)")
        width, height = image_size(dpath)
        if {n.split(".")[-1].upper() for n in channel_names(dpath)} <= {"A"}:  # an alpha matte, not distances
            raise InputFileError(f"depth file {dpath} holds only an alpha channel ({', '.join(channel_names(dpath))}): "
                                 f"give a depth EXR in metres (channel Z, or the first one)")
        if not is_latlong(width, height):
            raise InputFileError(f"depth file {dpath} is {width}x{height} pixels ({width / height:.2f}:1); a lat-long "
                                 f"depth panorama is 2:1, metres along each ray from the camera")
        depth_file = str(dpath.resolve())
    resolved = replace(params, input_path=str(path), input_kind=kind, objects=objects, depth_file=depth_file)
    if resolved.sequence:
        _check_sequence(resolved)
    check_stage_options(resolved)
    return resolved


def _non_finite_obj_vertex(path: Path) -> int | None:
    """The line number of an OBJ file's first ``v`` line with a NaN or
    infinite coordinate (the mesh reader would drop it and report no faces)."""
    with open(path, errors="replace") as fh:
        for number, line in enumerate(fh, start=1):
            if line.startswith("v "):
                try:
                    if not all(math.isfinite(float(x)) for x in line.split()[1:4]):
                        return number
                except ValueError:
                    return None  # not a number at all: the mesh reader says what it cannot read
    return None


def _check_image_size(path: Path, kind: str) -> None:
    """Degenerate inputs: a side under :data:`MIN_IMAGE_SIDE_PX`, or a photo
    more elongated than :data:`MAX_PHOTO_ASPECT` (sizes as displayed, after
    the EXIF orientation)."""
    width, height = image_size(path)
    if min(width, height) < MIN_IMAGE_SIDE_PX:
        raise InputFileError(f"input {path} is {width}x{height} pixels; give an image at least "
                             f"{MIN_IMAGE_SIDE_PX} pixels on each side")
    aspect = max(width, height) / min(width, height)
    if kind == "photo" and aspect > MAX_PHOTO_ASPECT:
        raise InputFileError(f"photo {path} is {width}x{height} pixels, {aspect:.1f}:1; crop it to at most "
                             f"{MAX_PHOTO_ASPECT:g}:1 (a 360 panorama is 2:1: --input-kind pano-ldr)")
    if kind in ("pano-ldr", "pano-hdr") and not is_latlong(width, height):
        raise InputFileError(f"{kind} input {path} is {width}x{height} pixels ({width / height:.2f}:1); a 360 "
                             f"lat-long panorama is 2:1 (for a photo: --input-kind photo --fov DEG)")
    hdr_file = holds_radiance(path)
    if kind == "pano-hdr" and not hdr_file:
        raise InputFileError(f"pano-hdr input {path} is an 8/16-bit image: its pixels are display values, not "
                             f"radiance; give the EXR / HDR, or --input-kind pano-ldr")
    if kind == "pano-ldr" and hdr_file:
        raise InputFileError(f"pano-ldr input {path} holds linear radiance, not a photo's display values; "
                             f"--input-kind pano-hdr")


def is_latlong(width: int, height: int) -> bool:
    """A lat-long panorama's 2:1, to 1 % (an odd row or column of a resize)."""
    return abs(width / height - 2.0) < 0.02


def check_stage_options(params: ShotParams) -> None:
    """Every ``methods`` / ``options`` entry names a stage, a method it has
    and options of the right type (one line naming the fix otherwise),
    before any stage runs."""
    for stage_name, method in params.methods.items():
        spec = STAGES.get(stage_name)
        if spec is None or spec.methods is None:
            with_methods = ", ".join(name for name, s in STAGES.items() if s.methods is not None)
            raise InvalidParameterError(f"stage {stage_name!r} has no methods to choose (stages with methods: "
                                        f"{with_methods})")
        spec.methods.get(method)
    for stage_name, options in params.options.items():
        spec = STAGES.get(stage_name)
        if spec is None:
            raise InvalidParameterError(f"unknown stage {stage_name!r} in --set {stage_name}.…; stages: "
                                        f"{', '.join(ALL_STAGES)}")
        spec.check_options(params, options)
        if stage_name == "render":  # its values too: a shot must not keep a render that can never run
            render_stage.check_render_options(options)
        if stage_name == "emitter" and "representation" in options:
            emitter_stage.check_representation(options["representation"])
        if stage_name == "comp" and "view" in options:
            check_view(options["view"], "option comp.view")


def _is_prim_name(text: str) -> bool:
    from pxr import Sdf

    return isinstance(text, str) and Sdf.Path.IsValidIdentifier(text)


def _prim_name(text: str) -> str:
    cleaned = "".join(c if (c.isalnum() or c == "_") else "_" for c in text) or "Object"
    return cleaned if not cleaned[0].isdigit() else f"_{cleaned}"


def _resolve_out(out) -> tuple[Path, str | None]:
    """The shot folder as an absolute path; a symlink is followed (the shot
    is written at its target, the link stays) and the note says so."""
    out = absolute_path(out)  # `render ..` from inside the shot: the shot, not a work folder inside it
    check_path_name(out, "shot folder")
    if out.is_symlink():
        target = Path(os.path.realpath(out))
        return target, f"note: {out} is a symlink: the shot is written at its target {target} (the link stays)"
    return out, None


def _check_output(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"--out {out} is a file; give a folder path for the shot")
    if out.exists() and any(out.iterdir()):
        if not force:
            raise OutputPathError(f"shot folder {out} already exists; pass --force to update it (unchanged stages "
                                  f"are skipped)")
        if not (out / SHOT_LAYER).is_file():
            raise OutputPathError(f"{out} is a folder of other files, not a shot (no {SHOT_LAYER}); --force only "
                                  f"updates a shot: choose another --out or empty that folder")
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise OutputPathError(f"cannot create {out}: {parent} is a file")


#: what to do about an OSError, by errno
_OS_HINTS = {
    errno.ENOSPC: "the disk is full: free some space or choose another --out",
    errno.EDQUOT: "the disk quota is used up: free some space or choose another --out",
    errno.EROFS: "the file system is read-only: write the shot elsewhere (run's --out, or a copy of the shot)",
    # a shot's folder is replaced by a rename on commit, which a mount point (a bind mount of the shot) refuses
    errno.EBUSY: "the shot's folder is a mount point or in use: mount its parent instead, or work on a copy",
    errno.EACCES: "permission denied: choose a folder you may write or fix its permissions",
    errno.EPERM: "operation not permitted: choose a folder you may write or fix its permissions",
}


@contextmanager
def _user_errors(out: Path, input_path: str | None = None):
    """Errors name the user's paths: a work folder ``.OUT.tmp-*`` becomes
    ``OUT``, its copy of the input the input itself; an OSError (a full
    disk, a read-only file system, a permission) becomes one
    :class:`OutputPathError` line."""
    import re

    work = re.compile(rf"{re.escape(str(out.parent))}/\.{re.escape(out.name)}\.tmp-[^/\s'\";,:)]+")
    source = None
    if input_path:
        source = str(out / layout.source_relpath(input_path))

    def user_paths(text: str) -> str:
        text = work.sub(lambda _: str(out), text)
        return text.replace(source, input_path) if source else text

    try:
        yield
    except DepthLightError as exc:
        exc.args = (user_paths(str(exc)),)
        raise
    except OSError as exc:
        where = user_paths(str(exc.filename)) if exc.filename else str(out)
        hint = _OS_HINTS.get(exc.errno, "check that path")
        raise OutputPathError(f"cannot write or read {where}: {exc.strerror or exc}; {hint}; nothing was written, "
                              f"{out} is as it was") from None


@contextmanager
def _shot_lock(out: Path, log: Callable, wait: bool):
    """Hold ``out``'s lock (waiting or not) with an interrupted commit of a
    dead run finished or rolled back and its work folders removed."""
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise OutputPathError(f"cannot create {out}: {parent} is a file")
    parent.mkdir(parents=True, exist_ok=True)
    with ShotLock(out, wait=wait, log=log):
        recover(out, log)
        yield


def _writers() -> dict:
    """Shot-relative output -> the stage that writes it."""
    return {rel: name for name, spec in STAGES.items() for rel in spec.outputs}


def _input_digests(paths, shot_dir: Path) -> dict:
    digests = {}
    for rel in paths:
        p = Path(rel)
        full = p if p.is_absolute() else shot_dir / p
        if not full.exists():
            writer = _writers().get(str(rel))
            fix = (f"run 'depthlight stage {writer} {shot_dir}' to write it again" if writer
                   else "run the earlier stages first (depthlight run ... --force)")
            raise ShotStateError(f"{rel} is missing in {shot_dir}; {fix}")
        if full.is_dir():
            digests[rel] = "dir"
            continue
        require_regular_file(full, "input")  # a FIFO or device would block the stage's reader
        digests[rel] = input_digest(full, rel)
    return digests


def _record_for(spec, params: ShotParams, shot_dir: Path) -> dict:
    """The record a stage would write now (its hash decides skipping)."""
    method = spec.method_of(params)
    if spec.methods is not None:
        method = spec.methods.get(method).name
    return make_record(spec.name, spec.version, method, spec.parameters(params, get_preset(params.quality)),
                       _input_digests(spec.inputs(params, shot_dir), shot_dir))


def _log_summary(summary: dict, log: Callable) -> None:
    state = "skipped (unchanged)" if summary["skipped"] else f"{summary['seconds']:.2f} s"
    log(f"[{summary['stage']:>9}] {state}")
    for note in summary["notes"]:
        log(f"            note: {note}")


def execute(stage_name: str, shot_dir: Path, params: ShotParams, log: Callable = logs.info, force: bool = False,
            force_overwrite: bool = False) -> dict:
    """Run one stage in ``shot_dir`` (already a working copy). Returns a
    summary ``{stage, skipped, seconds, outputs, notes}``.

    An output edited since its stage wrote it (its SHA-256 differs from the
    manifest's, :data:`~depthlight_usd.core.records.MANIFEST`) is kept: the
    stage is skipped with a note when nothing changed, and refused with
    :class:`ShotStateError` when it would be recomputed, unless
    ``force_overwrite``."""
    spec = STAGES[stage_name]
    preset = get_preset(params.quality)
    with native_stderr_silenced():  # the render's inputs come from USD's dependency walk, which warns on stderr
        record = _record_for(spec, params, shot_dir)
    previous = stored_record(shot_dir, spec)
    outputs_exist = all((shot_dir / rel).exists() for rel in spec.outputs)
    try:
        edited = edited_files(shot_dir, spec.outputs)
    except ShotStateError:
        if not force_overwrite:
            raise
        edited = []  # replaced as asked
        _rebuild_manifest(shot_dir, log)
    if not force and previous is not None and previous.get("hash") == record["hash"] and outputs_exist:
        _note_outputs(shot_dir, spec, stage_name, only_missing=True)
        for rel in edited:
            logs.warn(log, f"warning: {rel} was edited since the {stage_name} stage wrote it: kept (see "
                           f"'depthlight status')")
        return {"stage": stage_name, "skipped": True, "seconds": 0.0, "outputs": list(spec.outputs), "notes": []}
    blocking = [rel for rel in edited if rel not in spec.keeps_edits]
    if blocking and not force_overwrite:
        raise ShotStateError(f"{shot_dir / blocking[0]} was edited since the {stage_name} stage wrote it, and this run "
                             f"would replace it; nothing was written: keep the edit (leave the {stage_name} stage's "
                             f"parameters as they were) or pass --force-overwrite to replace it")
    kept = () if force_overwrite else tuple(rel for rel in edited if rel in spec.keeps_edits)
    for rel in spec.outputs:
        detach(shot_dir / rel)  # a hard link shared with the committed shot gets its own file first
    ctx = StageContext(shot_dir=shot_dir, params=params, preset=preset, spec=spec, record=record, log=log,
                       writers=_writers(), edited=kept)
    start = time.perf_counter()
    notes = spec.compute(ctx) or []
    seconds = time.perf_counter() - start
    _note_outputs(shot_dir, spec, stage_name, only_missing=False)
    return {"stage": stage_name, "skipped": False, "seconds": seconds, "outputs": list(spec.outputs), "notes": list(notes)}


def _rebuild_manifest(shot_dir: Path, log: Callable) -> None:
    """A damaged manifest, replaced (``--force-overwrite``) by every stage's
    outputs as they are now: later hand edits are caught again."""
    files = {rel: {"sha256": file_digest(shot_dir / rel), "stage": name}
             for name, spec in STAGES.items() for rel in spec.outputs if (shot_dir / rel).is_file()}
    write_manifest(shot_dir, files)
    log(f"note: the damaged manifest was written again from the shot's {len(files)} stage outputs as they are now "
        f"(edits made before this run count as the stages' own)")


def _note_outputs(shot_dir: Path, spec, stage_name: str, only_missing: bool) -> None:
    """Put the SHA-256 of ``spec``'s outputs in the manifest (``only_missing``:
    only those it lacks, for a skipped stage of a shot made before manifests)."""
    files = read_manifest(shot_dir)
    before = dict(files)
    for rel in spec.outputs:
        full = shot_dir / rel
        if full.is_file() and not (only_missing and rel in files):
            files[rel] = {"sha256": file_digest(full), "stage": stage_name}
        elif not full.exists():
            files.pop(rel, None)
    if files != before:
        write_manifest(shot_dir, files)


class _Transaction:
    """A work folder for ``out`` (:class:`~depthlight_usd.core.commit.WorkFolder`):
    ``copy`` for the estimation stages, ``link`` for render and comp (hard
    links: only what they add takes space); an interrupt removes it, and one
    during the swap waits for its end."""

    def __init__(self, out: Path, mode: str):
        self.out = out
        self.folder = WorkFolder(out, mode)
        self.work = self.folder.path

    def commit(self) -> None:
        with interrupts.critical():
            self.folder.commit()
            interrupts.set_work(self.folder.old, self.out, committed=True)
        self.folder.discard_old()
        interrupts.set_work(None, self.out, committed=True)

    def abort(self) -> None:
        self.folder.abort()


def _pipeline(order, params: ShotParams, out: Path, log: Callable, *, force_stages, mode: str = "copy",
              force_overwrite: bool = False) -> list:
    """Run ``order`` in a work folder of ``out`` and commit it; a run that
    changed nothing (every stage skipped, the manifest as it was) leaves
    ``out`` untouched. ``force_stages``: True (every stage recomputed),
    False, or the names of those recomputed whatever their records say."""
    txn = _Transaction(out, mode)
    try:
        manifest_before = read_manifest(txn.work)
        summaries = []
        for name in order:
            if name in RENDER_ORDER:
                _check_composes(txn.work)
            forced = force_stages if isinstance(force_stages, bool) else name in force_stages
            summary = execute(name, txn.work, params, log=log, force=forced, force_overwrite=force_overwrite)
            summaries.append(summary)
            _log_summary(summary, log)
            if name == "objects" and not summary["skipped"]:
                _check_objects(txn.work, params, log)
        changed = (not txn.folder.existed or any(not s["skipped"] for s in summaries)
                   or read_manifest(txn.work) != manifest_before)
        if changed:
            txn.commit()
        else:
            txn.abort()
        return summaries
    except BaseException:
        txn.abort()
        raise


def _check_composes(shot_dir: Path) -> None:
    """The render and the composite read the composed shot: a layer that
    fails (truncated, a missing file, a cycle) stops them in one line."""
    from pxr import UsdUtils

    problem = composition_problem(shot_dir / SHOT_LAYER)
    if problem:
        raise ShotStateError(f"{shot_dir / SHOT_LAYER} does not compose: {problem} (fix that file, or re-create it "
                             f"with 'depthlight run ... --force --force-overwrite')")
    with native_stderr_silenced():
        _layers, _assets, unresolved = UsdUtils.ComputeAllDependencies(str(shot_dir / SHOT_LAYER))
    if unresolved:
        raise ShotStateError(f"{unresolved[0]} is missing, and {shot_dir / SHOT_LAYER} needs it (restore it, or "
                             f"re-create it with 'depthlight run ... --force')")


def _check_objects(shot_dir: Path, params: ShotParams, log: Callable) -> None:
    """Each object's world bounds (the composed objects layer): a size beyond
    :data:`MIN_OBJECT_SIZE_M` .. :data:`MAX_OBJECT_SIZE_M` is an error; an
    object under the floor or covering no pixel of the photo a warning."""
    from pxr import Usd, UsdGeom

    with native_stderr_silenced():
        stage = Usd.Stage.Open(str(shot_dir / layout.OBJECTS_LAYER))
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    root = stage.GetPrimAtPath(layout.OBJECTS_PATH)
    specs = {o.name: o for o in params.objects}
    width_px, height_px = image_size(shot_dir / params.plate_relpath)
    for prim in (root.GetChildren() if root else []):
        box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
        spec = specs.get(prim.GetName())
        said = f"object {prim.GetName()}" + (f" ({Path(spec.path).name}, --scale {spec.scale:g})" if spec else "")
        if box.IsEmpty():
            raise InputFileError(f"{said} has no geometry with bounds; export it with its meshes")
        lo, hi = np.array(box.GetMin(), float), np.array(box.GetMax(), float)
        size_m = float((hi - lo).max())
        if not (MIN_OBJECT_SIZE_M <= size_m <= MAX_OBJECT_SIZE_M):
            at_one = f"; it is {size_m / spec.scale:.3g} m at --scale 1" if spec else ""
            raise InvalidParameterError(f"{said} is {size_m:.3g} m across, outside {MIN_OBJECT_SIZE_M:g} .. "
                                        f"{MAX_OBJECT_SIZE_M:g} m{at_one}: give the --scale that makes it its real "
                                        f"size in metres")
        if lo[1] < -FLOOR_SLACK_M:
            logs.warn(log, f"warning: {said} reaches {-lo[1]:.3g} m under the floor (lowest point y = "
                           f"{lo[1]:.3g} m); --at's y is where its base rests")
        pixels = _covered_pixels(lo, hi, camera_position_m(params.camera_height_m), params.fov_deg,
                                 params.tilt_deg, width_px, height_px)
        if pixels < 1.0:
            logs.warn(log, f"warning: {said} covers {pixels:.2g} pixels of the {width_px}x{height_px} photo "
                           f"(bounds {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()} m): it is out of "
                           f"view or too small to see; check --at and --scale")


def _covered_pixels(lo, hi, camera_m, fov_deg: float, tilt_deg: float, width_px: int, height_px: int) -> float:
    """Pixels of the photo the box ``lo .. hi`` (world, metres) covers, from
    its corners' projection clipped to the frame (an upper bound of the
    object's coverage; a box the camera is inside, or partly behind the
    camera, counts as the whole frame)."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    tilt = math.radians(tilt_deg)
    forward = np.array([0.0, math.sin(tilt), math.cos(tilt)])
    up = np.array([0.0, math.cos(tilt), -math.sin(tilt)])
    right = np.array([-1.0, 0.0, 0.0])  # +X is the camera's left
    rel = corners - np.asarray(camera_m, float)
    depth = rel @ forward
    if (depth <= 0).all():
        return 0.0
    if (depth <= 0).any():
        return float(width_px * height_px)
    half_w = math.tan(math.radians(fov_deg) / 2.0)
    half_h = half_w * height_px / width_px
    x_ndc = (rel @ right) / depth / half_w
    y_ndc = (rel @ up) / depth / half_h
    x0, x1 = max(x_ndc.min(), -1.0), min(x_ndc.max(), 1.0)
    y0, y1 = max(y_ndc.min(), -1.0), min(y_ndc.max(), 1.0)
    if x1 <= x0 or y1 <= y0:
        return 0.0
    return float((x1 - x0) / 2.0 * width_px * (y1 - y0) / 2.0 * height_px)


def run_shot(input_path, *, out, camera_height_m: float | None = None, fov_deg: float | None = None,
             tilt_deg: float | None = None, input_kind: str | None = None, quality: str | None = None, objects=(),
             methods=None, options=None, depth_file=None, config=None, force: bool = False, render: bool = False,
             comp: bool = False, log: Callable = logs.info, wait: bool = True, force_overwrite: bool = False,
             frames=None, camera_track=None, frame_step: int = 1, fps: float = 24.0, reference_frame=None) -> dict:
    """Run every stage from one photo or panorama to ``out/shot.usda``, then
    (``render`` / ``comp``) the Mitsuba render and the composite.

    A plate sequence: ``input_path`` a frame pattern (``plate.####.exr``),
    ``frames`` its range (``"1001-1096"``), ``camera_track`` its track
    (USD, ``.chan``, CSV); ``frame_step`` fuses every n-th frame into the
    panorama, ``fps`` is the shot's rate, ``reference_frame`` (default the
    first) the frame the still stages see (:func:`plate_sequence`,
    docs/sequences.md).

    Parameters mirror ``depthlight run`` (see ``depthlight run --help``);
    methods per stage go in ``methods={"depth": "onnx"}``, their options in
    ``options={"depth": {"model": "da2.onnx"}}``; render and comp options in
    ``options["render"]`` / ``options["comp"]``. ``config``: a TOML file of
    defaults (:mod:`depthlight_usd.core.config`); explicit arguments win.
    ``objects`` is a sequence of :class:`ObjectSpec`. ``wait``: wait for
    another writer of ``out`` (False: fail at once, ``--no-wait``);
    ``force_overwrite``: replace outputs edited by hand. Returns
    ``{"shot": path, "stages": [summaries]}``.
    """
    from depthlight_usd.core.config import Config, load_config, merge_options
    input_path, out, camera_height_m, fov_deg, tilt_deg, input_kind, quality, objects, methods, options, \
        depth_file, config, frames, camera_track, frame_step, fps, reference_frame, log = _api_arguments(
            input_path, out, camera_height_m, fov_deg, tilt_deg, input_kind, quality, objects, methods, options,
            depth_file, config, frames, camera_track, frame_step, fps, reference_frame, log)
    force, render, comp, wait, force_overwrite = (arguments.flag(v, n) for v, n in (
        (force, "force"), (render, "render"), (comp, "comp"), (wait, "wait"), (force_overwrite, "force_overwrite")))
    cfg = load_config(config) if config else Config()

    def pick(value, key, default):
        return value if value is not None else cfg.run.get(key, default)

    camera_height_m = pick(camera_height_m, "camera_height_m", None)
    if camera_height_m is None:
        raise InvalidParameterError("the camera height is needed: --camera-height METRES "
                                    "(or camera_height_m under [run] in the config)")
    fov_deg, tilt_deg = pick(fov_deg, "fov_deg", 90.0), pick(tilt_deg, "tilt_deg", 0.0)
    sequence = {}
    if frames is not None or camera_track is not None or is_pattern(input_path):
        input_path, sequence, fov_deg, tilt_deg = plate_sequence(
            input_path, frames, camera_track, step=frame_step, fps=float(fps), reference_frame=reference_frame,
            fov_deg=float(fov_deg))
    input_kind, quality = pick(input_kind, "input_kind", "auto"), pick(quality, "quality", DEFAULT_QUALITY)
    # a stage whose method is switched away from the config's drops the config's options for it
    switched = {k for k, v in (methods or {}).items() if cfg.methods.get(k, v) != v}
    methods = {**cfg.methods, **(methods or {})}
    options = merge_options({k: v for k, v in cfg.options.items() if k not in switched}, options)
    depth_file = depth_file or cfg.depth_file
    out, note = _resolve_out(out)
    if comp and not render and not (out / layout.AOVS).is_file():
        raise InvalidParameterError("--comp needs the render passes: add --render")
    if note:
        log(note)
    _check_output(out, force)
    if out.is_dir():
        check_shot_files(out)
    params = validate(
        ShotParams(
            input_path=str(input_path), camera_height_m=float(camera_height_m), fov_deg=float(fov_deg),
            tilt_deg=float(tilt_deg), input_kind=input_kind, quality=quality,
            objects=[o if isinstance(o, ObjectSpec) else ObjectSpec(**o) for o in objects],
            methods=dict(methods or {}), options={k: dict(v) for k, v in (options or {}).items()},
            depth_file=str(depth_file) if depth_file else None, sequence=sequence,
        )
    )
    _note_orientation(params, log)
    order = ORDER + (("render",) if render else ()) + (("comp",) if comp else ())
    with _user_errors(out, params.input_path), _shot_lock(out, log, wait):
        _check_output(out, force)  # again, under the lock: another run may have made it meanwhile
        params = _keep_recorded_options(params, out, render=render, comp=comp)
        summaries = _pipeline(order, params, out, log, force_stages=False, force_overwrite=force_overwrite)
    return {"shot": out / SHOT_LAYER, "stages": summaries}


def _api_arguments(input_path, out, camera_height_m, fov_deg, tilt_deg, input_kind, quality, objects, methods,
                   options, depth_file, config, frames, camera_track, frame_step, fps, reference_frame, log) -> tuple:
    """:func:`run_shot`'s keywords type-checked (:mod:`depthlight_usd.core.arguments`), in order."""
    a = arguments
    return (a.path(input_path, "input_path", "an image file or a frame pattern"),
            a.path(out, "out", "a folder for the shot"),
            a.optional_number(camera_height_m, "camera_height_m", "a number of metres"),
            a.optional_number(fov_deg, "fov_deg", "a number of degrees"),
            a.optional_number(tilt_deg, "tilt_deg", "a number of degrees"),
            a.text(input_kind, "input_kind", "auto, photo, pano-ldr or pano-hdr"),
            a.text(quality, "quality", "draft, preview or final"),
            a.objects(objects), a.methods(methods), a.stage_options(options),
            a.optional_path(depth_file, "depth_file", "a depth image"),
            a.optional_path(config, "config", "a TOML file"),
            a.text(frames, "frames", 'a frame range such as "1001-1096"'),
            a.optional_path(camera_track, "camera_track", "a camera track file (USD, .chan, CSV)"),
            a.whole(frame_step, "frame_step"), a.number(fps, "fps", "frames per second"),
            None if reference_frame is None else a.whole(reference_frame, "reference_frame", "a frame number"),
            a.log_callable(log, logs.info))


def _note_orientation(params: ShotParams, log: Callable) -> None:
    """Say when a photo's EXIF orientation turns it (a portrait phone photo
    is stored sideways): it is used as viewers show it, and ``--fov`` is
    the field of view across its width as shown."""
    if params.input_kind != "photo":
        return
    orientation = image_orientation(params.input_path)
    if orientation != 1:
        width, height = image_size(params.input_path)
        log(f"note: {params.input_path} has EXIF orientation {orientation}: used as viewers show it, "
            f"{width}x{height}; --fov {params.fov_deg:g} is its field of view across those {width} pixels")


def _keep_recorded_options(params: ShotParams, out: Path, *, render: bool, comp: bool) -> ShotParams:
    """A re-run that does not render (or composite) keeps the shot's recorded
    render (comp) options, so its records, and the next ``depthlight
    render``'s skipping, stay as they were."""
    if not (out / SHOT_LAYER).is_file():
        return params
    recorded = load_params(out, required=False)
    if recorded is None:
        return params
    options = {k: dict(v) for k, v in params.options.items()}
    for stage, asked in (("render", render), ("comp", comp)):
        if not asked and stage not in options and stage in recorded.options:
            options[stage] = dict(recorded.options[stage])
    return replace(params, options=options)


def load_params(shot_dir: Path, required: bool = True) -> ShotParams | None:
    """The parameters recorded in ``shot_dir/shot.usda``; None when it has
    none and ``required`` is false (a shot another tool wrote)."""
    shot = Path(shot_dir) / SHOT_LAYER
    if not shot.is_file():
        raise ShotStateError(f"{shot_dir} is not a DepthLight shot (no {SHOT_LAYER}); create it with 'depthlight run'")
    data = open_shot_layer(shot).customLayerData.get("depthlight", {})
    if "shotParams" not in data:
        if not required:
            return None
        raise ShotStateError(f"{shot} carries no DepthLight parameters; re-create the shot with 'depthlight run'")
    return ShotParams.from_json(data["shotParams"])


def run_stage(stage_name: str, shot_dir, *, method: str | None = None, options: dict | None = None,
              log: Callable = logs.info, force: bool = True, wait: bool = True, force_overwrite: bool = False,
              **param_overrides) -> dict:
    """Re-run one stage of an existing shot (always recomputed), e.g. from a
    pipeline hook: ``run_stage("depth", "shots/x", method="room-prior")``.

    The shot's recorded parameters are used, with ``method``, ``options`` and
    any ShotParams field overridden; ``shot.usda`` records the change.
    ``force=False`` skips the stage when its record shows nothing changed
    (``depthlight render`` / ``comp`` do that: renders are expensive). Stages
    downstream are not re-run: the summary lists those now out of date.
    ``wait`` and ``force_overwrite`` as for :func:`run_shot`.

    ``render`` and ``comp`` also run on a shot that another tool wrote (its
    ``shot.usda`` following docs/usd.md, with no DepthLight parameters):
    everything then comes from the composed stage, and ``shot.usda`` is left
    as it is. They work on hard links to the shot's files (only what they
    write takes disk space).
    """
    if not isinstance(stage_name, str) or stage_name not in STAGES:
        raise InvalidParameterError(f"unknown stage {stage_name!r}; stages: {', '.join(ORDER + RENDER_ORDER)}")
    shot_dir = arguments.path(shot_dir, "shot_dir", "a shot folder")
    method = arguments.text(method, "method", "a method name")
    options = arguments.plain(arguments.mapping(options, "options", f"{stage_name} option -> value"))
    force, wait, force_overwrite = (arguments.flag(v, n) for v, n in (
        (force, "force"), (wait, "wait"), (force_overwrite, "force_overwrite")))
    log = arguments.log_callable(log, logs.info)
    param_overrides = _checked_overrides(param_overrides)
    shot_dir, note = _resolve_out(shot_dir)
    if note:
        log(note)
    check_shot_files(shot_dir)
    if needs_recovery(shot_dir):
        with _user_errors(shot_dir), _shot_lock(shot_dir, log, wait):
            pass  # an interrupted commit left the shot in the journal's hands: finish it first
    load_params(shot_dir, required=False)  # a shot at all (else one line) before taking its lock
    with _user_errors(shot_dir), _shot_lock(shot_dir, log, wait):
        return _run_stage_locked(stage_name, shot_dir, method, options, log, force, force_overwrite,
                                 param_overrides)


#: the ShotParams fields ``run_stage`` takes as keyword overrides, and their checks
#: (``methods``/``options`` are its own keywords; ``source`` and ``sequence`` belong to the shot)
OVERRIDES = {
    "input_path": lambda v: arguments.path(v, "input_path", "an image file"),
    "camera_height_m": lambda v: arguments.number(v, "camera_height_m", "a number of metres"),
    "fov_deg": lambda v: arguments.number(v, "fov_deg", "a number of degrees"),
    "tilt_deg": lambda v: arguments.number(v, "tilt_deg", "a number of degrees"),
    "input_kind": lambda v: arguments.text(v, "input_kind", "auto, photo, pano-ldr or pano-hdr") or "auto",
    "quality": lambda v: arguments.text(v, "quality", "draft, preview or final") or DEFAULT_QUALITY,
    "objects": arguments.objects,
    "depth_file": lambda v: arguments.optional_path(v, "depth_file", "a depth image"),
}


def _checked_overrides(overrides: dict) -> dict:
    """``run_stage``'s ``**param_overrides``, each known and type-checked."""
    for name in overrides:
        if name in ("methods", "options"):
            raise InvalidParameterError(f"run_stage takes one stage's method=... and options={{...}}, not {name}=")
        if name not in OVERRIDES:
            raise InvalidParameterError(f"run_stage cannot override {name!r}; it takes {', '.join(OVERRIDES)} "
                                        f"(and method=, options=)")
    return {name: OVERRIDES[name](value) for name, value in overrides.items()}


def _run_stage_locked(stage_name, shot_dir, method, options, log, force, force_overwrite, param_overrides) -> dict:
    if stage_name in RENDER_ORDER and load_params(shot_dir, required=False) is None:
        return _run_foreign(stage_name, shot_dir, options or {}, log, force, force_overwrite)
    params = load_params(shot_dir)
    methods = dict(params.methods)
    if method is not None:
        if STAGES[stage_name].methods is None:
            raise InvalidParameterError(f"stage {stage_name!r} has no methods to choose")
        methods[stage_name] = method
    merged = {k: dict(v) for k, v in params.options.items()}
    if method is not None and merged.get(stage_name):
        # options recorded for the old method that the new one does not take go (said), not block the switch
        accepted = STAGES[stage_name].option_types(replace(params, methods=methods))
        dropped = sorted(k for k in merged[stage_name] if k not in accepted and k not in (options or {}))
        for key in dropped:
            del merged[stage_name][key]
        if dropped:
            log(f"note: {', '.join(f'{stage_name}.{k}' for k in dropped)} dropped: method {method!r} does not take "
                f"{'it' if len(dropped) == 1 else 'them'}")
    if options:
        merged.setdefault(stage_name, {}).update(options)
    params = replace(params, methods=methods, options=merged, **param_overrides)
    if stage_name in RENDER_ORDER and not param_overrides:
        check_stage_options(params)  # the render reads the USD: the original input may be gone
    else:
        params = validate(params)
    # the shot stage records the parameters in shot.usda: after the stage whose layer it composes, before a
    # render or comp, which then read what it wrote (a hand edit it keeps, or drops under --force-overwrite)
    order = [stage_name] if stage_name == "shot" else ["shot", stage_name] if stage_name in RENDER_ORDER else \
        [stage_name, "shot"]
    # only the stage asked for is forced: the shot stage runs when its record changed (a forced one would
    # rewrite a shot.usda edited by hand, and refuse to, for a render of that very edit)
    txn_summaries = _pipeline(order, params, shot_dir, log, force_stages={stage_name} if force else False,
                              force_overwrite=force_overwrite,
                              mode="link" if stage_name in RENDER_ORDER else "copy")
    stale = []
    with_shot = {s["stage"] for s in txn_summaries}
    full = ORDER + RENDER_ORDER
    for name in full[full.index(stage_name) + 1:]:
        if name in with_shot:
            continue
        spec = STAGES[name]
        previous = stored_record(shot_dir, spec)
        if name in RENDER_ORDER and previous is None:
            continue  # never rendered / composited: nothing out of date
        try:
            record = _record_for(spec, params, shot_dir)
        except ShotStateError:
            stale.append(name)
            continue
        if previous is None or previous.get("hash") != record["hash"]:
            stale.append(name)
    return {"shot": shot_dir / SHOT_LAYER, "stages": txn_summaries, "stale": stale}


def _run_foreign(stage_name: str, shot_dir: Path, options: dict, log: Callable, force: bool,
                 force_overwrite: bool) -> dict:
    """Render or composite a shot written by another tool: no recorded
    parameters, so the quality is the shot's ``/Render/Settings``
    ``depthlight:quality`` (else the default preset)."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(shot_dir / SHOT_LAYER))
    quality = DEFAULT_QUALITY
    settings = layer.GetPrimAtPath(layout.RENDER_SETTINGS_PATH) if layer else None
    if settings and "depthlight:quality" in settings.attributes:
        quality = str(settings.attributes["depthlight:quality"].default or DEFAULT_QUALITY)
    params = ShotParams(input_path="", camera_height_m=1.0, quality=quality, options={stage_name: dict(options)})
    check_stage_options(params)
    summaries = _pipeline([stage_name], params, shot_dir, log, force_stages=force, mode="link",
                          force_overwrite=force_overwrite)
    return {"shot": shot_dir / SHOT_LAYER, "stages": summaries, "stale": []}


def shot_status(shot_dir) -> dict:
    """What is out of date, edited or missing in a shot, by stage:
    ``{"shot": path, "stages": [{"stage", "state", "files"}]}`` with
    ``state`` one of ``ok``, ``stale`` (its inputs or parameters changed
    since it ran: ``files`` the inputs that changed), ``edited`` (``files``
    changed since the stage wrote them), ``missing`` (outputs gone),
    ``not run`` (render / comp never ran). Reads only; takes no lock."""
    shot_dir, _note = _resolve_out(shot_dir)
    check_shot_files(shot_dir)
    params = load_params(shot_dir, required=False)
    rows = []
    for name in ORDER + RENDER_ORDER:
        spec = STAGES[name]
        if params is None and name not in RENDER_ORDER:
            continue
        missing = [rel for rel in spec.outputs if not (shot_dir / rel).exists()]
        previous = stored_record(shot_dir, spec)
        if name in RENDER_ORDER and previous is None and len(missing) == len(spec.outputs):
            rows.append({"stage": name, "state": "not run", "files": []})
            continue
        edited = edited_files(shot_dir, spec.outputs)
        if missing:
            rows.append({"stage": name, "state": "missing", "files": missing})
            continue
        if edited:
            rows.append({"stage": name, "state": "edited", "files": edited})
            continue
        run_params = params or ShotParams(input_path="", camera_height_m=1.0,
                                          options={name: dict((previous or {}).get("params", {}).get("options", {}))})
        try:
            record = _record_for(spec, run_params, shot_dir)
        except DepthLightError as exc:
            rows.append({"stage": name, "state": "stale", "files": [str(exc)]})
            continue
        if previous is None or previous.get("hash") != record["hash"]:
            was = (previous or {}).get("inputs", {})
            changed = sorted(rel for rel, digest in record["inputs"].items() if was.get(rel) != digest)
            rows.append({"stage": name, "state": "stale", "files": changed or ["parameters"]})
            continue
        rows.append({"stage": name, "state": "ok", "files": []})
    return {"shot": shot_dir / SHOT_LAYER, "stages": rows}
