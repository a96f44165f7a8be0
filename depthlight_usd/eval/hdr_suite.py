"""``depthlight eval --suite hdr``: the HDR and light stages in isolation.

For each true 360 HDR panorama (by default the CC0 Poly Haven ones in
``../shared/data/hdri``), a phone records the whole sphere
(:func:`~depthlight_usd.eval.scenes.phone_exposure`: auto exposure with the
geometric-mean luminance at 0.18; :func:`~depthlight_usd.eval.scenes.phone_ldr`:
clipped, sRGB, 8 bits): a 360 LDR panorama, nothing outpainted. The pipeline
runs on it exactly as ``depthlight run PNG --input-kind pano-ldr
--camera-height 1.6 --quality draft`` does (:func:`depthlight_usd.run_shot`),
and two of its textures are compared with the truth in the same exposure
(``truth_rec709 x exposure`` in ACEScg, resized to the texture's size):

``itm``
    ``textures/pano_hdr_estimate.exr``: the hdr stage alone (inverse tone
    mapping; what ``--light-method none`` would make the emission texture);
``itm+light``
    ``textures/pano_hdr.exr``: after the light stage refitted the light
    intensities so the reconstructed room re-renders the panorama.

Metrics (radiance: the mean of the three ACEScg channels; ``dOmega`` from
:func:`~depthlight_usd.core.conventions.pixel_solid_angle_sr`):

``energy_ratio``
    mean radiance over the sphere ``sum L dOmega / 4 pi``, estimate / truth;
``irradiance_ratio_mean`` / ``irradiance_ratio_up``
    irradiance on a diffuse probe ``E(n) = sum L max(n . d, 0) dOmega`` for
    the 6 axis normals: the mean of the 6 ratios estimate / truth, and the
    one facing up (+Y);
``irradiance_rel_rmse``
    ``sqrt(mean_n (E_est(n) - E_true(n))^2) / mean_n E_true(n)``.

Targets: the energy ratio within 0.8 - 1.25 indoors, 0.5 - 2 outdoors (a sun
clipped to a few texels is harder). Outdoor panoramas are named by file stem
(``--outdoor``; default :data:`OUTDOOR`).

:func:`calibrate_itm` fits the itm gain law's ``light_gain`` and
``size_exponent`` to the true energy of the clipped regions of the same
phone-exposed panoramas, leave-one-panorama-out (``--calibrate``).
"""

from __future__ import annotations

import inspect
import json
import shutil
import time
from pathlib import Path

import numpy as np

from depthlight_usd.core import logs
from depthlight_usd.core.progress import Progress
from depthlight_usd.core.sampling import sphere_mean_radiance
from depthlight_usd.eval import hdri

#: the folder of the default panoramas (the hdri suite's); tests point it elsewhere
SHARED_HDRI = hdri.SHARED_HDRI
#: file stems (or their prefix before ``_1k`` ...) of the outdoor panoramas in ../shared/data/hdri
OUTDOOR = ("kiara_1_dawn", "venice_sunset")
#: target range of the energy ratio per class
TARGETS = {"indoor": (0.8, 1.25), "outdoor": (0.5, 2.0)}
COLUMNS = ("itm", "itm+light")
#: texture of each column in the shot
TEXTURES = {"itm": "textures/pano_hdr_estimate.exr", "itm+light": "textures/pano_hdr.exr"}
#: small: the first two indoor panoramas (alphabetically) and every outdoor one, at 512 px; full: all at 1024
SIZES = {"small": {"pano_px": 512, "indoor": 2}, "full": {"pano_px": 1024, "indoor": None}}
CAMERA_HEIGHT_M = 1.6
QUALITY = "draft"
#: the diffuse probe's 6 normals, world frame (+Y up, +Z forward, +X left)
NORMALS = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
           "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}


def default_panoramas() -> list:
    """The ``.hdr`` files of :data:`SHARED_HDRI`, sorted; none when it is not there."""
    folder = Path(SHARED_HDRI)
    return sorted(folder.glob("*.hdr")) if folder.is_dir() else []


def outdoor_names(names=None) -> tuple:
    """``--outdoor`` values (repeatable, comma-separated) as a tuple of stems;
    ``None``: :data:`OUTDOOR`."""
    if names is None:
        return OUTDOOR
    return tuple(n.strip() for item in names for n in str(item).split(",") if n.strip())


def is_outdoor(path, outdoor=OUTDOOR) -> bool:
    """Whether a panorama file is outdoor: its stem is a name of ``outdoor``
    or starts with one followed by ``_`` (``venice_sunset`` names
    ``venice_sunset_1k.hdr``)."""
    stem = Path(path).stem
    return any(stem == name or stem.startswith(name + "_") for name in outdoor)


def pick_panoramas(panoramas, size: str, outdoor=OUTDOOR) -> list:
    """The size's selection of the default panoramas: small, the first two
    indoor ones alphabetically and every outdoor one; full, all."""
    keep = SIZES[size]["indoor"]
    if keep is None:
        return list(panoramas)
    ordered = sorted(panoramas, key=lambda p: Path(p).name)
    indoor = [p for p in ordered if not is_outdoor(p, outdoor)][:keep]
    return [p for p in ordered if p in indoor or is_outdoor(p, outdoor)]


# ------------------------------------------------------------------ metrics
def _radiance(pano: np.ndarray) -> np.ndarray:
    pano = np.asarray(pano, np.float64)
    return pano.mean(axis=-1) if pano.ndim == 3 else pano


def probe_irradiance(pano: np.ndarray) -> dict:
    """Irradiance ``E(n) = sum L max(n . d, 0) dOmega`` on a diffuse probe at
    the camera for each normal of :data:`NORMALS`."""
    from depthlight_usd.core.conventions import (
        panorama_directions,
        pixel_solid_angle_sr,
    )

    radiance = _radiance(pano)
    height, width = radiance.shape
    weighted = radiance * pixel_solid_angle_sr(width, height)
    dirs = panorama_directions(width, height)
    return {name: float((weighted * np.maximum(dirs @ np.asarray(n), 0.0)).sum()) for name, n in NORMALS.items()}


def compare(estimate: np.ndarray, truth: np.ndarray) -> dict:
    """The metrics of the module docstring, ``estimate`` against ``truth``
    (same size, same colour space)."""
    e_est, e_true = probe_irradiance(estimate), probe_irradiance(truth)
    est, true = np.array(list(e_est.values())), np.array(list(e_true.values()))
    ratios = est / np.maximum(true, 1e-30)
    energy_est, energy_true = sphere_mean_radiance(estimate), sphere_mean_radiance(truth)
    return {"energy": energy_est, "energy_true": energy_true,
            "energy_ratio": energy_est / max(energy_true, 1e-30),
            "irradiance": e_est, "irradiance_true": e_true,
            "irradiance_ratio_mean": float(ratios.mean()),
            "irradiance_ratio_up": float(e_est["+y"] / max(e_true["+y"], 1e-30)),
            "irradiance_rel_rmse": float(np.sqrt(np.mean((est - true) ** 2)) / max(true.mean(), 1e-30))}


def in_target(energy_ratio: float, outdoor: bool) -> bool:
    low, high = TARGETS["outdoor" if outdoor else "indoor"]
    return bool(low <= energy_ratio <= high)


# -------------------------------------------------------------------- suite
def phone_panorama(truth_rec709: np.ndarray):
    """``(exposure, ldr_encoded)``: the panorama as a phone records it (auto
    exposure, clip, sRGB, 8 bits; :mod:`depthlight_usd.eval.scenes`)."""
    from depthlight_usd.eval.scenes import phone_exposure, phone_ldr

    exposure = phone_exposure(truth_rec709)
    return exposure, phone_ldr(truth_rec709, exposure)


def _light_fit_record(path) -> dict | None:
    """The light stage's ``depthlight:lightFit`` header of pano_hdr.exr."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        oiio.geterror()
        return None
    text = inp.spec().get_string_attribute("depthlight:lightFit")
    inp.close()
    return json.loads(text) if text else None


def run_panorama(pano_path, width_px: int, work: Path, outdoor=OUTDOOR) -> dict:
    """One panorama: phone LDR -> ``run_shot(..., input_kind="pano-ldr")`` ->
    the metrics of both columns against the truth in the phone's exposure."""
    from depthlight_usd import run_shot
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import rec709_to_acescg

    pano_path = Path(pano_path)
    start = time.perf_counter()
    truth = hdri.load_panorama(pano_path, width_px)
    exposure, ldr = phone_panorama(truth)
    png = image_io.write_png(work / f"{pano_path.stem}_ldr.png", ldr)
    shot = work / pano_path.stem
    if shot.exists():
        shutil.rmtree(shot)  # a fresh shot: a stage record does not see a changed method default
    run_shot(png, out=shot, input_kind="pano-ldr", camera_height_m=CAMERA_HEIGHT_M, quality=QUALITY,
             log=lambda *_: None)
    result = {"panorama": pano_path.name, "class": "outdoor" if is_outdoor(pano_path, outdoor) else "indoor",
              "exposure": exposure, "clipped_share": float((ldr.max(axis=-1) >= 1.0).mean()), "columns": {}}
    for column in COLUMNS:
        estimate = image_io.read_image(shot / TEXTURES[column])[..., :3]
        height, width = estimate.shape[:2]
        true_acescg = rec709_to_acescg(image_io.resize_area((exposure * truth).astype(np.float32), width, height))
        row = compare(estimate, true_acescg)
        row["in_target"] = in_target(row["energy_ratio"], result["class"] == "outdoor")
        result["columns"][column] = row
    fit = _light_fit_record(shot / TEXTURES["itm+light"]) or {}
    result["light_fit"] = {k: fit.get(k) for k in ("skipped", "receivers", "residual_rel_median_before",
                                                   "residual_rel_median", "energy_ratio", "seconds")}
    result["seconds"] = time.perf_counter() - start
    return result


def _resolve(size: str, panoramas, outdoor):
    """``(settings, panoramas)``: the given ones as they are, else the size's
    pick of the defaults; a user's mistake raises before any work."""
    from depthlight_usd.errors import InvalidParameterError

    if size not in SIZES:
        raise InvalidParameterError(f"unknown suite size {size!r}: use {', '.join(SIZES)}")
    chosen = list(panoramas) if panoramas else pick_panoramas(default_panoramas(), size, outdoor)
    chosen = hdri.check_panoramas(chosen)
    unknown = [name for name in outdoor if not any(is_outdoor(p, (name,)) for p in chosen)]
    if unknown and tuple(outdoor) != OUTDOOR:  # a name the user gave that names none of the panoramas
        raise InvalidParameterError(f"--outdoor {', '.join(unknown)} names none of the panoramas "
                                    f"({', '.join(Path(p).stem for p in chosen)}); give their file stems")
    return SIZES[size], chosen


def eval_hdr(out, *, size: str = "small", panoramas=None, outdoor=None, log=logs.info) -> dict:
    """The hdr suite (module docstring) into the folder ``out``:
    ``results.json``, ``summary.md`` and ``shots/`` (each panorama's phone
    LDR and shot). ``panoramas``: files to use (all of them, at the size's
    width); default the size's pick of :func:`default_panoramas`."""
    outdoor = outdoor_names(outdoor)
    settings, panoramas = _resolve(size, panoramas, outdoor)
    out = Path(out)
    work = out / "shots"
    work.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = []
    progress = Progress(len(panoramas), log)
    for pano in panoramas:
        progress.step(f"panorama {pano.stem}")
        rows.append(run_panorama(pano, settings["pano_px"], work, outdoor))
        c = rows[-1]["columns"]
        log(f"    {pano.stem}: energy ratio itm {c['itm']['energy_ratio']:.3f}, "
            f"itm+light {c['itm+light']['energy_ratio']:.3f}")
    seconds = time.perf_counter() - start
    summary = summarise(rows)
    record = {"suite": "hdr", "size": size, "pano_px": settings["pano_px"], "quality": QUALITY,
              "camera_height_m": CAMERA_HEIGHT_M, "outdoor": list(outdoor), "targets": TARGETS,
              "itm_defaults": itm_defaults(), "seconds": seconds, "panoramas": rows, "summary": summary}
    (out / "results.json").write_text(json.dumps(record, indent=2))
    (out / "summary.md").write_text(summary_markdown(rows, summary, size, seconds))
    progress.done(f"{len(rows)} panoramas")
    log(f"wrote {out / 'results.json'}, {out / 'summary.md'}, shots in {work}")
    return record


def summarise(rows: list) -> dict:
    """Per class and column: how many panoramas, how many in the target range,
    and the median energy ratio."""
    summary = {}
    for cls in ("indoor", "outdoor"):
        members = [r for r in rows if r["class"] == cls]
        if not members:
            continue
        summary[cls] = {"count": len(members), "target": list(TARGETS[cls])}
        for column in COLUMNS:
            ratios = [r["columns"][column]["energy_ratio"] for r in members]
            summary[cls][column] = {"in_target": int(sum(r["columns"][column]["in_target"] for r in members)),
                                    "energy_ratio_median": float(np.median(ratios)),
                                    "irradiance_rel_rmse_median": float(np.median(
                                        [r["columns"][column]["irradiance_rel_rmse"] for r in members]))}
    return summary


def summary_markdown(rows: list, summary: dict, size: str, seconds: float) -> str:
    lines = [f"# HDR and light stages on {len(rows)} phone-exposed 360 panoramas ({size}, {seconds:.0f} s)", "",
             "Columns per metric: itm alone (pano_hdr_estimate.exr) / itm + light fit (pano_hdr.exr).", "",
             ("| panorama | class | energy ratio | irradiance ratio mean | irradiance ratio up | "
             "irradiance rel. RMSE | clipped |"), "|---|---|---|---|---|---|---|"]
    for r in rows:
        a, b = r["columns"]["itm"], r["columns"]["itm+light"]
        cells = [f"{a[k]:.3f} / {b[k]:.3f}" for k in ("energy_ratio", "irradiance_ratio_mean",
                                                        "irradiance_ratio_up", "irradiance_rel_rmse")]
        lines.append(f"| {Path(r['panorama']).stem} | {r['class']} | {' | '.join(cells)} | "
                     f"{100 * r['clipped_share']:.2f} % |")
    lines += ["", ("| class | target energy ratio | panoramas | in range: itm | in range: itm + light | "
                  "median energy ratio: itm / itm + light |"), "|---|---|---|---|---|---|"]
    for cls, s in summary.items():
        lines.append(f"| {cls} | {s['target'][0]:g} - {s['target'][1]:g} | {s['count']} | "
                     f"{s['itm']['in_target']} / {s['count']} | {s['itm+light']['in_target']} / {s['count']} | "
                     f"{s['itm']['energy_ratio_median']:.3f} / {s['itm+light']['energy_ratio_median']:.3f} |")
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------- calibration
def itm_defaults() -> dict:
    """The keyword defaults of :func:`depthlight_usd.stages.hdr.inverse_tone_map`."""
    from depthlight_usd.stages.hdr import inverse_tone_map

    return {name: p.default for name, p in inspect.signature(inverse_tone_map).parameters.items()
            if p.default is not inspect.Parameter.empty}


def region_table(truth_rec709: np.ndarray, name: str = "") -> dict:
    """The clipped regions of a panorama as a phone records it, with what the
    gain law needs to give each region's itm energy for any parameters.

    The phone LDR (:func:`phone_panorama`) is decoded as the panorama stage
    decodes a ``pano-ldr`` PNG (sRGB -> linear Rec.709 -> ACEScg). Regions
    are the itm's (any Rec.709 channel of the sRGB value at or above its
    ``clip_threshold``, labelled by :func:`~depthlight_usd.core.sampling.label_wrapped`).
    Inside region ``k`` the itm radiance is ``L_lin (1 + (g_k - 1) s(x))``
    (``s`` the ramp), so its energy is ``A_k + (g_k - 1) B_k``: ``A_k`` and
    ``B_k`` come from :func:`~depthlight_usd.stages.hdr.inverse_tone_map`
    itself with one gain for all regions (``size_exponent = 0``,
    ``light_gain`` 1, then 2), so the ramp is the stage's own.
    Energies are ``sum L dOmega`` (channel mean, ACEScg, the phone's exposure).
    """
    from scipy import ndimage

    from depthlight_usd.core.colour import (
        acescg_to_rec709,
        rec709_to_acescg,
        srgb_decode,
        srgb_encode,
    )
    from depthlight_usd.core.conventions import pixel_solid_angle_sr
    from depthlight_usd.core.sampling import label_wrapped
    from depthlight_usd.stages.hdr import inverse_tone_map

    defaults = itm_defaults()
    exposure, ldr_encoded = phone_panorama(truth_rec709)
    ldr = rec709_to_acescg(srgb_decode(ldr_encoded)).astype(np.float32)
    truth = rec709_to_acescg(exposure * np.asarray(truth_rec709, np.float64))
    height, width = ldr.shape[:2]
    solid = np.broadcast_to(pixel_solid_angle_sr(width, height), (height, width))
    clipped = srgb_encode(acescg_to_rec709(ldr)).max(axis=-1) >= defaults["clip_threshold"]
    labels, count = label_wrapped(clipped)
    index = np.arange(1, count + 1)
    one = inverse_tone_map(ldr, light_gain=1.0, size_exponent=0.0)
    two = inverse_tone_map(ldr, light_gain=2.0, size_exponent=0.0)

    def per_region(values):
        return ndimage.sum_labels(_radiance(values) * solid, labels, index) if count else np.zeros(0)

    base_a = per_region(one)
    return {"name": name, "exposure": exposure, "shape": [height, width],
            "solid_angle_sr": ndimage.sum_labels(solid, labels, index) if count else np.zeros(0),
            "true": per_region(truth), "base": base_a, "ramp": per_region(two) - base_a,
            "total_ldr": float((_radiance(one) * solid).sum()), "total_true": float((_radiance(truth) * solid).sum()),
            "reference_sr": defaults["reference_sr"], "max_gain": defaults["max_gain"]}


def region_energies(table: dict, light_gain: float, size_exponent: float) -> np.ndarray:
    """The itm energy of each region of ``table`` (:func:`region_table`) under
    the gain law ``clip(light_gain (reference_sr / Omega)^size_exponent, 1, max_gain)``."""
    gains = np.clip(light_gain * (table["reference_sr"] / np.maximum(table["solid_angle_sr"], 1e-12)) ** size_exponent,
                    1.0, table["max_gain"])
    return table["base"] + (gains - 1.0) * table["ramp"]


def errors(table: dict, light_gain: float, size_exponent: float) -> dict:
    """A panorama's itm error under the given parameters: the median and the
    energy-weighted mean of ``|log(estimated / true region energy)|``, and the
    whole sphere's energy ratio estimate / truth."""
    energies = region_energies(table, light_gain, size_exponent)
    if len(energies) == 0:
        return {"regions": 0, "median_abs_log": None, "weighted_abs_log": None,
                "energy_ratio": table["total_ldr"] / max(table["total_true"], 1e-30)}
    log_ratio = np.abs(np.log(np.maximum(energies, 1e-30) / np.maximum(table["true"], 1e-30)))
    total = table["total_ldr"] + float((energies - table["base"]).sum())
    return {"regions": len(energies), "median_abs_log": float(np.median(log_ratio)),
            "weighted_abs_log": float((log_ratio * table["true"]).sum() / max(table["true"].sum(), 1e-30)),
            "energy_ratio": total / max(table["total_true"], 1e-30)}


OBJECTIVES = {
    "regions": "every clipped region, log(estimated / true region energy), weighted by its true energy",
    "panorama": "every panorama once, log(estimated / true energy of all its clipped regions)",
}


def fit_gain_law(tables: list, start=(20.0, 0.5), objective: str = "regions") -> dict:
    """``light_gain`` and ``size_exponent`` by least squares (scipy) on
    ``log(light_gain)`` and ``size_exponent``, bounded to ``1 <= light_gain <=
    max_gain`` and ``0 <= size_exponent <= 2``.

    ``objective="regions"``: ``sum_k w_k log(E_k / T_k)^2`` over every region
    of ``tables``, ``w_k = T_k / sum T`` (the true region energy).
    ``"panorama"``: ``sum_p log(sum_k E_k / sum_k T_k)^2``, one term per
    panorama (its clipped energy as a whole)."""
    from scipy.optimize import least_squares

    tables = [t for t in tables if len(t["true"])]
    if not tables:
        return {"light_gain": None, "size_exponent": None, "regions": 0, "cost": None, "status": "no clipped regions"}
    true = np.concatenate([t["true"] for t in tables])
    weight = np.sqrt(true / true.sum())

    def residual(x):
        if objective == "panorama":
            return np.array([np.log(max(region_energies(t, np.exp(x[0]), x[1]).sum(), 1e-30) / max(t["true"].sum(), 1e-30))
                             for t in tables])
        energies = np.concatenate([region_energies(t, np.exp(x[0]), x[1]) for t in tables])
        return weight * np.log(np.maximum(energies, 1e-30) / np.maximum(true, 1e-30))

    max_gain = min(t["max_gain"] for t in tables)
    x0 = np.clip([np.log(start[0]), start[1]], [0.0, 0.0], [np.log(max_gain), 2.0])
    fit = least_squares(residual, x0, bounds=([0.0, 0.0], [np.log(max_gain), 2.0]), x_scale=[1.0, 0.1],
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    return {"light_gain": float(np.exp(fit.x[0])), "size_exponent": float(fit.x[1]), "regions": len(true),
            "cost": float(2 * fit.cost), "status": fit.message}


def rounded(light_gain: float, size_exponent: float) -> tuple:
    """Two significant digits for the gain, two decimals for the exponent."""
    return float(f"{light_gain:.2g}"), round(float(size_exponent), 2)


def _rms_log(values) -> float:
    values = np.log(np.maximum(np.asarray(values, np.float64), 1e-30))
    return float(np.sqrt(np.mean(values ** 2)))


def leave_one_out(tables: list, defaults: dict, objective: str = "regions") -> dict:
    """The fit on every table, then per held-out table the fit on the others
    and :func:`errors` with ``defaults`` (``before``), with that fit
    (``after``) and with the rounded fit on all (``all_rounded``); a summary:
    the RMS of the log sphere-energy ratios and the count in the target range."""
    start = (defaults["light_gain"], defaults["size_exponent"])
    fit_all = fit_gain_law(tables, start, objective)
    if fit_all["light_gain"] is not None:
        fit_all["rounded"] = dict(zip(("light_gain", "size_exponent"),
                                      rounded(fit_all["light_gain"], fit_all["size_exponent"])))
    rows = []
    for index, table in enumerate(tables):
        others = fit_gain_law(tables[:index] + tables[index + 1:], start, objective)
        row = {"panorama": table["name"], "class": table["class"], "exposure": table["exposure"],
               "fit_on_others": {k: others[k] for k in ("light_gain", "size_exponent", "regions")},
               "before": errors(table, defaults["light_gain"], defaults["size_exponent"])}
        row["after"] = (None if others["light_gain"] is None
                        else errors(table, others["light_gain"], others["size_exponent"]))
        if fit_all["light_gain"] is not None:
            row["all_rounded"] = errors(table, fit_all["rounded"]["light_gain"], fit_all["rounded"]["size_exponent"])
        rows.append(row)
    summary = {}
    for key in ("before", "after"):
        done = [r for r in rows if r[key] is not None]
        medians = [r[key]["median_abs_log"] for r in done if r[key]["median_abs_log"] is not None]
        summary[key] = {"panoramas": len(done),
                        "rms_log_energy_ratio": _rms_log([r[key]["energy_ratio"] for r in done]) if done else None,
                        "in_target": int(sum(in_target(r[key]["energy_ratio"], r["class"] == "outdoor") for r in done)),
                        "median_abs_log_median": float(np.median(medians)) if medians else None}
    return {"objective": objective, "description": OBJECTIVES[objective], "all": fit_all, "panoramas": rows,
            "summary": summary}


def calibrate_itm(panoramas, *, width_px: int | None = None, outdoor=OUTDOOR, log=logs.info) -> dict:
    """Fit the itm gain law to the true clipped energy of phone-exposed
    panoramas (files, each read at ``width_px``; ``None``: its own width),
    leave-one-panorama-out (:func:`leave_one_out`).

    Returns ``{"defaults", "width_px", "all": the fit on every panorama
    (objective ``regions``: every clipped region weighted by its true energy)
    with its rounded values, "panoramas": the leave-one-out rows, "summary",
    "alternative": the same for the objective ``panorama``}``."""
    from depthlight_usd.core import image_io

    defaults = itm_defaults()
    tables = []
    progress = Progress(len(panoramas), log, prefix="[calibrate]")
    for pano in panoramas:
        pano = Path(pano)
        progress.step(f"regions of {pano.stem}")
        width = width_px or image_io.image_size(pano)[0]
        table = region_table(hdri.load_panorama(pano, width), pano.stem)
        table["class"] = "outdoor" if is_outdoor(pano, outdoor) else "indoor"
        tables.append(table)
    briefed = leave_one_out(tables, defaults, "regions")
    progress.done(f"{len(tables)} panoramas")
    return {"defaults": {k: defaults[k] for k in ("light_gain", "size_exponent", "reference_sr", "clip_threshold",
                                                   "max_gain", "ramp")},
            "width_px": width_px, **briefed, "alternative": leave_one_out(tables, defaults, "panorama")}


def eval_calibrate(out, *, size: str = "small", panoramas=None, outdoor=None, log=logs.info) -> dict:
    """``--calibrate``: :func:`calibrate_itm` on the suite's panoramas at the
    size's width, into ``out/calibration.json`` and ``out/calibration.md``."""
    outdoor = outdoor_names(outdoor)
    settings, panoramas = _resolve(size, panoramas, outdoor)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = calibrate_itm(panoramas, width_px=settings["pano_px"], outdoor=outdoor, log=log)
    result.update(size=size, seconds=time.perf_counter() - start)
    (out / "calibration.json").write_text(json.dumps(result, indent=2))
    (out / "calibration.md").write_text(calibration_markdown(result))
    fit = result["all"]
    if fit["light_gain"] is not None:
        log(f"fitted on all {len(panoramas)} panoramas: light_gain {fit['light_gain']:.3f}, size_exponent "
            f"{fit['size_exponent']:.3f} (rounded {fit['rounded']['light_gain']:g}, "
            f"{fit['rounded']['size_exponent']:g}); defaults {result['defaults']['light_gain']:g}, "
            f"{result['defaults']['size_exponent']:g}")
    log(f"wrote {out / 'calibration.json'}, {out / 'calibration.md'}")
    return result


def calibration_markdown(result: dict) -> str:
    d = result["defaults"]

    def cell(e, key, fmt):
        value = e.get(key) if e else None
        return "-" if value is None else format(value, fmt)

    lines = [(f"# itm gain-law calibration ({len(result['panoramas'])} panoramas at {result['width_px']} px, "
             f"{result['seconds']:.0f} s)"), "",
             (f"Defaults: light_gain {d['light_gain']:g}, size_exponent {d['size_exponent']:g} "
             f"(reference_sr {d['reference_sr']:g}, clip_threshold {d['clip_threshold']:g}, ramp {d['ramp']:g})."), ""]
    for part in (result, result["alternative"]):
        fit, s = part["all"], part["summary"]
        lines += [f"## objective `{part['objective']}`: {part['description']}", ""]
        if fit["light_gain"] is not None:
            lines += [(f"Fitted on all: light_gain {fit['light_gain']:.3f}, size_exponent {fit['size_exponent']:.3f} "
                      f"(rounded {fit['rounded']['light_gain']:g}, {fit['rounded']['size_exponent']:g}; "
                      f"{fit['regions']} regions)."), ""]
        lines += ["Leave-one-out: `before` the defaults, `after` the fit on the other panoramas.", "",
                  ("| panorama | class | regions | fit on others (gain, exponent) | median abs log ratio before / after | "
                  "weighted abs log ratio before / after | sphere energy ratio before / after |"),
                  "|---|---|---|---|---|---|---|"]
        for r in part["panoramas"]:
            b, a, o = r["before"], r.get("after"), r["fit_on_others"]
            fitted = "-" if o["light_gain"] is None else f"{o['light_gain']:.2f}, {o['size_exponent']:.3f}"
            lines.append(f"| {r['panorama']} | {r['class']} | {b['regions']} | {fitted} | "
                         f"{cell(b, 'median_abs_log', '.3f')} / {cell(a, 'median_abs_log', '.3f')} | "
                         f"{cell(b, 'weighted_abs_log', '.3f')} / {cell(a, 'weighted_abs_log', '.3f')} | "
                         f"{cell(b, 'energy_ratio', '.3f')} / {cell(a, 'energy_ratio', '.3f')} |")
        lines += ["", (f"RMS of log sphere energy ratio: {cell(s['before'], 'rms_log_energy_ratio', '.3f')} before, "
                      f"{cell(s['after'], 'rms_log_energy_ratio', '.3f')} after; in the target range: "
                      f"{s['before']['in_target']} / {s['before']['panoramas']} before, "
                      f"{s['after']['in_target']} / {s['after']['panoramas']} after."), ""]
    return "\n".join(lines)
