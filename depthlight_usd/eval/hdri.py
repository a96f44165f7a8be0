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
protocol.

Methods (each with the pipeline's HDR stage on its LDR panorama):

``depthlight``
    the default panorama fill (``classical``);
``mirror``
    Khan et al. 2006's fill, the baseline;
``oracle-fill``
    the photo, and where the photo did not see, the true panorama as the
    same phone would have recorded it (a perfect outpainter): what is left
    is the HDR stage's error;
``oracle-elevation``
    the photo, and where it did not see, the true panorama's mean over
    azimuth at each elevation: the best any fill can do that knows how the
    light varies with elevation but not where around the room it is (a
    diagnostic: how much a fill must know to beat the mirror);
``configured`` (with ``--config``)
    the panorama and HDR methods of a studio config (its inpainting
    network, its outpainter command, its LDR-to-HDR network).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from depthlight_usd.core import logs
from depthlight_usd.core.progress import Progress

METHODS = ("depthlight", "mirror", "oracle-fill", "oracle-elevation")
BASELINE = "mirror"
SIZES = {"small": {"headings_deg": (0.0, 120.0, 240.0), "fovs_deg": (75.0,), "photo_px": (320, 240),
                   "pano_px": 512, "probe_px": 48, "probe_spp": 36},
         "full": {"headings_deg": tuple(range(0, 360, 45)), "fovs_deg": (60.0, 75.0, 90.0), "photo_px": (640, 480),
                  "pano_px": 1024, "probe_px": 96, "probe_spp": 144}}
SHARED_HDRI = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "hdri"


def default_panoramas() -> list:
    return sorted(SHARED_HDRI.glob("*.hdr")) if SHARED_HDRI.is_dir() else []


def method_params(method: str, photo_path, fov_deg: float, cfg=None):
    """The :class:`~depthlight_usd.pipeline.ShotParams` of a pipeline method:
    its panorama and HDR stage methods and options (``configured``: those of
    the loaded config ``cfg``, :func:`~depthlight_usd.core.config.load_config`)."""
    from depthlight_usd.pipeline import ShotParams, validate

    methods, options = {"panorama": "mirror" if method == "mirror" else "classical"}, {}
    if method == "configured":
        methods = {k: v for k, v in cfg.methods.items() if k in ("panorama", "hdr")}
        options = {k: v for k, v in cfg.options.items() if k in ("panorama", "hdr")}
    return validate(ShotParams(input_path=str(photo_path), camera_height_m=1.5, fov_deg=fov_deg,
                               input_kind="photo", methods=methods, options=options))


def estimate_panorama(params, photo_path, pano_px: int, oracle_ldr_rec709=None, oracle: str | None = None):
    """The pipeline's panorama + HDR stages on one photo: radiance, linear Rec.709.

    ``oracle`` (``"fill"`` or ``"elevation"``) replaces the fill of the
    unseen part by the true LDR panorama ``oracle_ldr_rec709`` (sRGB-decoded
    Rec.709, the photo's exposure) or by its mean over azimuth at each row."""
    from depthlight_usd.core.colour import acescg_to_rec709, rec709_to_acescg
    from depthlight_usd.stages.hdr import METHODS as HDR_METHODS
    from depthlight_usd.stages.panorama import (
        panorama_from_inputs,
        photo_acescg,
        project_photo,
    )

    if oracle is None:
        ldr, _ = panorama_from_inputs(params, photo_path, pano_px)
    else:
        seen, mask = project_photo(photo_acescg(photo_path), params.fov_deg, params.tilt_deg, pano_px)
        true_ldr = rec709_to_acescg(oracle_ldr_rec709).astype(np.float32)
        if oracle == "elevation":
            true_ldr = np.broadcast_to(true_ldr.mean(axis=1, keepdims=True), true_ldr.shape)
        ldr = np.where(mask[:, :, None] > 0, seen, true_ldr).astype(np.float32)
    hdr = HDR_METHODS.get(params.method("hdr")).function(ldr, **params.stage_options("hdr"))
    return np.maximum(acescg_to_rec709(hdr), 0.0)


def check_panoramas(panoramas) -> list:
    """The suites' panorama files as paths, each an existing, readable,
    floating-point (radiance) image in the 2:1 lat-long layout; a user's
    mistake raises in one line before any folder is made or any work done."""
    from depthlight_usd.core import image_io
    from depthlight_usd.errors import InputFileError

    if not panoramas:
        raise InputFileError(f"no HDR panoramas: none in {SHARED_HDRI} (give --panorama FILE, repeatable)")
    out = [Path(p) for p in panoramas]
    for pano in out:
        if not pano.is_file():
            raise InputFileError(f"HDR panorama not found: {pano} (give --panorama an existing .hdr/.exr file)")
        width, height = image_io.image_size(pano)  # an unreadable file: one line naming it
        if not image_io.holds_radiance(pano):
            raise InputFileError(f"{pano} holds display values, not radiance (give --panorama a float .hdr/.exr "
                                 f"360 panorama)")
        if width != 2 * height:
            raise InputFileError(f"{pano} is {width}x{height}, not a 2:1 lat-long panorama (give --panorama a 360 "
                                 f"lat-long .hdr/.exr)")
    return out


def load_panorama(pano_path: Path, width_px: int) -> np.ndarray:
    """An HDR panorama file as linear Rec.709 at ``width_px x width_px / 2``."""
    from depthlight_usd.core import image_io

    hdr = image_io.to_rgb(image_io.read_image(pano_path, what="HDR panorama"))
    return image_io.resize_area(np.maximum(hdr, 0).astype(np.float32), width_px, width_px // 2)


def run_crop(pano_path: Path, hdr: np.ndarray, heading_deg: float, fov_deg: float, size: dict, work: Path,
             methods=METHODS, cfg=None) -> dict:
    """One crop of the panorama ``hdr`` (read from ``pano_path``): photo, estimates, probes, errors."""
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import srgb_decode, srgb_encode
    from depthlight_usd.eval import metrics
    from depthlight_usd.eval.probes import crop_shift_px, panorama_crop, probe_spheres
    from depthlight_usd.eval.scenes import phone_exposure, phone_ldr

    width, height = size["photo_px"]
    view = panorama_crop(hdr, fov_deg, heading_deg, width, height)
    exposure = phone_exposure(view)
    name = f"{pano_path.stem}_h{int(heading_deg):03d}_f{int(fov_deg)}"
    photo = work / f"{name}.png"
    image_io.write_png(photo, phone_ldr(view, exposure))
    truth = exposure * np.roll(hdr, crop_shift_px(hdr.shape[1], heading_deg), axis=1)
    true_ldr = srgb_decode(phone_ldr(truth, 1.0))  # the whole panorama as the phone records the photo
    true_probes, disc = probe_spheres(truth, size["probe_px"], size["probe_spp"])
    result = {"panorama": pano_path.name, "heading_deg": heading_deg, "fov_deg": fov_deg, "methods": {}}
    sheet = [srgb_encode(np.clip(np.concatenate(list(true_probes.values()), axis=1), 0, 1))]
    for method in methods:
        params = method_params(method, photo, fov_deg, cfg)
        oracle = method.removeprefix("oracle-") if method.startswith("oracle-") else None
        estimate = estimate_panorama(params, photo, size["pano_px"], true_ldr, oracle)
        probes, _ = probe_spheres(estimate, size["probe_px"], size["probe_spp"])
        result["methods"][method] = {
            material: {"rmse": metrics.rmse(probes[material], true_probes[material], disc),
                       "si_rmse": metrics.si_rmse(probes[material], true_probes[material], disc),
                       "angular_deg": metrics.angular_error_deg(probes[material], true_probes[material], disc)}
            for material in true_probes}
        sheet.append(srgb_encode(np.clip(np.concatenate(list(probes.values()), axis=1), 0, 1)))
    image_io.write_png(work / f"{name}_probes.png", np.concatenate(sheet, axis=0))
    return result


def eval_hdri(out, *, size: str = "small", panoramas=None, config=None, log=logs.info) -> dict:
    """The hdri suite (module docstring) into the folder ``out``: ``results.json``,
    ``summary.md``, ``crops/`` (photos, probe sheets: truth, then one row per
    method). ``config``: a studio config run as the method ``configured``."""
    from depthlight_usd.core.config import load_config
    from depthlight_usd.errors import InvalidParameterError

    if size not in SIZES:
        raise InvalidParameterError(f"unknown suite size {size!r}: use {', '.join(SIZES)}")
    settings = SIZES[size]
    panoramas = check_panoramas(panoramas or default_panoramas())
    methods = METHODS + (("configured",) if config else ())
    cfg = load_config(config) if config else None
    if cfg:
        method_params("configured", panoramas[0], 75.0, cfg)  # unknown methods fail before any work
    out = Path(out)
    work = out / "crops"
    work.mkdir(parents=True, exist_ok=True)
    todo = [(p, h, f) for p in panoramas for h in settings["headings_deg"] for f in settings["fovs_deg"]]
    crops, loaded = [], {}
    progress = Progress(len(todo), log)
    for pano, heading, fov in todo:
        progress.step(f"crop {pano.stem} heading {heading:g} fov {fov:g}")
        if pano not in loaded:
            loaded.clear()  # one panorama in memory at a time
            loaded[pano] = load_panorama(pano, settings["pano_px"])
        crops.append(run_crop(pano, loaded[pano], heading, fov, settings, work, methods, cfg))
        d = crops[-1]["methods"]
        log("    diffuse si-RMSE " + ", ".join(f"{m} {d[m]['diffuse']['si_rmse']:.4f}" for m in methods))
    summary = summarise(crops, methods)
    (out / "results.json").write_text(json.dumps({"suite": "hdri", "size": size, "crops": crops,
                                                  "summary": summary}, indent=2))
    (out / "summary.md").write_text(summary_markdown(summary, methods, size, len(crops), len(panoramas)))
    progress.done(f"{len(crops)} crops")
    log(f"wrote {out / 'results.json'}, {out / 'summary.md'}, probe sheets in {work}")
    return {"crops": crops, "summary": summary}


def summarise(crops: list, methods=METHODS) -> dict:
    """Mean and worst of each metric per method and material, and per method
    the share of crops whose diffuse si-RMSE is below the mirror's
    (``diffuse_wins``)."""
    summary = {"diffuse_wins": {}}
    for method in methods:
        summary[method] = {}
        for material in crops[0]["methods"][method]:
            values = {k: np.array([c["methods"][method][material][k] for c in crops]) for k in
                      ("rmse", "si_rmse", "angular_deg")}
            summary[method][material] = {"rmse": float(values["rmse"].mean()), "si_rmse": float(values["si_rmse"].mean()),
                                         "si_rmse_worst": float(values["si_rmse"].max()),
                                         "angular_deg": float(values["angular_deg"].mean())}
        if method != BASELINE:
            wins = [c["methods"][method]["diffuse"]["si_rmse"] < c["methods"][BASELINE]["diffuse"]["si_rmse"]
                    for c in crops]
            summary["diffuse_wins"][method] = float(np.mean(wins))
    return summary


def summary_markdown(summary: dict, methods, size: str, n_crops: int, n_panoramas: int) -> str:
    lines = [f"# Real HDR panoramas ({size}): {n_crops} crops of {n_panoramas} panoramas", "",
             "| method | material | RMSE mean | si-RMSE mean | si-RMSE worst | angular deg mean |",
             "|---|---|---|---|---|---|"]
    for method in methods:
        for material, row in summary[method].items():
            lines.append(f"| {method} | {material} | {row['rmse']:.4g} | {row['si_rmse']:.4g} | "
                         f"{row['si_rmse_worst']:.4g} | {row['angular_deg']:.3g} |")
    lines += ["", "| method | crops with diffuse si-RMSE below mirror's |", "|---|---|"]
    lines += [f"| {m} | {100 * share:.0f} % |" for m, share in summary["diffuse_wins"].items()]
    lines += ["", f"target: depthlight below mirror on >= 80 % of crops; measured "
                  f"{100 * summary['diffuse_wins']['depthlight']:.0f} %"]
    return "\n".join(lines) + "\n"
