"""``depthlight bench --render`` and ``--lights``: what each quality costs and
how far it is from the truth of the same shot.

``--render``: for each preset, the whole job (photo -> shot -> render ->
comp) at one render width (960 px by default, so errors compare pixel for
pixel), its seconds per stage and end to end, and the RMSE of its composite
(ACEScg) against a reference: the ``final`` preset rendered at 4x its spp.
RMSE is taken over *object pixels* (reference coverage > 0) and over the
*shadow region* (no object, reference ``|shadow - 1| > 0.02``) separately.
A PNG plots error against end-to-end time.

``--lights``: on one shot, the objects AOV rendered with each light-sampling
method at equal spp, RMSE over fully covered object pixels against a
4096 spp reference.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from depthlight_usd.core import image_io, interrupts

SHADOW_REGION_EPS = 0.02


def _sample_objects():
    from depthlight_usd.pipeline import ObjectSpec

    mesh = Path(__file__).resolve().parents[2] / "samples" / "bunny.ply"
    return [ObjectSpec(str(mesh), (0.4, 0.76, 2.2), 1.5)] if mesh.exists() else []


def _run(photo, out, quality, render_options, fov_deg, camera_height_m, objects):
    from depthlight_usd.pipeline import run_shot

    start = time.perf_counter()
    result = run_shot(photo, out=out, camera_height_m=camera_height_m, fov_deg=fov_deg, quality=quality,
                      objects=objects, options={"render": render_options}, render=True, comp=True,
                      log=lambda *_: None)
    total = time.perf_counter() - start
    seconds = {s["stage"]: s["seconds"] for s in result["stages"]}
    return seconds, total


def composite_errors(comp, reference_comp, reference_aovs) -> dict:
    """RMSE over object pixels and over the shadow region (see module docstring)."""
    alpha = reference_aovs["objects"][..., 3]
    shadow = np.abs(reference_aovs["shadow"] - 1.0).max(axis=-1)
    objects = alpha > 0
    region = (~objects) & (shadow > SHADOW_REGION_EPS)
    diff2 = ((comp - reference_comp) ** 2).mean(axis=-1)
    return {"objects_rmse": float(np.sqrt(diff2[objects].mean())) if objects.any() else float("nan"),
            "shadow_rmse": float(np.sqrt(diff2[region].mean())) if region.any() else float("nan"),
            "object_px": int(objects.sum()), "shadow_px": int(region.sum())}


def bench_render(photo, *, presets=("draft", "preview", "final"), width_px: int = 960, reference_factor: int = 4,
                 fov_deg: float = 90.0, camera_height_m: float = 1.2, plot=None, printer=print) -> dict:
    from depthlight_usd.comp.composite import read_aovs
    from depthlight_usd.core.presets import get_preset

    objects = _sample_objects()
    rows = {}
    with interrupts.temporary_folder(prefix="depthlight-bench-") as tmp:
        ref_spp = get_preset("final").spp * reference_factor
        printer(f"reference: final preset at {ref_spp} spp, {width_px} px wide ...")
        _s, ref_total = _run(photo, Path(tmp) / "reference", "final", {"width_px": width_px, "spp": ref_spp, "seed": 7},
                             fov_deg, camera_height_m, objects)
        ref_comp = image_io.read_image(Path(tmp) / "reference" / "comp" / "comp.exr")[..., :3]
        ref_aovs = read_aovs(Path(tmp) / "reference" / "render" / "aovs.exr")
        for preset in presets:
            out = Path(tmp) / preset
            seconds, total = _run(photo, out, preset, {"width_px": width_px}, fov_deg, camera_height_m, objects)
            comp = image_io.read_image(out / "comp" / "comp.exr")[..., :3]
            rows[preset] = {"seconds": seconds, "total_s": total, **composite_errors(comp, ref_comp, ref_aovs)}
    stages = [s for s in next(iter(rows.values()))["seconds"]]
    printer(f"photo {Path(photo).name}, render {width_px} px wide, reference {ref_total:.0f} s")
    printer(f"{'preset':<8}" + "".join(f"{s:>9}" for s in stages) + f"{'total s':>9}{'obj RMSE':>10}{'shd RMSE':>10}")
    for preset, row in rows.items():
        printer(f"{preset:<8}" + "".join(f"{row['seconds'][s]:>9.2f}" for s in stages)
                + f"{row['total_s']:>9.1f}{row['objects_rmse']:>10.4f}{row['shadow_rmse']:>10.4f}")
    if plot:
        _plot(rows, plot)
        printer(f"plot: {plot}")
    return rows


def _plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    times = [r["total_s"] for r in rows.values()]
    for key, label in (("objects_rmse", "object pixels"), ("shadow_rmse", "shadow region")):
        ax.plot(times, [r[key] for r in rows.values()], "o-", label=label)
    for name, r in rows.items():
        ax.annotate(name, (r["total_s"], r["objects_rmse"]), textcoords="offset points", xytext=(4, 4))
    ax.set_xlabel("end-to-end seconds")
    ax.set_ylabel("composite RMSE (ACEScg)")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def bench_lights(shot_dir, *, spp: int = 16, reference_spp: int = 4096, width_px: int = 480,
                 seeds=(1, 2), printer=print) -> dict:
    from depthlight_usd.render.lights import METHODS
    from depthlight_usd.render.mitsuba_scene import PIXEL_SAMPLERS
    from depthlight_usd.render.passes import render_passes
    from depthlight_usd.render.variant import choose_variant
    from depthlight_usd.usd.scene import describe_shot, open_shot

    variant = choose_variant(log=printer)
    stage = open_shot(shot_dir)
    shot = describe_shot(stage, resolution=None)
    height = max(1, round(width_px * shot.resolution[1] / shot.resolution[0]))
    shot = describe_shot(stage, resolution=(width_px, height))
    shot.catchers = []  # the lighting pass is what light sampling changes
    start = time.perf_counter()
    # the reference uses Mitsuba's own texture sampling and independent samples: none of the code compared
    ref = render_passes(shot, spp=reference_spp, sampling="texture", sampler="independent", seed=11,
                        log=lambda *_: None)
    printer(f"reference {reference_spp} spp (texture sampling, independent samples) in "
            f"{time.perf_counter() - start:.0f} s")
    inside = ref.aovs["mask"][..., 0] >= 1.0
    reference = ref.aovs["objects"][..., :3]
    rows = {}
    for sampler in PIXEL_SAMPLERS:
        for method in METHODS.names():
            start = time.perf_counter()
            errors = []
            for seed in seeds:
                img = render_passes(shot, spp=spp, sampling=method, sampler=sampler, seed=seed,
                                    log=lambda *_: None).aovs["objects"][..., :3]
                errors.append(float(np.sqrt(np.mean((img - reference)[inside] ** 2))))
            rows[(method, sampler)] = {"rmse": float(np.mean(errors)),
                                       "seconds": (time.perf_counter() - start) / len(seeds)}
    baseline = min(rows[("uniform", s)]["rmse"] for s in PIXEL_SAMPLERS)
    printer(f"light sampling at {spp} spp, {width_px}x{height}, {variant}, {int(inside.sum())} object pixels, "
            f"RMSE mean of seeds {list(seeds)}")
    printer(f"{'method':<10}{'sampler':<13}{'RMSE':>9}{'seconds':>9}{'vs uniform, same sampler':>26}"
            f"{'vs best uniform':>17}")
    for (method, sampler), row in rows.items():
        rmse = max(row["rmse"], 1e-30)
        printer(f"{method:<10}{sampler:<13}{row['rmse']:>9.4f}{row['seconds']:>9.2f}"
                f"{rows[('uniform', sampler)]['rmse'] / rmse:>25.1f}x{baseline / rmse:>16.1f}x")
    return {f"{m}/{s}": row for (m, s), row in rows.items()}
