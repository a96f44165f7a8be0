"""``depthlight batch --export-opencue job.xml``: the batch as an OpenCue job spec.

The spec follows OpenCue's job specification DTD, ``cjsl-1.14.dtd``
(``<spec>`` with ``show``, ``shot``, ``user``, then ``job`` elements whose
``layers`` hold ``layer`` elements of ``cmd``, ``range``, ``chunk``, ...;
``<depends>`` after the jobs). Per shot one job with:

``SHOT_estimate`` (type ``Util``, range ``1``)
    ``depthlight run`` with the shot's arguments and ``--force`` (stages
    whose records match are skipped, so a retried frame is cheap); a still
    also renders and composites here (``--render --comp``).
``SHOT_frames`` (type ``Render``, the shot's frame range, ``chunk`` frames per task)
    ``depthlight render OUT --frames #FRAME_START#-#FRAME_END# --no-shot-lock``:
    RQD substitutes the chunk's first and last frame. A ``LAYER_ON_LAYER``
    dependency orders it after the estimation layer, and its chunks write
    disjoint frames (each renamed into place whole), which is why it does
    not take the shot's lock.

Commands are written as a shell would split them (:func:`shlex.join`) so a
wrangler can read, copy and run them. No Cuebot is reachable from where
this is developed: the spec is tested by parsing what this module writes
(structure, element order, the commands through ``depthlight``'s own
parser), not by a submission (docs/sequences.md).
"""

from __future__ import annotations

import getpass
import json
import re
import shlex
import xml.etree.ElementTree as ET
from pathlib import Path

from depthlight_usd.farm.batch import DEFAULT_CHUNK, Batch, ShotJob

DTD_VERSION = "1.14"
DOCTYPE = (f'<!DOCTYPE spec PUBLIC "SPI Cue Specification Language" '
           f'"http://localhost:8080/spcue/dtd/cjsl-{DTD_VERSION}.dtd">')
#: render options -> the ``depthlight render`` flag that sets them
RENDER_FLAGS = {"quality": "--quality", "spp": "--spp", "max_depth": "--max-depth", "width_px": "--width",
                "variant": "--variant", "sampling": "--sampling", "sampler": "--sampler", "light": "--light",
                "seed": "--seed"}
#: run_shot keywords -> the ``depthlight run`` flag that sets them
RUN_FLAGS = {"frames": "--frames", "camera_track": "--camera", "frame_step": "--frame-step", "fps": "--fps",
             "reference_frame": "--reference-frame", "camera_height_m": "--camera-height", "fov_deg": "--fov",
             "tilt_deg": "--tilt", "quality": "--quality", "config": "--config"}


def nmtoken(text: str) -> str:
    """``text`` as an XML NMTOKEN (letters, digits, ``. - _ :``), as the DTD
    requires of job and layer names."""
    return re.sub(r"[^A-Za-z0-9._:-]", "_", text) or "_"


def render_arguments(render: dict, comp: dict) -> list:
    """``depthlight render`` flags for the batch's ``[render]`` / ``[comp]`` options."""
    args = []
    for key, value in render.items():
        if key == "crop":
            args += [] if value else ["--full-frame"]
        else:
            args += [RENDER_FLAGS[key], str(value)]
    if comp.get("bleeding"):
        args.append("--bleeding")
    return args


def run_command(job: ShotJob, batch: Batch) -> list:
    """The estimation layer's command as an argument list."""
    args = ["depthlight", "run", job.input, "--out", str(job.out), "--force"]
    for key, flag in RUN_FLAGS.items():
        if key in job.run and job.run[key] is not None:
            args += [flag, str(job.run[key])]
    for obj in job.run.get("objects", []):
        args += ["--object", obj.path, "--at", ",".join(f"{x:g}" for x in obj.at_m), "--scale", f"{obj.scale:g}"]
        if obj.rotate_y_deg:
            args += ["--rotate-y", f"{obj.rotate_y_deg:g}"]
    for stage, method in job.run.get("methods", {}).items():
        args += [f"--{stage}-method", method]
    for stage, options in job.run.get("options", {}).items():
        for key, value in options.items():
            args += ["--set", f"{stage}.{key}={json.dumps(value)}"]
    if job.frames is None:
        args += ["--render", "--comp", *render_arguments(batch.render, batch.comp)]
    return args


def frames_command(job: ShotJob, batch: Batch) -> list:
    """The frame layer's command (RQD fills in ``#FRAME_START#`` / ``#FRAME_END#``)."""
    return ["depthlight", "render", str(job.out), "--frames", "#FRAME_START#-#FRAME_END#", "--no-shot-lock",
            *render_arguments(batch.render, batch.comp)]


def job_spec(batch: Batch, *, show: str = "depthlight", user: str | None = None, chunk: int = DEFAULT_CHUNK,
             max_retries: int = 3) -> str:
    """The spec's XML text (module docstring)."""
    spec = ET.Element("spec")
    ET.SubElement(spec, "show").text = nmtoken(show)
    ET.SubElement(spec, "shot").text = nmtoken(Path(batch.source).stem or "batch")
    ET.SubElement(spec, "user").text = nmtoken(user or getpass.getuser())
    depends = []
    for job in batch.jobs:
        job_name = nmtoken(f"depthlight-{job.name}")
        element = ET.SubElement(spec, "job", name=job_name)
        ET.SubElement(element, "maxretries").text = str(int(max_retries))
        layers = ET.SubElement(element, "layers")
        estimate = nmtoken(f"{job.name}_estimate")
        _layer(layers, estimate, "Util", shlex.join(run_command(job, batch)), "1", 1)
        if job.frames is not None:
            frames = nmtoken(f"{job.name}_frames")
            _layer(layers, frames, "Render", shlex.join(frames_command(job, batch)),
                   f"{job.frames[0]}-{job.frames[1]}", chunk)
            depends.append((job_name, frames, estimate))
    if depends:
        element = ET.SubElement(spec, "depends")
        for job_name, layer, on_layer in depends:
            depend = ET.SubElement(element, "depend", type="LAYER_ON_LAYER", anyframe="False")
            for tag, text in (("depjob", job_name), ("deplayer", layer), ("onjob", job_name), ("onlayer", on_layer)):
                ET.SubElement(depend, tag).text = text
    ET.indent(spec)
    return f'<?xml version="1.0"?>\n{DOCTYPE}\n{ET.tostring(spec, encoding="unicode")}\n'


def _layer(layers, name: str, kind: str, cmd: str, frame_range: str, chunk: int) -> None:
    layer = ET.SubElement(layers, "layer", name=name, type=kind)
    ET.SubElement(layer, "cmd").text = cmd
    ET.SubElement(layer, "range").text = frame_range
    ET.SubElement(layer, "chunk").text = str(int(chunk))


def write_job(batch: Batch, path, force: bool = False, **kwargs) -> Path:
    """Write :func:`job_spec` to ``path`` (beside it, then renamed: never
    half written); an existing file is replaced only with ``force``, a
    folder that does not exist is not made."""
    from depthlight_usd.core.commit import check_output_file

    path = Path(path).expanduser()
    check_output_file(path, force=force)
    part = path.with_name(f".{path.name}.part")
    part.write_text(job_spec(batch, **kwargs))
    part.replace(path)
    return path
