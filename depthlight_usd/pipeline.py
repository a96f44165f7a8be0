"""Running stages: the whole shot (:func:`run_shot`) or one stage
(:func:`run_stage`), always into a temporary folder that is moved into place,
so a failure never leaves a half-written shot and never touches an input."""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

from depthlight_usd.comp import stage as comp_stage
from depthlight_usd.core import layout, logs
from depthlight_usd.core.image_io import HDR_EXTENSIONS, image_size
from depthlight_usd.core.layout import ALL_STAGES, ORDER, RENDER_ORDER
from depthlight_usd.core.params import ObjectSpec, ShotParams
from depthlight_usd.core.presets import DEFAULT_QUALITY, get_preset
from depthlight_usd.core.records import file_digest, make_record
from depthlight_usd.errors import (
    InputFileError,
    InvalidParameterError,
    OutputPathError,
    ShotStateError,
)
from depthlight_usd.framework.stage import StageContext, stored_record
from depthlight_usd.render import stage as render_stage
from depthlight_usd.stages import SPECS

#: every stage by name: the estimation stages, then the render delegate and the compositor
STAGES = {**SPECS, "render": render_stage.SPEC, "comp": comp_stage.SPEC}
INPUT_KINDS = ("auto", "photo", "pano-ldr", "pano-hdr")
OBJECT_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz", ".ply", ".obj")
SHOT_LAYER = layout.SHOT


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
    return "pano-ldr" if abs(width / height - 2.0) < 0.02 else "photo"


def validate(params: ShotParams) -> ShotParams:
    """Check every parameter before anything is written; returns the params
    with absolute paths and the input kind resolved."""
    path = Path(params.input_path).expanduser()
    if not path.exists():
        raise InputFileError(f"input not found: {path} (check the path)")
    if path.is_dir():
        raise InputFileError(f"input is a folder, not an image: {path}")
    path = path.resolve()
    try:
        kind = resolve_input_kind(path, params.input_kind)
    except InputFileError:
        raise InputFileError(
            f"input cannot be read as an image: {path} (give a JPEG, PNG, TIFF, EXR or HDR file)"
        ) from None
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
        if not opath.is_file():
            raise InputFileError(f"object file not found: {opath} (check the --object path)")
        if opath.suffix.lower() not in OBJECT_EXTENSIONS:
            raise InputFileError(f"object {opath} is not USD, PLY or OBJ (use one of {', '.join(OBJECT_EXTENSIONS)})")
        at = tuple(float(x) for x in obj.at_m)
        if len(at) != 3 or not all(math.isfinite(x) for x in at):
            raise InvalidParameterError(f"--at must be three finite numbers x,y,z in metres, got {obj.at_m}")
        if not (math.isfinite(obj.scale) and obj.scale > 0):
            raise InvalidParameterError(f"--scale must be positive, got {obj.scale}")
        if not math.isfinite(obj.rotate_y_deg):
            raise InvalidParameterError(f"--rotate-y must be finite, got {obj.rotate_y_deg}")
        name = obj.name or _prim_name(opath.stem)
        if any(o.name == name for o in objects):
            name = f"{name}_{i + 1}"
        objects.append(ObjectSpec(str(opath.resolve()), at, float(obj.scale), float(obj.rotate_y_deg), name))
    depth_file = None
    if params.depth_file:
        dpath = Path(params.depth_file).expanduser()
        if not dpath.is_file():
            raise InputFileError(f"depth file not found: {dpath} (give a depth EXR in metres)")
        depth_file = str(dpath.resolve())
    resolved = replace(params, input_path=str(path), input_kind=kind, objects=objects, depth_file=depth_file)
    check_stage_options(resolved)
    return resolved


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


def _prim_name(text: str) -> str:
    cleaned = "".join(c if (c.isalnum() or c == "_") else "_" for c in text) or "Object"
    return cleaned if not cleaned[0].isdigit() else f"_{cleaned}"


def _check_output(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"--out {out} is a file; give a folder path for the shot")
    if out.exists() and any(out.iterdir()) and not force:
        raise OutputPathError(f"shot folder {out} already exists; pass --force to update it (unchanged stages are skipped)")
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise OutputPathError(f"cannot create {out}: {parent} is a file")


def _input_digests(paths, shot_dir: Path) -> dict:
    digests = {}
    for rel in paths:
        p = Path(rel)
        full = p if p.is_absolute() else shot_dir / p
        if not full.exists():
            raise ShotStateError(f"{rel} is missing in {shot_dir}; run the earlier stages first (depthlight run ... --force)")
        digests[rel] = file_digest(full) if full.is_file() else "dir"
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


def execute(stage_name: str, shot_dir: Path, params: ShotParams, log: Callable = logs.info, force: bool = False) -> dict:
    """Run one stage in ``shot_dir`` (already a working copy). Returns a
    summary ``{stage, skipped, seconds, outputs, notes}``."""
    spec = STAGES[stage_name]
    preset = get_preset(params.quality)
    record = _record_for(spec, params, shot_dir)
    previous = stored_record(shot_dir, spec)
    outputs_exist = all((shot_dir / rel).exists() for rel in spec.outputs)
    if not force and previous is not None and previous.get("hash") == record["hash"] and outputs_exist:
        return {"stage": stage_name, "skipped": True, "seconds": 0.0, "outputs": list(spec.outputs), "notes": []}
    ctx = StageContext(shot_dir=shot_dir, params=params, preset=preset, spec=spec, record=record, log=log)
    start = time.perf_counter()
    notes = spec.compute(ctx) or []
    seconds = time.perf_counter() - start
    return {"stage": stage_name, "skipped": False, "seconds": seconds, "outputs": list(spec.outputs), "notes": list(notes)}


class _Transaction:
    """Work in a temporary sibling folder of ``out``; commit moves it into place."""

    def __init__(self, out: Path):
        self.out = out
        out.parent.mkdir(parents=True, exist_ok=True)
        self.work = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        if out.is_dir():
            shutil.rmtree(self.work)
            shutil.copytree(out, self.work, symlinks=True)

    def commit(self) -> None:
        backup = None
        if self.out.exists():
            backup = self.out.with_name(f".{self.out.name}.old-{os.getpid()}")
            os.rename(self.out, backup)
        os.rename(self.work, self.out)
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)

    def abort(self) -> None:
        shutil.rmtree(self.work, ignore_errors=True)


def _pipeline(order, params: ShotParams, out: Path, log: Callable, force_stages: bool) -> list:
    txn = _Transaction(out)
    try:
        summaries = []
        for name in order:
            summary = execute(name, txn.work, params, log=log, force=force_stages)
            summaries.append(summary)
            _log_summary(summary, log)
        txn.commit()
        return summaries
    except BaseException:
        txn.abort()
        raise


def run_shot(input_path, *, out, camera_height_m: float | None = None, fov_deg: float | None = None,
             tilt_deg: float | None = None, input_kind: str | None = None, quality: str | None = None, objects=(),
             methods=None, options=None, depth_file=None, config=None, force: bool = False, render: bool = False,
             comp: bool = False, log: Callable = logs.info) -> dict:
    """Run every stage from one photo or panorama to ``out/shot.usda``, then
    (``render`` / ``comp``) the Mitsuba render and the composite.

    Parameters mirror ``depthlight run`` (see ``depthlight run --help``);
    methods per stage go in ``methods={"depth": "onnx"}``, their options in
    ``options={"depth": {"model": "da2.onnx"}}``; render and comp options in
    ``options["render"]`` / ``options["comp"]``. ``config``: a TOML file of
    defaults (:mod:`depthlight_usd.core.config`); explicit arguments win.
    ``objects`` is a sequence of :class:`ObjectSpec`. Returns
    ``{"shot": path, "stages": [summaries]}``.
    """
    from depthlight_usd.core.config import Config, load_config, merge_options
    cfg = load_config(config) if config else Config()

    def pick(value, key, default):
        return value if value is not None else cfg.run.get(key, default)

    camera_height_m = pick(camera_height_m, "camera_height_m", None)
    if camera_height_m is None:
        raise InvalidParameterError("the camera height is needed: --camera-height METRES "
                                    "(or camera_height_m under [run] in the config)")
    fov_deg, tilt_deg = pick(fov_deg, "fov_deg", 90.0), pick(tilt_deg, "tilt_deg", 0.0)
    input_kind, quality = pick(input_kind, "input_kind", "auto"), pick(quality, "quality", DEFAULT_QUALITY)
    # a stage whose method is switched away from the config's drops the config's options for it
    switched = {k for k, v in (methods or {}).items() if cfg.methods.get(k, v) != v}
    methods = {**cfg.methods, **(methods or {})}
    options = merge_options({k: v for k, v in cfg.options.items() if k not in switched}, options)
    depth_file = depth_file or cfg.depth_file
    if comp and not render and not (Path(out).expanduser() / "render" / "aovs.exr").is_file():
        raise InvalidParameterError("--comp needs the render passes: add --render")

    out = Path(out).expanduser().absolute()
    _check_output(out, force)
    params = validate(
        ShotParams(
            input_path=str(input_path), camera_height_m=float(camera_height_m), fov_deg=float(fov_deg),
            tilt_deg=float(tilt_deg), input_kind=input_kind, quality=quality,
            objects=[o if isinstance(o, ObjectSpec) else ObjectSpec(**o) for o in objects],
            methods=dict(methods or {}), options={k: dict(v) for k, v in (options or {}).items()},
            depth_file=str(depth_file) if depth_file else None,
        )
    )
    order = ORDER + (("render",) if render else ()) + (("comp",) if comp else ())
    summaries = _pipeline(order, params, out, log, force_stages=False)
    return {"shot": out / SHOT_LAYER, "stages": summaries}


def load_params(shot_dir: Path, required: bool = True) -> ShotParams | None:
    """The parameters recorded in ``shot_dir/shot.usda``; None when it has
    none and ``required`` is false (a shot another tool wrote)."""
    from pxr import Sdf

    shot = Path(shot_dir) / SHOT_LAYER
    if not shot.is_file():
        raise ShotStateError(f"{shot_dir} is not a DepthLight shot (no {SHOT_LAYER}); create it with 'depthlight run'")
    layer = Sdf.Layer.OpenAsAnonymous(str(shot))
    if layer is None:
        raise ShotStateError(f"{shot} cannot be read as a USD layer; fix it or re-create the shot with 'depthlight run'")
    data = layer.customLayerData.get("depthlight", {})
    if "shotParams" not in data:
        if not required:
            return None
        raise ShotStateError(f"{shot} carries no DepthLight parameters; re-create the shot with 'depthlight run'")
    return ShotParams.from_json(data["shotParams"])


def run_stage(stage_name: str, shot_dir, *, method: str | None = None, options: dict | None = None,
              log: Callable = logs.info, force: bool = True, **param_overrides) -> dict:
    """Re-run one stage of an existing shot (always recomputed), e.g. from a
    pipeline hook: ``run_stage("depth", "shots/x", method="room-prior")``.

    The shot's recorded parameters are used, with ``method``, ``options`` and
    any ShotParams field overridden; ``shot.usda`` records the change.
    ``force=False`` skips the stage when its record shows nothing changed
    (``depthlight render`` / ``comp`` do that: renders are expensive). Stages
    downstream are not re-run: the summary lists those now out of date.

    ``render`` and ``comp`` also run on a shot that another tool wrote (its
    ``shot.usda`` following docs/usd.md, with no DepthLight parameters):
    everything then comes from the composed stage, and ``shot.usda`` is left
    as it is.
    """
    if stage_name not in STAGES:
        raise InvalidParameterError(f"unknown stage {stage_name!r}; stages: {', '.join(ORDER + RENDER_ORDER)}")
    shot_dir = Path(shot_dir).expanduser().absolute()
    if stage_name in RENDER_ORDER and load_params(shot_dir, required=False) is None:
        return _run_foreign(stage_name, shot_dir, options or {}, log, force)
    params = load_params(shot_dir)
    methods = dict(params.methods)
    if method is not None:
        if STAGES[stage_name].methods is None:
            raise InvalidParameterError(f"stage {stage_name!r} has no methods to choose")
        methods[stage_name] = method
    merged = {k: dict(v) for k, v in params.options.items()}
    if options:
        merged.setdefault(stage_name, {}).update(options)
    unknown = set(param_overrides) - set(ShotParams.__dataclass_fields__)
    if unknown:
        raise InvalidParameterError(f"unknown parameters {sorted(unknown)} for stage {stage_name}")
    params = replace(params, methods=methods, options=merged, **param_overrides)
    if stage_name in RENDER_ORDER and not param_overrides:
        check_stage_options(params)  # the render reads the USD: the original input may be gone
    else:
        params = validate(params)
    order = [stage_name] if stage_name == "shot" else [stage_name, "shot"]
    txn_summaries = _pipeline_stage(order, params, shot_dir, log, force)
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


def _run_foreign(stage_name: str, shot_dir: Path, options: dict, log: Callable, force: bool) -> dict:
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
    return {"shot": shot_dir / SHOT_LAYER, "stages": _pipeline_stage([stage_name], params, shot_dir, log, force),
            "stale": []}


def _pipeline_stage(order, params, shot_dir, log, force=True):
    """Re-run ``order[0]`` and refresh shot.usda's parameters."""
    txn = _Transaction(shot_dir)
    try:
        summaries = [execute(order[0], txn.work, params, log=log, force=force)]
        if len(order) > 1:
            summaries.append(execute("shot", txn.work, params, log=log))
        txn.commit()
    except BaseException:
        txn.abort()
        raise
    for summary in summaries:
        _log_summary(summary, log)
    return summaries
