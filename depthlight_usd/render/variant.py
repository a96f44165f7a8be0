"""Choosing the Mitsuba variant, safely.

``llvm_ad_rgb`` (vectorised, multi-threaded) needs an LLVM shared library;
Dr.Jit loads the one named by ``DRJIT_LIBLLVM_PATH``. LLVM 15 and 16 abort
the whole process in the middle of a render (an uncatchable ``abort()``),
so they are never chosen, and a candidate is only used after a tiny render
in a *child process* succeeded with it: the probe can crash, we cannot.
With no good LLVM the delegate falls back to ``scalar_rgb`` (correct, slower).

Candidates, best (newest) first: ``$DEPTHLIGHT_LIBLLVM`` if set, then
``libLLVM*.so*`` under ``/usr/lib/llvm-*/lib``, ``/usr/lib/x86_64-linux-gnu``,
``/usr/lib/aarch64-linux-gnu``, ``/usr/lib64``, ``/usr/local/lib`` and the
Homebrew prefixes; the version is read from the file name. Probe results are
cached per library (path, size, mtime) and Mitsuba version in
``~/.cache/depthlight-usd/llvm-probe.json``.
"""

from __future__ import annotations

import glob
import json
import os
import re
import subprocess
import sys
from pathlib import Path

from depthlight_usd.core import logs
from depthlight_usd.errors import InvalidParameterError, RenderError

VARIANTS = ("llvm_ad_rgb", "scalar_rgb")
MIN_LLVM_MAJOR = 17
#: LLVM majors that abort the process during a render (never used, even when asked for).
ABORTING_LLVM_MAJORS = (15, 16)
SEARCH_GLOBS = (
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm*/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm*/lib/libLLVM*.dylib",
)
PROBE_TIMEOUT_S = 120
_PROBE_SCRIPT = """
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
scene = mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 2},
    "s": {"type": "sphere"}, "e": {"type": "constant"},
    "c": {"type": "perspective", "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0]),
          "film": {"type": "hdrfilm", "width": 8, "height": 8}}})
img = mi.render(scene, spp=4)
import numpy as np
assert np.isfinite(np.array(img)).all()
print("depthlight-probe-ok")
"""
_chosen: dict = {}


def llvm_major(path) -> int | None:
    """Major version from a library name: ``libLLVM-19.so`` -> 19,
    ``libLLVM.so.19.1`` -> 19, ``libLLVM-14.0.6.so.1`` -> 14; the
    ``/usr/lib/llvm-N/`` folder decides for a bare ``libLLVM.so``."""
    name = Path(path).name
    match = re.match(r"libLLVM-(\d+)", name) or re.match(r"libLLVM\.(?:so|dylib)\.(\d+)", name)
    if match is None:
        match = re.search(r"/llvm-?(\d+)[./]", str(path))
    return int(match.group(1)) if match else None


def llvm_candidates(globs=SEARCH_GLOBS) -> list[tuple[int, str]]:
    """``(major, path)`` of every LLVM library found that may be used
    (major >= 17), newest first, duplicates (same real file) removed."""
    found, seen = [], set()
    paths = [os.environ["DEPTHLIGHT_LIBLLVM"]] if os.environ.get("DEPTHLIGHT_LIBLLVM") else []
    for pattern in globs:
        paths += sorted(glob.glob(pattern))
    for path in paths:
        real = os.path.realpath(path)
        major = llvm_major(path)
        if real in seen or major is None or not os.path.isfile(real):
            continue
        if major < MIN_LLVM_MAJOR or major in ABORTING_LLVM_MAJORS:
            continue
        seen.add(real)
        found.append((major, path))
    return sorted(found, key=lambda item: -item[0])


def _cache_path() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "depthlight-usd" / "llvm-probe.json"


def _cache_key(path: str) -> str:
    import mitsuba

    st = os.stat(os.path.realpath(path))
    return f"{os.path.realpath(path)}|{st.st_size}|{int(st.st_mtime)}|{mitsuba.__version__}|{sys.executable}"


def probe_llvm(path: str, timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """True when a tiny ``llvm_ad_rgb`` render in a child process succeeds
    with this library (the child may abort; this process does not)."""
    cache_file = _cache_path()
    key = _cache_key(path)
    try:
        cache = json.loads(cache_file.read_text())
    except (OSError, ValueError):
        cache = {}
    if key in cache:
        return bool(cache[key])
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=os.path.realpath(path))
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE_SCRIPT], env=env, capture_output=True, text=True,
                              timeout=timeout_s)
        ok = done.returncode == 0 and "depthlight-probe-ok" in done.stdout
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    try:
        cache[key] = ok
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        cache_file.write_text(json.dumps(cache, indent=1))
    except OSError:
        pass
    return ok


def _automatic() -> tuple[str, str]:
    """The best variant that works here and why (probed once per process)."""
    import mitsuba as mi

    if "auto" in _chosen:
        return _chosen["auto"]
    variant, why = "scalar_rgb", "no LLVM >= 17 passed the probe"
    if "llvm_ad_rgb" not in mi.variants():
        why = "this Mitsuba build has no llvm_ad_rgb"
    else:
        for major, path in llvm_candidates():
            if probe_llvm(path):
                os.environ["DRJIT_LIBLLVM_PATH"] = os.path.realpath(path)
                variant, why = "llvm_ad_rgb", f"LLVM {major} ({path})"
                break
    _chosen["auto"] = (variant, why)
    return variant, why


def choose_variant(requested: str | None = None, log=logs.info) -> str:
    """Set and return the Mitsuba variant: ``requested`` when given (an
    ``llvm_ad_rgb`` request still needs a library that passed the probe),
    else ``llvm_ad_rgb`` with the newest good LLVM, else ``scalar_rgb``.
    The LLVM library is chosen once per process (Dr.Jit cannot switch it)."""
    if requested is not None and requested not in VARIANTS:
        raise InvalidParameterError(f"unknown --variant {requested!r}; choose one of {', '.join(VARIANTS)}")
    import mitsuba as mi

    if requested == "scalar_rgb":
        variant, why = "scalar_rgb", "as requested"
    else:
        variant, why = _automatic()
        if requested == "llvm_ad_rgb" and variant != "llvm_ad_rgb":
            raise RenderError(f"--variant llvm_ad_rgb needs LLVM >= 17 ({why}); install it (Debian: apt install "
                              "libllvm19) or use --variant scalar_rgb")
    if mi.variant() != variant:
        mi.set_variant(variant)
        log(f"[   render] Mitsuba {mi.__version__} variant {variant}: {why}")
    return variant
