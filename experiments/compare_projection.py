"""Projection plugins compared: mask IoU (mean and worst view) of ``amodal`` and ``visible``
on the four studio sequences and the occlusion case, and with ``--pose`` the MPJPE of the
pose stage reading the amodal masks or the projection stage's visible masks.

Run: python experiments/compare_projection.py [--pose] [--seeds 0 1 2] [--out DIR]
Writes ``projection.csv`` and ``projection.md`` into ``experiments/results/`` (or --out).
"""

from __future__ import annotations

import argparse
import csv
import math
from datetime import date
from pathlib import Path

import numpy as np
from tqdm import tqdm

from framework.cli import compose
from framework.experiment_tools import machine
from framework.pipeline import run_pipeline

CASES = (
    ("handshake", ["dataset=synthetic_handshake"]),
    ("shoulder touch", ["dataset=synthetic_shoulder_touch"]),
    ("kick", ["dataset=synthetic_kick"]),
    ("CMU handshake", ["dataset=synthetic_cmu_handshake"]),
    ("handshake, occluding views", ["dataset=synthetic_handshake",
                                    "dataset.occluding_view=true"]),
)
MASKS = ("segmentation.mask_iou", "segmentation.mask_iou_min_view")


def run(overrides: list[str]) -> dict[str, float]:
    cfg = dict(compose(overrides + ["output.progress=false", "output.artefacts=false"]))
    return run_pipeline(cfg, progress=False).metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pose", action="store_true", help="also compare the pose's masks")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(machine())
    rows = []
    jobs = [(c, o, p) for c, o in CASES for p in ("amodal", "visible")]
    for case, over, proj in tqdm(jobs, desc="masks", unit="run"):
        m = run(over + [f"projection={proj}", "pose=none"])
        rows.append({"case": case, "projection": proj, "pose_masks": "", "seed": 0,
                     **{k: m.get(k, math.nan) for k in MASKS},
                     "time_ms.projection": m.get("time_ms.projection", math.nan),
                     "pose.mpjpe_mm": math.nan})
    if args.pose:
        jobs = [(c, o, pm, s) for c, o in CASES[:4] for pm in ("amodal", "projection")
                for s in args.seeds]
        for case, over, pm, seed in tqdm(jobs, desc="pose", unit="run"):
            m = run(over + ["projection=visible", f"pose.masks={pm}", f"seed={seed}"])
            rows.append({"case": case, "projection": "visible", "pose_masks": pm,
                         "seed": seed, **{k: m.get(k, math.nan) for k in MASKS},
                         "time_ms.projection": m.get("time_ms.projection", math.nan),
                         "pose.mpjpe_mm": m.get("pose.mpjpe_mm", math.nan)})
    keys = list(rows[0])
    with open(args.out / "projection.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    lines = [f"Measured {date.today().isoformat()} with "
             f"`python experiments/compare_projection.py{' --pose' if args.pose else ''}` "
             f"({machine()}).", "",
             "Mask IoU per case (seed 0, pose off): mean over views and persons / the "
             "worst view's mean (`segmentation.mask_iou` / `mask_iou_min_view`), and the "
             "projection stage's median ms per frame.", "",
             "| case | amodal | visible | amodal ms | visible ms |", "|---|---:|---:|---:|---:|"]
    for case, _ in CASES:
        a = next(r for r in rows if r["case"] == case and r["projection"] == "amodal")
        v = next(r for r in rows if r["case"] == case and r["projection"] == "visible"
                 and not r["pose_masks"])
        lines.append(f"| {case} | {a[MASKS[0]]:.4f} / {a[MASKS[1]]:.4f} | "
                     f"{v[MASKS[0]]:.4f} / {v[MASKS[1]]:.4f} | "
                     f"{a['time_ms.projection']:.1f} | {v['time_ms.projection']:.1f} |")
    if args.pose:
        lines += ["", f"MPJPE (mm) with `projection=visible`, mean over seeds "
                  f"{', '.join(map(str, args.seeds))}, by the masks the pose reads "
                  "(`pose.masks`; head refinement reads them):", "",
                  "| case | amodal | projection (visible) |", "|---|---:|---:|"]
        for case, _ in CASES[:4]:
            vals = {pm: np.mean([r["pose.mpjpe_mm"] for r in rows if r["case"] == case
                                 and r["pose_masks"] == pm]) for pm in ("amodal", "projection")}
            lines.append(f"| {case} | {vals['amodal']:.1f} | {vals['projection']:.1f} |")
    text = "\n".join(lines) + "\n"
    (args.out / "projection.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
