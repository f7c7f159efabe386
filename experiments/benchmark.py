"""End-to-end benchmark of the whole pipeline on the synthetic studio.

Baseline: synthetic_handshake, two people, 8 cameras 640x480, visual_hull 64^3, given
silhouettes, skin_color blobs, graph_cut, particle_filter (conf/config.yaml defaults),
``--frames`` consecutive frames (default 14: frames 2..15, around the contact, after two
warm-up frames 0..1 that are processed but not timed). Each configuration runs
``--passes`` times and every stage keeps its smallest median over the passes (the
machine is shared: the minimum filters other processes' load). The studio
is rendered once up front and its frames cached, so the pipeline numbers exclude the
rendering (printed separately). Reported:

1. per-stage and per-sub-step median ms, the share of the pipeline time each takes, the
   end-to-end frames per second (1000 / median of the per-frame sum of the stages) and the
   95th-percentile frame time (a live system is judged by its slow frames; also without
   the frames where people's proportions are fitted, which are counted), and the
   same run's wall clock per frame (throughput) with ``runner.overlap=true`` (frame t+1's
   upstream stages on a second thread) and with ``runner.overlap=process`` (every stage
   before the pose stage in a forked worker process; also its transfer ms per frame and
   latency, read start to pose done), with their MPJPE (equal: the same poses);
2. the numpy reference peer: the same run with every stage that has compiled kernels set
   to ``kernels=numpy`` (the vectorised reference the tests compare the kernels with),
   per stage ms and the reference / kernel ratio, with both runs' accuracy;
3. the reconstruction peers on the same silhouettes, interleaved frame by frame:
   ``open3d_carve`` (Open3D VoxelGrid.carve_silhouette) vs ``visual_hull`` (our LUT), at
   every resolution of the growth table, min over ``--repeats`` calls per frame;
4. cost growth: the per-stage median ms against voxel resolution (32..128), camera count
   (4..16, the studio re-rendered for each) and number of people (2: the handshake,
   3: synthetic_three with ``reconstruction.outside=reject``, at 64^3 over its wider box and
   at the two-person grid's voxel edge), as a table and a PNG.

    python experiments/benchmark.py                 # ~5 min on 2 cores
    python experiments/benchmark.py --frames 4 --no-growth
    mvmocap run runner.overlap=process     # a run with the process variant on its own

Writes experiments/results/benchmark.md, benchmark_growth.csv and benchmark_growth.png.
The machine is shared by whatever else runs: read the numbers as medians on a busy box.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from framework.cli import compose
from framework.experiment_tools import CachedFrames, machine
from framework.pipeline import run_pipeline
from framework.registry import Registry, default_registry
from framework.stages import STAGES, Dataset, FrameResult

RESULTS = Path(__file__).resolve().parent / "results"
STAGES = list(STAGES[1:])  # the per-frame stages, in pipeline order
RESOLUTIONS = [32, 48, 64, 96, 128]
CAMERAS = [4, 6, 8, 12, 16]
WARMUP = 2
OPTIONS = {"passes": 2}
"""Runs per configuration (``--passes``)."""
"""Frames processed before the timed ones (pose initialisation runs extra rounds)."""
_CACHE: dict[str, Dataset] = {}


def _cached(key: str) -> Dataset:
    return _CACHE[key]


def cache(registry: Registry, key: str, overrides: list[str], positions: list[int]) -> float:
    """Render the frames of the dataset in ``overrides`` into the cache; ms per frame."""
    cfg = compose(overrides)
    base = registry.build("dataset", cfg.dataset, seed=int(cfg.seed))
    positions = [p for p in positions if p < len(base)]
    _CACHE[key] = CachedFrames(base, positions)
    return _CACHE[key].render_ms


CALIBRATE_KEY = "time_ms.pose.calibrate"
"""The particle filter's proportion-fit ms of a frame (0 on frames without one)."""


def timed_run(registry: Registry, key: str, overrides: list[str],
              warmup: int = WARMUP) -> dict[str, float]:
    """Per-stage minimum over ``--passes`` runs of ``timed_pass`` without evaluation, and
    the accuracy of one more run with it (evaluation runs between frames, where the
    ``runner.overlap`` worker would get ahead of the clock)."""
    acc = timed_pass(registry, key, overrides, warmup, evaluate=True)
    runs = [timed_pass(registry, key, overrides, warmup, evaluate=False)
            for _ in range(OPTIONS["passes"])]
    out = dict(runs[0])
    for k in out:
        if k not in ("voxels", "voxel_accuracy", "mpjpe_mm"):  # p95 too: min over passes
            out[k] = min(r.get(k, math.nan) for r in runs)
    out.update({k: acc[k] for k in ("voxels", "voxel_accuracy", "mpjpe_mm")})
    return out


def timed_pass(registry: Registry, key: str, overrides: list[str],
               warmup: int = WARMUP, evaluate: bool = False) -> dict[str, float]:
    """Run the pipeline on cached frames; medians of every time_ms column + end to end.

    The first ``warmup`` frames (the particle filter's initialisation frame among them)
    are processed, so that tracking is in its steady state, but not counted.
    """
    cfg = dict(compose(overrides + ["output.progress=false"]))
    cfg["dataset"] = {"name": "cached", "key": key}
    rows = run_pipeline(cfg, None, registry=registry, progress=False,
                        evaluate=evaluate).rows[warmup:]
    out = {}
    for k in sorted({k for r in rows for k in r if k.startswith("time_ms.")}):
        vals = [r[k] for r in rows if k in r and math.isfinite(r[k])]
        out[k[len("time_ms."):]] = float(np.median(vals)) if vals else math.nan
    totals = [sum(r.get(f"time_ms.{s}", 0.0) for s in STAGES) for r in rows]
    out["total"] = float(np.median(totals))
    # the slow frames: linear interpolation between order statistics (numpy's default)
    out["total_p95"] = float(np.percentile(totals, 95))
    # wall clock from one frame done to the next: with runner.overlap below the stage sum
    walls = [r["time_ms.wall"] for r in rows]
    out["wall"], out["wall_p95"] = float(np.median(walls)), float(np.percentile(walls, 95))
    # the frames where a person's proportions are fitted (once or twice per person and
    # take: plugins.pose.body_calibration) apart, and the p95 of the others
    cal = [r.get(CALIBRATE_KEY, 0.0) for r in rows]
    steady = [t for t, c in zip(totals, cal, strict=True) if not c > 0]
    out["calibrate_frames"] = float(sum(c > 0 for c in cal))
    out["calibrate_ms"] = float(max(cal, default=0.0))
    out["steady_p95"] = float(np.percentile(steady, 95)) if steady else math.nan
    if not evaluate:
        return out
    out["voxels"] = float(np.median([r.get("reconstruction.voxels", math.nan) for r in rows]))
    out["voxel_accuracy"] = float(np.nanmean([r.get("segmentation.voxel_accuracy", math.nan)
                                              for r in rows]))
    out["mpjpe_mm"] = float(np.nanmean([r.get("pose.mpjpe_mm", math.nan) for r in rows]))
    return out


def peer_ratio(registry: Registry, key: str, resolution: int, repeats: int) -> dict[str, float]:
    """visual_hull vs open3d_carve on the same silhouettes: min ms per frame, medians."""
    ds = _CACHE[key]
    info = ds.info(seed=0)
    stages = {}
    for name in ("visual_hull", "open3d_carve"):
        st = registry.build("reconstruction", {"name": name, "resolution": resolution})
        st.prepare(ds.rig, info)
        st.reset()
        stages[name] = st
    ms: dict[str, list[float]] = {n: [] for n in stages}
    voxels: dict[str, list[int]] = {n: [] for n in stages}
    for frame in ds.frames:
        for name, st in stages.items():  # interleaved: both see the same machine load
            best = math.inf
            for _ in range(repeats):
                result = FrameResult(frame=frame, silhouettes=frame.silhouettes)
                t0 = time.perf_counter()
                vol = st(result)
                best = min(best, (time.perf_counter() - t0) * 1e3)
            ms[name].append(best)
            voxels[name].append(len(vol))
    vh, o3 = float(np.median(ms["visual_hull"])), float(np.median(ms["open3d_carve"]))
    return {"resolution": resolution, "visual_hull_ms": vh, "open3d_carve_ms": o3,
            "ratio": o3 / vh, "visual_hull_voxels": float(np.median(voxels["visual_hull"])),
            "open3d_carve_voxels": float(np.median(voxels["open3d_carve"]))}


def _overlap(overrides: list[str]) -> bool:
    return bool((compose(overrides).get("runner") or {}).get("overlap", False))


def reference_overrides(overrides: list[str]) -> list[str]:
    """``<stage>.kernels=numpy`` for every stage of the composed config with a ``kernels``
    choice (the compiled kernels' numpy references); [] when no stage has one."""
    cfg = compose(overrides)
    return [f"{s}.kernels=numpy" for s in STAGES
            if s in cfg and hasattr(cfg[s], "get") and cfg[s].get("kernels") is not None]


def reference_table(base: dict[str, float], ref: dict[str, float],
                    ref_ov: list[str]) -> list[str]:
    """Markdown lines: per stage ms of the kernels vs the numpy references, and accuracy."""
    out = ["## Compiled kernels vs their numpy references (same process)", "",
           f"Reference run: `{' '.join(ref_ov)}`. Ratio = reference ms / kernel ms.", "",
           "| stage | kernels ms | numpy reference ms | ratio |", "|---|---:|---:|---:|"]
    for k in [*STAGES, "total", "total_p95", "wall", "wall_p95"]:
        if k in base and k in ref and math.isfinite(base[k]) and base[k] > 0:
            out.append(f"| {k} | {base[k]:.2f} | {ref[k]:.2f} | {ref[k] / base[k]:.2f}x |")
    out += ["", f"Accuracy: voxel accuracy {base['voxel_accuracy']:.4f} (kernels) vs "
            f"{ref['voxel_accuracy']:.4f} (reference); MPJPE {base['mpjpe_mm']:.2f} vs "
            f"{ref['mpjpe_mm']:.2f} mm (one seed, these frames; the three-seed comparison "
            "on all four sequences is in REPORT.md)."]
    return out


def calibration_line(run: dict[str, float]) -> str:
    """What the frames with a proportion fit cost and the p95 without them."""
    n = int(run.get("calibrate_frames", 0))
    if not n:
        return "No proportion fit among the timed frames."
    return (f"Among the timed frames, {n} fit people's proportions "
            "(`plugins.pose.body_calibration`: from 6 cameras on, offline, the joint fit "
            "of four frames at a person's 10th frame, once per person and take; "
            f"{run['calibrate_ms']:.0f} ms of fitting in the slowest of them); the 95th "
            f"percentile of the other frames: {run['steady_p95']:.1f} ms (sum of the "
            "stages).")


def growth_plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=110)
    colours = plt.get_cmap("tab10")
    for ax, (factor, label) in zip(axes, [("resolution", "voxel resolution (per side)"),
                                          ("cameras", "cameras"),
                                          ("people", "people")], strict=True):
        sel = [r for r in rows if r["factor"] == factor]
        xs = [r["value"] for r in sel]
        bottom = np.zeros(len(sel))
        for i, s in enumerate(STAGES):
            ys = np.array([r.get(s, 0.0) if math.isfinite(r.get(s, math.nan)) else 0.0
                           for r in sel])
            ax.bar(range(len(xs)), ys, bottom=bottom, color=colours(i), label=s)
            bottom += ys
        if factor == "resolution":
            o3 = [r.get("open3d_carve_ms", math.nan) for r in sel]
            ax.plot(range(len(xs)), o3, "k^--", label="open3d_carve (hull only)")
        ax.set_xticks(range(len(xs)), [str(int(x)) if isinstance(x, (int, float)) else x
                                       for x in xs], fontsize=7)
        ax.set_xlabel(label)
        ax.set_ylabel("median ms per frame")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("pipeline cost growth (studio rendering excluded)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=14,
                    help="timed consecutive frames after the warm-up ones")
    ap.add_argument("--repeats", type=int, default=3, help="peer timing: calls per frame")
    ap.add_argument("--passes", type=int, default=OPTIONS["passes"],
                    help="runs per configuration; each stage keeps its minimum median")
    ap.add_argument("--no-growth", action="store_true", help="baseline and peers only")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    OPTIONS["passes"] = max(1, a.passes)
    registry = default_registry()
    if "cached" not in registry.names("dataset"):
        registry.add("dataset", "cached", _cached, "frames rendered once (benchmark.py)")
    positions = list(range(0, WARMUP + a.frames))
    lines = ["# Benchmark: the whole pipeline on the synthetic studio", "",
             f"Machine: {machine()}.", ""]
    print(lines[2])

    # 1. baseline
    base_ov = ["dataset=synthetic_handshake"]
    render_ms = cache(registry, "base", base_ov, positions)
    base = timed_run(registry, "base", base_ov)
    total = base["total"]
    lines += [f"Baseline: synthetic_handshake frames {positions[WARMUP]}..{positions[-1]} "
              f"(after {WARMUP} warm-up frames), 2 people, "
              "8 cameras 640x480, visual_hull 64^3, skin_color, graph_cut, particle_filter. "
              f"Median voxels {base['voxels']:.0f}; voxel accuracy "
              f"{base['voxel_accuracy']:.4f}; MPJPE {base['mpjpe_mm']:.1f} mm.", "",
              f"**End to end: {total:.1f} ms per frame median = {1000 / total:.2f} "
              f"frames/s; 95th percentile {base['total_p95']:.1f} ms** (sum of the "
              f"stages; wall clock {base['wall']:.1f} ms median, {base['wall_p95']:.1f} ms "
              "95th percentile) "
              f"(studio rendering excluded; rendering 8 views costs {render_ms:.0f} ms "
              "per frame on top).", "", calibration_line(base), "",
              "| stage / step | median ms | share of pipeline |", "|---|---:|---:|"]
    for stage in STAGES:
        for k in [stage] + sorted(k for k in base if k.startswith(stage + ".")):
            if k in base and "time_ms." + k != CALIBRATE_KEY:  # its own line above
                name = k if "." not in k else "&nbsp;&nbsp;" + k
                lines.append(f"| {name} | {base[k]:.2f} | {100 * base[k] / total:.1f} % |")
    lines.append(f"| **total** | {total:.2f} | 100 % |")
    print("\n".join(lines[4:]))

    # the frame loop with the upstream stages one frame ahead on a second thread
    ov = "runner.overlap=" + ("false" if _overlap(base_ov) else "true")
    other = timed_run(registry, "base", base_ov + [ov])
    ov_line = (f"With `{ov}`: wall clock {other['wall']:.1f} ms median, "
               f"{other['wall_p95']:.1f} ms 95th percentile (sum of the stages "
               f"{other['total']:.1f} ms); MPJPE {other['mpjpe_mm']:.2f} mm.")
    print(ov_line)
    lines += ["", ov_line]
    # the stages before the pose stage in a worker process, the pose stage here
    proc = timed_run(registry, "base", base_ov + ["runner.overlap=process"])
    same = "equal" if proc["mpjpe_mm"] == base["mpjpe_mm"] else "DIFFERENT"
    proc_line = (f"With `runner.overlap=process`: wall clock {proc['wall']:.1f} ms median, "
                 f"{proc['wall_p95']:.1f} ms 95th percentile (sum of the stages "
                 f"{proc['total']:.1f} ms; transfer {proc.get('transfer', math.nan):.2f} ms "
                 f"per frame; latency {proc.get('latency', math.nan):.1f} ms median, read "
                 f"start to pose done); MPJPE {proc['mpjpe_mm']:.2f} mm ({same} to the plain "
                 "loop's).")
    print(proc_line)
    lines += ["", proc_line]

    # 2. the numpy reference implementations of the compiled kernels
    ref_ov = reference_overrides(base_ov)
    if ref_ov:
        ref = timed_run(registry, "base", base_ov + ref_ov)
        ref_lines = reference_table(base, ref, ref_ov)
        print("\n".join(ref_lines))
        lines += [""] + ref_lines

    # 3. reconstruction peers at 64^3 (and across resolutions in the growth table)
    peers = {64: peer_ratio(registry, "base", 64, a.repeats)}
    p = peers[64]
    peer_line = (f"Reconstruction peers, same silhouettes, 64^3: visual_hull "
                 f"{p['visual_hull_ms']:.2f} ms ({p['visual_hull_voxels']:.0f} voxels), "
                 f"open3d_carve {p['open3d_carve_ms']:.2f} ms "
                 f"({p['open3d_carve_voxels']:.0f} voxels): open3d_carve / visual_hull = "
                 f"**{p['ratio']:.1f}x**.")
    print(peer_line)
    lines += ["", peer_line]

    growth: list[dict] = []
    if not a.no_growth:
        for res in RESOLUTIONS:
            m = timed_run(registry, "base", base_ov + [f"reconstruction.resolution={res}"])
            pr = peers.get(res) or peer_ratio(registry, "base", res, a.repeats)
            peers[res] = pr
            growth.append({"factor": "resolution", "value": res, **m,
                           "open3d_carve_ms": pr["open3d_carve_ms"],
                           "visual_hull_alone_ms": pr["visual_hull_ms"]})
            print(f"resolution {res:4d}: total {m['total']:.1f} ms, voxels {m['voxels']:.0f}, "
                  f"hull {m['reconstruction']:.2f} ms (open3d_carve {pr['open3d_carve_ms']:.1f}"
                  f" ms, {pr['ratio']:.1f}x), seg {m['segmentation']:.1f}, pose {m['pose']:.1f}",
                  flush=True)
        for n in CAMERAS:
            ov = base_ov + [f"dataset.num_cameras={n}"]
            rms = cache(registry, f"cam{n}", ov, positions)
            m = timed_run(registry, f"cam{n}", ov)
            growth.append({"factor": "cameras", "value": n, **m, "render_ms": rms})
            print(f"cameras {n:3d}: total {m['total']:.1f} ms (render {rms:.0f} ms/frame), "
                  f"hull {m['reconstruction']:.2f}, blobs {m['blobs']:.1f}, "
                  f"seg {m['segmentation']:.1f}, pose {m['pose']:.1f}", flush=True)
            del _CACHE[f"cam{n}"]
        three = ["dataset=synthetic_three", "reconstruction.outside=reject"]
        cache(registry, "three", three, list(range(7, 7 + WARMUP + a.frames)))
        # 64^3 over the three people's wider box has coarser voxels; also match the
        # two-person grid's voxel edge so that the comparison is at equal detail
        b2, b3 = _CACHE["base"].bounds(), _CACHE["three"].bounds()
        edge = float(np.max((b2[1] - b2[0]) / 64))
        same = [int(math.ceil(x)) for x in (b3[1] - b3[0]) / edge]
        same_ov = three + [f"reconstruction.resolution=[{same[0]},{same[1]},{same[2]}]"]
        for people, key, ov in (("2", "base", base_ov), ("3", "three", three),
                                (f"3 ({edge * 100:.1f} cm voxels)", "three", same_ov)):
            m = timed_run(registry, key, ov)
            growth.append({"factor": "people", "value": people, **m})
            print(f"people {people}: total {m['total']:.1f} ms, voxels {m['voxels']:.0f}, "
                  f"hull {m['reconstruction']:.2f}, seg {m['segmentation']:.1f}, "
                  f"pose {m['pose']:.1f}", flush=True)
        keys = ["factor", "value", *STAGES, "total", "voxels", "open3d_carve_ms",
                "render_ms", "voxel_accuracy", "mpjpe_mm"]
        a.out.mkdir(parents=True, exist_ok=True)
        with open(a.out / "benchmark_growth.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore", restval="")
            w.writeheader()
            for r in growth:
                w.writerow({k: (f"{r[k]:.3f}" if isinstance(r.get(k), float) else r.get(k))
                            for k in keys if k in r})
        growth_plot(growth, a.out / "benchmark_growth.png")
        lines += ["", "## Cost growth (median ms per frame; studio rendering excluded)", "",
                  "| factor | value | voxels | " + " | ".join(STAGES) +
                  " | total | fps | open3d_carve |",
                  "|---|---:|---:|" + "---:|" * (len(STAGES) + 3)]
        for r in growth:
            o3 = r.get("open3d_carve_ms")
            lines.append(
                f"| {r['factor']} | {r['value']} | {r['voxels']:.0f} | "
                + " | ".join(f"{r.get(s, math.nan):.1f}" for s in STAGES)
                + f" | {r['total']:.1f} | {1000 / r['total']:.2f} | "
                + ("" if o3 is None else f"{o3:.1f}") + " |")
        lines += ["", "![growth](benchmark_growth.png)"]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "benchmark.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out / 'benchmark.md'}" + ("" if a.no_growth else
          ", benchmark_growth.csv, benchmark_growth.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
