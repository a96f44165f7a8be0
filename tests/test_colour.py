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
    # OCIO evaluates its built-in sRGB curve with a fast float32 pow: up to 2.4e-5 off the exact
    # IEC 61966-2-1 curve over [0, 1] (measured); 1e-4 is 4x that, while a plain gamma-2.2 decode
    # (8.5e-3 off) or a wrong matrix (the next test) would fail
    np.testing.assert_allclose(ours, theirs, atol=1e-4)


def test_srgb_decode_known_values():
    # IEC 61966-2-1 values; the decoder works in float32 (rtol 1e-5 is a few float32 ulps, the
    # reference 0.21404114 = ((0.5 + 0.055) / 1.055) ** 2.4 is typed to 8 digits)
    np.testing.assert_allclose(colour.srgb_decode([0.0, 0.04045, 0.5, 1.0]),
                               [0.0, 0.04045 / 12.92, 0.21404114, 1.0], rtol=1e-5)
    x = np.linspace(0, 1, 11)
    np.testing.assert_allclose(colour.srgb_encode(colour.srgb_decode(x)), x, atol=1e-6)  # float32 round trip


# ---- independent references for the Rec.709 <-> ACEScg matrices -------------------------------
# Published constants, typed here (not read from the package or from colour-science):
# Rec.709 primaries and D65 white (ITU-R BT.709-6), AP1 primaries and the ACES white
# (SMPTE ST 2065-1 / ACES S-2014-004), the Bradford cone response matrix (Lam 1985).
REC709_XY = ((0.64, 0.33), (0.30, 0.60), (0.15, 0.06))
D65_XY = (0.3127, 0.3290)
AP1_XY = ((0.713, 0.293), (0.165, 0.830), (0.128, 0.044))
ACES_WHITE_XY = (0.32168, 0.33767)
BRADFORD = np.array([[0.8951, 0.2664, -0.1614], [-0.7502, 1.7135, 0.0367], [0.0389, -0.0685, 1.0296]])
CAT02 = np.array([[0.7328, 0.4296, -0.1624], [-0.7036, 1.6975, 0.0061], [0.0030, 0.0136, 0.9834]])


def _xyz(xy):
    x, y = xy
    return np.array([x / y, 1.0, (1.0 - x - y) / y])


def _npm(primaries_xy, white_xy):
    """RGB -> XYZ normalised primary matrix (SMPTE RP 177-1993)."""
    p = np.stack([_xyz(xy) for xy in primaries_xy], axis=1)
    return p * np.linalg.solve(p, _xyz(white_xy))


def _von_kries(cone, src_white_xy, dst_white_xy):
    """XYZ -> XYZ chromatic adaptation ``M^-1 diag(M w_dst / M w_src) M``."""
    gain = (cone @ _xyz(dst_white_xy)) / (cone @ _xyz(src_white_xy))
    return np.linalg.solve(cone, np.diag(gain) @ cone)


def _rgb_to_rgb(src, src_white, dst, dst_white, cone=BRADFORD):
    return np.linalg.solve(_npm(dst, dst_white), _von_kries(cone, src_white, dst_white) @ _npm(src, src_white))


def test_matrices_match_bradford_from_first_principles():
    # the module docstring claims Bradford (D65 -> ACES white); each direction is built here on its
    # own from the primaries (the inverse is not derived from the forward matrix). Both are exact
    # double-precision computations from the same published xy: 1e-9 is rounding noise only.
    to_ap1 = _rgb_to_rgb(REC709_XY, D65_XY, AP1_XY, ACES_WHITE_XY)
    to_709 = _rgb_to_rgb(AP1_XY, ACES_WHITE_XY, REC709_XY, D65_XY)
    np.testing.assert_allclose(colour.rec709_to_acescg_matrix(), to_ap1, atol=1e-9)
    np.testing.assert_allclose(colour.acescg_to_rec709_matrix(), to_709, atol=1e-9)
    # the tolerance tells CATs apart: CAT02 (also common in ACES tools) is > 1e-3 away
    cat02 = _rgb_to_rgb(REC709_XY, D65_XY, AP1_XY, ACES_WHITE_XY, cone=CAT02)
    assert np.abs(cat02 - to_ap1).max() > 1e-3


def test_matrices_match_colour_science_bradford():
    import colour as colour_science

    rec709 = colour_science.RGB_COLOURSPACES["ITU-R BT.709"]
    acescg = colour_science.RGB_COLOURSPACES["ACEScg"]
    rgb = np.random.default_rng(2).uniform(-0.5, 4.0, (2, 5, 3))  # batch shape, out-of-gamut and HDR values
    to_ap1 = colour_science.RGB_to_RGB(rgb, rec709, acescg, chromatic_adaptation_transform="Bradford")
    to_709 = colour_science.RGB_to_RGB(rgb, acescg, rec709, chromatic_adaptation_transform="Bradford")
    # float64 on both sides, values up to 4: 1e-9 is rounding noise
    np.testing.assert_allclose(colour.rec709_to_acescg(rgb), to_ap1, atol=1e-9)
    np.testing.assert_allclose(colour.acescg_to_rec709(rgb), to_709, atol=1e-9)


def test_conversions_match_oiio_ocio_linear():
    # white, Rec.709 red, green, blue and a mixed colour through OCIO's built-in config
    pixels = np.array([[[1, 1, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.2, 0.5, 0.9]]], np.float32)
    for src, dst, ours in (("lin_rec709_scene", "lin_ap1_scene", colour.rec709_to_acescg),
                           ("lin_ap1_scene", "lin_rec709_scene", colour.acescg_to_rec709)):
        theirs = oiio.ImageBufAlgo.colorconvert(oiio.ImageBuf(pixels), src, dst).get_pixels(oiio.FLOAT)
        # OCIO applies the matrix in float32: measured <= 5e-8 on these values (<= 1.7); 1e-6 is 20x that
        np.testing.assert_allclose(ours(pixels.astype(np.float64)), theirs, atol=1e-6)


def test_known_values_white_and_saturated_red():
    # white is white in both spaces (both are white-balanced, the CAT maps D65 to the ACES white)
    np.testing.assert_allclose(colour.rec709_to_acescg([1.0, 1.0, 1.0]), [1.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(colour.acescg_to_rec709([1.0, 1.0, 1.0]), [1.0, 1.0, 1.0], atol=1e-12)
    # Rec.709 red in AP1: (0.6130974, 0.07019372, 0.020615593) from OpenImageIO 3.2's built-in
    # OCIO config (lin_rec709_scene -> lin_ap1_scene), typed here to 6 decimals: 5e-7 is the rounding
    np.testing.assert_allclose(colour.rec709_to_acescg([1.0, 0.0, 0.0]), [0.613097, 0.070194, 0.020616], atol=5e-7)
    # AP1 red in Rec.709 is out of gamut (negative G, B): (1.705051, -0.13025641, -0.024003357) from OCIO
    np.testing.assert_allclose(colour.acescg_to_rec709([1.0, 0.0, 0.0]), [1.705051, -0.130256, -0.024003], atol=5e-7)
    # float32 in, float32 out (the photo path); the round trip keeps float32 precision: two float32
    # roundings of values <= 1.7 (eps 6e-8 each) stay far below 1e-6
    rgb32 = np.array([[0.2, 0.5, 0.9]], np.float32)
    assert colour.rec709_to_acescg(rgb32).dtype == np.float32
    np.testing.assert_allclose(colour.acescg_to_rec709(colour.rec709_to_acescg(rgb32)), rgb32, atol=1e-6)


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
        # against the published AP1 primaries and ACES white (typed here, not the package's constant);
        # the header stores float32: 0.713 etc. round by < 3e-8, so 1e-6 only absorbs that
        np.testing.assert_allclose(values, [*np.ravel(AP1_XY), *ACES_WHITE_XY], atol=1e-6)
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
