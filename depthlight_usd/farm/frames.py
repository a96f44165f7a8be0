"""One frame of a plate sequence: its render and its composite, each with a
record so a frame already there is skipped.

A frame's render record holds the render options, the quality, the frame
number and the digests of every file the composed shot reads (the shot's
layers, textures and assets: :func:`~depthlight_usd.usd.scene.shot_dependencies`)
except the plate frames, which the render does not read; its comp record the
digests of that frame's AOVs and plate. A frame is *done* when both records
in the headers of ``render/aovs.####.exr`` and ``comp/comp.####.exr`` match
what they would be now. Frames are written to hidden temporary names and
renamed (:func:`depthlight_usd.core.image_io.write_exr`), so a killed
worker leaves no half-written frame, only a ``.NAME.partPID.exr`` that
:func:`sweep_partial` removes.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

from depthlight_usd.comp.stage import comp_frame
from depthlight_usd.core import image_io, layout, logs
from depthlight_usd.core.records import file_digest, make_record
from depthlight_usd.core.stderr import native_stderr_silenced
from depthlight_usd.pipeline import check_stage_options, load_params
from depthlight_usd.render.stage import render_frame
from depthlight_usd.sequence.frames import frame_path
from depthlight_usd.usd.layers import input_digest
from depthlight_usd.usd.scene import shot_dependencies

#: bumped when a frame's render or comp changes what it writes
FRAME_VERSION = 1


def frame_params(shot_dir, render_options: dict | None = None, comp_options: dict | None = None):
    """The shot's recorded parameters with these render / comp options, checked."""
    params = load_params(Path(shot_dir))
    if not params.sequence:
        from depthlight_usd.errors import ShotStateError

        raise ShotStateError(f"{shot_dir} is a still, not a plate sequence; render it with 'depthlight render' "
                             f"(no --frames), or make a sequence shot with 'depthlight run plate.####.exr "
                             f"--frames A-B --camera track.usda'")
    options = {k: dict(v) for k, v in params.options.items()}
    if render_options is not None:
        options["render"] = dict(render_options)
    if comp_options is not None:
        options["comp"] = dict(comp_options)
    params = replace(params, options=options)
    check_stage_options(params)
    return params


def render_inputs(shot_dir, params) -> dict:
    """Digests of what every frame's render reads (module docstring); once per shot."""
    shot_dir = Path(shot_dir)
    plates = {str(frame_path(params.sequence["pattern"], f).resolve()) for f in params.frames}
    with native_stderr_silenced():
        files = shot_dependencies(shot_dir / layout.SHOT, shot_dir, with_root=True)
    digests = {}
    for rel in files:
        full = Path(rel) if Path(rel).is_absolute() else shot_dir / rel
        if str(full.resolve()) in plates or full.is_dir() or not full.exists():
            continue
        digests[rel] = input_digest(full, rel)  # a FIFO or device: one line (the render would block reading it)
    return digests


def render_record(params, frame: int, inputs: dict) -> dict:
    return make_record("render-frame", FRAME_VERSION, None,
                       {"frame": int(frame), "options": params.stage_options("render"), "quality": params.quality},
                       inputs)


def comp_record(shot_dir, params, frame: int) -> dict:
    aovs = layout.frame_relpath(layout.AOVS_FRAMES, frame)
    plate = str(frame_path(params.sequence["pattern"], frame))
    return make_record("comp-frame", FRAME_VERSION, None,
                       {"frame": int(frame), "options": params.stage_options("comp")},
                       {aovs: file_digest(Path(shot_dir) / aovs), plate: file_digest(plate)})


def _matches(path: Path, record: dict) -> bool:
    stored = image_io.read_record(path)
    return stored is not None and stored.get("hash") == record["hash"]


def rendered(shot_dir, params, frame: int, inputs: dict) -> bool:
    return _matches(Path(shot_dir) / layout.frame_relpath(layout.AOVS_FRAMES, frame),
                    render_record(params, frame, inputs))


def frame_done(shot_dir, params, frame: int, inputs: dict) -> bool:
    """Both the frame's AOVs and its composite are there and up to date."""
    if not rendered(shot_dir, params, frame, inputs):
        return False
    return _matches(Path(shot_dir) / layout.frame_relpath(layout.COMP_FRAMES, frame),
                    comp_record(shot_dir, params, frame))


def run_frames(shot_dir, frames, render_options: dict, comp_options: dict, inputs: dict, force: bool = False,
               log=logs.LOGGER.debug) -> list:
    """Render and composite ``frames`` (skipping what is done, unless
    ``force``): one dict per frame ``{frame, rendered, composited, seconds,
    pid}``. The task a farm worker runs."""
    params = frame_params(shot_dir, render_options, comp_options)
    out = []
    for frame in frames:
        start = time.perf_counter()
        did_render = force or not rendered(shot_dir, params, frame, inputs)
        if did_render:
            render_frame(shot_dir, params, frame, render_record(params, frame, inputs), log)
        record = comp_record(shot_dir, params, frame)
        comp_path = Path(shot_dir) / layout.frame_relpath(layout.COMP_FRAMES, frame)
        did_comp = did_render or not _matches(comp_path, record)
        if did_comp:
            comp_frame(shot_dir, params, frame, record)
        out.append({"frame": int(frame), "rendered": did_render, "composited": did_comp,
                    "seconds": time.perf_counter() - start, "pid": os.getpid()})
    return out


def sweep_partial(shot_dir) -> list:
    """Remove the hidden temporary frame files a killed worker left in
    ``render/`` and ``comp/`` (``.NAME.partPID.EXT``); call it only while no
    worker writes this shot. Returns what was removed."""
    removed = []
    for folder in ("render", "comp"):
        for path in sorted((Path(shot_dir) / folder).glob(".*.part*")):
            path.unlink(missing_ok=True)
            removed.append(str(path))
    return removed


def write_sequence_script(shot_dir, params) -> Path:
    """``comp/comp_sequence.nk`` for the frame range, at the frames' render
    resolution (the first frame's AOVs), written to a temporary name and renamed."""
    from depthlight_usd.comp.nuke import write_sequence_script as nuke_sequence

    seq = params.sequence
    first_aovs = Path(shot_dir) / layout.frame_relpath(layout.AOVS_FRAMES, seq["first"])
    width, height = image_io.image_size(first_aovs)
    target = Path(shot_dir) / layout.NUKE_SEQUENCE
    tmp = target.with_name(f".{target.name}.part{os.getpid()}")
    nuke_sequence(tmp, width, height, seq["first"], seq["last"],
                  bleeding=bool(params.stage_options("comp").get("bleeding", False)))
    os.replace(tmp, target)
    return target
