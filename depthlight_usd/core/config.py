"""Studio config files (TOML): defaults for a run, methods and options per stage.

::

    [run]                       # any of: quality, camera_height_m, fov_deg, tilt_deg, input_kind
    quality = "preview"

    [depth]                     # one table per stage: 'method' and that method's options
    method = "onnx"
    model = "models/depth_anything_v2_vits.onnx"   # relative paths: from this file's folder
    tiles = "dense"

    [panorama]
    method = "command"
    command = ["/studio/bin/outpaint", "{input}", "{mask}", "{output}", "--fov", "{fov}"]

Precedence: built-in defaults < config < explicit arguments (command-line
flags, Python keyword arguments), option by option; a stage whose method an
argument switches to another one drops the config's options for that stage
(they belong to the config's method).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from depthlight_usd.core.files import require_regular_file
from depthlight_usd.core.layout import ALL_STAGES
from depthlight_usd.errors import InputFileError, InvalidParameterError

#: [run] keys and whether each is a number (else a string)
RUN_KEYS = {"quality": False, "camera_height_m": True, "fov_deg": True, "tilt_deg": True, "input_kind": False}
#: option keys holding file paths, resolved from the config file's folder
PATH_KEYS = ("model", "path", "depth_file")


@dataclass
class Config:
    run: dict = field(default_factory=dict)
    methods: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    depth_file: str | None = None


def load_config(path) -> Config:
    """Read and check a config file (module docstring)."""
    path = Path(path).expanduser()
    require_regular_file(path, "config file")
    if not path.is_file():
        raise InputFileError(f"config file not found: {path} (give --config PATH to a .toml file)")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputFileError(f"config {path} is not valid TOML: {exc} (fix the file; see docs/config.md)") from None
    stages = ALL_STAGES
    config = Config()
    for table, values in data.items():
        if not isinstance(values, dict):
            raise InvalidParameterError(f"config {path}: {table!r} must be a table like [{table}]")
        if table == "run":
            unknown = set(values) - set(RUN_KEYS)
            if unknown:
                raise InvalidParameterError(f"config {path}: unknown [run] keys {sorted(unknown)}; "
                                            f"known: {', '.join(RUN_KEYS)}")
            for key, value in values.items():
                number = isinstance(value, (int, float)) and not isinstance(value, bool)
                if RUN_KEYS[key] != number or not (number or isinstance(value, str)):
                    raise InvalidParameterError(f"config {path}: [run] {key} must be "
                                                f"{'a number' if RUN_KEYS[key] else 'a string'}, got {value!r}")
            config.run = dict(values)
            continue
        if table not in stages:
            raise InvalidParameterError(f"config {path}: unknown table [{table}]; "
                                        f"tables: [run] and one per stage ({', '.join(stages)})")
        options = dict(values)
        if "method" in options:
            config.methods[table] = str(options.pop("method"))
        for key in PATH_KEYS:
            if isinstance(options.get(key), str):
                options[key] = str((path.parent / Path(options[key]).expanduser()).resolve())
        if table == "depth" and "depth_file" in options:
            config.depth_file = options.pop("depth_file")
        if options:
            config.options[table] = options
    return config


def merge_options(base: dict, override: dict | None) -> dict:
    """Per-stage option dicts, ``override`` winning key by key."""
    merged = {stage: dict(values) for stage, values in base.items()}
    for stage, values in (override or {}).items():
        merged.setdefault(stage, {}).update(values)
    return merged
