"""Colour: the ACEScg matrices against OpenImageIO's OCIO, EXR tagging."""

import numpy as np
import OpenImageIO as oiio
import pytest

from depthlight_usd.core import colour, image_io


def test_srgb_to_acescg_matches_oiio_ocio():
    rng = np.random.default_rng(1)
    encoded = rng.uniform(0, 1, (8, 8, 3)).astype(np.float32)
    ours = colour.rec709_to_acescg(colour.srgb_decode(encoded))
    buf = oiio.ImageBuf(encoded)
    theirs = oiio.ImageBufAlgo.colorconvert(buf, "srgb_rec709_scene", "lin_ap1_scene").get_pixels(oiio.FLOAT)
    # OCIO's sRGB curve and matrix run in float32 (and its LUT-free path differs by ~1e-4)
    np.testing.assert_allclose(ours, theirs, atol=5e-4)


def test_srgb_decode_known_values():
    np.testing.assert_allclose(colour.srgb_decode([0.0, 0.04045, 0.5, 1.0]),
                               [0.0, 0.04045 / 12.92, 0.21404114, 1.0], rtol=1e-5)
    x = np.linspace(0, 1, 11)
    np.testing.assert_allclose(colour.srgb_encode(colour.srgb_decode(x)), x, atol=1e-6)


def test_matrices_invert_and_keep_white():
    m = colour.rec709_to_acescg_matrix()
    np.testing.assert_allclose(m @ colour.acescg_to_rec709_matrix(), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-6)  # white stays white (adapted)


def test_exr_header_carries_ap1_and_big_values_survive(tmp_path):
    import OpenEXR

    path = tmp_path / "x.exr"
    pixels = np.full((4, 6, 3), 1.0e6, np.float32)
    pixels[0, 0] = [0.25, 70000.0, 3.0]
    image_io.write_exr(path, pixels)
    with OpenEXR.File(str(path)) as f:
        header = f.header()
        chroma = header["chromaticities"]
        values = [chroma.red.x, chroma.red.y, chroma.green.x, chroma.green.y, chroma.blue.x, chroma.blue.y,
                  chroma.white.x, chroma.white.y] if hasattr(chroma, "red") else list(np.ravel(chroma))
        np.testing.assert_allclose(values, colour.AP1_CHROMATICITIES, atol=1e-6)
        assert header["colorInteropID"] == "lin_ap1_scene"
    back = image_io.read_image(path)
    np.testing.assert_array_equal(back, pixels)  # 32-bit float: exact


def test_half_used_when_values_fit(tmp_path):
    path = tmp_path / "h.exr"
    image_io.write_exr(path, np.full((2, 2, 3), 0.5, np.float32))
    assert oiio.ImageInput.open(str(path)).spec().format == oiio.HALF


def test_nan_exr_is_refused(tmp_path):
    from depthlight_usd.errors import NonFiniteImageError

    path = tmp_path / "n.exr"
    pixels = np.ones((3, 3, 3), np.float32)
    pixels[1, 1, 0] = np.nan
    image_io.write_exr(path, pixels, force_float=True)
    with pytest.raises(NonFiniteImageError, match="NaN"):
        image_io.require_finite(image_io.read_image(path), path)
