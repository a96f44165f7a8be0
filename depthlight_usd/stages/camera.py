"""Stage ``camera``: the USD camera that took the photo, and the plate.

Writes ``layers/camera.usda`` with ``/World/Camera`` at (0, h, 0) looking
toward +Z, pitched by the tilt, and copies the input into ``source/``. The
plate (the picture objects are composited into) is that copy for a photo, or
a perspective view of the panorama (field of view ``fov_deg``, 3:2) for
panorama inputs, written to ``plate/plate.png`` / ``plate/plate.exr``.

Lens: a horizontal aperture of 36 mm (full-frame), focal length
``f = (36 / 2) / tan(fov / 2)`` mm, vertical aperture ``36 * H / W`` mm,
authored in USD's unit for them, tenths of a scene unit: on the metres stage
18 mm is ``focalLength = 0.18`` (:func:`depthlight_usd.usd.authoring.lens_units_from_mm`).

A plate sequence's camera carries the track (anchored into the shot's world,
:func:`depthlight_usd.sequence.tracks.anchor`): one ``xformOp:transform``
and ``focalLength`` time sample per frame (time code = frame number), the
default values being the reference frame's, and ``depthlight:plate`` time
samples naming each frame's file; the layer carries ``timeCodesPerSecond``,
``framesPerSecond`` and the frame range as ``startTimeCode`` /
``endTimeCode``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from depthlight_usd.core import conventions, image_io, layout
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.authoring import (
    lens_units_from_mm,
    relative_asset,
    set_frame_range,
)

HORIZONTAL_APERTURE_MM = 36.0
PANO_PLATE_SIZE_PX = (1536, 1024)
CLIPPING_RANGE_M = (0.01, 10000.0)


def focal_length_mm(fov_deg: float, horizontal_aperture_mm: float = HORIZONTAL_APERTURE_MM) -> float:
    """Pinhole focal length for a horizontal field of view:
    ``f = (aperture / 2) / tan(fov / 2)``."""
    return 0.5 * horizontal_aperture_mm / np.tan(np.radians(fov_deg) / 2.0)


def _inputs(params, shot_dir):
    return [params.input_path, *([params.sequence["track"]] if params.sequence else [])]


def _parameters(params, preset):
    return {
        "fov_deg": params.fov_deg,
        "tilt_deg": params.tilt_deg,
        "camera_height_m": params.camera_height_m,
        "input_kind": params.input_kind,
        **({"sequence": params.sequence} if params.sequence else {}),
    }


def _compute(ctx) -> list:
    from pxr import Gf, Sdf, UsdGeom

    params = ctx.params
    source = ctx.path(params.source_relpath)
    source.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(params.input_path, source)
    notes = []
    if params.input_kind != "photo":
        _write_pano_plate(ctx, source)
        notes.append(f"plate rendered from the panorama at fov {params.fov_deg:g} deg into {params.plate_relpath}")
    width_px, height_px = image_io.image_size(ctx.path(params.plate_relpath))
    stage = ctx.new_layer(layout.CAMERA_LAYER)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    xf = UsdGeom.Xformable(cam)
    if not params.sequence:
        xf.AddTranslateOp().Set(Gf.Vec3d(*conventions.camera_position_m(params.camera_height_m)))
        xf.AddRotateYOp().Set(180.0)
        xf.AddRotateXOp().Set(float(params.tilt_deg))
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    cam.CreateHorizontalApertureAttr(lens_units_from_mm(HORIZONTAL_APERTURE_MM))
    cam.CreateVerticalApertureAttr(lens_units_from_mm(HORIZONTAL_APERTURE_MM * height_px / width_px))
    cam.CreateFocalLengthAttr(lens_units_from_mm(focal_length_mm(params.fov_deg)))
    cam.CreateClippingRangeAttr(Gf.Vec2f(*CLIPPING_RANGE_M))
    prim = cam.GetPrim()
    plate_attr = prim.CreateAttribute("depthlight:plate", Sdf.ValueTypeNames.Asset, custom=True)
    plate_attr.Set(Sdf.AssetPath(relative_asset(ctx.path(params.plate_relpath), ctx.path(layout.CAMERA_LAYER))))
    prim.CreateAttribute("depthlight:plateResolution", Sdf.ValueTypeNames.Int2, custom=True).Set(
        Gf.Vec2i(width_px, height_px)
    )
    prim.CreateAttribute("depthlight:fovDeg", Sdf.ValueTypeNames.Double, custom=True).Set(float(params.fov_deg))
    prim.SetCustomDataByKey("depthlight:sourcePath", params.input_path)
    if params.sequence:
        notes.append(_author_track(stage, cam, plate_attr, params, width_px / height_px))
    ctx.save_stage(stage, layout.CAMERA_LAYER)
    return notes


def _author_track(stage, cam, plate_attr, params, aspect: float) -> str:
    """The sequence's poses, lenses and plates as time samples (module docstring)."""
    from pxr import Gf, Sdf, UsdGeom

    from depthlight_usd.sequence.frames import frame_path
    from depthlight_usd.sequence.tracks import shot_track

    seq = params.sequence
    track = shot_track(seq, params.camera_height_m, aspect)
    op = UsdGeom.Xformable(cam).AddTransformOp()
    op.Set(Gf.Matrix4d(track.usd_matrix(seq["reference"]).tolist()))
    focal = cam.GetFocalLengthAttr()
    for frame in params.frames:
        op.Set(Gf.Matrix4d(track.usd_matrix(frame).tolist()), float(frame))
        focal.Set(lens_units_from_mm(focal_length_mm(track.fov_deg(frame, params.fov_deg))), float(frame))
        plate_attr.Set(Sdf.AssetPath(str(frame_path(seq["pattern"], frame))), float(frame))
    set_frame_range(stage, seq)
    return f"camera track {seq['track']}: frames {seq['first']}-{seq['last']} at {seq['fps']:g} fps"


def _write_pano_plate(ctx, source: Path) -> None:
    """Perspective view of the input panorama (what a camera with this fov and
    tilt would have seen): the plate for panorama inputs."""
    from depthlight_usd.core.sampling import sample_panorama_for_camera

    params = ctx.params
    pano = image_io.to_rgb(image_io.require_finite(image_io.read_image(source, what="input panorama"), source))
    view = sample_panorama_for_camera(pano, params.fov_deg, params.tilt_deg, *PANO_PLATE_SIZE_PX)
    if params.input_kind == "pano-hdr":
        from depthlight_usd.core.colour import rec709_to_acescg

        ctx.write_exr(params.plate_relpath, rec709_to_acescg(view))
    else:
        ctx.write_png(params.plate_relpath, np.clip(view, 0.0, 1.0))


SPEC = StageSpec(
    name="camera",
    version=2,
    outputs=(layout.CAMERA_LAYER,),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    description="USD camera of the photo (fov, tilt, height) and the plate",
)
