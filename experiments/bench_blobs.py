"""Benchmark of the blobs stage on the synthetic studio (given silhouettes -> visual hull
-> blobs): ms per frame for 2D detection and 3D fusion (+ identity), and the blob metrics.

    python experiments/bench_blobs.py            # the paper sequences + CMU handshake, 8 x 640x480
    python experiments/bench_blobs.py --frames 6 --plugin example_based
    python experiments/bench_blobs.py --sequences synthetic_cmu_handshake --repeats 1

Times: median over the frames of one run; of ``--repeats`` runs the best and the median
run are printed.
"""

from __future__ import annotations

import argparse

import numpy as np

from framework.pipeline import run_pipeline

SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake")


def bench_blobs(dataset_name: str, frames: int, plugin: str = "skin_color",
                **dataset_overrides) -> dict[str, float]:
    """Run the chain on the first ``frames`` frames (0 = all) of ``dataset_name``.

    Returns medians of ``detect_ms``, ``fuse_ms`` (fusion), ``identity_ms`` (tracking),
    ``blobs_ms`` (the whole stage) and means of ``error_mm``, ``identity_accuracy``
    (non-merged blobs), ``part_accuracy``, ``recall``, plus ``merged_frames`` (frames
    with a merged blob).
    """
    cfg = {
        "seed": 0,
        "frames": {"start": 0, "stop": frames or None, "step": 1},
        "dataset": {"name": dataset_name, **dataset_overrides},
        "silhouette": {"name": "given"},
        "reconstruction": {"name": "visual_hull"},
        "blobs": {"name": plugin},
        "segmentation": {"name": "none"},
    }
    s = run_pipeline(cfg, out_dir=None, progress=False, keep_results=True)
    t = {k: np.array([r.times_ms.get(k, np.nan) for r in s.results])
         for k in ("blobs", "blobs.detect", "blobs.fuse", "blobs.identity")}
    m = s.metrics
    return {
        "detect_ms": float(np.median(t["blobs.detect"])),
        "fuse_ms": float(np.median(t["blobs.fuse"])),
        "identity_ms": float(np.median(t["blobs.identity"])),
        "blobs_ms": float(np.median(t["blobs"])),
        "error_mm": m.get("blobs.error_mm", float("nan")),
        "identity_accuracy": m.get("blobs.identity_accuracy", float("nan")),
        "part_accuracy": m.get("blobs.part_accuracy", float("nan")),
        "recall": m.get("blobs.recall", float("nan")),
        "merged_frames": float(sum(any(b.merged for b in r.blobs.blobs3d) for r in s.results)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=0, help="frames per sequence (0 = all)")
    ap.add_argument("--plugin", default="skin_color")
    ap.add_argument("--sequences", nargs="+", default=list(SEQUENCES))
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs per sequence: times are per-frame medians, the best run and "
                         "the median run are printed (the shared VM's speed drifts by "
                         "+-20%% between runs); the metrics must agree across runs")
    args = ap.parse_args()
    if args.repeats < 1:
        raise SystemExit("--repeats must be >= 1")
    times = ("detect_ms", "fuse_ms", "identity_ms", "blobs_ms")
    for name in args.sequences:
        runs = [bench_blobs(name, args.frames, args.plugin) for _ in range(args.repeats)]
        for r in runs[1:]:  # seeded and deterministic: only the times may differ
            if any(r[k] != runs[0][k] for k in r if k not in times):
                raise SystemExit(f"{name}: the metrics differ between runs (not reproducible)")
        best = {k: min(r[k] for r in runs) for k in times}
        mid = {k: float(np.median([r[k] for r in runs])) for k in times}
        print(f"{name:26s} " + " ".join(f"{k}={best[k]:.2f}" for k in times)
              + " (median run: " + " ".join(f"{mid[k]:.2f}" for k in times) + ") "
              + " ".join(f"{k}={v:.3f}" for k, v in runs[0].items() if k not in times),
              flush=True)


if __name__ == "__main__":
    main()
