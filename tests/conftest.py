"""Shared fixtures: small synthetic photos made on the fly, and one draft
shot of the bundled sample reused by the USD tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import depthlight_usd  # noqa: F401  (registers the schema plugin)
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


@pytest.fixture
def photo_file(tmp_path) -> Path:
    return write_photo(tmp_path / "photo.png", synthetic_photo())


@pytest.fixture(scope="session")
def sample_shot(tmp_path_factory) -> Path:
    """A draft shot of samples/classroom.jpg with the bunny on the table."""
    out = tmp_path_factory.mktemp("shots") / "classroom"
    depthlight_usd.run_shot(SAMPLES / "classroom.jpg", out=out, camera_height_m=1.2, fov_deg=90.0, quality="draft",
                            objects=[depthlight_usd.ObjectSpec(str(SAMPLES / "bunny.ply"), (0.4, 0.76, 2.2), 1.5)],
                            log=lambda *_: None)
    return out


@pytest.fixture
def shot_copy(sample_shot, tmp_path) -> Path:
    dst = tmp_path / "shot"
    shutil.copytree(sample_shot, dst)
    return dst
