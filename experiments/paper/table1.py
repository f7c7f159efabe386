"""Table 1 analogue: median milliseconds per frame of each processing step.

Runs the whole pipeline (conf/config.yaml defaults: given silhouettes, visual_hull 64^3,
skin_color blobs, graph_cut, particle_filter) on the paper's three sequences of the
synthetic studio (8 cameras, 640x480, two people) and reports, per sequence, the median
over frames of the runner's per-stage and per-sub-step wall times (frames.csv
``time_ms.*`` columns), beside the paper's numbers (Pentium 4, 3 GHz). The pose rows are
measured twice: with the default voxel likelihood (a signed distance field of each
person's voxels) and with ``pose.likelihood=silhouette`` (distance transforms of each
person's masks in every view, the paper's cue).

Mapping of the paper's rows to ours:

    skin blob extraction      blobs.detect        (colour thresholds, 2D blobs, all views)
    3D position estimation    blobs.fuse + blobs.identity   (multi-view fusion, labels)
    segmentation              segmentation        (graph cut, blob detection excluded)
    distance image generation pose.cues           (SDF / mask DTs for both people)
    torso / arms / legs       pose.torso / .arms / .legs    (both people)

    python experiments/paper/table1.py                 # 3 sequences x 2 likelihoods (~3 min)
    python experiments/paper/table1.py --stride 2      # every other frame

Writes experiments/results/table1.md and table1.csv.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from framework.cli import compose
from framework.experiment_tools import machine
from framework.pipeline import run_pipeline

SEQUENCES = ["synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick"]
RESULTS = Path(__file__).resolve().parents[1] / "results"

# (row label, our time_ms columns summed per frame, paper ms or None)
ROWS: list[tuple[str, tuple[str, ...], float | None]] = [
    ("silhouettes (given)", ("silhouette",), None),
    ("visual hull (64^3)", ("reconstruction",), None),
    ("skin blob extraction", ("blobs.detect",), 4.0),
    ("3D position estimation (blob fusion + identity)", ("blobs.fuse", "blobs.identity"), 21.0),
    ("segmentation (graph cut)", ("segmentation",), 9.0),
    ("  data term", ("segmentation.data",), None),
    ("  graph build", ("segmentation.grid",), None),
    ("  min cut", ("segmentation.cut",), None),
    ("projection to per-person masks", ("projection",), None),
    ("distance images / cues", ("pose.cues",), 60.0),
    ("torso", ("pose.torso",), 49.0),
    ("arms", ("pose.arms",), 95.0),
    ("legs", ("pose.legs",), 129.0),
    ("pose total", ("pose",), 60.0 + 49.0 + 95.0 + 129.0),
    ("pipeline total (excl. rendering the studio)",
     ("silhouette", "reconstruction", "blobs", "segmentation", "projection", "pose"), None),
    ("studio rendering (dataset, not in the pipeline)", ("dataset",), None),
]


def medians(rows: list[dict[str, float]]) -> dict[str, float]:
    """Median over frames of each ROWS entry (sum of its columns per frame), ms."""
    out = {}
    for label, cols, _ in ROWS:
        vals = [sum(r.get(f"time_ms.{c}", math.nan) for c in cols) for r in rows]
        vals = [v for v in vals if math.isfinite(v)]
        out[label] = float(np.median(vals)) if vals else math.nan
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    columns: dict[str, dict[str, float]] = {}
    frames: dict[str, int] = {}
    for likelihood in ("voxel", "silhouette"):
        pooled = []
        for seq in SEQUENCES:
            cfg = compose([f"dataset={seq}", f"pose.likelihood={likelihood}",
                           f"frames.step={a.stride}", "output.progress=false"])
            rows = run_pipeline(cfg, None, progress=True).rows
            pooled += rows
            if likelihood == "voxel":
                columns[seq] = medians(rows)
                frames[seq] = len(rows)
        columns[f"all three, {likelihood} likelihood"] = medians(pooled)
        frames[f"all three, {likelihood} likelihood"] = len(pooled)
    a.out.mkdir(parents=True, exist_ok=True)
    names = list(columns)
    with open(a.out / "table1.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "paper_ms", *names])
        for label, _, paper in ROWS:
            w.writerow([label.strip(), "" if paper is None else paper,
                        *(f"{columns[n][label]:.2f}" for n in names)])
    short = {"synthetic_handshake": "handshake", "synthetic_shoulder_touch": "shoulder",
             "synthetic_kick": "kick"}
    head = ["step", "paper (P4 3 GHz)", *(short.get(n, n) for n in names)]
    lines = [
        "# Table 1 analogue: median ms per frame",
        "",
        f"Machine: {machine()}; 8 cameras 640x480, 64^3 voxels, two people; medians over "
        f"frames ({', '.join(f'{short.get(n, n)}: {frames[n]}' for n in names)}). Pose "
        "times are for both people together. Generated by `python experiments/paper/"
        "table1.py`.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for label, _, paper in ROWS:
        cells = ["—" if paper is None else f"{paper:.0f}"]
        cells += [f"{columns[n][label]:.1f}" for n in names]
        lines.append(f"| {label.replace('  ', '&nbsp;&nbsp;')} | " + " | ".join(cells) + " |")
    (a.out / "table1.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {a.out / 'table1.md'} and table1.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
