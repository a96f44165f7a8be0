"""``depthlight eval --suite hdri``: lighting estimated from crops of real HDR panoramas.

For each panorama (by default the CC0 Poly Haven ones in
``../shared/data/hdri``) and each crop (a heading and a horizontal field of
view), a phone-like LDR photo is made (:func:`~depthlight_usd.eval.probes.panorama_crop`,
auto exposure, clipping, sRGB, 8 bits). The pipeline's own panorama and HDR
stages estimate the 360 HDR panorama from the photo alone; the truth is the
panorama turned to the crop's heading, in the photo's exposure. Both light
three probe spheres at the camera (diffuse, matte silver, mirror:
:func:`~depthlight_usd.eval.probes.probe_spheres`), compared with RMSE,
scale-invariant RMSE and RGB angular error
(:mod:`depthlight_usd.eval.metrics`), the StyleLight / DiffusionLight
protocol. Methods: ``depthlight`` (the default panorama fill and HDR) and
``mirror`` (Khan et al. 2006's fill, the same HDR).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

METHODS = {"depthlight": "classical", "mirror": "mirror"}
SIZES = {"small": {"headings_deg": (0.0, 120.0, 240.0), "fovs_deg": (75.0,), "photo_px": (320, 240),
                   "pano_px": 512, "probe_px": 48, "probe_spp": 36},
         "full": {"headings_deg": tuple(range(0, 360, 45)), "fovs_deg": (60.0, 75.0, 90.0), "photo_px": (640, 480),
                  "pano_px": 1024, "probe_px": 96, "probe_spp": 144}}
SHARED_HDRI = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "hdri"


def default_panoramas() -> list:
    return sorted(SHARED_HDRI.glob("*.hdr")) if SHARED_HDRI.is_dir() else []


def estimate_panorama(photo_path, fov_deg: float, pano_px: int, fill: str) -> np.ndarray:
    """The pipeline's panorama + HDR stages on one photo: radiance, linear Rec.709."""
    from depthlight_usd.core.colour import acescg_to_rec709
    from depthlight_usd.pipeline import ShotParams, validate
    from depthlight_usd.stages.hdr import METHODS as HDR_METHODS
    from depthlight_usd.stages.panorama import panorama_from_inputs

    params = validate(ShotParams(input_path=str(photo_path), camera_height_m=1.5, fov_deg=fov_deg,
                                 input_kind="photo", methods={"panorama": fill}))
    ldr, _ = panorama_from_inputs(params, photo_path, pano_px)
    return np.maximum(acescg_to_rec709(HDR_METHODS.get(None).function(ldr)), 0.0)


def load_panorama(pano_path: Path, width_px: int) -> np.ndarray:
    """An HDR panorama file as linear Rec.709 at ``width_px x width_px / 2``."""
    from depthlight_usd.core import image_io

    hdr = image_io.to_rgb(image_io.read_image(pano_path, what="HDR panorama"))
    return image_io.resize_area(np.maximum(hdr, 0).astype(np.float32), width_px, width_px // 2)


def run_crop(pano_path: Path, hdr: np.ndarray, heading_deg: float, fov_deg: float, size: dict, work: Path) -> dict:
    """One crop of the panorama ``hdr`` (read from ``pano_path``): photo, estimates, probes, errors."""
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import srgb_encode
    from depthlight_usd.eval import metrics
    from depthlight_usd.eval.probes import crop_heading_deg, panorama_crop, probe_spheres
    from depthlight_usd.eval.scenes import phone_exposure, phone_ldr

    width, height = size["photo_px"]
    view = panorama_crop(hdr, fov_deg, heading_deg, width, height)
    exposure = phone_exposure(view)
    name = f"{pano_path.stem}_h{int(heading_deg):03d}_f{int(fov_deg)}"
    photo = work / f"{name}.png"
    image_io.write_png(photo, phone_ldr(view, exposure))
    shift = int(round(crop_heading_deg(hdr.shape[1], heading_deg) / 360 * hdr.shape[1]))
    truth = exposure * np.roll(hdr, shift, axis=1)
    true_probes, disc = probe_spheres(truth, size["probe_px"], size["probe_spp"])
    result = {"panorama": pano_path.name, "heading_deg": heading_deg, "fov_deg": fov_deg, "methods": {}}
    sheet = [srgb_encode(np.clip(np.concatenate(list(true_probes.values()), axis=1), 0, 1))]
    for method, fill in METHODS.items():
        estimate = estimate_panorama(photo, fov_deg, size["pano_px"], fill)
        probes, _ = probe_spheres(estimate, size["probe_px"], size["probe_spp"])
        result["methods"][method] = {
            material: {"rmse": metrics.rmse(probes[material], true_probes[material], disc),
                       "si_rmse": metrics.si_rmse(probes[material], true_probes[material], disc),
                       "angular_deg": metrics.angular_error_deg(probes[material], true_probes[material], disc)}
            for material in true_probes}
        sheet.append(srgb_encode(np.clip(np.concatenate(list(probes.values()), axis=1), 0, 1)))
    image_io.write_png(work / f"{name}_probes.png", np.concatenate(sheet, axis=0))
    return result


def eval_hdri(out, *, size: str = "small", panoramas=None, log=print) -> dict:
    from depthlight_usd.errors import InputFileError, InvalidParameterError

    if size not in SIZES:
        raise InvalidParameterError(f"unknown suite size {size!r}: use {', '.join(SIZES)}")
    settings = SIZES[size]
    panoramas = [Path(p) for p in (panoramas or default_panoramas())]
    if not panoramas:
        raise InputFileError(f"no HDR panoramas: none in {SHARED_HDRI} (give --panorama FILE, repeatable)")
    out = Path(out)
    work = out / "crops"
    work.mkdir(parents=True, exist_ok=True)
    todo = [(p, h, f) for p in panoramas for h in settings["headings_deg"] for f in settings["fovs_deg"]]
    crops, loaded = [], {}
    for i, (pano, heading, fov) in enumerate(todo):
        if pano not in loaded:
            loaded.clear()  # one panorama in memory at a time
            loaded[pano] = load_panorama(pano, settings["pano_px"])
        crops.append(run_crop(pano, loaded[pano], heading, fov, settings, work))
        d = crops[-1]["methods"]
        log(f"[eval] crop {i + 1}/{len(todo)}: {pano.stem} heading {heading:g} fov {fov:g}: diffuse si-RMSE "
            + ", ".join(f"{m} {d[m]['diffuse']['si_rmse']:.4f}" for m in METHODS))
    summary = summarise(crops)
    (out / "results.json").write_text(json.dumps({"suite": "hdri", "size": size, "crops": crops,
                                                  "summary": summary}, indent=2))
    lines = [f"# Real HDR panoramas ({size}): {len(crops)} crops of {len(panoramas)} panoramas", "",
             "| method | material | RMSE mean | si-RMSE mean | si-RMSE worst | angular deg mean |",
             "|---|---|---|---|---|---|"]
    for method in METHODS:
        for material, row in summary[method].items():
            lines.append(f"| {method} | {material} | {row['rmse']:.4g} | {row['si_rmse']:.4g} | "
                         f"{row['si_rmse_worst']:.4g} | {row['angular_deg']:.3g} |")
    lines += ["", f"depthlight's diffuse si-RMSE below mirror's on {100 * summary['diffuse_wins']:.0f} % of crops "
                  "(target >= 80 %)"]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    log(f"wrote {out / 'results.json'}, {out / 'summary.md'}, probe sheets in {work}")
    return {"crops": crops, "summary": summary}


def summarise(crops: list) -> dict:
    summary = {}
    for method in METHODS:
        summary[method] = {}
        for material in crops[0]["methods"][method]:
            values = {k: np.array([c["methods"][method][material][k] for c in crops]) for k in
                      ("rmse", "si_rmse", "angular_deg")}
            summary[method][material] = {"rmse": float(values["rmse"].mean()), "si_rmse": float(values["si_rmse"].mean()),
                                         "si_rmse_worst": float(values["si_rmse"].max()),
                                         "angular_deg": float(values["angular_deg"].mean())}
    wins = [c["methods"]["depthlight"]["diffuse"]["si_rmse"] < c["methods"]["mirror"]["diffuse"]["si_rmse"]
            for c in crops]
    summary["diffuse_wins"] = float(np.mean(wins))
    return summary
