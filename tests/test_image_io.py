"""Image I/O details the stages rely on."""

from __future__ import annotations

import numpy as np
import pytest

from depthlight_usd.core import image_io
from depthlight_usd.errors import InputFileError


def test_grey_png_from_a_2d_array_round_trips(tmp_path):
    mask = np.zeros((16, 32), np.float32)
    mask[:, 8:20] = 1.0
    image_io.write_png(tmp_path / "m.png", mask)
    back = image_io.read_image(tmp_path / "m.png")
    assert back.shape == (16, 32, 1) and np.array_equal(back[:, :, 0], mask)


def _write_oriented_tiff(path, stored: np.ndarray, orientation: int):
    oiio = image_io._oiio()
    height, width = stored.shape[:2]
    spec = oiio.ImageSpec(width, height, 1, oiio.UINT8)
    spec.attribute("Orientation", orientation)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    out.write_image(np.ascontiguousarray(stored[:, :, None]))  # (H, W, C): a flat array has the wrong stride
    out.close()


@pytest.mark.parametrize("orientation, shown", [
    (1, lambda s: s),
    (3, lambda s: s[::-1, ::-1]),        # rotated 180 degrees
    (6, lambda s: np.rot90(s, k=-1)),    # stored 90 degrees anticlockwise: shown turned clockwise
    (8, lambda s: np.rot90(s, k=1)),     # stored 90 degrees clockwise: shown turned anticlockwise
])
def test_exif_orientation_is_applied_as_viewers_show_it(tmp_path, orientation, shown):
    """Independent truth: the EXIF definitions (TIFF 6.0 tag 274) as numpy rotations of a 2x3 image."""
    stored = np.arange(6, dtype=np.uint8).reshape(2, 3) * 40
    path = tmp_path / "o.tif"
    _write_oriented_tiff(path, stored, orientation)
    expected = shown(stored).astype(np.float32) / 255.0
    back = image_io.read_image(path)[:, :, 0]
    np.testing.assert_allclose(back, expected, atol=1e-6)  # lossless 8-bit; 1e-6: float rounding of v / 255
    assert image_io.image_size(path) == (expected.shape[1], expected.shape[0])


def test_a_decoder_warning_is_an_error_naming_the_file(tmp_path):
    oiio = image_io._oiio()
    full, cut = tmp_path / "full.jpg", tmp_path / "cut.jpg"
    out = oiio.ImageOutput.create(str(full))
    out.open(str(full), oiio.ImageSpec(64, 48, 3, oiio.UINT8))
    out.write_image(np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8))
    out.close()
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    assert image_io.read_image(full).shape == (48, 64, 3)
    with pytest.raises(InputFileError, match=r"cut\.jpg is damaged or truncated: .*Premature end of JPEG"):
        image_io.read_image(cut)
