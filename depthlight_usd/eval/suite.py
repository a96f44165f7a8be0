"""``depthlight eval --suite scenes``: composites against ground truth.

For each procedural room (:mod:`depthlight_usd.eval.scenes`, one per seed;
``--size full`` adds the sunlit courtyard, :func:`~depthlight_usd.eval.worlds.courtyard`)
and each object position on its floor (``near`` the window, ``far`` from it,
on the other side of the view), the truth is rendered with Mitsuba: the
plate (a phone's LDR of the camera's view) and the same view with the
object. The pipeline then runs from the plate alone, and each method's
composite is compared with the truth, in the plate's exposed linear space
clipped to [0, 1] (where a composite lives):

``depthlight``
    the default pipeline with the suite's emitter (``--emitter``):
    ``hybrid`` (the default here: the adaptive mesh for the near field, the
    far field as a dome, a sun as a distant light, ``--emitter-method
    adaptive --emitter-representation hybrid``) or ``uniform`` (the
    pipeline's own default, the uniform all-mesh grid);
``hdri-infinite``
    the same shot and HDR panorama rendered as an infinitely distant
    environment (``--light envmap``): the regular HDRI approach;
``depthlight-oracle`` / ``hdri-infinite-oracle``
    the same two with the true HDR panorama (in the plate's exposure) and
    the true depth at the camera (``--hdr-method file``, ``--depth-method
    file``): what is left is the representation's error, not the estimate's;
``mirror``
    Khan et al. 2006's panorama (``--panorama-method mirror``), the paper's
    weakest baseline, otherwise the default pipeline;
``configured`` (with ``--config``)
    the pipeline with a studio config: its ONNX models or outpainter.

Per case and method: RMSE over the object's pixels (coverage 1 in the
render), RMSE over the shadow region (truth with / without objects < 0.97,
off the object, within 1.5 object sizes of it), the shadow direction error in degrees
(:func:`~depthlight_usd.eval.metrics.shadow_direction_error_deg`, the
truth's shadow being that ratio) and the seconds. Writes ``results.json``
(every number), ``summary.md`` (mean and worst per method, ours against
hdri-infinite), one contact sheet per case (plate | truth | depthlight |
hdri-infinite | 4x error of each) and ``error_vs_time.png`` (depthlight's
object error against its end-to-end time at each quality preset).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from depthlight_usd.core import logs
from depthlight_usd.core.progress import Progress

METHODS = ("depthlight", "hdri-infinite", "depthlight-oracle", "hdri-infinite-oracle", "mirror")
SIZES = {  # plate width; truth and render spp; room seeds; pipeline quality; photo field of view
    "small": {"width_px": 160, "spp": 64, "render_spp": 64, "seeds": (1, 2), "quality": "draft", "fov_deg": 80.0,
              "pano_px": 512, "pano_spp": 32, "presets": ("draft", "preview"), "objects": ("diffuse-sphere",),
              "courtyard": False},
    "full": {"width_px": 480, "spp": 256, "render_spp": 256, "seeds": (1, 2, 3, 4, 5, 6), "quality": "preview",
             "fov_deg": 80.0, "pano_px": 1024, "pano_spp": 128, "presets": ("draft", "preview", "final"),
             "objects": ("diffuse-sphere", "glossy-sphere", "bunny"), "courtyard": True},
}
SHADOW_RATIO = 0.97
#: ``--emitter`` name -> (emitter method, representation): what the depthlight methods' shots model
EMITTERS = {"hybrid": ("adaptive", "hybrid"), "uniform": ("uniform", "mesh")}
DEFAULT_EMITTER = "hybrid"


def near_object(object_px: np.ndarray, reach: float = 1.5) -> np.ndarray:
    """Pixels within ``reach`` times the object's image size of its bounding box:
    where its shadow can be (the object changes the noise of the whole render,
    not its light)."""
    near = np.zeros_like(object_px, dtype=bool)
    rows, cols = np.nonzero(object_px)
    if rows.size == 0:
        return near
    h, w = np.ptp(rows) + 1, np.ptp(cols) + 1
    r0, r1 = max(0, int(rows.min() - reach * h)), int(rows.max() + reach * h) + 1
    c0, c1 = max(0, int(cols.min() - reach * w)), int(cols.max() + reach * w) + 1
    near[r0:r1, c0:c1] = True
    return near


def _comp_rec709(shot_dir: Path) -> np.ndarray:
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import acescg_to_rec709

    return np.clip(acescg_to_rec709(image_io.read_image(shot_dir / "comp" / "comp.exr")[..., :3]), 0.0, 1.0)


def _errors(comp, truth, object_px, shadow_px, shadow_est, shadow_true, contact_px, min_offset_px) -> dict:
    from depthlight_usd.eval import metrics

    return {"objects_rmse": metrics.rmse(comp, truth, object_px),
            "shadow_rmse": metrics.rmse(comp, truth, shadow_px),
            "shadow_direction_deg": metrics.shadow_direction_error_deg(shadow_est, shadow_true, contact_px,
                                                                       min_offset_px)}


def scene_frame_objects(described, frame):
    """The shot's objects (project frame) moved into the world's frame, as Mitsuba shapes."""
    from dataclasses import replace

    from depthlight_usd.render.mitsuba_scene import object_shapes
    from depthlight_usd.usd.scene import SphereData

    moved = []
    for obj in described.objects:
        if isinstance(obj, SphereData):
            moved.append(replace(obj, centre=frame.points_to_scene(obj.centre[None])[0]))
        else:
            normals = None if obj.normals is None else frame.directions_to_scene(obj.normals)
            moved.append(replace(obj, points=frame.points_to_scene(obj.points), normals=normals))
    return object_shapes(replace(described, objects=moved))


def energy_ratio(estimate_exr, truth_exr) -> float:
    """Mean radiance over the sphere (solid-angle weighted, channel mean) of
    an estimated panorama (ACEScg) over the truth's (linear Rec.709, in the
    plate's exposure), at the estimate's size: how much light the shot holds."""
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import rec709_to_acescg
    from depthlight_usd.core.sampling import sphere_mean_radiance

    estimate = image_io.read_image(estimate_exr)[..., :3]
    height, width = estimate.shape[:2]
    truth = rec709_to_acescg(image_io.resize_area(image_io.read_image(truth_exr)[..., :3], width, height))
    return sphere_mean_radiance(estimate) / max(sphere_mean_radiance(truth), 1e-30)


def _method_runs(case: Path, emitter: str = DEFAULT_EMITTER) -> dict:
    """method -> (shot folder, methods, options, depth file) of the pipeline runs, each with the
    ``emitter``'s method and representation (:data:`EMITTERS`)."""
    method, representation = EMITTERS[emitter]
    em_methods, em_options = {"emitter": method}, {"emitter": {"representation": representation}}
    return {"depthlight": ("shot", em_methods, em_options, None),
            "mirror": ("mirror", {"panorama": "mirror", **em_methods}, em_options, None),
            "depthlight-oracle": ("oracle", {"hdr": "file", "depth": "file", **em_methods},
                                  {"hdr": {"path": str(case / "true_pano.exr")}, **em_options},
                                  case / "true_depth.exr"),
            "configured": ("configured", em_methods, em_options, None)}


def _shot_of(case: Path, method: str) -> Path:
    runs = _method_runs(case)
    if method in runs:
        return case / runs[method][0]
    return case / ("oracle" if method.endswith("oracle") else "shot")


def _run_methods(methods_here, case, plate, world, size, obj_spec, config, emitter=DEFAULT_EMITTER) -> tuple:
    """Every method's shot, rendered and composited: ``(comps, aovs, seconds)``."""
    from depthlight_usd.comp.composite import read_aovs
    from depthlight_usd.pipeline import run_shot, run_stage

    comps, aovs, seconds = {}, {}, {}
    render_options = {"width_px": size["width_px"], "spp": size["render_spp"]}
    for method in methods_here:
        start = time.perf_counter()
        shot = _shot_of(case, method)
        if method.startswith("hdri-infinite"):
            run_stage("render", shot, options={"light": "envmap"}, log=lambda *_: None)
            run_stage("comp", shot, log=lambda *_: None)
        else:
            _folder, methods, options, depth_file = _method_runs(case, emitter)[method]
            run_shot(plate, out=shot, camera_height_m=world.frame.camera_height_m, fov_deg=world.fov_deg,
                     quality=size["quality"], objects=[obj_spec], options={**options, "render": render_options},
                     methods=methods, depth_file=depth_file, config=config if method == "configured" else None,
                     render=True, comp=True, force=True, log=lambda *_: None)
        seconds[method] = time.perf_counter() - start
        comps[method] = _comp_rec709(shot)
        aovs[method] = read_aovs(shot / "render" / "aovs.exr")
    return comps, aovs, seconds


def _preset_trade(presets, plate, world, size, obj_spec, truth, object_px, case, emitter=DEFAULT_EMITTER) -> dict:
    """The speed / accuracy trade: depthlight at each preset's own spp, its seconds and object RMSE."""
    from depthlight_usd.pipeline import run_shot

    method, representation = EMITTERS[emitter]
    out = {}
    for preset in presets:
        shot = case / f"preset_{preset}"
        start = time.perf_counter()
        run_shot(plate, out=shot, camera_height_m=world.frame.camera_height_m, fov_deg=world.fov_deg, quality=preset,
                 objects=[obj_spec], methods={"emitter": method},
                 options={"render": {"width_px": size["width_px"]}, "emitter": {"representation": representation}},
                 render=True, comp=True, force=True, log=lambda *_: None)
        error = float(np.sqrt(np.mean((_comp_rec709(shot) - truth)[object_px] ** 2)))
        out[preset] = {"seconds": time.perf_counter() - start, "objects_rmse": error}
    return out


def run_case(world, position: str, obj: str, size: dict, work: Path, config=None, objects=None,
             emitter: str = DEFAULT_EMITTER, log=logs.info) -> dict:
    """One world, object and position: truth, every method, their errors.
    ``objects``: name -> (file, scale), :func:`~depthlight_usd.eval.scenes.evaluation_objects`;
    ``emitter``: a name of :data:`EMITTERS`."""
    from depthlight_usd.core import image_io
    from depthlight_usd.eval import scenes
    from depthlight_usd.pipeline import ObjectSpec
    from depthlight_usd.render.passes import project_points
    from depthlight_usd.usd.scene import describe_shot, open_shot

    width = size["width_px"]
    resolution = (width, int(round(width * world.aspect)))
    fov, frame, shapes, seed = world.fov_deg, world.frame, world.shapes, world.seed
    case = work / f"{world.name}_{obj}_{position}"
    case.mkdir(parents=True, exist_ok=True)
    plate_hdr = scenes.render_view(shapes, frame, fov, resolution, size["spp"], seed=seed)
    exposure = scenes.phone_exposure(plate_hdr)
    plate = case / "plate.png"
    image_io.write_png(plate, scenes.phone_ldr(plate_hdr, exposure))
    obj_file, obj_scale = (objects or scenes.evaluation_objects(work / "objects"))[obj]
    at = world.positions[position]
    obj_spec = ObjectSpec(str(obj_file), at, obj_scale)
    pano, distance = scenes.render_panorama(shapes, frame, size["pano_px"], size["pano_spp"], seed=seed)
    image_io.write_exr(case / "true_pano.exr", exposure * pano, force_float=True)
    image_io.write_exr(case / "true_depth.exr", distance, channels=["Z"], force_float=True)
    result = {"world": world.name, "object": obj, "position": position, "at_m": list(at), "exposure": exposure,
              "unseen_light": bool(world.unseen_light), "methods": {}}
    methods_here = METHODS + (("configured",) if config else ())
    comps, aovs, seconds = _run_methods(methods_here, case, plate, world, size, obj_spec, config, emitter)
    described = describe_shot(open_shot(case / "shot"))
    with_objects, truth_tries = scenes.render_view_like({**shapes, **scene_frame_objects(described, frame)}, frame,
                                                        fov, resolution, size["spp"], plate_hdr, seed=seed)
    truth = np.clip(exposure * with_objects, 0.0, 1.0)
    object_px = aovs["depthlight"]["mask"][..., 0] >= 0.999
    ratio = with_objects.mean(axis=-1) / np.maximum(plate_hdr.mean(axis=-1), 1e-9)
    near = near_object(object_px)
    shadow_px = (ratio < SHADOW_RATIO) & (aovs["depthlight"]["mask"][..., 0] <= 0) & near
    base = np.array(at, dtype=np.float64)  # where the object rests: the floor, a platform, a table top
    contact = project_points(described.camera, base[None], resolution)[0][0]
    # shadows for the direction metric: below the threshold and near the object only, for the truth and
    # every estimate alike (render noise elsewhere is no shadow); a true shadow centred within a tenth of
    # the object's image size of its contact point has no direction to get wrong
    true_shadow = np.where(shadow_px, ratio, 1.0)
    rows, cols = np.nonzero(object_px)
    min_offset_px = 0.1 * max(np.ptp(rows) + 1, np.ptp(cols) + 1) if rows.size else 0.0
    for method in methods_here:
        est = aovs[method]["shadow"].mean(axis=-1)
        est_shadow = np.where((aovs[method]["mask"][..., 0] <= 0) & near & (est < SHADOW_RATIO), est, 1.0)
        result["methods"][method] = {**_errors(comps[method], truth, object_px, shadow_px, est_shadow, true_shadow,
                                               contact, min_offset_px), "seconds": seconds[method],
                                     "energy_ratio": energy_ratio(_shot_of(case, method) / "textures" / "pano_hdr.exr",
                                                                  case / "true_pano.exr")}
    result["methods"]["depthlight"]["energy_ratio_unfitted"] = energy_ratio(
        case / "shot" / "textures" / "pano_hdr_estimate.exr", case / "true_pano.exr")
    result["object_px"], result["shadow_px"] = int(object_px.sum()), int(shadow_px.sum())
    result["truth_renders"] = truth_tries  # renders until the truth with objects shared the plate's noise
    result["presets"] = _preset_trade(size["presets"], plate, world, size, obj_spec, truth, object_px, case,
                                      emitter)
    _contact_sheet(case / "contact.png", np.clip(exposure * plate_hdr, 0, 1), truth, comps)
    row = result["methods"]
    log(f"{world.name} {obj} {position:<5}: object RMSE "
        + ", ".join(f"{m} {row[m]['objects_rmse']:.4f}" for m in methods_here)
        + f"; energy ratio {row['depthlight']['energy_ratio_unfitted']:.2f} -> {row['depthlight']['energy_ratio']:.2f}")
    return result


def _contact_sheet(path, plate, truth, comps) -> None:
    from depthlight_usd.core import image_io
    from depthlight_usd.core.colour import srgb_encode

    tiles = [plate, truth, comps["depthlight"], comps["hdri-infinite"],
             np.clip(4 * np.abs(comps["depthlight"] - truth), 0, 1), np.clip(4 * np.abs(comps["hdri-infinite"] - truth), 0, 1)]
    image_io.write_png(path, srgb_encode(np.concatenate(tiles, axis=1)))


def summarise(cases: list) -> dict:
    summary = {}
    for method in cases[0]["methods"]:
        for key in ("objects_rmse", "shadow_rmse", "shadow_direction_deg", "seconds", "energy_ratio"):
            values = np.array([c["methods"][method].get(key, np.nan) for c in cases], dtype=float)
            finite = values[np.isfinite(values)]
            summary.setdefault(method, {})[key] = {"mean": float(finite.mean()) if finite.size else None,
                                                   "worst": float(finite.max()) if finite.size else None}
    for ours, theirs, key in (("depthlight", "hdri-infinite", "objects_rmse_ratio_vs_hdri_infinite"),
                              ("depthlight-oracle", "hdri-infinite-oracle", "oracle_objects_rmse_ratio_vs_hdri_infinite")):
        a, b = summary[ours]["objects_rmse"]["mean"], summary[theirs]["objects_rmse"]["mean"]
        summary[key] = a / b if a is not None and b else None
    # a case whose object no pixel shows (hidden behind real geometry) has no object error: left out
    scored = [c for c in cases if np.isfinite(c["methods"]["depthlight"]["objects_rmse"])]
    for label, subset in (("photo_sees_its_lights", [c for c in scored if not c.get("unseen_light")]),
                          ("unseen_lights", [c for c in scored if c.get("unseen_light")])):
        if subset:
            mean = {m: float(np.mean([c["methods"][m]["objects_rmse"] for c in subset])) for m in subset[0]["methods"]}
            summary[label] = {"cases": len(subset), "objects_rmse_mean": mean,
                              "ratio_vs_hdri_infinite": mean["depthlight"] / max(mean["hdri-infinite"], 1e-30),
                              "ratio_vs_oracle": mean["depthlight"] / max(mean["depthlight-oracle"], 1e-30)}
    return summary


def write_report(out: Path, cases: list, summary: dict, size_name: str, emitter: str = DEFAULT_EMITTER) -> None:
    methods = list(cases[0]["methods"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"suite": "scenes", "size": size_name, "emitter": emitter,
                                                  "cases": cases, "summary": summary}, indent=2, default=float))
    method, representation = EMITTERS[emitter]
    lines = [f"# Synthetic rooms ({size_name}): {len(cases)} cases", "",
             f"Emitter: {emitter} (--emitter-method {method} --emitter-representation {representation}).", "",
             "| method | object RMSE mean | worst | shadow RMSE mean | worst | shadow direction deg mean | "
             "worst | energy ratio mean | seconds mean |", "|---|---|---|---|---|---|---|---|---|"]

    def cell(v):
        return "-" if v is None else f"{v:.4g}"

    for method in methods:
        m = summary[method]
        lines.append(f"| {method} | {cell(m['objects_rmse']['mean'])} | {cell(m['objects_rmse']['worst'])} | "
                     f"{cell(m['shadow_rmse']['mean'])} | {cell(m['shadow_rmse']['worst'])} | "
                     f"{cell(m['shadow_direction_deg']['mean'])} | {cell(m['shadow_direction_deg']['worst'])} | "
                     f"{cell(m['energy_ratio']['mean'])} | {cell(m['seconds']['mean'])} |")
    ratio = summary["objects_rmse_ratio_vs_hdri_infinite"]
    oracle = summary["oracle_objects_rmse_ratio_vs_hdri_infinite"]
    lines += ["", f"depthlight / hdri-infinite object RMSE: {cell(ratio)} (target <= 0.7)",
              f"with oracle panorama and depth, depthlight / hdri-infinite: {cell(oracle)} (target <= 0.5)"]
    for label, what in (("photo_sees_its_lights", "rooms whose lights the photo sees (directly or by what they light)"),
                        ("unseen_lights", "rooms with light the photo cannot know (skylight, lamp behind, sun)")):
        if label in summary:
            part = summary[label]
            lines.append(f"{what}: {part['cases']} cases, depthlight / hdri-infinite {cell(part['ratio_vs_hdri_infinite'])}, "
                         f"depthlight / depthlight-oracle {cell(part['ratio_vs_oracle'])}")
    lines += ["",
              "| case | " + " | ".join(f"{m} obj RMSE" for m in methods) + " | energy ratio (unfitted -> fitted) |",
              "|---|" + "---|" * (len(methods) + 1)]
    for c in cases:
        d = c["methods"]["depthlight"]
        lines.append(f"| {c['world']} {c['object']} {c['position']} | "
                     + " | ".join(cell(c["methods"][m]["objects_rmse"]) for m in methods)
                     + f" | {cell(d.get('energy_ratio_unfitted'))} -> {cell(d.get('energy_ratio'))} |")
    lines += ["", "| preset | seconds per case | object RMSE |", "|---|---|---|"]
    lines += [f"| {p} | {cell(v['seconds'])} | {cell(v['objects_rmse'])} |" for p, v in summary["presets"].items()]
    (out / "summary.md").write_text("\n".join(lines) + "\n")


def plot_presets(path: Path, cases: list) -> None:
    """Mean object RMSE against mean end-to-end seconds, one point per preset."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    presets = list(cases[0]["presets"])
    seconds = [np.mean([c["presets"][p]["seconds"] for c in cases]) for p in presets]
    errors = [np.mean([c["presets"][p]["objects_rmse"] for c in cases]) for p in presets]
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    ax.plot(seconds, errors, "o-")
    for name, x, y in zip(presets, seconds, errors):
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4))
    ax.set_xlabel("end-to-end seconds per case")
    ax.set_ylabel("object RMSE against the truth")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def eval_scenes(out, *, size: str = "small", seeds=None, xml_scenes=(), config=None, emitter: str = DEFAULT_EMITTER,
                log=logs.info) -> dict:
    """The suite over procedural rooms (``seeds``) and Mitsuba XML scenes
    (``xml_scenes``, paths); see the module docstring. ``config``: a studio
    config (its ONNX models, its outpainter) run as one more method,
    ``configured``; ``emitter``: what the depthlight methods' shots model, a
    name of :data:`EMITTERS`."""
    from depthlight_usd.errors import InvalidParameterError
    from depthlight_usd.eval import worlds as world_kinds

    if size not in SIZES:
        raise InvalidParameterError(f"unknown suite size {size!r}: use {', '.join(SIZES)}")
    if emitter not in EMITTERS:
        raise InvalidParameterError(f"unknown emitter {emitter!r}: use {', '.join(EMITTERS)}")
    settings = dict(SIZES[size])
    out = Path(out)
    work = out / "cases"
    worlds = [world_kinds.procedural(seed, settings["fov_deg"]) for seed in (settings["seeds"] if seeds is None
                                                                             else seeds)]
    if settings["courtyard"] and seeds is None:
        worlds.append(world_kinds.courtyard(settings["fov_deg"]))
    worlds += [world_kinds.from_xml(path) for path in xml_scenes]
    if not worlds:
        raise InvalidParameterError("nothing to evaluate: give room seeds or --scene FILE")
    todo = [(w, obj, pos) for w in worlds for obj in settings["objects"] for pos in w.positions]
    from depthlight_usd.eval.scenes import evaluation_objects

    objects = evaluation_objects(work / "objects")
    cases = []
    progress = Progress(len(todo), log)
    for world, obj, position in todo:
        progress.step(f"case {world.name}, {obj} {position}")
        cases.append(run_case(world, position, obj, settings, work, config=config, objects=objects,
                              emitter=emitter, log=log))
    summary = summarise(cases)
    summary["presets"] = {p: {k: float(np.nanmean([c["presets"][p][k] for c in cases]))
                              for k in ("seconds", "objects_rmse")} for p in settings["presets"]}
    write_report(out, cases, summary, size, emitter)
    plot_presets(out / "error_vs_time.png", cases)
    progress.done(f"{len(cases)} cases")
    log(f"wrote {out / 'results.json'}, {out / 'summary.md'}, {len(cases)} contact sheets in {work}")
    return {"cases": cases, "summary": summary}
