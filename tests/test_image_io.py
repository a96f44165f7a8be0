"""Image I/O details the stages rely on."""

from __future__ import annotations

import numpy as np

from depthlight_usd.core import image_io


def test_grey_png_from_a_2d_array_round_trips(tmp_path):
    mask = np.zeros((16, 32), np.float32)
    mask[:, 8:20] = 1.0
    image_io.write_png(tmp_path / "m.png", mask)
    back = image_io.read_image(tmp_path / "m.png")
    assert back.shape == (16, 32, 1) and np.array_equal(back[:, :, 0], mask)
