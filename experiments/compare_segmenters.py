"""Compare the segmentation plugins on the synthetic studio; sweep k; time the graph cut.

Each sequence is run once through ``framework.pipeline.run_pipeline`` up to the blobs
(ground-truth silhouettes ``silhouette: given``, ``reconstruction: visual_hull``, detected
blobs ``blobs: skin_color``, ``segmentation: none``); every segmenter then runs on the
cached frames exactly as the runner would (prepare, reset, one call per frame, the
framework's mask projection, the segmentation metrics). Segmentation ms per frame is the
minimum over ``--repeats`` passes of the sequence (the machine is shared; min filters
the noise of other processes). Each segmenter runs twice: on the detected blobs and on
"oracle" blobs (the ground-truth blob centres with the true ids, merged when two
people's blobs are closer than 15 cm), which separates segmentation errors from
blob-identity errors. Outputs in ``--out`` (default experiments/results/):

    segmentation_compare.csv     plugin x sequence summary (printed as a table)
    segmentation_per_frame.csv   one row per plugin x sequence x frame
    segmentation_k_sweep.csv/.png  graph_cut voxel accuracy against k
    segmentation_timing.csv      graph_cut ms against the number of occupied voxels

    python experiments/compare_segmenters.py                 # everything (~10 min)
    python experiments/compare_segmenters.py --quick         # 4 frames per sequence
"""

from __future__ import annotations

import argparse
import copy
import csv
import itertools
import math
import time
from pathlib import Path

import numpy as np

from framework.data import PARTS, Blob3D, BlobDetections
from framework.pipeline import run_pipeline
from framework.registry import default_registry
from plugins.evaluation.segmentation import mvmocap_evaluate
from plugins.projection.amodal import project_person_masks

SEQUENCES = ["synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake", "synthetic_three"]
PLUGINS: dict[str, dict] = {
    "graph_cut": {"name": "graph_cut"},
    "graph_cut_26": {"name": "graph_cut", "neighbourhood": 26},
    "connected_components": {"name": "connected_components"},
    "nearest_blob": {"name": "nearest_blob"},
    "temporal": {"name": "temporal"},
}
K_VALUES = [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 2e-2, 3e-2, 5e-2, 0.1, 0.3, 1.0, 10.0, 100.0]
RESULTS = Path(__file__).resolve().parent / "results"
RECONSTRUCTION = {"synthetic_three": {"outside": "reject"}}
"""Per-sequence visual-hull overrides: synthetic_three's capture box is wider than some
cameras' field of view, and with the default ``outside: keep`` ~80k ghost voxels (of
~81k) survive there; ``reject`` carves voxels that leave any image (~1.1k voxels left)."""


def base_config(dataset: str, resolution: int = 64, stop: int | None = None) -> dict:
    return {
        "seed": 0,
        "frames": {"start": 0, "stop": stop, "step": 1},
        "dataset": {"name": dataset},
        "silhouette": {"name": "given"},
        "reconstruction": {"name": "visual_hull", "resolution": resolution,
                           **RECONSTRUCTION.get(dataset, {})},
        "blobs": {"name": "skin_color"},
        "segmentation": {"name": "none"},
        "pose": {"name": "none"},
    }


def cached_frames(dataset: str, resolution: int = 64, stop: int | None = None):
    """(rig, info, results): the sequence run up to the blob stage."""
    cfg = base_config(dataset, resolution, stop)
    registry = default_registry()
    ds = registry.build("dataset", cfg["dataset"], seed=0)
    summary = run_pipeline(cfg, out_dir=None, keep_results=True, progress=False)
    for r in summary.results:  # the segmenters never read the images
        r.frame.images = r.frame.images[:, :1, :1].copy()
    return ds.rig, ds.info(seed=0), summary.results


def oracle_blobs(gt_blobs: np.ndarray, merge_gate: float = 0.15) -> BlobDetections:
    """The true blob centres [P,5,3] as 3D blobs with the true ids; blobs of different
    people closer than ``merge_gate`` metres are merged into one blob at their midpoint
    carrying both ids (what a blob detector does when two blobs touch)."""
    blobs = [Blob3D(np.asarray(pos, dtype=float), part, {p + 1})
             for p in range(gt_blobs.shape[0]) for part, pos in zip(PARTS, gt_blobs[p],
                                                                    strict=True)]
    merged = True
    while merged:
        merged = False
        for a, b in itertools.combinations(range(len(blobs)), 2):
            ba, bb = blobs[a], blobs[b]
            if not (ba.persons & bb.persons) and np.linalg.norm(
                    ba.position - bb.position) < merge_gate:
                blobs[a] = Blob3D(0.5 * (ba.position + bb.position), ba.part,
                                  ba.persons | bb.persons)
                del blobs[b]
                merged = True
                break
    return BlobDetections([], blobs)


def with_oracle_blobs(results) -> list:
    """Shallow copies of the cached frames whose blobs are the ground-truth blobs."""
    out = []
    for r in results:
        c = copy.copy(r)
        c.blobs = oracle_blobs(np.asarray(r.frame.gt.blobs))
        out.append(c)
    return out


def run_segmenter(cfg: dict, rig, info, results, repeats: int = 1, masks: bool = True,
                  ) -> list[dict]:
    """One segmenter over the cached frames; per-frame metrics and ms."""
    registry = default_registry()
    stage = registry.build("segmentation", cfg, seed=0)
    stage.prepare(rig, info)
    best_ms = np.full(len(results), np.inf)
    segs = []
    for _ in range(repeats):
        stage.reset()
        segs = []
        for i, r in enumerate(results):
            t0 = time.perf_counter()
            seg = stage(r)
            best_ms[i] = min(best_ms[i], (time.perf_counter() - t0) * 1e3)
            segs.append(seg)
    rows = []
    for i, (r, seg) in enumerate(zip(results, segs, strict=True)):
        r.segmentation = seg
        r.masks = project_person_masks(rig, r.volume, seg, r.silhouettes) if masks else None
        m = mvmocap_evaluate(r) or {}
        gt = r.frame.gt
        rows.append({
            "frame": r.frame.index,
            "touching": bool(gt.touching) if gt is not None else False,
            "voxels": len(r.volume),
            "merged_blobs": sum(b.merged for b in r.blobs.blobs3d),
            "ms": float(best_ms[i]),
            **{k.split(".", 1)[1]: v for k, v in m.items()},
        })
        r.segmentation, r.masks = None, None
    return rows


def nanmean(vals) -> float:
    a = np.asarray([v for v in vals], dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def touching_best(rows: list[dict]) -> float:
    """Mean best-permutation accuracy over the touching frames."""
    return nanmean(r["voxel_accuracy_best_perm"] for r in rows if r["touching"])


def write_csv(rows: list[dict], path: Path) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def fmt(v: float) -> str:
    return "   -  " if not np.isfinite(v) else f"{v:.4f}"


def compare(sequences, plugins, stop, repeats, out: Path, ks, blob_sources) -> None:
    per_frame, summary, sweep = [], [], []
    for seq in sequences:
        t0 = time.perf_counter()
        rig, info, results = cached_frames(seq, stop=stop)
        print(f"{seq}: {len(results)} frames cached in {time.perf_counter() - t0:.0f} s "
              f"({np.mean([len(r.volume) for r in results]):.0f} voxels/frame)", flush=True)
        sources = {"detected": results, "oracle": with_oracle_blobs(results)}
        for source in blob_sources:
            frames = sources[source]
            for name, cfg in plugins.items():
                rows = run_segmenter(cfg, rig, info, frames, repeats=repeats)
                for r in rows:
                    per_frame.append({"sequence": seq, "blobs": source, "plugin": name, **r})
                accs = [r["voxel_accuracy"] for r in rows]
                summary.append({
                    "sequence": seq, "blobs": source, "plugin": name, "frames": len(rows),
                    "touching_frames": sum(r["touching"] for r in rows),
                    "acc_all": nanmean(accs),
                    "acc_min": float(np.nanmin(accs)) if np.isfinite(accs).any() else math.nan,
                    "acc_touching": nanmean(r["voxel_accuracy_touching"] for r in rows),
                    "acc_best_perm": nanmean(r["voxel_accuracy_best_perm"] for r in rows),
                    "acc_touching_best_perm": touching_best(rows),
                    "voxel_iou": nanmean(r["voxel_iou"] for r in rows),
                    "mask_iou": nanmean(r["mask_iou"] for r in rows),
                    "ms_median": float(np.median([r["ms"] for r in rows])),
                    "ms_max": float(np.max([r["ms"] for r in rows])),
                })
        for source in blob_sources:
            for k in ks:
                rows = run_segmenter({"name": "graph_cut", "k": k}, rig, info,
                                     sources[source], masks=False)
                sweep.append({
                    "k": k, "sequence": seq, "blobs": source,
                    "acc_all": nanmean(r["voxel_accuracy"] for r in rows),
                    "acc_min": float(np.nanmin([r["voxel_accuracy"] for r in rows])),
                    "acc_touching": nanmean(r["voxel_accuracy_touching"] for r in rows),
                    "acc_best_perm": nanmean(r["voxel_accuracy_best_perm"] for r in rows),
                    "acc_touching_best_perm": touching_best(rows),
                    "voxel_iou": nanmean(r["voxel_iou"] for r in rows),
                })
        del results, sources
    out.mkdir(parents=True, exist_ok=True)
    write_csv(per_frame, out / "segmentation_per_frame.csv")
    write_csv(summary, out / "segmentation_compare.csv")
    print_summary(summary)
    print_losses(per_frame)
    if ks:
        write_csv(sweep, out / "segmentation_k_sweep.csv")
        plot_sweep(sweep, out / "segmentation_k_sweep.png")
        print_sweep(sweep)


def print_summary(summary: list[dict]) -> None:
    print("\n| sequence | blobs | plugin | frames (touch) | acc all | acc min | acc touching | "
          "acc best-perm (touching) | voxel IoU | 2D IoU | ms median | ms max |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for s in summary:
        print(f"| {s['sequence']} | {s['blobs']} | {s['plugin']} | {s['frames']} "
              f"({s['touching_frames']}) | {fmt(s['acc_all'])} | {fmt(s['acc_min'])} | "
              f"{fmt(s['acc_touching'])} | {fmt(s['acc_best_perm'])} "
              f"({fmt(s['acc_touching_best_perm'])}) | {fmt(s['voxel_iou'])} | "
              f"{fmt(s['mask_iou'])} | {s['ms_median']:.2f} | {s['ms_max']:.2f} |")


def print_losses(per_frame: list[dict]) -> None:
    """Frames where some plugin falls below 0.99 voxel accuracy."""
    by_key: dict[tuple, dict] = {}
    for r in per_frame:
        key = (r["sequence"], r["blobs"], r["frame"])
        by_key.setdefault(key, {"touching": r["touching"], "merged": r["merged_blobs"]})
        by_key[key][r["plugin"]] = r["voxel_accuracy_best_perm"]
    plugins = list(dict.fromkeys(r["plugin"] for r in per_frame))
    print("\nframes where a plugin's voxel accuracy (best id permutation) < 0.99:")
    print("| sequence | blobs | frame | touching | merged blobs | " + " | ".join(plugins) + " |")
    print("|---|---|---|---|---|" + "---|" * len(plugins))
    for (seq, source, frame), d in by_key.items():
        vals = [d.get(p, math.nan) for p in plugins]
        if any(np.isfinite(v) and v < 0.99 for v in vals):
            print(f"| {seq} | {source} | {frame} | {d['touching']} | {d['merged']} | "
                  + " | ".join(fmt(v) for v in vals) + " |")


def print_sweep(sweep: list[dict]) -> None:
    for source in dict.fromkeys(s["blobs"] for s in sweep):
        rows = [s for s in sweep if s["blobs"] == source]
        seqs = list(dict.fromkeys(s["sequence"] for s in rows))
        print(f"\nk sweep, graph_cut, {source} blobs: voxel accuracy all / touching "
              "(best id permutation)")
        print("| k | " + " | ".join(seqs) + " |")
        print("|---|" + "---|" * len(seqs))
        for k in dict.fromkeys(s["k"] for s in rows):
            cells = [next(s for s in rows if s["k"] == k and s["sequence"] == q) for q in seqs]
            print(f"| {k:g} | " + " | ".join(
                f"{fmt(c['acc_best_perm'])} / {fmt(c['acc_touching_best_perm'])}"
                for c in cells) + " |")


def plot_sweep(sweep: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sources = list(dict.fromkeys(s["blobs"] for s in sweep))
    fig, axes = plt.subplots(1, len(sources), figsize=(6.5 * len(sources), 4.5),
                             squeeze=False, sharey=True)
    for ax, source in zip(axes[0], sources, strict=True):
        rows = [s for s in sweep if s["blobs"] == source]
        for i, seq in enumerate(dict.fromkeys(s["sequence"] for s in rows)):
            sr = [s for s in rows if s["sequence"] == seq]
            ks = [s["k"] for s in sr]
            ax.semilogx(ks, [s["acc_best_perm"] for s in sr], "o-", color=f"C{i}",
                        label=seq.replace("synthetic_", ""))
            ax.semilogx(ks, [s["acc_touching_best_perm"] for s in sr], "x--",
                        color=f"C{i}", alpha=0.7)
        ax.set_xlabel("k (data term weight)")
        ax.set_title(f"graph_cut, {source} blobs (64^3, 6-neighbour Potts)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("voxel accuracy, best id perm (solid: all, dashed: touching)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def timing(out: Path, resolutions, stop: int, repeats: int) -> None:
    """graph_cut ms against the number of occupied voxels (reconstruction.resolution)."""
    rows = []
    for res in resolutions:
        rig, info, results = cached_frames("synthetic_handshake", resolution=res, stop=stop)
        for nb in (6, 26):
            for graph in ("pairs", "grid"):
                cfg = {"name": "graph_cut", "neighbourhood": nb, "graph": graph}
                fr = run_segmenter(cfg, rig, info, results, repeats=repeats, masks=False)
                rows.append({"resolution": res, "neighbourhood": nb, "graph": graph,
                             "voxels": float(np.mean([r["voxels"] for r in fr])),
                             "ms_median": float(np.median([r["ms"] for r in fr])),
                             "acc_all": nanmean(r["voxel_accuracy"] for r in fr)})
                print(f"res {res:3d} nb {nb:2d} {graph:5s}: {rows[-1]['voxels']:7.0f} voxels "
                      f"{rows[-1]['ms_median']:6.2f} ms  acc {rows[-1]['acc_all']:.4f}",
                      flush=True)
    write_csv(rows, out / "segmentation_timing.csv")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", nargs="*", default=SEQUENCES)
    ap.add_argument("--plugins", nargs="*", default=list(PLUGINS))
    ap.add_argument("--quick", action="store_true", help="4 frames per sequence")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ks", nargs="*", type=float, default=K_VALUES)
    ap.add_argument("--timing", nargs="*", type=int, default=[64, 96, 128],
                    help="reconstruction resolutions for the timing scan ([] skips it)")
    ap.add_argument("--blobs", nargs="*", default=["detected", "oracle"],
                    choices=["detected", "oracle"],
                    help="blob sources: skin_color detections and/or ground-truth blobs")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    stop = 4 if args.quick else None
    compare(args.sequences, {p: PLUGINS[p] for p in args.plugins}, stop, args.repeats,
            args.out, args.ks, args.blobs)
    if args.timing:
        print("\ngraph_cut timing (synthetic_handshake, first 8 frames):")
        timing(args.out, args.timing, stop=8, repeats=args.repeats)


if __name__ == "__main__":
    main()
