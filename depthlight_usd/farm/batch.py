"""``depthlight batch``: many shots, and the frames of each, as tasks.

Per shot, the estimation stages run once (one task: :func:`estimate`, the
pipeline's ``run_shot`` with ``force``, so stages whose records match are
skipped); then the frames that are not done
(:func:`~depthlight_usd.farm.frames.frame_done`) go out in chunks of
``chunk`` frames (:func:`~depthlight_usd.farm.frames.run_frames`). While a
shot's frames run, this process holds the shot's lock
(:class:`~depthlight_usd.core.lock.ShotLock`): no other ``depthlight``
command writes the shot meanwhile, and each frame file is renamed into
place whole. When the shot's last chunk is in, the temporary files of
killed workers are swept and ``comp/comp_sequence.nk`` is written.

Executors: serial (in this process, the same tasks in the same order) or
Dask distributed (``distributed.LocalCluster`` by default, or a studio's
scheduler at ``tcp://host:8786``). A worker that dies mid-task has its
tasks re-run elsewhere by the scheduler; frames it finished are skipped,
the one it was writing was never renamed into place.

Batch files are TOML (docs/sequences.md): an optional ``[defaults]`` table
(any key of a shot), ``[render]`` and ``[comp]`` option tables, and one
``[[shot]]`` table per shot with ``input``, ``out``, ``camera_height_m`` and,
for a plate sequence, ``frames`` and ``camera``; paths are relative to the
batch file's folder.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from depthlight_usd.core import logs
from depthlight_usd.core.commit import recover
from depthlight_usd.core.lock import ShotLock
from depthlight_usd.core.progress import format_seconds
from depthlight_usd.errors import InputFileError, InvalidParameterError
from depthlight_usd.farm import frames as frame_tasks
from depthlight_usd.pipeline import ObjectSpec, run_shot
from depthlight_usd.sequence.frames import parse_frame_range

#: frames per task unless told
DEFAULT_CHUNK = 4
#: keys of a ``[[shot]]`` table -> run_shot's keyword (None: handled apart)
SHOT_KEYS = {"name": None, "input": None, "out": None, "objects": None, "frames": "frames", "camera": "camera_track",
             "frame_step": "frame_step", "fps": "fps", "reference_frame": "reference_frame",
             "camera_height_m": "camera_height_m", "fov_deg": "fov_deg", "tilt_deg": "tilt_deg",
             "quality": "quality", "methods": "methods", "options": "options", "config": "config"}

#: each key's TOML type (a batch file's value of another type is refused, naming the key)
SHOT_KEY_TYPES = {"name": str, "input": str, "out": str, "objects": list, "frames": str, "camera": str,
                  "frame_step": int, "fps": (int, float), "reference_frame": int, "camera_height_m": (int, float),
                  "fov_deg": (int, float), "tilt_deg": (int, float), "quality": str, "methods": dict,
                  "options": dict, "config": str}
_TYPE_WORDS = {str: 'a string ("...")', list: "a list", int: "a whole number", dict: "a table",
               (int, float): "a number"}


@dataclass
class ShotJob:
    """One shot of a batch: ``run`` holds run_shot's keywords."""

    name: str
    input: str
    out: Path
    run: dict = field(default_factory=dict)
    frames: tuple | None = None  # (first, last) of a plate sequence
    #: run the estimation stages first (False: the shot exists, only its frames are asked for)
    estimate: bool = True
    #: hold the shot's lock while its frames run (False: an OpenCue frame layer, ordered after the estimation
    #: by the job's dependency, whose chunks write disjoint frames)
    lock: bool = True
    #: render and composite the frames even when their records match (``depthlight render --frames --force``)
    force: bool = False

    @property
    def n_frames(self) -> int:
        return 0 if self.frames is None else self.frames[1] - self.frames[0] + 1


@dataclass
class Batch:
    jobs: list
    render: dict = field(default_factory=dict)
    comp: dict = field(default_factory=dict)
    source: str = ""


def _path(base: Path, value) -> str:
    path = Path(str(value)).expanduser()
    return str(path if path.is_absolute() else (base / path))


#: the keys of an object table in a batch file, and what each must be
OBJECT_KEYS = {"path": "a file path", "at": "[x, y, z] in metres", "scale": "a positive number",
               "rotate_y": "degrees", "floating": "true or false"}


def _number(value) -> bool:
    """A finite int or float (TOML's booleans are Python ints: not a number here)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _object_spec(table, base: Path, where: str) -> ObjectSpec:
    """One ``objects`` entry of a shot as an :class:`ObjectSpec`; each key checked, so a wrong value
    is one line naming it (``where``) and what it must be."""
    if not isinstance(table, dict):
        raise InputFileError(f"{where}: must be a table such as {{ path = \"bunny.ply\", at = [0, 0, 2] }}, "
                             f"got {table!r}")
    unknown = set(table) - set(OBJECT_KEYS)
    if unknown:
        raise InputFileError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(OBJECT_KEYS)}")
    at, scale, rotate = table.get("at", [0.0, 0.0, 2.0]), table.get("scale", 1.0), table.get("rotate_y", 0.0)
    floating = table.get("floating", False)
    checks = (("path", isinstance(table.get("path"), str) and table["path"] != ""),
              ("at", isinstance(at, list) and len(at) == 3 and all(_number(x) for x in at)),
              ("scale", _number(scale) and scale > 0), ("rotate_y", _number(rotate)),
              ("floating", isinstance(floating, bool)))
    for key, ok in checks:
        if not ok:
            got = "nothing" if key not in table else repr(table[key])
            raise InputFileError(f"{where}: {key} must be {OBJECT_KEYS[key]}, got {got}")
    return ObjectSpec(_path(base, table["path"]), tuple(float(x) for x in at), float(scale), float(rotate),
                      floating=floating)


def load_batch(path) -> Batch:
    """A batch file (module docstring); one line naming the problem otherwise."""
    import tomllib

    path = Path(path).expanduser()
    if not path.is_file():
        raise InputFileError(f"batch file not found: {path} (give a TOML file with [[shot]] tables)")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputFileError(f"batch file {path} is not valid TOML: {' '.join(str(exc).split())}") from None
    unknown = set(data) - {"defaults", "render", "comp", "shot"}
    if unknown:
        raise InputFileError(f"batch file {path}: unknown table(s) {', '.join(sorted(unknown))}; known: defaults, "
                             f"render, comp, shot")
    shots = data.get("shot", [])
    if not isinstance(shots, list) or not shots:
        raise InputFileError(f"batch file {path} has no [[shot]] table; add one per shot (input, out, "
                             f"camera_height_m, and frames + camera for a sequence)")
    base, defaults = path.parent, dict(data.get("defaults", {}))
    jobs = []
    for index, table in enumerate(shots, start=1):
        entry = {**defaults, **table}
        unknown = set(entry) - set(SHOT_KEYS)
        if unknown:
            raise InputFileError(f"batch file {path}, shot {index}: unknown key(s) {', '.join(sorted(unknown))}; "
                                 f"known: {', '.join(SHOT_KEYS)}")
        for key in ("input", "out"):
            if key not in entry:
                raise InputFileError(f"batch file {path}, shot {index}: missing {key} = \"...\"")
        for key, value in entry.items():
            expected = SHOT_KEY_TYPES[key]
            if isinstance(value, bool) or not isinstance(value, expected):
                example = ' (e.g. frames = "1001-1096")' if key == "frames" else ""
                raise InputFileError(f"batch file {path}, shot {index}: {key} must be {_TYPE_WORDS[expected]}, got "
                                     f"{value!r}{example}")
        run = {SHOT_KEYS[k]: v for k, v in entry.items() if SHOT_KEYS[k] is not None}
        if "camera_track" in run:
            run["camera_track"] = _path(base, run["camera_track"])
        if "config" in run:
            run["config"] = _path(base, run["config"])
        objects = entry.get("objects", [])
        if not isinstance(objects, list):
            raise InputFileError(f"batch file {path}, shot {index}: objects must be a list of tables, e.g. "
                                 f"objects = [{{ path = \"bunny.ply\", at = [0, 0, 2] }}]")
        run["objects"] = [_object_spec(o, base, f"batch file {path}, shot {index}, object {k}")
                          for k, o in enumerate(objects, start=1)]
        frames = None
        if "frames" in run:
            frame_range = parse_frame_range(str(run["frames"]))
            frames = (frame_range.first, frame_range.last)
        out = Path(_path(base, entry["out"]))
        jobs.append(ShotJob(str(entry.get("name", out.name)), _path(base, entry["input"]), out, run, frames))
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise InputFileError(f"batch file {path}: two shots share a name; give each shot its own name = \"...\"")
    return Batch(jobs, dict(data.get("render", {})), dict(data.get("comp", {})), str(path))


def estimate(job: ShotJob, render: dict, comp: dict) -> dict:
    """The estimation stages of one shot (a task); a still also renders and
    composites here. Returns ``{"shot", "ran"}``: the stages that ran."""
    options = {k: dict(v) for k, v in job.run.get("options", {}).items()}
    still = job.frames is None
    if still:
        options["render"], options["comp"] = dict(render), dict(comp)
    result = run_shot(job.input, out=job.out, force=True, log=logs.LOGGER.debug, render=still, comp=still,
                      **{**job.run, "options": options})
    return {"shot": str(result["shot"]), "ran": [s["stage"] for s in result["stages"] if not s["skipped"]]}


def chunks(frames: list, size: int) -> list:
    """``frames`` in consecutive runs of at most ``size``."""
    size = max(1, int(size))
    return [frames[i:i + size] for i in range(0, len(frames), size)]


class _Progress:
    """``[batch] frames 12/48 done, 36 left, 2.4 frames/min, ETA 15m00s``."""

    def __init__(self, total: int, log):
        self.total, self.done, self.log = total, 0, log
        self.started, self.rendered = time.monotonic(), 0

    def add(self, n_done: int, n_rendered: int, label: str = "") -> None:
        self.done += n_done
        self.rendered += n_rendered
        elapsed = time.monotonic() - self.started
        rate = self.rendered / elapsed * 60.0 if elapsed > 0 and self.rendered else 0.0
        left = self.total - self.done
        eta = format_seconds(left / rate * 60.0) if rate > 0 else "?"
        self.log(f"[batch] frames {self.done}/{self.total} done, {left} left, {rate:.1f} frames/min, ETA {eta}"
                 + (f" ({label})" if label else ""))


def dask_client(scheduler: str | None, workers: int):
    """A Dask client: of ``scheduler`` (``tcp://host:8786``) or of a new
    ``distributed.LocalCluster`` of ``workers`` single-threaded worker
    processes, which ``client.close()`` shuts down with it."""
    from distributed import Client

    if scheduler:
        try:
            return Client(scheduler, timeout="20s")
        except OSError as exc:
            raise InvalidParameterError(f"cannot reach the Dask scheduler {scheduler}: {' '.join(str(exc).split())} "
                                        f"(start it with 'dask scheduler' or check --scheduler)") from None
    if int(workers) < 1:
        raise InvalidParameterError(f"--workers must be at least 1 for a local cluster, got {workers}")
    return Client(n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=None)


def run_batch(batch: Batch, *, client=None, chunk: int = DEFAULT_CHUNK, log=logs.info) -> dict:
    """Run every shot of ``batch``: on the Dask ``client`` or, with None, in
    this process. Returns ``{"shots": {name: {"ran", "frames"}}, "seconds",
    "frames_rendered"}``; ``frames`` lists each frame's result dict (module
    docstring of :mod:`depthlight_usd.farm.frames`)."""
    start = time.monotonic()
    total = sum(j.n_frames for j in batch.jobs)
    progress = _Progress(total, log)
    report = {job.name: {"ran": [], "frames": []} for job in batch.jobs}
    locks: list = []  # the shots' locks held while their frames run
    try:
        if client is None:
            for job in batch.jobs:
                if job.estimate:
                    report[job.name]["ran"] = estimate(job, batch.render, batch.comp)["ran"]
                    log(f"[batch] {job.name}: estimated ({', '.join(report[job.name]['ran']) or 'nothing changed'})")
                if job.frames:
                    plan = _plan(job, batch, locks, progress, chunk)
                    for part in plan["chunks"]:
                        done = frame_tasks.run_frames(job.out, part, batch.render, batch.comp, plan["inputs"],
                                                      force=job.force)
                        _record(report[job.name], done, progress, job.name)
                    _finish(job, plan, locks)
        else:
            _run_dask(batch, client, chunk, locks, progress, report, log)
    finally:
        for lock in locks:
            lock.__exit__(None, None, None)
    rendered = sum(r["rendered"] for shot in report.values() for r in shot["frames"])
    return {"shots": report, "seconds": time.monotonic() - start, "frames_rendered": rendered}


def _plan(job: ShotJob, batch: Batch, locks: list, progress: _Progress, chunk: int) -> dict:
    """Take the shot's lock (an interrupted commit of a dead run finished or
    rolled back first, as every writer does), find the frames left and cut
    them in chunks."""
    params = frame_tasks.frame_params(job.out, batch.render, batch.comp)  # a sequence shot at all, before its lock
    lock = None
    if job.lock:
        lock = ShotLock(job.out, wait=True, log=progress.log)
        lock.__enter__()
        locks.append(lock)
        recover(job.out, progress.log)
        params = frame_tasks.frame_params(job.out, batch.render, batch.comp)
    first, last = job.frames
    if first < params.sequence["first"] or last > params.sequence["last"]:
        raise InvalidParameterError(f"--frames {first}-{last} is outside the shot's frames "
                                    f"{params.sequence['first']}-{params.sequence['last']} ({job.out})")
    wanted = [f for f in params.frames if first <= f <= last]
    inputs = frame_tasks.render_inputs(job.out, params)
    todo = wanted if job.force else [f for f in wanted if not frame_tasks.frame_done(job.out, params, f, inputs)]
    skipped = len(wanted) - len(todo)
    if skipped:
        progress.add(skipped, 0, f"{job.name}: {skipped} frames already done")
    return {"lock": lock, "params": params, "inputs": inputs, "chunks": chunks(todo, chunk)}


def _record(entry: dict, done: list, progress: _Progress, name: str) -> None:
    entry["frames"].extend(done)
    progress.add(len(done), sum(r["rendered"] for r in done), f"{name} {done[0]['frame']}-{done[-1]['frame']}")


def _finish(job: ShotJob, plan: dict, locks: list) -> None:
    """The shot's frames are all in: sweep, write the Nuke script, let go of its lock."""
    if plan["lock"] is not None:  # with the lock no other writer is at work: their leftovers are a dead one's
        frame_tasks.sweep_partial(job.out)
    frame_tasks.write_sequence_script(job.out, plan["params"])
    if plan["lock"] is not None:
        locks.remove(plan["lock"])
        plan["lock"].__exit__(None, None, None)


def _run_dask(batch: Batch, client, chunk: int, locks: list, progress: _Progress, report: dict, log) -> None:
    from distributed import as_completed

    jobs = {job.name: job for job in batch.jobs}
    pending = as_completed()
    kinds, plans, left = {}, {}, {}
    token = uuid.uuid4().hex[:8]  # task keys of this run, never those of an earlier run on the same scheduler

    def frames_of(job):
        plans[job.name] = _plan(job, batch, locks, progress, chunk)
        left[job.name] = len(plans[job.name]["chunks"])
        for part in plans[job.name]["chunks"]:
            future = client.submit(frame_tasks.run_frames, str(job.out), part, batch.render, batch.comp,
                                   plans[job.name]["inputs"], force=job.force,
                                   key=f"frames-{job.name}-{part[0]}-{part[-1]}-{token}", pure=False)
            kinds[future.key] = ("frames", job.name)
            pending.add(future)
        if left[job.name] == 0:
            _finish(job, plans[job.name], locks)

    for job in batch.jobs:
        if not job.estimate:
            frames_of(job)
            continue
        future = client.submit(estimate, job, batch.render, batch.comp, key=f"estimate-{job.name}-{token}", pure=False)
        kinds[future.key] = ("estimate", job.name)
        pending.add(future)
    for future in pending:
        kind, name = kinds[future.key]
        job = jobs[name]
        result = future.result()
        if kind == "estimate":
            report[name]["ran"] = result["ran"]
            log(f"[batch] {name}: estimated ({', '.join(result['ran']) or 'nothing changed'})")
            if job.frames:
                frames_of(job)
            continue
        _record(report[name], result, progress, name)
        left[name] -= 1
        if left[name] == 0:
            _finish(job, plans[name], locks)


def render_sequence(shot_dir, frames=None, *, render: dict | None = None, comp: dict | None = None, client=None,
                    chunk: int = DEFAULT_CHUNK, lock: bool = True, force: bool = False, log=logs.info) -> dict:
    """``depthlight render SHOT --frames A-B``: the frames ``frames``
    (``(first, last)``, default the shot's whole range) of an existing
    sequence shot, rendered and composited (no estimation; ``force``: even
    those done); as :func:`run_batch`."""
    shot_dir = Path(shot_dir)
    if frames is None:
        seq = frame_tasks.frame_params(shot_dir).sequence
        frames = (seq["first"], seq["last"])
    job = ShotJob(shot_dir.name, "", shot_dir, frames=tuple(frames), estimate=False, lock=lock, force=force)
    return run_batch(Batch([job], dict(render or {}), dict(comp or {})), client=client, chunk=chunk, log=log)
