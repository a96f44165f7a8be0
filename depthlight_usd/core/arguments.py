"""The Python API's arguments checked at the door: a pipeline hook that
passes ``fov_deg="90"``, ``objects=ObjectSpec(...)`` or
``force_overwrite="false"`` gets one :class:`InvalidParameterError` line
naming the keyword and what it takes, never a ``TypeError`` from deep
inside, and never a truthy string taken as ``True``.

The command line's values arrive typed by argparse; these checks are for
the library's keywords (:func:`depthlight_usd.run_shot`,
:func:`depthlight_usd.run_stage`, :class:`~depthlight_usd.core.params.ObjectSpec`).
numpy scalars count as the Python numbers they hold.
"""

from __future__ import annotations

import numbers
import os
from typing import Callable

import numpy as np

from depthlight_usd.errors import InvalidParameterError


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def number(value, name: str, what: str = "a number") -> float:
    """``value`` as a float: a real number, not a bool (``True`` is not 1 degree)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InvalidParameterError(f"{name} must be {what}, got {_shown(value)} ({type(value).__name__})")
    return float(value)


def optional_number(value, name: str, what: str = "a number"):
    return None if value is None else number(value, name, what)


def whole(value, name: str, what: str = "a whole number") -> int:
    """``value`` as an int: an integral number (``2.0`` passes, ``1001.7`` does not), not a bool."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) or float(value) != int(value):
        raise InvalidParameterError(f"{name} must be {what}, got {_shown(value)} ({type(value).__name__})")
    return int(value)


def flag(value, name: str) -> bool:
    """``value`` as a bool: ``True`` or ``False`` only (``"false"`` is truthy in Python)."""
    if not isinstance(value, (bool, np.bool_)):
        raise InvalidParameterError(f"{name} must be True or False, got {_shown(value)} ({type(value).__name__})")
    return bool(value)


def path(value, name: str, what: str = "a file path") -> str:
    """``value`` as a str path: a str or an ``os.PathLike`` (not bytes, not a URL)."""
    if isinstance(value, (bytes, bytearray)):
        raise InvalidParameterError(f"{name} must be {what} as a str or pathlib.Path, got bytes {_shown(value)}: "
                                    f"decode it (os.fsdecode)")
    if not isinstance(value, (str, os.PathLike)):
        raise InvalidParameterError(f"{name} must be {what} (a str or pathlib.Path), got {_shown(value)} "
                                    f"({type(value).__name__})")
    text = os.fspath(value)
    if not isinstance(text, str):
        raise InvalidParameterError(f"{name} must be {what} as a str or pathlib.Path, got bytes {_shown(text)}")
    if "://" in text:
        raise InvalidParameterError(f"{name} {text!r} is a URL: files are read from disk only, download it first")
    return text


def optional_path(value, name: str, what: str = "a file path"):
    return None if value is None else path(value, name, what)


def text(value, name: str, what: str = "a string"):
    """``value`` as a str, or None."""
    if value is not None and not isinstance(value, str):
        raise InvalidParameterError(f"{name} must be {what}, got {_shown(value)} ({type(value).__name__})")
    return value


def mapping(value, name: str, what: str) -> dict:
    """``value`` as a dict (None: empty)."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InvalidParameterError(f"{name} must be a dict of {what}, got {_shown(value)} ({type(value).__name__})")
    return value


def plain(value):
    """``value`` with numpy scalars as the Python numbers they hold and paths
    as str, in lists, tuples and dicts too (an option read from an array or
    built with pathlib)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(plain(v) for v in value)
    return value


def stage_options(value, name: str = "options") -> dict:
    """``{stage: {option: value}}`` with plain values (:func:`plain`)."""
    options = mapping(value, name, "stage name -> dict of options, e.g. {'depth': {'ceiling_height_m': 2.7}}")
    for stage, table in options.items():
        if not isinstance(stage, str):
            raise InvalidParameterError(f"{name} keys must be stage names (str), got {_shown(stage)}")
        mapping(table, f"{name}[{stage!r}]", "option -> value, e.g. {'ceiling_height_m': 2.7}")
    return {stage: plain(dict(table or {})) for stage, table in options.items()}


def methods(value, name: str = "methods") -> dict:
    """``{stage: method name}``."""
    table = mapping(value, name, "stage name -> method name, e.g. {'depth': 'room-prior'}")
    for stage, method in table.items():
        if not isinstance(stage, str) or not (method is None or isinstance(method, str)):
            raise InvalidParameterError(f"{name} must map stage names to method names (str), got "
                                        f"{_shown(stage)}: {_shown(method)}")
    return dict(table)


def log_callable(value, default: Callable) -> Callable:
    """The ``log`` keyword: a callable of one str, or None for the default."""
    if value is None:
        return default
    if not callable(value):
        raise InvalidParameterError(f"log must be a callable of one str (or None for the 'depthlight_usd' logger), "
                                    f"got {_shown(value)}")
    return value


def objects(value, name: str = "objects") -> list:
    """The ``objects`` keyword: a list (or tuple) of :class:`ObjectSpec` or
    of dicts of its fields, each field checked; returns ObjectSpecs."""
    from dataclasses import fields

    from depthlight_usd.core.params import ObjectSpec

    if value is None:
        return []
    if isinstance(value, (ObjectSpec, dict, str, os.PathLike)) or not isinstance(value, (list, tuple)):
        raise InvalidParameterError(f"{name} must be a list of ObjectSpec, got {_shown(value)}: wrap it in [ ]")
    known = [f.name for f in fields(ObjectSpec)]
    specs = []
    for i, item in enumerate(value):
        where = f"{name}[{i}]"
        if isinstance(item, dict):
            unknown = sorted(set(item) - set(known))
            if unknown or "path" not in item:
                raise InvalidParameterError(f"{where} has {'unknown keys ' + ', '.join(map(str, unknown)) if unknown else 'no path'}"
                                            f"; an object's keys are {', '.join(known)}")
            item = ObjectSpec(**item)
        if not isinstance(item, ObjectSpec):
            raise InvalidParameterError(f"{where} must be an ObjectSpec (or a dict of its fields), got {_shown(item)}")
        at = item.at_m
        if isinstance(at, (str, bytes)) or not isinstance(at, (list, tuple, np.ndarray)) or len(at) != 3:
            raise InvalidParameterError(f"{where}.at_m must be three numbers x, y, z in metres, got {_shown(at)}")
        specs.append(ObjectSpec(
            path=path(item.path, f"{where}.path", "an object file (USD, PLY or OBJ)"),
            at_m=tuple(number(x, f"{where}.at_m", "three numbers x, y, z in metres") for x in at),
            scale=number(item.scale, f"{where}.scale", "a positive number"),
            rotate_y_deg=number(item.rotate_y_deg, f"{where}.rotate_y_deg", "a number of degrees"),
            name=text(item.name, f"{where}.name", "a USD prim name (letters, digits, _)") or "",
            floating=flag(item.floating, f"{where}.floating")))
    return specs
