"""``depthlight bench --sequence``: what a plate sequence buys and what the farm costs.

1. **Fusion**: a procedural room (:func:`depthlight_usd.eval.scenes.room`)
   rendered as a true HDR panorama; a camera pans across it over 48 frames
   (known poses, a locked exposure, phone-like 8-bit frames); the panorama
   stage fuses 1, 4, 12 and 48 of them (every 48th, 12th, 4th, every frame).
   A diffuse probe sphere lit by the estimate is compared with the one lit
   by the truth (scale-invariant RMSE, the hdri suite's protocol:
   :mod:`depthlight_usd.eval.hdri`) for two estimates: the hdr stage on the
   filled panorama (the hdri suite's pipeline: panorama and hdr stages),
   and the shot's light-fitted HDR panorama ``pano_hdr.exr`` (``depthlight
   run`` of the sequence at ``draft``, every stage).
   Printed: the seen fraction of the sphere (solid-angle weighted) and both
   errors per count, and what every texel seen gives (``360``: the true LDR
   panorama through the hdr stage, and as a ``pano-ldr`` shot): the floor
   no fusion can go below.
2. **Farm**: frames per minute at ``draft`` of the same shot's frames
   rendered and composited serially and on a ``LocalCluster`` of 2 workers,
   and whether the two runs wrote byte-identical EXRs.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import numpy as np

from depthlight_usd.core import conventions, image_io, layout, logs

FIRST_FRAME = 1001
FRAME_COUNTS = (1, 4, 12, 48)
#: the camera's height above the room's floor (metres) the shots are built with
CAMERA_HEIGHT_M = 1.5


def pan_headings_deg(n_frames: int, pan_deg: float, pano_width_px: int) -> list:
    """``n_frames`` headings from 0 to ``pan_deg`` (positive: toward +X),
    each snapped to a whole column of a ``pano_width_px`` panorama so a crop
    re-projects exactly (:func:`depthlight_usd.eval.probes.crop_shift_px`)."""
    step = 360.0 / pano_width_px
    return [round(pan_deg * k / max(1, n_frames - 1) / step) * step for k in range(n_frames)]


def write_pan_plate(folder, pano_rec709: np.ndarray, headings_deg, fov_deg: float, size_px, exposure: float,
                    first: int = FIRST_FRAME) -> str:
    """The frames a camera at the panorama's centre sees at each heading,
    exposed by ``exposure`` like a phone (8-bit sRGB PNG): ``plate.####.png``
    in ``folder``; returns that pattern."""
    from depthlight_usd.eval.probes import panorama_crop
    from depthlight_usd.eval.scenes import phone_ldr

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    width, height = size_px
    for k, heading in enumerate(headings_deg):
        view = panorama_crop(pano_rec709, fov_deg, heading, width, height)
        image_io.write_png(folder / f"plate.{first + k:04d}.png", phone_ldr(view, exposure))
    return str(folder / "plate.####.png")


def write_csv_track(path, headings_deg, fov_deg: float, camera_height_m: float, *, first: int = FIRST_FRAME,
                    origin_m=(0.0, 0.0, 0.0), yaw_offset_deg: float = 0.0) -> Path:
    """A CSV track (docs/sequences.md) of a camera at ``origin + (0, h, 0)``
    turning to each heading, in a track space turned by ``yaw_offset_deg``
    about +Y from the shot's (rotation ZXY: ``ry = 180 + heading + offset``,
    a camera looks down its -Z)."""
    lines = ["frame,tx_m,ty_m,tz_m,rx_deg,ry_deg,rz_deg,hfov_deg"]
    x, y, z = (float(c) for c in origin_m)
    for k, heading in enumerate(headings_deg):
        lines.append(f"{first + k},{x!r},{y + camera_height_m!r},{z!r},0,{180.0 + heading + yaw_offset_deg!r},0,"
                     f"{fov_deg!r}")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def seen_fraction(mask: np.ndarray) -> float:
    """The part of the sphere a mask covers, weighted by solid angle: ``sum(mask dOmega) / 4 pi``."""
    height, width = mask.shape
    return float((mask * conventions.pixel_solid_angle_sr(width, height)).sum() / (4.0 * math.pi))


def room_truth(seed: int, pano_width_px: int, spp: int) -> np.ndarray:
    """A procedural room's true HDR panorama (linear Rec.709) at its camera."""
    from depthlight_usd.eval import scenes

    r = scenes.room(seed)
    radiance, _distance = scenes.render_panorama(scenes.room_shapes(r), scenes.Frame.level(r.camera_height_m),
                                                 pano_width_px, spp)
    return np.maximum(radiance, 0.0).astype(np.float32)


def fusion_table(work, *, seed: int = 0, n_frames: int = 48, pan_deg: float = 345.0, fov_deg: float = 60.0,
                 pano_width_px: int = 256, photo_px=(160, 120), probe_px: int = 48, probe_spp: int = 36,
                 counts=FRAME_COUNTS, log=logs.info) -> tuple:
    """Rows ``{frames, seen, hdr_si_rmse, shot_si_rmse}`` (module docstring,
    part 1), the last one with every texel seen (``frames`` = "360"); and
    the plate's pattern and track."""
    from depthlight_usd.core.colour import (
        acescg_to_rec709,
        rec709_to_acescg,
        srgb_decode,
    )
    from depthlight_usd.eval import metrics
    from depthlight_usd.eval.probes import panorama_crop, probe_spheres
    from depthlight_usd.eval.scenes import phone_exposure, phone_ldr
    from depthlight_usd.pipeline import ShotParams, run_shot
    from depthlight_usd.stages.hdr import METHODS as HDR_METHODS
    from depthlight_usd.stages.panorama import (
        fill_classical,
        fused_sequence,
        photo_acescg,
    )

    work = Path(work)
    truth = room_truth(seed, pano_width_px, spp=16)
    headings = pan_headings_deg(n_frames, pan_deg, pano_width_px)
    exposure = phone_exposure(panorama_crop(truth, fov_deg, headings[0], *photo_px))
    pattern = write_pan_plate(work / "plate", truth, headings, fov_deg, photo_px, exposure)
    track = write_csv_track(work / "track.csv", headings, fov_deg, CAMERA_HEIGHT_M)
    true_probes, disc = probe_spheres(exposure * truth, probe_px, probe_spp)

    def diffuse_error(hdr_acescg) -> float:
        hdr = image_io.resize_area(np.maximum(acescg_to_rec709(hdr_acescg), 0.0).astype(np.float32),
                                   pano_width_px, pano_width_px // 2)
        probes, _ = probe_spheres(hdr, probe_px, probe_spp)
        return float(metrics.si_rmse(probes["diffuse"], true_probes["diffuse"], disc))

    def shot_error(out: Path) -> float:
        return diffuse_error(image_io.read_image(out / layout.PANO_HDR)[..., :3])

    rows = []
    for count in counts:
        step = max(1, n_frames // count)
        sequence = {"pattern": pattern, "first": FIRST_FRAME, "last": FIRST_FRAME + n_frames - 1,
                    "reference": FIRST_FRAME, "track": str(track), "step": step, "fps": 24.0}
        reference = str(Path(pattern).with_name(f"plate.{FIRST_FRAME:04d}.png"))
        params = ShotParams(input_path=reference, camera_height_m=CAMERA_HEIGHT_M, fov_deg=fov_deg,
                            input_kind="photo", sequence=sequence)
        seen_pano, mask, used = fused_sequence(params, pano_width_px)
        ldr = fill_classical(photo_acescg(reference), seen_pano, mask, fov_deg, 0.0, pano_width_px)
        out = work / f"shot_{len(used)}"
        run_shot(pattern, out=out, camera_height_m=CAMERA_HEIGHT_M, quality="draft",
                 frames=f"{FIRST_FRAME}-{FIRST_FRAME + n_frames - 1}", camera_track=str(track), frame_step=step,
                 force=True, log=lambda *_: None)
        rows.append({"frames": len(used), "seen": seen_fraction(mask),
                     "hdr_si_rmse": diffuse_error(HDR_METHODS.get(None).function(ldr)), "shot_si_rmse": shot_error(out)})
        log(f"[sequence] room {seed}, {len(used):>2} frames: seen {100 * rows[-1]['seen']:.1f} % of the sphere, "
            f"diffuse si-RMSE hdr stage {rows[-1]['hdr_si_rmse']:.4f}, shot {rows[-1]['shot_si_rmse']:.4f}")
    true_srgb = phone_ldr(exposure * truth, 1.0)  # the whole room as the frames record it
    true_ldr = rec709_to_acescg(srgb_decode(true_srgb)).astype(np.float32)
    pano_file = work / "true_ldr.png"
    image_io.write_png(pano_file, true_srgb)
    out = work / "shot_360"
    run_shot(pano_file, out=out, camera_height_m=CAMERA_HEIGHT_M, fov_deg=fov_deg, input_kind="pano-ldr",
             quality="draft", force=True, log=lambda *_: None)
    rows.append({"frames": "360", "seen": 1.0, "hdr_si_rmse": diffuse_error(HDR_METHODS.get(None).function(true_ldr)),
                 "shot_si_rmse": shot_error(out)})
    log(f"[sequence] room {seed}, all seen: diffuse si-RMSE hdr stage {rows[-1]['hdr_si_rmse']:.4f}, shot "
        f"{rows[-1]['shot_si_rmse']:.4f} (the floor)")
    return rows, pattern, str(track)


def farm_rate(pattern: str, track: str, work, *, n_frames: int = 8, workers: int = 2, log=logs.info) -> dict:
    """Frames per minute of render + comp at ``draft`` (module docstring,
    part 2): one shot of the pan's first ``n_frames`` frames, its frames
    rendered serially into one copy and on a LocalCluster of ``workers``
    into another; ``identical``: whether the two wrote the same bytes."""
    from depthlight_usd.eval.scenes import sphere_usd
    from depthlight_usd.farm.batch import dask_client, render_sequence
    from depthlight_usd.pipeline import ObjectSpec, run_shot

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    ball = sphere_usd(work / "ball.usda", radius_m=0.25)
    shot = work / "serial"
    if shot.exists():
        shutil.rmtree(shot)
    start = time.monotonic()
    run_shot(pattern, out=shot, camera_height_m=1.5, quality="draft", frames=f"{FIRST_FRAME}-{FIRST_FRAME + n_frames - 1}",
             camera_track=track, objects=[ObjectSpec(str(ball), (0.3, 0.9, 3.0), 1.0)], log=lambda *_: None)
    estimate_s = time.monotonic() - start
    parallel = work / f"workers{workers}"
    if parallel.exists():
        shutil.rmtree(parallel)
    shutil.copytree(shot, parallel)
    serial = render_sequence(shot, log=lambda *_: None)
    client = dask_client(None, workers)
    try:
        client.run(lambda: __import__("mitsuba"))  # worker start-up is not frame time
        dask = render_sequence(parallel, client=client, chunk=1, log=lambda *_: None)
    finally:
        client.close()
    files = sorted(p.relative_to(shot) for p in shot.glob("*/*.*.exr"))
    identical = all((shot / f).read_bytes() == (parallel / f).read_bytes() for f in files)
    result = {"frames": n_frames, "estimate_s": estimate_s, "serial_fpm": 60.0 * n_frames / serial["seconds"],
              "workers": workers, "dask_fpm": 60.0 * n_frames / dask["seconds"], "identical": identical,
              "exr_files": len(files)}
    log(f"[sequence] {n_frames} frames at draft: serial {result['serial_fpm']:.2f} frames/min, {workers} workers "
        f"{result['dask_fpm']:.2f} frames/min; {len(files)} EXRs byte-identical: {identical}")
    return result


def bench_sequence(work, *, seeds=(0, 9, 10), log=logs.info) -> dict:
    """Both parts (module docstring); prints the tables and returns them."""
    work = Path(work)
    tables = {}
    for seed in seeds:
        tables[seed], pattern, track = fusion_table(work / f"room{seed}", seed=seed, log=log)
    farm = farm_rate(pattern, track, work / "farm", log=log)
    header = ("| room | frames used | seen (sphere) | hdr stage: diffuse si-RMSE | / 1 frame | shot (light fit): "
              "diffuse si-RMSE | / 1 frame |")
    lines = [header, "|---|---|---|---|---|---|---|"]
    for seed, rows in tables.items():
        hdr_1, shot_1 = rows[0]["hdr_si_rmse"], rows[0]["shot_si_rmse"]
        for row in rows:
            lines.append(f"| {seed} | {row['frames']} | {100 * row['seen']:.1f} % | {row['hdr_si_rmse']:.4f} | "
                         f"{row['hdr_si_rmse'] / hdr_1:.2f} | {row['shot_si_rmse']:.4f} | "
                         f"{row['shot_si_rmse'] / shot_1:.2f} |")
    lines += ["", "| frames | serial frames/min | 2 workers frames/min | byte-identical |", "|---|---|---|---|",
              f"| {farm['frames']} | {farm['serial_fpm']:.2f} | {farm['dask_fpm']:.2f} | {farm['identical']} |"]
    print("\n".join(lines))
    return {"fusion": tables, "farm": farm}
