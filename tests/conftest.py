"""Shared fixtures: small synthetic photos made on the fly, and one draft
shot of the bundled sample reused by the USD tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import SAMPLES, copy_shot, synthetic_photo, write_photo  # noqa: E402

import depthlight_usd  # noqa: F401  (registers the schema plugin)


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
    return copy_shot(sample_shot, tmp_path)
