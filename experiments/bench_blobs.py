"""Benchmark of the blobs stage on the synthetic studio (given silhouettes -> visual hull
-> blobs): ms per frame for 2D detection and 3D fusion (+ identity), and the blob metrics.

    python experiments/bench_blobs.py            # the paper sequences + CMU handshake, 8 x 640x480
    python experiments/bench_blobs.py --frames 6 --plugin example_based
    python experiments/bench_blobs.py --sequences synthetic_cmu_handshake --repeats 1

Times: median over the frames of one run; of ``--repeats`` runs the best and the median
run are printed. The VM's speed drifts by 20-40 % between minutes, so each run also times,
in the same process and on the same frames, the stage's canvas detector against the plain
per-view detector (``plugins.blobs.reference.detect_plain``: classify, close and label
each whole silhouette box with OpenCV's statistics), interleaved; ``peer_ratio`` = plain
/ canvas does not drift with the machine, and ``plain_ms`` shows how fast the machine is
running.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from framework.pipeline import run_pipeline
from framework.registry import default_registry
from plugins.blobs.reference import detect_plain

SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake")


def bench_blobs(dataset_name: str, frames: int, plugin: str = "skin_color",
                **dataset_overrides) -> dict[str, float]:
    """Run the chain on the first ``frames`` frames (0 = all) of ``dataset_name``.

    Returns medians of ``detect_ms``, ``fuse_ms`` (fusion), ``identity_ms`` (tracking),
    ``blobs_ms`` (the whole stage) and means of ``error_mm``, ``identity_accuracy``
    (non-merged blobs), ``part_accuracy``, ``recall``, plus ``merged_frames`` (frames
    with a merged blob), and the same-process detector peer (``detect_peer``):
    ``canvas_ms``, ``plain_ms`` and ``peer_ratio``.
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
        **detect_peer(dataset_name, plugin, s.results, **dataset_overrides),
    }


def detect_peer(dataset_name: str, plugin: str, results: list, rounds: int = 3,
                **dataset_overrides) -> dict[str, float]:
    """Median ms per frame of the stage's ``detect`` (one canvas for all views) and of
    ``detect_plain`` (per view) on the frames of ``results``, ``rounds`` times each,
    alternating which goes first; raises if they find different blobs."""
    ds = default_registry().build("dataset", {"name": dataset_name, **dataset_overrides})
    stage = default_registry().build("blobs", {"name": plugin})
    stage.prepare(ds.rig, ds.info())
    inputs = [(r.frame.images, r.silhouettes) for r in results]
    for images, sil in inputs:
        for a, b in zip(stage.detect(images, sil), detect_plain(stage, images, sil),
                        strict=True):
            if [(x.kind, x.area, x.bbox) for x in a] != [(x.kind, x.area, x.bbox) for x in b] \
                    or not all(np.allclose(x.center, y.center, atol=1e-9)
                               for x, y in zip(a, b, strict=True)):
                raise SystemExit(f"{dataset_name}: detect and detect_plain disagree")
    ms: dict[str, list[float]] = {"canvas": [], "plain": []}
    for k in range(rounds):
        order = ("canvas", "plain") if k % 2 == 0 else ("plain", "canvas")
        for name in order:
            for images, sil in inputs:
                t0 = time.perf_counter()
                if name == "canvas":
                    stage.detect(images, sil)
                else:
                    detect_plain(stage, images, sil)
                ms[name].append((time.perf_counter() - t0) * 1e3)
    canvas, plain = float(np.median(ms["canvas"])), float(np.median(ms["plain"]))
    return {"canvas_ms": canvas, "plain_ms": plain, "peer_ratio": plain / canvas}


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
    times = ("detect_ms", "fuse_ms", "identity_ms", "blobs_ms", "canvas_ms", "plain_ms",
             "peer_ratio")
    for name in args.sequences:
        runs = [bench_blobs(name, args.frames, args.plugin) for _ in range(args.repeats)]
        for r in runs[1:]:  # seeded and deterministic: only the times may differ
            if any(r[k] != runs[0][k] for k in r if k not in times):
                raise SystemExit(f"{name}: the metrics differ between runs (not reproducible)")
        mid = {k: float(np.median([r[k] for r in runs])) for k in times}
        best = {k: min(r[k] for r in runs) for k in times}
        best["peer_ratio"] = mid["peer_ratio"]  # a ratio has no "best": the median run's
        print(f"{name:26s} " + " ".join(f"{k}={best[k]:.2f}" for k in times)
              + " (median run: " + " ".join(f"{mid[k]:.2f}" for k in times) + ") "
              + " ".join(f"{k}={v:.3f}" for k, v in runs[0].items() if k not in times),
              flush=True)


if __name__ == "__main__":
    main()
