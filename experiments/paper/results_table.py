"""Accuracy table: segmentation plugins and pose plugins on the studio sequences.

Segmentation: every segmentation plugin (graph_cut — the paper —, connected_components,
nearest_blob, temporal) on the paper's three sequences and the CMU handshake, after
``silhouette: given``, ``reconstruction: visual_hull`` (64^3) and ``blobs: skin_color``;
``pose: none``. Reported: the mean over frames of ``segmentation.voxel_accuracy`` (share
of occupied voxels inside a body that get the right person) on all frames and on the
touching frames only, and ``segmentation.mask_iou``.

Pose: every pose plugin (particle_filter with the voxel likelihood — default —, with the
paper's silhouette distance-transform likelihood, and voxel_fit) after ``graph_cut``.
Reported: MPJPE (mean per-joint position error over the 15 evaluation joints, mm) on all
and on the touching frames, and PCK@100 mm.

Each sequence is rendered once and its frames cached in memory, then every configuration
runs through ``framework.pipeline.run_pipeline`` on the cached frames (a wrapper dataset
registered as ``dataset: cached``), so the table costs one studio rendering per sequence.

    python experiments/paper/results_table.py                # ~10 min on 2 cores
    python experiments/paper/results_table.py --stride 2     # every other frame
    python experiments/paper/results_table.py --sequence synthetic_kick --with-three

Writes experiments/results/results.md and results.csv (one row per plugin x sequence).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from framework.cli import compose
from framework.data import MultiViewFrame
from framework.experiment_tools import CachedFrames
from framework.pipeline import frame_indices, load_frame_artefacts, run_pipeline
from framework.registry import Registry, default_registry

SEQUENCES = ["synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake"]
SEQ_OVERRIDES = {"synthetic_three": ["reconstruction.outside=reject"]}
"""synthetic_three's capture box leaves some cameras' view; ``keep`` would leave ghost
voxels there (see experiments/compare_segmenters.py)."""
SEGMENTERS: dict[str, list[str]] = {
    "graph_cut": ["segmentation=graph_cut"],
    "graph_cut (26-nbhd)": ["segmentation=graph_cut", "segmentation.neighbourhood=26"],
    "connected_components": ["segmentation=connected_components"],
    "nearest_blob": ["segmentation=nearest_blob"],
    "temporal": ["segmentation=temporal"],
}
POSERS: dict[str, list[str]] = {
    "particle_filter (voxel SDF)": ["pose=particle_filter"],
    "particle_filter (silhouette DT, paper)": ["pose=particle_filter",
                                               "pose.likelihood=silhouette"],
    "voxel_fit": ["pose=voxel_fit"],
}
RESULTS = Path(__file__).resolve().parents[1] / "results"
METRICS = ["segmentation.voxel_accuracy", "segmentation.voxel_accuracy_touching",
           "segmentation.mask_iou", "pose.mpjpe_mm", "pose.mpjpe_mm_touching",
           "pose.mpjpe_mm_not_touching", "pose.pck100", "segmentation.voxel_accuracy_best_perm"]

_CACHE: dict[str, CachedFrames] = {}


def cached(key: str) -> CachedFrames:
    """Factory of the ``cached`` dataset: a sequence cached by ``cache_sequence``."""
    return _CACHE[key]


def cache_sequence(registry: Registry, sequence: str, stride: int) -> float:
    """Render ``sequence`` (every ``stride``-th frame) into the cache; returns seconds."""
    cfg = compose([f"dataset={sequence}"])
    base = registry.build("dataset", cfg.dataset, seed=int(cfg.seed))
    t0 = time.perf_counter()
    _CACHE[sequence] = CachedFrames(base, list(frame_indices(len(base), {"step": stride})))
    return time.perf_counter() - t0


def run(registry: Registry, sequence: str, overrides: list[str]) -> dict[str, float]:
    """Summary metrics of one configuration on a cached sequence, plus ``pose.mpjpe_mm_perm``:
    MPJPE under the one person-id permutation that fits the whole sequence best (the
    studio's ids are arbitrary: the tracker may call A the person the ground truth calls B).
    """
    cfg = compose(overrides + SEQ_OVERRIDES.get(sequence, []) + ["output.progress=false"])
    cfg = dict(cfg)
    cfg["dataset"] = {"name": "cached", "key": sequence}
    with tempfile.TemporaryDirectory() as tmp:
        metrics = run_pipeline(cfg, tmp, registry=registry, progress=False,
                               save_artefacts=True).metrics
        files = sorted(Path(tmp, "frames").glob("*.npz"))
        est = [load_frame_artefacts(f).get("pose_joints") for f in files]
    metrics["pose.mpjpe_mm_perm"] = perm_mpjpe(est, _CACHE[sequence].frames)
    return metrics


def perm_mpjpe(estimates: list, frames: list[MultiViewFrame]) -> float:
    """Sequence MPJPE (mm) under the best single permutation of person ids."""
    if not estimates or any(e is None or len(e) == 0 for e in estimates):
        return math.nan
    est = np.stack(estimates)                                   # [F,P,15,3]
    gt = np.stack([f.gt.joints for f in frames[: len(est)]])    # [F,P,15,3]
    if est.shape != gt.shape:
        return math.nan
    best = math.inf
    for perm in itertools.permutations(range(est.shape[1])):
        err = np.linalg.norm(est[:, list(perm)] - gt, axis=-1) * 1e3
        best = min(best, float(np.nanmean(err)))
    return best


def fmt(v: float, digits: int) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", action="append", default=None)
    ap.add_argument("--with-three", action="store_true", help="add synthetic_three")
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    sequences = a.sequence or list(SEQUENCES)
    if a.with_three:
        sequences.append("synthetic_three")
    registry = default_registry()
    if "cached" not in registry.names("dataset"):
        registry.add("dataset", "cached", cached, "frames rendered once (results_table.py)")
    table: list[dict] = []
    for seq in sequences:
        secs = cache_sequence(registry, seq, a.stride)
        n = len(_CACHE[seq])
        print(f"{seq}: {n} frames rendered in {secs:.1f} s")
        for kind, variants, base in (
                ("segmentation", SEGMENTERS, ["pose=none"]),
                ("pose", POSERS, ["segmentation=graph_cut"])):
            for label, ov in variants.items():
                t0 = time.perf_counter()
                m = run(registry, seq, base + ov)
                row = {"kind": kind, "plugin": label, "sequence": seq, "frames": n,
                       **{k: m.get(k, math.nan) for k in METRICS},
                       "pose.mpjpe_mm_perm": m.get("pose.mpjpe_mm_perm", math.nan),
                       "ms_segmentation": m.get("time_ms.segmentation", math.nan),
                       "ms_pose": m.get("time_ms.pose", math.nan)}
                table.append(row)
                print(f"  {kind:12s} {label:40s} acc={fmt(row[METRICS[0]], 4)} "
                      f"acc_touch={fmt(row[METRICS[1]], 4)} mpjpe={fmt(row[METRICS[3]], 1)} "
                      f"mpjpe_touch={fmt(row[METRICS[4]], 1)} "
                      f"acc_perm={fmt(row[METRICS[7]], 4)} "
                      f"mpjpe_perm={fmt(row['pose.mpjpe_mm_perm'], 1)} "
                      f"({time.perf_counter() - t0:.0f} s)", flush=True)
        del _CACHE[seq]
    a.out.mkdir(parents=True, exist_ok=True)
    with open(a.out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    short = {s: s.replace("synthetic_", "") for s in sequences}
    lines = ["# Accuracy on the synthetic studio", "",
             "8 cameras 640x480, given silhouettes, visual_hull 64^3, skin_color blobs; "
             + ("all frames" if a.stride == 1 else f"every {a.stride}-th frame")
             + ". Generated by "
             "`python experiments/paper/results_table.py`.", "",
             "## Segmentation: voxel accuracy, all frames / touching frames "
             "[best id permutation per frame]", "",
             "| plugin | " + " | ".join(short[s] for s in sequences) + " |",
             "|---|" + "---:|" * len(sequences)]
    for label in SEGMENTERS:
        cells = []
        for s in sequences:
            r = next(r for r in table if r["plugin"] == label and r["sequence"] == s)
            cells.append(f"{fmt(r[METRICS[0]], 4)} / {fmt(r[METRICS[1]], 4)} "
                         f"[{fmt(r[METRICS[7]], 4)}]")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "## Pose (after graph_cut): MPJPE mm, all frames / touching frames "
              "(PCK@100mm) [MPJPE under the best sequence-wide id permutation]", "",
              "| plugin | " + " | ".join(short[s] for s in sequences) + " |",
              "|---|" + "---:|" * len(sequences)]
    for label in POSERS:
        cells = []
        for s in sequences:
            r = next(r for r in table if r["plugin"] == label and r["sequence"] == s)
            cells.append(f"{fmt(r[METRICS[3]], 1)} / {fmt(r[METRICS[4]], 1)} "
                         f"({fmt(r[METRICS[6]], 2)}) [{fmt(r['pose.mpjpe_mm_perm'], 1)}]")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    (a.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {a.out / 'results.md'} and results.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
