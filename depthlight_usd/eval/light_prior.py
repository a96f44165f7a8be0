"""``depthlight eval --suite hdr --tune-light-prior``: the light fit's two
hyperparameters chosen on real panoramas by leave-one-panorama-out.

The light stage's prior for a seen light's scale is log-normal, median 1,
sigma ``PRIORS["seen"][1]`` in log units (:mod:`depthlight_usd.stages.light`),
and the fit counts its data as ``EFFECTIVE_SAMPLES`` independent samples
(:mod:`depthlight_usd.lightfit.solve`). Both trade the photo's evidence
against the itm estimate, so they are chosen together: on a grid
(:data:`GRID_LOG_SIGMAS` x :data:`GRID_SAMPLES`; log sigma 0 is the former
linear prior ``1 +- 2``), every panorama of the hdr suite runs through the
pipeline (:func:`~depthlight_usd.eval.hdr_suite.run_panorama`), and for each
held-out panorama the pair with the lowest RMS of ``log(energy ratio)`` on
the others is scored on it (Hastie, Tibshirani & Friedman, "The Elements of
Statistical Learning", 2009, section 7.10: cross-validation). The report
gives the grid, each fold's pick, the held-out count in the target range,
and the pair most folds chose.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from depthlight_usd.core import logs
from depthlight_usd.core.progress import Progress
from depthlight_usd.eval import hdr_suite

#: log sigma of the seen lights' prior (0: the former linear prior 1 +- 2)
GRID_LOG_SIGMAS = (0.0, 0.7, 1.1, 1.6)
#: the data's effective sample counts
GRID_SAMPLES = (200, 60, 30)
#: the linear prior log sigma 0 stands for (mean, sigma)
LINEAR_SEEN_PRIOR = (1.0, 2.0)


@contextmanager
def light_prior(log_sigma: float, samples: int):
    """The light fit with the seen lights' prior ``log_sigma`` (0: linear
    :data:`LINEAR_SEEN_PRIOR`) and ``samples`` effective samples for the
    ``with`` block; the module values are put back after it."""
    from depthlight_usd.lightfit import solve
    from depthlight_usd.stages import light

    saved = (dict(light.PRIORS), light.LOG_PRIOR_KINDS, solve.EFFECTIVE_SAMPLES)
    try:
        light.PRIORS = {**light.PRIORS, "seen": (1.0, float(log_sigma)) if log_sigma > 0 else LINEAR_SEEN_PRIOR}
        light.LOG_PRIOR_KINDS = ("seen",) if log_sigma > 0 else ()
        solve.EFFECTIVE_SAMPLES = samples
        yield
    finally:
        light.PRIORS, light.LOG_PRIOR_KINDS, solve.EFFECTIVE_SAMPLES = saved


def _rms_log(ratios) -> float:
    return float(np.sqrt(np.mean(np.log(np.asarray(ratios, np.float64)) ** 2)))


def leave_one_out(grid: dict, classes: dict) -> dict:
    """``grid``: ``{(log_sigma, samples): {panorama: energy ratio}}``;
    ``classes``: ``{panorama: "indoor" | "outdoor"}``. Per held-out
    panorama the pair with the lowest RMS log energy ratio on the others,
    and its ratio there; the count in the target range held out, and the
    pair most folds chose (ties: the lowest RMS on all)."""
    names = sorted(classes)
    folds = []
    for held in names:
        others = [n for n in names if n != held]
        pick = min(grid, key=lambda key: (_rms_log([grid[key][n] for n in others]), key))
        ratio = grid[pick][held]
        folds.append({"panorama": held, "class": classes[held], "pick": list(pick), "energy_ratio": ratio,
                      "in_target": hdr_suite.in_target(ratio, classes[held] == "outdoor")})
    votes = Counter(tuple(f["pick"]) for f in folds)
    chosen = min(votes, key=lambda key: (-votes[key], _rms_log([grid[key][n] for n in names])))
    return {"folds": folds, "held_out_in_target": int(sum(f["in_target"] for f in folds)), "panoramas": len(names),
            "chosen": list(chosen), "votes": votes[chosen]}


def tune_light_prior(out, *, size: str = "small", panoramas=None, outdoor=None, log_sigmas=GRID_LOG_SIGMAS,
                     samples=GRID_SAMPLES, log=logs.info) -> dict:
    """The grid on the suite's panoramas (:func:`~depthlight_usd.eval.hdr_suite.eval_hdr`'s
    choice for ``size``), into ``out/light_prior.json`` and ``out/light_prior.md``."""
    from depthlight_usd.lightfit import solve
    from depthlight_usd.stages import light

    outdoor = hdr_suite.outdoor_names(outdoor)
    settings, panoramas = hdr_suite._resolve(size, panoramas, outdoor)
    out = Path(out)
    work = out / "shots"
    work.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    pairs = [(float(s), int(n)) for s in log_sigmas for n in samples]
    grid, classes = {}, {}
    progress = Progress(len(pairs) * len(panoramas), log, prefix="[tune]")
    for pair in pairs:
        grid[pair] = {}
        with light_prior(*pair):
            for pano in panoramas:
                progress.step(f"log sigma {pair[0]:g}, {pair[1]} samples: {Path(pano).stem}")
                row = hdr_suite.run_panorama(pano, settings["pano_px"], work, outdoor)
                grid[pair][row["panorama"]] = row["columns"]["itm+light"]["energy_ratio"]
                classes[row["panorama"]] = row["class"]
    result = {"size": size, "grid": [{"log_sigma": s, "samples": n, "energy_ratio": grid[(s, n)]} for s, n in pairs],
              "current": {"log_sigma": light.PRIORS["seen"][1] if "seen" in light.LOG_PRIOR_KINDS else 0.0,
                          "samples": int(solve.EFFECTIVE_SAMPLES)},
              **leave_one_out(grid, classes), "seconds": time.perf_counter() - start}
    (out / "light_prior.json").write_text(json.dumps(result, indent=2))
    (out / "light_prior.md").write_text(tuning_markdown(result, classes))
    progress.done(f"{len(pairs)} pairs x {len(panoramas)} panoramas")
    log(f"chosen by {result['votes']} of {result['panoramas']} folds: log sigma {result['chosen'][0]:g}, "
        f"{result['chosen'][1]} samples; held out, {result['held_out_in_target']} / {result['panoramas']} in range; "
        f"wrote {out / 'light_prior.json'}, {out / 'light_prior.md'}")
    return result


def tuning_markdown(result: dict, classes: dict) -> str:
    names = sorted(classes)
    lines = [f"# Light-fit prior by leave-one-panorama-out ({result['panoramas']} panoramas, {result['seconds']:.0f} s)",
             "", "Energy ratio (itm + light) per grid pair; in range: the class's target.", "",
             "| log sigma | samples | in range | RMS log | " + " | ".join(Path(n).stem for n in names) + " |",
             "|---|---|---|---|" + "---|" * len(names)]
    for cell in result["grid"]:
        ratios = cell["energy_ratio"]
        count = sum(hdr_suite.in_target(ratios[n], classes[n] == "outdoor") for n in names)
        lines.append(f"| {cell['log_sigma']:g} | {cell['samples']} | {count} / {len(names)} | "
                     f"{_rms_log([ratios[n] for n in names]):.3f} | " + " | ".join(f"{ratios[n]:.3f}" for n in names)
                     + " |")
    lines += ["", "| held out | class | pick (log sigma, samples) | energy ratio | in range |", "|---|---|---|---|---|"]
    for f in result["folds"]:
        lines.append(f"| {Path(f['panorama']).stem} | {f['class']} | {f['pick'][0]:g}, {f['pick'][1]} | "
                     f"{f['energy_ratio']:.3f} | {'yes' if f['in_target'] else 'no'} |")
    lines += ["", f"Held out: {result['held_out_in_target']} / {result['panoramas']} in range. Chosen by "
              f"{result['votes']} folds: log sigma {result['chosen'][0]:g}, {result['chosen'][1]} samples "
              f"(in use: {result['current']['log_sigma']:.3g}, {result['current']['samples']})."]
    return "\n".join(lines) + "\n"
