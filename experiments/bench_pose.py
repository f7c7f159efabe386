"""Pose-stage benchmark: accuracy (MPJPE, PCK) and time per person per frame.

Two input modes per sequence, rendered once and shared by every estimator:

* ``oracle``: per-person voxels from ``gt.label_points`` on the 64^3 grid the visual hull
  would use, per-person masks from ``gt.label_maps``, 3D blobs from ``gt.blobs``;
* ``full``: the real pipeline (given silhouettes -> visual_hull -> skin_color blobs ->
  graph_cut -> per-person masks), the pose stage on its output.

Times: ``ms/pers`` is wall time per person per frame (median over frames 2..F), ``cpu ms``
the process CPU time (less sensitive to other jobs on a shared machine).

Estimators: ``pf_voxel`` / ``pf_silhouette`` (particle_filter with either likelihood) and
``voxel_fit``. ``--sweep`` runs the particle-count sweep (same count on every level) on
the oracle input of ``--sweep-sequence`` and writes experiments/results/pose_particles.csv
and .png.

    python experiments/bench_pose.py                       # all paper sequences + CMU
    python experiments/bench_pose.py --sequences synthetic_handshake --modes oracle
    python experiments/bench_pose.py --sweep --sweep-only
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from framework.data import Blob3D, BlobDetections, Segmentation, VoxelVolume
from framework.evaluation import match_persons, relabel_ground_truth
from framework.registry import default_registry
from framework.skeleton import EVAL_JOINTS, PARTS
from framework.stages import FrameResult
from plugins.evaluation.pose import mvmocap_evaluate
from plugins.projection.amodal import project_person_masks
from plugins.reconstruction.visual_hull import grid_geometry

SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake")
ESTIMATORS = {
    "pf_voxel": {"name": "particle_filter", "likelihood": "voxel"},
    "pf_silhouette": {"name": "particle_filter", "likelihood": "silhouette"},
    "voxel_fit": {"name": "voxel_fit"},
}
FULL_STAGES = (("silhouette", "given"), ("reconstruction", "visual_hull"),
               ("blobs", "skin_color"), ("segmentation", "graph_cut"))
RESULTS = Path(__file__).resolve().parent / "results"


def oracle_result(frame, ds, resolution: int = 64) -> FrameResult:
    """FrameResult with ground-truth voxels, segmentation, masks and blobs."""
    gt = frame.gt
    origin, size, shape = grid_geometry(ds.bounds(), resolution)
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1)
    idx = idx.reshape(-1, 3)
    labels = gt.label_points(origin + (idx + 0.5) * size)
    occ = labels > 0
    vol = VoxelVolume(origin, size, shape, idx[occ])
    persons = tuple(range(1, ds.num_persons + 1))
    seg = Segmentation(labels[occ], persons)
    # the studio's face blob is the whole skin-coloured head: its centre, the head joint
    pos = gt.blobs.copy()
    pos[:, 0] = gt.joints[:, EVAL_JOINTS.index("head")]
    blobs = [Blob3D(position=pos[p - 1, k], part=part, persons={p},
                    kind="shoe" if part.endswith("foot") else "skin")
             for p in persons for k, part in enumerate(PARTS)]
    masks = {p: gt.label_maps == p for p in persons}
    return FrameResult(frame=frame, volume=vol, segmentation=seg, masks=masks,
                       blobs=BlobDetections([], blobs))


def load(seq: str, modes: list[str], max_frames: int | None):
    """Render the sequence once; FrameResults per mode (images dropped to save memory)."""
    reg = default_registry()
    ds = reg.build("dataset", {"name": seq})
    info = ds.info(seed=0)
    stages = []
    if "full" in modes:
        for stage, name in FULL_STAGES:
            obj = reg.build(stage, {"name": name}, seed=0)
            obj.prepare(ds.rig, info)
            obj.reset()
            stages.append((stage, obj))
    from framework.stages import STAGE_SPECS

    out: dict[str, list[FrameResult]] = {m: [] for m in modes}
    n = len(ds) if max_frames is None else min(len(ds), max_frames)
    perm = None  # estimated -> true person ids, fixed on the first frame that tells
    for i in range(n):
        frame = ds[i]
        if "full" in modes:
            r = FrameResult(frame=frame)
            for stage, obj in stages:
                setattr(r, STAGE_SPECS[stage].field, obj(r))
            r.masks = project_person_masks(ds.rig, r.volume, r.segmentation, r.silhouettes)
            r.silhouettes = None
            # the pipeline's id alignment (framework.pipeline): the pipeline's person 1
            # need not be the studio's person 1; the oracle shares the frame, so the
            # relabelled truth goes into a copy
            if perm is None:
                perm = match_persons(r, info.num_persons)
            if perm is not None and frame.gt is not None:
                r.frame = replace(frame, gt=relabel_ground_truth(frame.gt, perm))
            out["full"].append(r)
        if "oracle" in modes:
            out["oracle"].append(oracle_result(frame, ds))
        frame.images = None
        frame.silhouettes = None
    return ds, info, out


def run(estimator_cfg: dict, ds, info, results: list[FrameResult], seed: int = 0) -> dict:
    """Run one estimator over cached results; mean metrics and median times."""
    est = default_registry().build("pose", estimator_cfg, seed=seed)
    est.prepare(ds.rig, info)
    est.reset()
    rows, times, cpu, subs = [], [], [], {}
    for r in results:
        est.timings = {}
        t0, c0 = time.perf_counter(), time.process_time()
        r.poses = est(r)
        times.append((time.perf_counter() - t0) * 1e3 / ds.num_persons)
        cpu.append((time.process_time() - c0) * 1e3 / ds.num_persons)
        for k, v in est.timings.items():
            subs.setdefault(k, []).append(v / ds.num_persons)
        rows.append(mvmocap_evaluate(r) or {})
    keys = sorted({k for row in rows for k in row})
    m = {k: float(np.nanmean([row.get(k, np.nan) for row in rows])) if any(
        np.isfinite(row.get(k, np.nan)) for row in rows) else float("nan") for k in keys}
    m["ms_per_person"] = float(np.median(times[1:] if len(times) > 1 else times))
    m["cpu_ms_per_person"] = float(np.median(cpu[1:] if len(cpu) > 1 else cpu))
    for k, v in subs.items():
        m[f"ms.{k}"] = float(np.median(v[1:] if len(v) > 1 else v))
    return m


def table(seq: str, rows: list[tuple[str, str, dict]]) -> None:
    print(f"\n== {seq}")
    head = (f"{'mode':7s} {'estimator':14s} {'MPJPE':>7s} {'touch':>7s} {'apart':>7s} "
            f"{'PCK50':>6s} {'PCK100':>6s} {'ms/pers':>8s} {'cpu ms':>7s}  per-level wall ms")
    print(head)
    for mode, name, m in rows:
        lv = " ".join(f"{k[3:]}={v:.1f}" for k, v in m.items() if k.startswith("ms."))
        print(f"{mode:7s} {name:14s} {m.get('pose.mpjpe_mm', np.nan):7.1f} "
              f"{m.get('pose.mpjpe_mm_touching', np.nan):7.1f} "
              f"{m.get('pose.mpjpe_mm_not_touching', np.nan):7.1f} "
              f"{m.get('pose.pck50', np.nan):6.2f} {m.get('pose.pck100', np.nan):6.2f} "
              f"{m['ms_per_person']:8.1f} {m['cpu_ms_per_person']:7.1f}  {lv}")


def sweep(seq: str, counts: list[int], max_frames: int | None, seeds: int) -> None:
    ds, info, res = load(seq, ["oracle"], max_frames)
    rows = []
    for lik in ("voxel", "silhouette"):
        for n in counts:
            errs, ms, cpu = [], [], []
            for s in range(seeds):
                m = run({"name": "particle_filter", "likelihood": lik, "particles": n},
                        ds, info, res["oracle"], seed=s)
                errs.append(m["pose.mpjpe_mm"])
                ms.append(m["ms_per_person"])
                cpu.append(m["cpu_ms_per_person"])
            rows.append({"likelihood": lik, "particles": n, "mpjpe_mm": np.mean(errs),
                         "mpjpe_std": np.std(errs), "ms_per_person": np.mean(ms),
                         "cpu_ms_per_person": np.mean(cpu)})
            print(f"sweep {seq} {lik:10s} N={n:5d}  MPJPE {np.mean(errs):6.1f} mm "
                  f"(sd {np.std(errs):4.1f})  {np.mean(ms):7.1f} ms/person "
                  f"({np.mean(cpu):.1f} cpu)")
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / "pose_particles.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot_sweep(rows, seq)
    print(f"wrote {RESULTS / 'pose_particles.csv'} and .png")


def plot_sweep(rows: list[dict], seq: str) -> None:
    """MPJPE and CPU ms per person vs particles per level -> pose_particles.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    for lik in ("voxel", "silhouette"):
        sub = [r for r in rows if r["likelihood"] == lik]
        x = [float(r["particles"]) for r in sub]
        ax[0].errorbar(x, [float(r["mpjpe_mm"]) for r in sub],
                       [float(r["mpjpe_std"]) for r in sub], marker="o", label=lik, capsize=3)
        ax[1].plot(x, [float(r["cpu_ms_per_person"]) for r in sub], marker="o", label=lik)
    labels = ("MPJPE (mm), mean +- sd over seeds", "CPU ms per person per frame")
    for a, lab in zip(ax, labels, strict=True):
        a.set_xscale("log")
        a.set_xlabel("particles per level")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
        a.legend()
    fig.suptitle(f"particle filter, {seq} (oracle cues)")
    fig.tight_layout()
    fig.savefig(RESULTS / "pose_particles.png", dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", nargs="+", default=list(SEQUENCES))
    ap.add_argument("--modes", nargs="+", default=["oracle", "full"], choices=["oracle", "full"])
    ap.add_argument("--estimators", nargs="+", default=list(ESTIMATORS), choices=list(ESTIMATORS))
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--sweep", action="store_true", help="also run the particle-count sweep")
    ap.add_argument("--sweep-only", action="store_true")
    ap.add_argument("--sweep-sequence", default="synthetic_handshake")
    ap.add_argument("--sweep-counts", nargs="+", type=int, default=[50, 100, 200, 500, 1000])
    ap.add_argument("--sweep-seeds", type=int, default=2)
    ap.add_argument("--plot-only", action="store_true", help="redraw the sweep PNG from the CSV")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a pose parameter of every estimator (YAML value), e.g. "
                         "--set ik_fraction=0 --set calibrate=false")
    args = ap.parse_args()
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            ap.error(f"--set needs KEY=VALUE, got {item!r}")
        for cfg in ESTIMATORS.values():
            cfg[key] = yaml.safe_load(value)
    if args.plot_only:
        with open(RESULTS / "pose_particles.csv") as fh:
            plot_sweep(list(csv.DictReader(fh)), args.sweep_sequence)
        return
    if not args.sweep_only:
        for seq in args.sequences:
            t0 = time.perf_counter()
            ds, info, res = load(seq, args.modes, args.max_frames)
            print(f"[{seq}: {len(next(iter(res.values())))} frames rendered and processed "
                  f"up to the pose stage in {time.perf_counter() - t0:.0f} s]")
            rows = []
            for mode in args.modes:
                for name in args.estimators:
                    rows.append((mode, name, run(ESTIMATORS[name], ds, info, res[mode])))
            table(seq, rows)
    if args.sweep or args.sweep_only:
        sweep(args.sweep_sequence, args.sweep_counts, args.max_frames, args.sweep_seeds)


if __name__ == "__main__":
    main()
