"""Small synthetic inputs shared by the tests (imported as ``helpers``; the
fixtures that use them are in conftest.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from depthlight_usd.core import image_io

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
SHARED_DATA = ROOT.parent / "shared" / "data"


def synthetic_photo(width=96, height=64, seed=0, window=True) -> np.ndarray:
    """sRGB-encoded room-like photo: a darker floor band, a wall, and a
    clipped 'window' (values 1.0) on the left."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width, 3), np.float32)
    img[:] = np.array([0.45, 0.42, 0.40])
    img[int(height * 0.62):] = np.array([0.25, 0.22, 0.20])
    img += rng.normal(0, 0.01, img.shape).astype(np.float32)
    if window:
        img[int(height * 0.15):int(height * 0.5), int(width * 0.05):int(width * 0.2)] = 1.0
    return np.clip(img, 0, 1)


def write_photo(path: Path, pixels: np.ndarray) -> Path:
    image_io.write_png(path, pixels)
    return path


def copy_shot(shot: Path, folder: Path) -> Path:
    """A copy of the shot folder ``shot`` at ``folder/shot`` (a test's own, to change freely)."""
    out = Path(folder) / "shot"
    shutil.copytree(shot, out)
    return out


def shot_digest(folder) -> dict:
    """SHA-256 of every file of a shot but its manifest folder: equal before and after means nothing changed."""
    import hashlib

    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file() and ".depthlight" not in p.parts}


def one_error_line(capsys) -> str:
    """The one ``depthlight: error:`` line on stderr (asserted to be the only line)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("depthlight: error:"), err
    return err[0]
