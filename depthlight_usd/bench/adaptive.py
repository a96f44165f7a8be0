"""``depthlight bench --adaptive``: the uniform emitter mesh against the
adaptive one with the hybrid representation, per preset, on the scenes
suite's worlds (procedural rooms, the sunlit courtyard).

For each world the truth is rendered once (the plate, the true panorama
and depth at the camera, the view with a diffuse sphere at the world's
``near`` position, :mod:`depthlight_usd.eval.scenes`). Every configuration
then runs the pipeline on the plate with the **true** panorama and depth
(``--hdr-method file``, ``--depth-method file``: what differs is the
emitter's representation, not the estimates) at each preset, renders at
one width and one spp for all (so seconds and noise compare), and
composites. Per configuration and preset: object RMSE (pixels the sphere
covers fully) and shadow RMSE (the truth's shadow region near the object)
of the composite against the truth, each as one render's RMSE and as the
bias RMSE, the render's own noise taken out (:func:`_errors`, over the
pipeline's render and the timed ones, one seed each: at draft on room 1,
one render's noise was nearly all of its RMSE, and two seeds of one
configuration differed by 8 %), the shadow direction error, the
render's seconds, the emitter's faces, and the emitter's layer bytes
(``layers/emitter.usda`` + ``layers/emitter_geometry.usdc``); for a world
with a sun, the distant light's irradiance against the true sun's, and the
sun from the plate (:data:`PLATE_CONFIGS`: the HDR estimated, with the
true depth or the default ``room-prior`` one; errors only, not timed). A PNG
plots object RMSE against render seconds.

Render seconds
    The render stage's own seconds hold Mitsuba's kernel compilation and
    scene setup, which dominate a small render. After the pipeline runs
    (which compile each configuration's kernels once), every shot of a
    world is described and rendered again in this process ``repeats``
    times, the configurations interleaved within each repeat (so a change
    of machine load falls on all of them alike), and the median is
    reported, wall clock and CPU seconds (``time.process_time``: every
    render thread's work; on a machine shared with other work the wall
    clock of one render moved by 2x between repeats), with the speed-up
    ``uniform / adaptive-hybrid`` in CPU seconds per world and preset.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from depthlight_usd.core import layout

#: configuration name -> (emitter method, representation)
CONFIGS = {"uniform": ("uniform", "mesh"), "adaptive-hybrid": ("adaptive", "hybrid")}
#: ``width_px``: the draft preset's render width, where the render itself outweighs Mitsuba's kernel
#: compilation and scene setup (at 160 px they were most of the render stage's seconds and the speed-up
#: read 1.06x where 480 px gave 1.44-1.50x in the rooms); ``repeats``: timed renders per shot (module docstring)
SETTINGS = {"width_px": 480, "spp": 64, "truth_spp": 256, "pano_px": 1024, "pano_spp": 64, "fov_deg": 80.0,
            "seeds": (1, 2), "courtyard": True, "repeats": 3}
#: the presets compared by default: ``final`` (400k uniform faces) adds a third of the run and nothing the
#: targets, stated at preview, need
DEFAULT_PRESETS = ("draft", "preview")


def _world_truth(world, settings, case: Path) -> dict:
    from depthlight_usd.core import image_io
    from depthlight_usd.eval import scenes

    case.mkdir(parents=True, exist_ok=True)
    width = settings["width_px"]
    resolution = (width, int(round(width * world.aspect)))
    plate_hdr = scenes.render_view(world.shapes, world.frame, world.fov_deg, resolution, settings["truth_spp"],
                                   seed=world.seed)
    exposure = scenes.phone_exposure(plate_hdr)
    image_io.write_png(case / "plate.png", scenes.phone_ldr(plate_hdr, exposure))
    pano, distance = scenes.render_panorama(world.shapes, world.frame, settings["pano_px"], settings["pano_spp"],
                                            seed=world.seed)
    image_io.write_exr(case / "true_pano.exr", exposure * pano, force_float=True)
    image_io.write_exr(case / "true_depth.exr", distance, channels=["Z"], force_float=True)
    return {"plate_hdr": plate_hdr, "exposure": exposure, "resolution": resolution}


#: for a world with a sun: the hybrid with the HDR estimated from the plate (the sun the light fit finds,
#: :mod:`depthlight_usd.lightfit.sun`) and the true depth (the room's geometry is not what is measured);
#: the same without the light fit's sun search (what the search adds); and the pipeline's own default
#: depth, ``room-prior`` (everything from the plate, as a user's shot)
PLATE_SUN, PLATE_NO_SUN, PLATE_ROOM_PRIOR = "plate-sun", "plate-no-sun", "plate-room-prior"
PLATE_CONFIGS = (PLATE_SUN, PLATE_NO_SUN, PLATE_ROOM_PRIOR)


def _run(world, case: Path, name: str, preset: str, obj_spec, settings) -> dict:
    from depthlight_usd.core.records import read_layer_record
    from depthlight_usd.eval.suite import _comp_rec709
    from depthlight_usd.pipeline import run_shot

    method, representation = CONFIGS.get(name, CONFIGS["adaptive-hybrid"])
    shot = case / f"{name}_{preset}"
    start = time.perf_counter()
    methods, options = {"depth": "room-prior" if name == PLATE_ROOM_PRIOR else "file", "emitter": method}, {}
    if name not in PLATE_CONFIGS:
        methods["hdr"], options["hdr"] = "file", {"path": str(case / "true_pano.exr")}
    if name == PLATE_NO_SUN:
        options["light"] = {"find_sun": False}
    result = run_shot(case / "plate.png", out=shot, camera_height_m=world.frame.camera_height_m, fov_deg=world.fov_deg,
                      quality=preset, objects=[obj_spec], methods=methods,
                      options={**options, "emitter": {"representation": representation},
                               "render": {"width_px": settings["width_px"], "spp": settings["spp"]}},
                      depth_file=case / "true_depth.exr", render=True, comp=True, force=True, log=lambda *_: None)
    seconds = {s["stage"]: s["seconds"] for s in result["stages"]}
    record = read_layer_record(shot / layout.EMITTER_LAYER)
    layer_bytes = sum((shot / rel).stat().st_size for rel in (layout.EMITTER_LAYER, layout.EMITTER_GEOMETRY))
    return {"shot": shot, "preset": preset, "render_stage_s": seconds["render"], "emitter_s": seconds["emitter"],
            "total_s": time.perf_counter() - start, "faces": record["result"]["faces"], "layer_bytes": layer_bytes,
            "analysis": record["result"], "render_repeats_s": [], "render_cpu_repeats_s": [], "pass_repeats_s": [],
            "comps": [_comp_rec709(shot)]}


def _time_renders(runs: dict, resolution, settings) -> None:
    """Describe, render and composite every shot of ``runs`` again ``settings["repeats"]`` times,
    repeat ``k`` with seed ``k`` (the pipeline's render was seed 0), the shots interleaved within each
    repeat; appends the seconds (describe and render) to each run's ``render_repeats_s``, the CPU
    seconds of this process over the same span (every render thread's) to ``render_cpu_repeats_s``,
    the passes' own to its ``pass_repeats_s`` and the composite (display Rec.709, as the suite compares) to its
    ``comps``."""
    from depthlight_usd.comp.composite import composite, plate_acescg
    from depthlight_usd.core.colour import acescg_to_rec709
    from depthlight_usd.core.presets import get_preset
    from depthlight_usd.render.passes import render_passes
    from depthlight_usd.usd.scene import describe_shot, open_shot

    for seed in range(1, int(settings["repeats"]) + 1):
        for run in runs.values():
            start, cpu_start = time.perf_counter(), time.process_time()
            shot = describe_shot(open_shot(run["shot"] / layout.SHOT), resolution=resolution, spp=settings["spp"],
                                 max_depth=get_preset(run["preset"]).max_depth)
            result = render_passes(shot, seed=seed, log=lambda *_: None)
            run["render_repeats_s"].append(time.perf_counter() - start)
            run["render_cpu_repeats_s"].append(time.process_time() - cpu_start)
            run["pass_repeats_s"].append(result.seconds)
            plate = plate_acescg(shot.camera.plate, *resolution)
            run["comps"].append(np.clip(acescg_to_rec709(composite(result.aovs, plate)), 0.0, 1.0))


def _errors(comps: list, truth: np.ndarray, pixels: np.ndarray) -> tuple:
    """``(RMSE, bias RMSE, noise)`` over ``pixels`` of renders ``comps`` (one per seed) against ``truth``:
    the mean of each render's RMSE (what one render at this spp gives); the RMSE left when the
    render's own noise is taken out, ``sqrt(max(mean((m - t)^2) - s^2 / N, 0))`` with ``m`` the mean
    of the N renders and ``s^2`` their per-pixel sample variance (E|m - t|^2 = bias^2 + s^2 / N + the
    truth's noise, which every configuration shares); and ``s``, one render's noise (nan for one
    render)."""
    if not pixels.any():
        return float("nan"), float("nan"), float("nan")
    stack = np.stack([c[pixels] for c in comps])
    rmse = float(np.mean([np.sqrt(np.mean((c - truth[pixels]) ** 2)) for c in stack]))
    if len(stack) < 2:
        return rmse, float("nan"), float("nan")
    variance = float(stack.var(axis=0, ddof=1).mean())
    mean_sq = float(np.mean((stack.mean(axis=0) - truth[pixels]) ** 2))
    return rmse, float(np.sqrt(max(mean_sq - variance / len(stack), 0.0))), float(np.sqrt(variance))


def bench_adaptive(out, *, presets=DEFAULT_PRESETS, settings=None, plot=None, printer=print) -> dict:
    """Run the comparison (module docstring); writes ``results.json`` into ``out`` and returns the rows."""
    from depthlight_usd.comp.composite import read_aovs
    from depthlight_usd.eval import metrics, scenes
    from depthlight_usd.eval import worlds as world_kinds
    from depthlight_usd.eval.suite import SHADOW_RATIO, near_object
    from depthlight_usd.pipeline import ObjectSpec
    from depthlight_usd.render.passes import project_points
    from depthlight_usd.usd.scene import describe_shot, open_shot
    from depthlight_usd.eval.suite import scene_frame_objects

    settings = {**SETTINGS, **(settings or {})}
    out = Path(out)
    worlds = [world_kinds.procedural(seed, settings["fov_deg"]) for seed in settings["seeds"]]
    if settings["courtyard"]:
        worlds.append(world_kinds.courtyard(settings["fov_deg"]))
    obj_file, obj_scale = scenes.evaluation_objects(out / "objects")["diffuse-sphere"]
    rows = []
    for world in worlds:
        case = out / world.name
        start = time.perf_counter()
        truth = _world_truth(world, settings, case)
        at = world.positions["near"]
        obj_spec = ObjectSpec(str(obj_file), at, obj_scale)
        runs = {(name, preset): _run(world, case, name, preset, obj_spec, settings)
                for preset in presets for name in CONFIGS}
        _time_renders(runs, truth["resolution"], settings)
        if world.name.startswith("courtyard"):  # the sun from the plate: errors only, not timed
            runs.update({(name, preset): _run(world, case, name, preset, obj_spec, settings)
                         for preset in presets for name in PLATE_CONFIGS})
        reference = runs[("uniform", presets[0])]["shot"]
        described = describe_shot(open_shot(reference))
        with_objects, _tries = scenes.render_view_like(
            {**world.shapes, **scene_frame_objects(described, world.frame)}, world.frame, world.fov_deg,
            truth["resolution"], settings["truth_spp"], truth["plate_hdr"], seed=world.seed)
        true_comp = np.clip(truth["exposure"] * with_objects, 0.0, 1.0)
        mask = read_aovs(reference / "render" / "aovs.exr")["mask"][..., 0]
        object_px = mask >= 0.999
        ratio = with_objects.mean(axis=-1) / np.maximum(truth["plate_hdr"].mean(axis=-1), 1e-9)
        near = near_object(object_px)
        shadow_px = (ratio < SHADOW_RATIO) & (mask <= 0) & near
        contact = project_points(described.camera, np.array([[at[0], 0.0, at[2]]]), truth["resolution"])[0][0]
        true_shadow = np.where(shadow_px, ratio, 1.0)
        sun_truth = None
        if world.name.startswith("courtyard"):
            toward, omega, radiance = scenes.courtyard_sun()
            sun_truth = {"direction": toward, "irradiance_luminance": float(
                truth["exposure"] * omega * (radiance @ np.array([0.2126, 0.7152, 0.0722])))}
        for (name, preset), run in runs.items():
            aovs = read_aovs(run["shot"] / "render" / "aovs.exr")
            est = aovs["shadow"].mean(axis=-1)
            est_shadow = np.where((aovs["mask"][..., 0] <= 0) & near & (est < SHADOW_RATIO), est, 1.0)
            obj_rmse, obj_bias, obj_noise = _errors(run["comps"], true_comp, object_px)
            shd_rmse, shd_bias, shd_noise = _errors(run["comps"], true_comp, shadow_px)
            row = {"world": world.name, "config": name, "preset": preset, "renders": len(run["comps"]),
                   "objects_rmse": obj_rmse, "objects_bias_rmse": obj_bias, "objects_noise": obj_noise,
                   "shadow_rmse": shd_rmse, "shadow_bias_rmse": shd_bias, "shadow_noise": shd_noise,
                   "shadow_direction_deg": metrics.shadow_direction_error_deg(est_shadow, true_shadow, contact),
                   "render_s": float(np.median(run["render_repeats_s"])) if run["render_repeats_s"]
                   else run["render_stage_s"], "render_repeats_s": run["render_repeats_s"],
                   "render_cpu_s": float(np.median(run["render_cpu_repeats_s"])) if run["render_cpu_repeats_s"]
                   else float("nan"),
                   "pass_s": {k: float(np.median([r[k] for r in run["pass_repeats_s"]]))
                              for k in (run["pass_repeats_s"][0] if run["pass_repeats_s"] else {})},
                   **{k: run[k] for k in ("render_stage_s", "emitter_s", "total_s", "faces", "layer_bytes")},
                   "far_share": run["analysis"]["far_share"]}
            sun = run["analysis"].get("sun")
            if sun_truth is not None and sun is not None:
                from depthlight_usd.core.colour import luminance_acescg

                row["sun_direction_error_deg"] = float(np.degrees(np.arccos(np.clip(
                    np.dot(sun["direction"], sun_truth["direction"]), -1.0, 1.0))))
                row["sun_energy_ratio"] = float(luminance_acescg(np.asarray(sun["irradiance_acescg"]))
                                                / sun_truth["irradiance_luminance"])
            rows.append(row)
        printer(f"{world.name}: {time.perf_counter() - start:.0f} s")
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"settings": settings, "rows": rows}, indent=2, default=float))
    _print_table(rows, presets, settings, printer)
    if plot:
        _plot(rows, presets, plot)
        printer(f"plot: {plot}")
    return {"rows": rows, "settings": settings}


def _mean(rows, key):
    values = np.array([r.get(key, np.nan) for r in rows], dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _relative(value, reference) -> float:
    """``value / reference - 1`` in percent (nan without a reference)."""
    return 100.0 * (value / reference - 1.0) if np.isfinite(reference) and reference > 0 else float("nan")


def _table_lines(rows, presets, label) -> list:
    """The table of ``rows`` (one world, or every world through their means) under the title ``label``:
    per preset and configuration, the errors (:func:`_errors`: one render's RMSE, and the bias RMSE
    with the render's noise taken out) and their change against the same preset's uniform mesh, the
    median render seconds (wall clock, and CPU: every render thread's work) and the speed-up in CPU
    seconds over the same preset's uniform mesh, the faces and their share of the uniform
    ``preview`` mesh's (the issue's reference)."""
    def mean(preset, name, key):
        return _mean([r for r in rows if r["preset"] == preset and r["config"] == name], key)

    keys = ("objects_rmse", "objects_bias_rmse", "shadow_rmse", "shadow_bias_rmse")
    ref = "preview" if "preview" in presets else presets[0]
    lines = [label, f"{'preset':<8}{'config':<16}{'obj RMSE':>9}{'vs uni':>8}{'obj bias':>9}{'vs uni':>8}"
                    f"{'shd RMSE':>9}{'vs uni':>8}{'shd bias':>9}{'vs uni':>8}{'shd deg':>8}{'wall s':>8}"
                    f"{'cpu s':>7}{'speed':>7}{'faces':>8}{'% ' + ref[:4]:>7}{'KB':>6}"]
    ref_faces = mean(ref, "uniform", "faces")
    for preset in presets:
        uni = {k: mean(preset, "uniform", k) for k in (*keys, "render_cpu_s")}
        for name in CONFIGS:
            text = f"{preset:<8}{name:<16}"
            for key in keys:
                value = mean(preset, name, key)
                text += f"{value:>9.4f}{_relative(value, uni[key]):>+7.1f}%"
            cpu, faces = mean(preset, name, "render_cpu_s"), mean(preset, name, "faces")
            lines.append(text + f"{mean(preset, name, 'shadow_direction_deg'):>8.1f}"
                                f"{mean(preset, name, 'render_s'):>8.2f}{cpu:>7.1f}"
                                f"{uni['render_cpu_s'] / cpu:>6.2f}x{faces:>8.0f}{100.0 * faces / ref_faces:>6.1f}%"
                                f"{mean(preset, name, 'layer_bytes') / 1024:>6.0f}")
    return lines


def _print_table(rows, presets, settings, printer) -> None:
    worlds = list(dict.fromkeys(r["world"] for r in rows))
    printer(f"emitter representation, {settings['width_px']} px wide, {settings['spp']} spp for every render, "
            f"true panorama and depth; errors over {settings['repeats'] + 1} renders (seeds); render s: median of "
            f"{settings['repeats']} renders in one process, the shots interleaved")
    for world in worlds:
        for line in _table_lines([r for r in rows if r["world"] == world], presets, f"{world}:"):
            printer(line)
        for r in rows:
            if r["world"] == world and r["pass_s"]:
                printer(f"  {r['preset']}, {r['config']}: one render's noise obj {r['objects_noise']:.4f} shd "
                        f"{r['shadow_noise']:.4f}; passes (median s) "
                        + ", ".join(f"{k} {v:.2f}" for k, v in r["pass_s"].items() if k != "total"))
        suns = [r for r in rows if r["world"] == world and "sun_energy_ratio" in r]
        for r in suns:
            printer(f"  sun ({r['preset']}, {r['config']}): {r['sun_direction_error_deg']:.2f} deg off, "
                    f"energy x{r['sun_energy_ratio']:.2f}")
        for r in rows:
            if r["world"] == world and r["config"] in PLATE_CONFIGS:
                found = (f"the light fit's sun {r['sun_direction_error_deg']:.1f} deg off, energy "
                         f"x{r['sun_energy_ratio']:.2f}" if "sun_energy_ratio" in r else "no sun")
                how = {PLATE_SUN: "true depth, with the sun search", PLATE_NO_SUN: "true depth, without the sun search",
                       PLATE_ROOM_PRIOR: "room-prior depth, with the sun search"}[r["config"]]
                printer(f"  from the plate ({r['preset']}, estimated HDR, {how}): "
                        f"{found}; shadow direction "
                        f"{r['shadow_direction_deg']:.1f} deg, obj RMSE {r['objects_rmse']:.4f}, shd RMSE "
                        f"{r['shadow_rmse']:.4f}")
    for line in _table_lines(rows, presets, f"mean over {len(worlds)} worlds:"):
        printer(line)


def _plot(rows, presets, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    for name in CONFIGS:
        xs = [_mean([r for r in rows if r["config"] == name and r["preset"] == p], "render_cpu_s") for p in presets]
        ys = [_mean([r for r in rows if r["config"] == name and r["preset"] == p], "objects_rmse") for p in presets]
        ax.plot(xs, ys, "o-", label=name)
        for p, x, y in zip(presets, xs, ys):
            ax.annotate(p, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("render CPU seconds (same spp)")
    ax.set_ylabel("object RMSE against the truth")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
