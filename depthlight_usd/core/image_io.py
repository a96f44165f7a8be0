"""Image reading and EXR writing through OpenImageIO.

Every EXR the tool writes is tagged as ACEScg: the ``chromaticities`` header
holds the AP1 primaries and the ACES white, ``colorInteropID`` is
``lin_ap1_scene``. Images whose values exceed the half-float range are written
as 32-bit float.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from depthlight_usd.core.colour import ACESCG_INTEROP_ID, AP1_CHROMATICITIES, HALF_MAX
from depthlight_usd.core.files import require_regular_file
from depthlight_usd.core.stderr import native_stderr_silenced
from depthlight_usd.errors import InputFileError, InvalidParameterError, NonFiniteImageError

#: Extensions treated as high dynamic range (linear) on input.
HDR_EXTENSIONS = (".hdr", ".exr")
RECORD_ATTRIBUTE = "depthlight:record"


def _oiio():
    import OpenImageIO as oiio

    return oiio


def read_image(path, *, what: str = "image") -> np.ndarray:
    """Read an image as float32 ``(H, W, C)``, upright.

    8/16-bit files come back in [0, 1] as stored (sRGB-encoded for photos);
    HDR files come back linear, as stored. An EXIF ``Orientation`` other
    than 1 is applied as image viewers do (a portrait phone photo stored
    sideways comes back portrait).

    Raises
    ------
    InputFileError
        When the file is missing, is a folder, is not an image, or its
        decoder reports a problem (a truncated JPEG, PNG or EXR): a warning
        of the decoder is an error here, since the pixels it leaves are made up.
    """
    path = Path(path)
    if not path.exists():
        raise InputFileError(f"{what} not found: {path} (check the path)")
    if path.is_dir():
        raise InputFileError(f"{what} is a folder, not an image file: {path} (give the image file itself)")
    require_regular_file(path, what)
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        oiio.geterror()
        raise InputFileError(
            f"{what} cannot be read as an image: {path} (give a JPEG, PNG, TIFF, EXR or HDR file)"
        )
    try:
        spec = inp.spec()
        if spec.width < 1 or spec.height < 1:
            raise InputFileError(f"{what} has no pixels: {path}")
        orientation = spec.get_int_attribute("Orientation", 1)
        with native_stderr_silenced():  # libpng prints its error there too; it comes back through geterror
            pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        problem = inp.geterror()
    finally:
        inp.close()
    oiio.geterror()  # the global error of a failed read, already reported through the input
    if pixels is None or problem:
        said = " ".join(problem.split()) if problem else "no pixels could be decoded"
        raise InputFileError(f"{what} {path} is damaged or truncated: {said} (re-export the file)")
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if orientation != 1:
        pixels = _reoriented(pixels, orientation)
    return pixels


def _reoriented(pixels: np.ndarray, orientation: int) -> np.ndarray:
    """``pixels`` stored with EXIF ``orientation`` (1-8), turned upright by
    OpenImageIO's ``reorient`` (what viewers show)."""
    oiio = _oiio()
    buf = oiio.ImageBuf(np.ascontiguousarray(pixels))
    buf.specmod().attribute("Orientation", int(orientation))
    upright = oiio.ImageBufAlgo.reorient(buf)
    out = np.asarray(upright.get_pixels(oiio.FLOAT), dtype=np.float32)
    return out.reshape(upright.spec().height, upright.spec().width, -1)


def require_finite(pixels: np.ndarray, path, *, what: str = "image") -> np.ndarray:
    """Raise :class:`NonFiniteImageError` if ``pixels`` has NaN or Inf."""
    bad = ~np.isfinite(pixels)
    if bad.any():
        raise NonFiniteImageError(
            f"{what} {path} has {int(bad.sum())} NaN/Inf values; "
            "fix or clamp them in your compositing package and export again"
        )
    return pixels


def to_rgb(pixels: np.ndarray) -> np.ndarray:
    """First three channels; grey images are repeated to RGB; alpha dropped."""
    if pixels.shape[2] >= 3:
        return np.ascontiguousarray(pixels[:, :, :3])
    return np.repeat(pixels[:, :, :1], 3, axis=2)


def _header(path):
    require_regular_file(path, "image")
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        said = " ".join(oiio.geterror().split())
        raise InputFileError(f"{path} is damaged or truncated, or not an image: {said or 'no header'} (re-export "
                             f"the file)")
    spec = inp.spec()
    inp.close()
    return spec


def image_orientation(path) -> int:
    """The EXIF ``Orientation`` of an image (1: stored upright; 5-8: stored
    on its side, i.e. width and height swap when shown)."""
    return _header(path).get_int_attribute("Orientation", 1)


def holds_radiance(path) -> bool:
    """Whether an image stores floating-point pixels (EXR, HDR, float TIFF:
    linear radiance) rather than 8/16-bit display values."""
    return str(_header(path).format) in ("half", "float", "double")


def channel_names(path) -> tuple:
    """An image's channel names, from its header."""
    return tuple(_header(path).channelnames)


def image_size(path) -> tuple[int, int]:
    """``(width_px, height_px)`` of an image as shown (after its EXIF
    orientation, as :func:`read_image` returns it), without reading its pixels."""
    spec = _header(path)
    if spec.get_int_attribute("Orientation", 1) in (5, 6, 7, 8):
        return spec.height, spec.width
    return spec.width, spec.height


def _temporary_sibling(path: Path) -> Path:
    """A hidden file next to ``path`` with the same extension (written, then renamed)."""
    return path.with_name(f".{path.stem}.part{os.getpid()}{path.suffix}")


def _write_atomic(path: Path, spec, pixels: np.ndarray) -> Path:
    """Write to a hidden sibling, then rename over ``path`` (never half written)."""
    from depthlight_usd.errors import OutputPathError

    oiio = _oiio()
    tmp = _temporary_sibling(path)
    out = oiio.ImageOutput.create(str(tmp))
    if out is None or not out.open(str(tmp), spec):
        raise OutputPathError(f"cannot write {path}: {oiio.geterror()} (check the folder is writable)")
    ok = out.write_image(np.ascontiguousarray(pixels))
    out.close()
    if not ok:
        tmp.unlink(missing_ok=True)
        raise OutputPathError(f"cannot write {path}: {oiio.geterror()}")
    os.replace(tmp, path)
    return path


def write_exr(path, pixels, *, channels=None, record: dict | None = None,
              force_float: bool = False, attributes: dict | None = None) -> Path:
    """Write an ACEScg-tagged EXR (zip compression), byte-identical for identical inputs.

    Parameters
    ----------
    pixels : array ``(H, W)`` or ``(H, W, C)``
    channels : list of str, optional
        Channel names (default R, G, B[, A] or Y / Z for one channel).
    record : dict, optional
        A stage record, stored as the JSON string attribute ``depthlight:record``.
    force_float : bool
        32-bit float even when all values fit in half floats.
    attributes : dict, optional
        Extra header attributes (str, float, int or matrices as 16 floats).
    """
    oiio = _oiio()
    arr = np.asarray(pixels, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    height, width, nch = arr.shape
    if channels is None:
        channels = {1: ["Y"], 3: ["R", "G", "B"], 4: ["R", "G", "B", "A"]}.get(nch) or [f"c{i}" for i in range(nch)]
    finite = arr[np.isfinite(arr)]
    fits_half = finite.size == 0 or float(np.abs(finite).max()) <= HALF_MAX
    fmt = oiio.HALF if (fits_half and not force_float) else oiio.FLOAT
    spec = oiio.ImageSpec(width, height, nch, fmt)
    spec.channelnames = tuple(channels)
    spec.attribute("compression", "zip")
    spec.attribute("chromaticities", oiio.TypeDesc("float[8]"), AP1_CHROMATICITIES)
    spec.attribute("colorInteropID", ACESCG_INTEROP_ID)
    spec.attribute("oiio:ColorSpace", ACESCG_INTEROP_ID)
    # no DateTime (OIIO writes the clock time unless told ""): the same pixels and record give
    # the same bytes, so a re-run stage that changed nothing leaves nothing downstream stale
    spec.attribute("DateTime", "")
    for key, value in (attributes or {}).items():
        if isinstance(value, str):
            spec.attribute(key, value)
        elif isinstance(value, (list, tuple, np.ndarray)) and len(value) == 16:
            spec.attribute(key, oiio.TypeDesc("matrix"), tuple(float(x) for x in np.ravel(value)))
        else:
            spec.attribute(key, value)
    if record is not None:
        spec.attribute(RECORD_ATTRIBUTE, json.dumps(record, sort_keys=True))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _write_atomic(path, spec, arr)


def write_png(path, rgb_encoded, *, record: dict | None = None) -> Path:
    """Write an 8-bit PNG of display-encoded values in [0, 1]."""
    oiio = _oiio()
    arr = np.clip(np.nan_to_num(np.asarray(rgb_encoded, dtype=np.float32)), 0.0, 1.0)
    if arr.ndim == 2:
        arr = arr[:, :, None]  # OIIO takes (H, W, C): a flat array is written with the wrong stride
    height, width, nch = arr.shape
    spec = oiio.ImageSpec(width, height, nch, oiio.UINT8)
    if record is not None:
        spec.attribute(RECORD_ATTRIBUTE, json.dumps(record, sort_keys=True))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _write_atomic(path, spec, arr)


def read_record(path) -> dict | None:
    """The stage record stored in an image header, or None."""
    if not Path(path).exists():
        return None
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        oiio.geterror()
        return None
    text = inp.spec().get_string_attribute(RECORD_ATTRIBUTE)
    inp.close()
    try:
        return json.loads(text) if text else None
    except ValueError:
        return None  # a damaged record: the stage runs again


def resize_area(pixels: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """Resize with OIIO's filtered resize (downscaling averages, no aliasing)."""
    oiio = _oiio()
    src = oiio.ImageBuf(np.ascontiguousarray(pixels, dtype=np.float32))
    nch = pixels.shape[2] if pixels.ndim == 3 else 1
    roi = oiio.ROI(0, int(width_px), 0, int(height_px), 0, 1, 0, nch)
    dst = oiio.ImageBufAlgo.resize(src, roi=roi)
    out = np.asarray(dst.get_pixels(oiio.FLOAT), dtype=np.float32)
    return out.reshape(int(height_px), int(width_px), nch) if pixels.ndim == 3 else out.reshape(int(height_px), int(width_px))


def upsample_bilinear(pixels: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """Enlarge by bilinear interpolation between pixel centres (OIIO's
    ``resample``, edges clamped): for smooth maps, 4-5x faster than
    :func:`resize_area`'s filtered resize."""
    oiio = _oiio()
    src = oiio.ImageBuf(np.ascontiguousarray(pixels, dtype=np.float32))
    nch = pixels.shape[2] if pixels.ndim == 3 else 1
    roi = oiio.ROI(0, int(width_px), 0, int(height_px), 0, 1, 0, nch)
    dst = oiio.ImageBufAlgo.resample(src, interpolate=True, roi=roi)
    out = np.asarray(dst.get_pixels(oiio.FLOAT), dtype=np.float32)
    return out.reshape(int(height_px), int(width_px), nch) if pixels.ndim == 3 else out.reshape(int(height_px), int(width_px))


#: the display every PNG preview and comp is made for
DISPLAY = "sRGB - Display"


def display_views() -> list:
    """The views of :data:`DISPLAY` in OpenImageIO's OCIO config (the
    ``comp.view`` choices)."""
    config = _oiio().ColorConfig()
    return [config.getViewNameByIndex(DISPLAY, i) for i in range(config.getNumViews(DISPLAY))]


def check_view(view, name: str = "view") -> None:
    """One line when ``view`` is not a view of :data:`DISPLAY`, listing them."""
    views = display_views()
    if view not in views:
        raise InvalidParameterError(f"{name} {view!r} is not a view of {DISPLAY!r}; choose one of {', '.join(views)}")


def display_srgb(rgb_acescg: np.ndarray, view: str = "Un-tone-mapped") -> np.ndarray:
    """ACEScg -> sRGB display values in [0, 1] through OpenImageIO's OCIO
    config (``sRGB - Display``, view ``Un-tone-mapped`` by default: the
    photo's pixels come back as they were)."""
    oiio = _oiio()
    buf = oiio.ImageBuf(np.ascontiguousarray(rgb_acescg, dtype=np.float32))
    check_view(view)
    out = oiio.ImageBufAlgo.ociodisplay(buf, DISPLAY, view, ACESCG_INTEROP_ID)
    if out.has_error:
        raise InputFileError(f"OCIO display transform failed: {out.geterror()} (view {view!r})")
    return np.clip(out.get_pixels(oiio.FLOAT), 0.0, 1.0)
