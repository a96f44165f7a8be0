"""The stage framework: a stage is a pure function of its input files and
parameters that writes its outputs into a shot folder and records both.

A stage module defines a :class:`StageSpec` (name, outputs, the function
listing its inputs and parameters, the function computing it). The pipeline
computes the record first; when the stage's primary output already carries a
record with the same hash (and every output exists) the stage is skipped.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from depthlight_usd.core import image_io, logs
from depthlight_usd.core.params import ShotParams
from depthlight_usd.core.presets import QualityPreset
from depthlight_usd.core.records import layer_record_data, read_layer_record
from depthlight_usd.core.registry import Registry
from depthlight_usd.errors import InputFileError, InvalidParameterError
from depthlight_usd.usd.authoring import new_stage


@dataclass(frozen=True)
class StageSpec:
    """What the pipeline needs to know of a stage.

    Attributes
    ----------
    name : str
    version : int
        Bumped when the stage's algorithm changes (re-runs then recompute).
    outputs : tuple of str
        Files written, relative to the shot; the first holds the record.
    inputs : callable(params) -> list of str
        Files read: shot-relative paths or absolute paths of the user's files.
    parameters : callable(params, preset) -> dict
        The JSON-able parameters that change the result.
    compute : callable(StageContext) -> list of str
        Writes the outputs; returns notes for the user (may be empty).
    methods : Registry or None
    method_of : callable(params) -> str or None
    options : dict or None
        ``name -> type`` of the options the stage itself reads
        (``--set STAGE.NAME=VALUE``); stages with methods take their
        options from the chosen method's keyword parameters instead.
    keeps_edits : tuple of str
        Outputs whose hand edits the stage carries into what it writes
        (the shot stage's ``shot.usda``: the root layer a DCC edits), so an
        edit there does not stop a re-run; :attr:`StageContext.edited` says
        which were edited.
    """

    name: str
    version: int
    outputs: tuple
    inputs: Callable
    parameters: Callable
    compute: Callable
    methods: Registry | None = None
    method_of: Callable = lambda params: None
    description: str = ""
    options: dict | None = None
    keeps_edits: tuple = ()

    def option_types(self, params) -> dict:
        """``name -> type`` (None: any) of every option this stage accepts
        for ``params``: its own :attr:`options`, or the keyword parameters
        with defaults of the method ``params`` choose (the default's type;
        a None default accepts anything)."""
        if self.methods is None:
            return dict(self.options or {})
        function = self.methods.get(self.method_of(params)).function
        types = dict(self.options or {})
        for name, parameter in inspect.signature(function).parameters.items():
            if parameter.default is inspect.Parameter.empty or name in PIPELINE_KEYWORDS:
                continue
            types[name] = _annotated_type(parameter) if parameter.default is None else type(parameter.default)
        return types

    def check_options(self, params, options: dict) -> None:
        """Raise :class:`InvalidParameterError` naming the first unknown
        option or wrong type, with the known ones; before anything runs."""
        types = self.option_types(params)
        method = f" method {self.methods.get(self.method_of(params)).name!r}" if self.methods is not None else ""
        for name, value in options.items():
            if name not in types:
                known = ", ".join(sorted(types)) or "none"
                raise InvalidParameterError(f"unknown option {self.name}.{name} for stage {self.name!r}{method}; "
                                            f"known: {known}")
            expected = types[name]
            if expected is not None and not _is_instance(value, expected):
                raise InvalidParameterError(f"option {self.name}.{name} must be {_type_word(expected)}, got {value!r} "
                                            f"(e.g. --set {self.name}.{name}={_example(expected)})")
            if isinstance(value, float) and not math.isfinite(value):
                raise InvalidParameterError(f"option {self.name}.{name} must be a finite number, got {value!r} "
                                            f"(e.g. --set {self.name}.{name}={_example(expected or float)})")


#: annotation words of a None-default option that say its type (``ceiling_height_m: float | None = None``)
ANNOTATED_TYPES = {"float": float, "int": int, "str": str, "bool": bool}


def _annotated_type(parameter) -> tuple | None:
    """The types a None-default option takes, from its annotation
    (``float | None`` -> ``(float, NoneType)``); None (anything) when the
    annotation names another type or there is none."""
    annotation = parameter.annotation
    words = [w.strip() for w in annotation.split("|")] if isinstance(annotation, str) else []
    if not words or any(w not in ANNOTATED_TYPES and w != "None" for w in words):
        return None
    return tuple(ANNOTATED_TYPES[w] for w in words if w != "None") + (type(None),)


#: keywords the pipeline itself passes to a method, not user options
PIPELINE_KEYWORDS = ("depth_file",)


def _is_instance(value, expected) -> bool:
    """JSON-ish type check: ints pass for floats, bools only for bools,
    lists for tuples; a str option may not be a number or a bool; a tuple
    of types passes any of them."""
    if isinstance(expected, tuple):
        return any(_is_instance(value, e) for e in expected)
    if expected is bool:
        return isinstance(value, bool)
    if expected is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if expected is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if expected in (list, tuple):
        return isinstance(value, (list, tuple))
    return isinstance(value, expected)


def _type_word(expected) -> str:
    if isinstance(expected, tuple):
        return " or ".join("unset (None)" if e is type(None) else _type_word(e) for e in expected)
    return {bool: "true or false", int: "a whole number", float: "a number", str: "a string",
            list: "a list", tuple: "a list"}.get(expected, expected.__name__)


def _example(expected) -> str:
    if isinstance(expected, tuple):
        return _example(expected[0])
    return {bool: "true", int: "4", float: "2.5", str: "NAME", list: '["a","b"]', tuple: '["a","b"]'}.get(expected, "...")


@dataclass
class StageContext:
    """Everything a stage's compute function gets."""

    shot_dir: Path
    params: ShotParams
    preset: QualityPreset
    spec: StageSpec
    record: dict
    log: Callable[[str], None] = logs.info
    notes: list = field(default_factory=list)
    #: shot-relative output -> the stage that writes it (the pipeline's), for :meth:`read_texture`'s fix
    writers: dict = field(default_factory=dict)
    #: outputs in :attr:`StageSpec.keeps_edits` edited by hand since the stage wrote them (to carry over)
    edited: tuple = ()

    def path(self, rel: str) -> Path:
        return self.shot_dir / rel

    @property
    def primary(self) -> str:
        return self.spec.outputs[0]

    def _record_for(self, rel: str):
        return self.record if rel == self.primary else None

    def read_texture(self, rel: str, channels: int, panorama: bool = True) -> np.ndarray:
        """The first ``channels`` channels of a shot texture an earlier stage
        wrote, refused in one line (:class:`InputFileError`) when it cannot be
        read, has fewer channels, holds NaN/Inf or (``panorama``) is not the
        preset's panorama size: a file damaged, edited or replaced by hand.
        The line names the stage that writes it, to run again."""
        path = self.path(rel)
        writer = self.writers.get(rel)
        fix = (f"run 'depthlight stage {writer} {self.shot_dir} --force-overwrite' to write it again" if writer
               else "write it again with the stage that made it")
        try:
            pixels = image_io.read_image(path, what=rel)
        except InputFileError as err:
            said = str(err).split(" (")[0]   # without the advice meant for a user's own file
            raise InputFileError(f"{said}; {fix}") from None
        if pixels.shape[2] < channels:
            raise InputFileError(f"{rel} has {pixels.shape[2]} channel(s), {channels} expected (replaced by hand?); "
                                 f"{fix}")
        bad = int((~np.isfinite(pixels[:, :, :channels])).sum())
        if bad:
            raise InputFileError(f"{rel} has {bad} NaN/Inf values (edited by hand?); {fix}")
        expected = (self.preset.pano_height_px, self.preset.pano_width_px)
        if panorama and pixels.shape[:2] != expected:
            raise InputFileError(f"{rel} is {pixels.shape[1]}x{pixels.shape[0]}, the shot's panorama "
                                 f"{expected[1]}x{expected[0]} ({self.preset.name}; replaced by hand?); {fix}")
        return pixels[:, :, :channels]

    def write_exr(self, rel: str, pixels: np.ndarray, **kwargs) -> Path:
        return image_io.write_exr(self.path(rel), pixels, record=self._record_for(rel), **kwargs)

    def write_png(self, rel: str, rgb_encoded: np.ndarray) -> Path:
        return image_io.write_png(self.path(rel), rgb_encoded, record=self._record_for(rel))

    def new_layer(self, rel: str):
        """A fresh USD stage for output ``rel`` with the World conventions set."""
        return new_stage(self.path(rel))

    def save_stage(self, stage, rel: str) -> Path:
        """Save a stage created by :meth:`new_layer`, recording the record."""
        layer = stage.GetRootLayer()
        if rel == self.primary:
            data = dict(layer.customLayerData)
            data["depthlight"] = layer_record_data(self.record)
            layer.customLayerData = data
        layer.Save()
        return self.path(rel)


def stored_record(shot_dir: Path, spec: StageSpec) -> dict | None:
    """The record stored with a stage's primary output, if any."""
    primary = shot_dir / spec.outputs[0]
    if primary.suffix in (".usda", ".usd", ".usdc"):
        return read_layer_record(primary)
    return image_io.read_record(primary)


def model_inputs(params, stage: str, keys=("model", "path")) -> list:
    """The files named by ``stage``'s ``model`` / ``path`` options, when they
    exist: inputs of the stage, so a changed file re-runs it (a missing one is
    reported by the method itself, naming the fix)."""
    options = params.stage_options(stage)
    return [str(options[k]) for k in keys if options.get(k) and Path(options[k]).is_file()]
