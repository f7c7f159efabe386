"""The ``visible`` projection's two code paths compared: ``projection.kernels=numpy`` (the
vectorised numpy / Open3D reference) and ``numba`` (the compiled kernels, plugins/projection/
kernels.py), in one process on the same inputs.

1. Speed: the projection inputs (voxels, labels, silhouettes, images) of ``--frames``
   frames of each studio sequence (seed 0, frames from 4 on) are computed once; then each
   frame is projected by every path in turn (numpy, numba with 1 thread, numba with 2
   threads), ``--repeats`` times, keeping each path's minimum per frame, wall-clock and
   process CPU time (the machine is shared: the minimum filters other processes' load,
   and CPU time is what it distorts least). Printed: per-path median ms over the frames,
   the numpy / numba ratios, and how many mask pixels the paths disagree on.
2. Accuracy (unless ``--no-accuracy``): the whole pipeline (default config) on the four
   studio sequences, seeds 0, 1, 2, once per path on the same rendered frames: mask IoU
   (mean and worst view) and MPJPE, means over the seeds.

    python experiments/projection_kernels.py                 # ~15 min on 2 busy cores
    python experiments/projection_kernels.py --no-accuracy   # speed only; --no-speed: accuracy

Writes experiments/results/projection_kernels.md (or into --out).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from framework.cli import compose
from framework.experiment_tools import CachedFrames, machine
from framework.pipeline import run_pipeline
from framework.registry import default_registry

RESULTS = Path(__file__).resolve().parent / "results"
SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake")
PATHS = {"numpy": {"kernels": "numpy"}, "numba": {"kernels": "numba", "threads": 1},
         "numba, 2 threads": {"kernels": "numba", "threads": 2}}
METRICS = ("segmentation.mask_iou", "segmentation.mask_iou_min_view", "pose.mpjpe_mm",
           "time_ms.projection")


class _Fresh(CachedFrames):
    """Cached frames handed out as shallow copies, so that a run relabelling a frame's
    ground truth (``relabel_ground_truth``) leaves the cache as it was for the next run."""

    def __init__(self, cached: CachedFrames) -> None:
        self.__dict__.update(cached.__dict__)

    def __getitem__(self, i: int):
        return dataclasses.replace(self.frames[i])


_CACHE: dict[str, _Fresh] = {}


def _cached(key: str) -> _Fresh:
    return _CACHE[key]


def projection_inputs(registry, seq: str, positions: list[int]) -> tuple[list, object]:
    """(FrameResults with volume, segmentation, silhouettes and images, the dataset) of
    ``positions`` of ``seq`` (seed 0), the projection and pose stages off."""
    cfg = compose([f"dataset={seq}"])
    _CACHE["speed"] = _Fresh(CachedFrames(registry.build("dataset", cfg.dataset, seed=0),
                                          positions))
    run = dict(compose([f"dataset={seq}", "projection=none", "pose=none",
                        "output.progress=false", "output.artefacts=false"]))
    run["dataset"] = {"name": "cached", "key": "speed"}
    summary = run_pipeline(run, None, registry=registry, progress=False, keep_results=True)
    return summary.results, _CACHE["speed"]


def speed(registry, frames: int, repeats: int) -> tuple[list[str], dict]:
    """Per sequence: each path's median over the frames of its minimum over ``repeats``
    interleaved calls, wall-clock and process CPU time (ms); the disagreeing pixels."""
    lines = ["| sequence | numpy ms | numba ms | numba 2 threads ms | numpy / numba | "
             "numpy / numba 2 threads | numpy CPU ms | numba CPU ms | CPU ratio | "
             "pixels differing | mask IoU numba vs numpy |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    allms: dict[str, list[float]] = {k: [] for k in PATHS}
    allcpu: dict[str, list[float]] = {k: [] for k in PATHS}
    for seq in SEQUENCES:
        results, ds = projection_inputs(registry, seq, list(range(4, 4 + frames)))
        cfg = compose([f"dataset={seq}"])
        stages = {}
        for name, over in PATHS.items():
            st = registry.build("projection", {**dict(cfg.projection), **over})
            st.prepare(ds.rig, ds.info(seed=0))
            st.reset()
            st(results[0])  # compiles (or loads the cached kernels) and starts the threads
            stages[name] = st
        ms: dict[str, list[float]] = {k: [] for k in PATHS}
        cpu: dict[str, list[float]] = {k: [] for k in PATHS}
        differ, inter, union = 0, 0, 0
        for r in results:
            best = dict.fromkeys(PATHS, math.inf)
            best_cpu = dict.fromkeys(PATHS, math.inf)
            masks = {}
            for _ in range(repeats):
                for name, st in stages.items():  # interleaved: the same machine load
                    t0, c0 = time.perf_counter(), time.process_time()
                    masks[name] = st(r)
                    best[name] = min(best[name], (time.perf_counter() - t0) * 1e3)
                    best_cpu[name] = min(best_cpu[name], (time.process_time() - c0) * 1e3)
            for name in PATHS:
                ms[name].append(best[name])
                allms[name].append(best[name])
                cpu[name].append(best_cpu[name])
                allcpu[name].append(best_cpu[name])
            for p, m in masks["numpy"].items():
                for other in ("numba", "numba, 2 threads"):
                    differ += int(np.count_nonzero(m != masks[other][p]))
                inter += int(np.count_nonzero(m & masks["numba"][p]))
                union += int(np.count_nonzero(m | masks["numba"][p]))
        med = {k: float(np.median(v)) for k, v in ms.items()}
        mc = {k: float(np.median(v)) for k, v in cpu.items()}
        row = (f"| {seq} | {med['numpy']:.2f} | {med['numba']:.2f} | "
               f"{med['numba, 2 threads']:.2f} | {med['numpy'] / med['numba']:.1f}x | "
               f"{med['numpy'] / med['numba, 2 threads']:.1f}x | {mc['numpy']:.2f} | "
               f"{mc['numba']:.2f} | {mc['numpy'] / mc['numba']:.1f}x | {differ} | "
               f"{inter / max(union, 1):.6f} |")
        print(row, flush=True)
        lines.append(row)
    med = {k: float(np.median(v)) for k, v in allms.items()}
    med.update({f"cpu {k}": float(np.median(v)) for k, v in allcpu.items()})
    return lines, med


def accuracy(registry, seeds: list[int]) -> list[str]:
    lines = ["| sequence | path | mask IoU | mask IoU worst view | MPJPE mm | "
             "projection ms (pipeline) |", "|---|---|---:|---:|---:|---:|"]
    for seq in SEQUENCES:
        per: dict[str, list[dict]] = {"numpy": [], "numba": []}
        for seed in seeds:
            cfg = compose([f"dataset={seq}", f"seed={seed}"])
            base = registry.build("dataset", cfg.dataset, seed=seed)
            _CACHE["acc"] = _Fresh(CachedFrames(base, range(len(base))))
            for path in per:
                run = dict(compose([f"dataset={seq}", f"seed={seed}",
                                    f"projection.kernels={path}", "output.progress=false",
                                    "output.artefacts=false"]))
                run["dataset"] = {"name": "cached", "key": "acc"}
                m = run_pipeline(run, None, registry=registry, progress=False).metrics
                per[path].append({k: float(m.get(k, math.nan)) for k in METRICS})
                print(seq, seed, path, per[path][-1], flush=True)
        for path, rows in per.items():
            mean = {k: float(np.mean([r[k] for r in rows])) for k in METRICS}
            lines.append(f"| {seq} | {path} | {mean[METRICS[0]]:.5f} | {mean[METRICS[1]]:.5f} "
                         f"| {mean[METRICS[2]]:.2f} | {mean[METRICS[3]]:.1f} |")
    return lines


def summary(med: dict) -> str:
    """One paragraph: the speed medians over all frames (``speed``'s second result)."""
    return (f"All frames, wall-clock: numpy {med['numpy']:.2f} ms, numba {med['numba']:.2f} "
            f"ms ({med['numpy'] / med['numba']:.1f}x), numba on 2 threads "
            f"{med['numba, 2 threads']:.2f} ms ({med['numpy'] / med['numba, 2 threads']:.1f}x)"
            f". Process CPU time (what a loaded machine distorts least; the 2-thread path's "
            f"sums both threads): numpy {med['cpu numpy']:.2f} ms, numba "
            f"{med['cpu numba']:.2f} ms (**{med['cpu numpy'] / med['cpu numba']:.1f}x**), "
            f"numba on 2 threads {med['cpu numba, 2 threads']:.2f} ms.")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6, help="timed frames per sequence")
    ap.add_argument("--repeats", type=int, default=5, help="calls per path and frame")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--no-accuracy", action="store_true", help="speed only")
    ap.add_argument("--no-speed", action="store_true", help="accuracy only")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    registry = default_registry()
    if "cached" not in registry.names("dataset"):
        registry.add("dataset", "cached", _cached, "frames rendered once (projection_kernels.py)")
    command = "python experiments/projection_kernels.py " + " ".join(sys.argv[1:] if argv is None
                                                                     else argv)
    lines = ["# Projection: numpy reference vs compiled kernels", "",
             f"Command: `{command.strip()}`", "", f"Machine: {machine()}.", "",
             f"## Speed (same process, min of {a.repeats} interleaved calls per frame, "
             f"median over {a.frames} frames per sequence)", ""]
    print(lines[4], flush=True)
    if a.no_speed:
        lines = lines[:-3]
    else:
        rows, med = speed(registry, a.frames, a.repeats)
        lines += rows + ["", summary(med)]
        print(lines[-1], flush=True)
    if not a.no_accuracy:
        lines += ["", f"## Accuracy (whole pipeline, default config, means over seeds "
                  f"{', '.join(map(str, a.seeds))})", ""]
        lines += accuracy(registry, a.seeds)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "projection_kernels.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out / 'projection_kernels.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
