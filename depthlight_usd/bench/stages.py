"""``depthlight bench --stages``: seconds per stage for each quality preset.

Each preset builds a full shot from the photo (best of ``repeats`` runs,
each into a fresh temporary folder, so nothing is skipped) and prints one
row per preset: every stage's seconds, the estimation stages' sum (camera,
panorama, hdr, depth, light) and the total.
"""

from __future__ import annotations

from pathlib import Path

from depthlight_usd.core import interrupts
from depthlight_usd.core.layout import ORDER

ESTIMATION = ("camera", "panorama", "hdr", "depth", "light")


def bench_stages(photo, *, presets=("draft", "preview", "final"), repeats: int = 3, fov_deg: float = 90.0,
                 camera_height_m: float = 1.2, objects=None, printer=print) -> dict:
    """Run and print the table; returns ``{preset: {stage: seconds}}``."""
    from depthlight_usd.pipeline import ObjectSpec, run_shot

    sample_mesh = Path(__file__).resolve().parents[2] / "samples" / "bunny.ply"
    if objects is None:
        objects = [ObjectSpec(str(sample_mesh), (0.4, 0.76, 2.2), 1.5)] if sample_mesh.exists() else []
    table = {}
    for preset in presets:
        best = {}
        for _ in range(max(1, repeats)):
            with interrupts.temporary_folder(prefix="depthlight-bench-") as tmp:
                result = run_shot(photo, out=Path(tmp) / "shot", camera_height_m=camera_height_m, fov_deg=fov_deg,
                                  quality=preset, objects=objects, log=lambda *_: None)
            for s in result["stages"]:
                best[s["stage"]] = min(best.get(s["stage"], float("inf")), s["seconds"])
        table[preset] = best
    header = f"{'preset':<8}" + "".join(f"{n:>10}" for n in ORDER) + f"{'estimate':>10}{'total':>9}"
    printer(f"seconds per stage, best of {repeats}, photo {Path(photo).name}")
    printer(header)
    for preset, row in table.items():
        estimation = sum(row[n] for n in ESTIMATION)
        printer(f"{preset:<8}" + "".join(f"{row[n]:>10.3f}" for n in ORDER) + f"{estimation:>10.3f}{sum(row.values()):>9.3f}")
    return table
