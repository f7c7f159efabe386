"""Benchmark of the cue stages: silhouettes and visual hull, on the synthetic studio.

Prints per-stage ms (median over frames and repeats) for silhouette ``given`` and
``background``, ``visual_hull`` and ``open3d_carve`` at 64^3 on the same frames in the
same process and their ratio; the growth of the visual hull time with the resolution
(32..128^3) and the camera count (4, 8, 16); completeness and excess (ground-truth masks)
on the three paper sequences; and the blob timings when ``experiments/bench_blobs.py``
exists.

    python experiments/bench_cues.py                      # defaults: 4 frames, 8 cameras
    python experiments/bench_cues.py --frames 2 --repeats 5
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from framework.registry import default_registry  # noqa: E402
from framework.stages import FrameResult  # noqa: E402

SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick")


def load(name: str, frames: int, **params):
    """Dataset ``name`` and ``frames`` of its frames, spread evenly over the sequence."""
    ds = default_registry().build("dataset", {"name": name, **params})
    idx = np.unique(np.linspace(0, len(ds) - 1, max(1, frames)).round().astype(int))
    return ds, [ds[int(i)] for i in idx]


def stage(kind: str, cfg: dict, ds):
    obj = default_registry().build(kind, cfg)
    obj.prepare(ds.rig, ds.info())
    obj.reset()
    return obj


def time_stage(obj, results: list[FrameResult], repeats: int) -> tuple[float, list]:
    """Median ms of ``obj(result)`` over frames x repeats; returns also the outputs."""
    times, outs = [], []
    for r in results:
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = obj(r)
            times.append((time.perf_counter() - t0) * 1e3)
        outs.append(out)
    return float(np.median(times)), outs


def iou(a, b) -> float:
    A, B = a.dense(), b.dense()
    return float((A & B).sum() / max((A | B).sum(), 1))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="synthetic_handshake")
    ap.add_argument("--frames", type=int, default=4, help="frames per measurement")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per frame")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--no-growth", action="store_true", help="skip the growth tables")
    args = ap.parse_args(argv)
    from plugins.evaluation.cues_hull import hull_scores, silhouette_iou

    t0 = time.perf_counter()
    ds, frames = load(args.dataset, args.frames)
    cam = ds.rig[0]
    print(f"dataset {ds.name}: {len(ds.rig)} cameras {cam.width}x{cam.height}, "
          f"{len(frames)} frames (rendered in {time.perf_counter() - t0:.1f} s)")
    results = [FrameResult(frame=f) for f in frames]

    print("\n== per-stage ms (median over frames x repeats) ==")
    given = stage("silhouette", {"name": "given"}, ds)
    ms, sils = time_stage(given, results, args.repeats)
    print(f"silhouette given           {ms:8.2f} ms")
    if ds.background() is not None:
        bgs = stage("silhouette", {"name": "background"}, ds)
        ms_bg, bsil = time_stage(bgs, results, 1)
        ious = [silhouette_iou(s, f.gt.label_maps > 0) for s, f in zip(bsil, frames, strict=True)
                if f.gt is not None and f.gt.label_maps is not None]
        print(f"silhouette background      {ms_bg:8.2f} ms   (plate; IoU vs GT "
              f"{np.mean(ious):.3f})")
    for r, s in zip(results, sils, strict=True):
        r.silhouettes = s
    res = args.resolution
    vh = stage("reconstruction", {"name": "visual_hull", "resolution": res}, ds)
    ms_vh, vols = time_stage(vh, results, args.repeats)
    vhc = stage("reconstruction", {"name": "visual_hull", "resolution": res, "test": "corners"},
                ds)
    ms_vhc, vols_c = time_stage(vhc, results, args.repeats)
    o3 = stage("reconstruction", {"name": "open3d_carve", "resolution": res}, ds)
    ms_o3, vols_o3 = time_stage(o3, results, 1)
    print(f"visual_hull {res}^3 (default) {ms_vh:8.2f} ms   ({np.mean([len(v) for v in vols]):.0f}"
          f" voxels; test {vh.test})")
    print(f"visual_hull {res}^3 (corners) {ms_vhc:8.2f} ms")
    print(f"open3d_carve {res}^3          {ms_o3:8.2f} ms   (last frame sub-steps: "
          + ", ".join(f"{k} {v:.1f}" for k, v in o3.timings.items()) + ")")
    print(f"ratio open3d_carve / visual_hull: {ms_o3 / ms_vh:.0f}x")
    print("IoU open3d_carve vs visual_hull corners: "
          f"{np.mean([iou(a, b) for a, b in zip(vols_o3, vols_c, strict=True)]):.3f}, "
          f"vs default: {np.mean([iou(a, b) for a, b in zip(vols_o3, vols, strict=True)]):.3f}")

    # ------------------------------------------------------------- blob timings
    print("\n== blobs ==")
    # BLOB TIMINGS: experiments/bench_blobs.py (blob helper) provides
    # bench_blobs(dataset_name: str, frames: int) -> dict[str, float] (ms per step).
    try:
        from experiments.bench_blobs import bench_blobs  # type: ignore[import-not-found]
    except ImportError:
        try:
            from bench_blobs import bench_blobs  # type: ignore[import-not-found,no-redef]
        except ImportError:
            bench_blobs = None  # type: ignore[assignment]
    if bench_blobs is None:
        print("(experiments/bench_blobs.py not found)")
    else:
        for k, v in bench_blobs(args.dataset, args.frames).items():
            unit = "ms" if k.endswith("_ms") else "mm" if k.endswith("_mm") else ""
            print(f"{k:26s} {v:8.3f} {unit}" if not unit else f"{k:26s} {v:8.2f} {unit}")

    if not args.no_growth:
        print("\n== visual_hull growth: resolution (8 cameras) ==")
        print(" resolution   voxels      ms")
        for r in (32, 64, 96, 128):
            obj = stage("reconstruction", {"name": "visual_hull", "resolution": r}, ds)
            ms, _ = time_stage(obj, results, args.repeats)
            print(f"   {r:4d}^3  {r ** 3:9d}  {ms:7.2f}")
        print("\n== visual_hull growth: cameras (64^3) ==")
        print(" cameras      ms")
        for n in (4, 8, 16):
            if n == len(ds.rig):
                rs = results
                dn = ds
            else:
                dn, fr = load(args.dataset, min(2, args.frames), num_cameras=n)
                rs = [FrameResult(frame=f, silhouettes=f.silhouettes) for f in fr]
            obj = stage("reconstruction", {"name": "visual_hull", "resolution": 64}, dn)
            ms, _ = time_stage(obj, rs, args.repeats)
            print(f"   {n:4d}   {ms:7.2f}")

    print(f"\n== completeness / excess, ground-truth masks, visual_hull {res}^3 ==")
    variants = (("bilinear (default)", {"test": "bilinear"}), ("center", {"test": "center"}),
                ("center, dilate_px=1", {"test": "center", "dilate_px": 1}))
    print(f" {'sequence':26s} " + "  ".join(f"{v:>26s}" for v, _ in variants))
    print(f" {'':26s} " + "  ".join(f"{'completeness  excess':>26s}" for _ in variants))
    for name in SEQUENCES:
        dn, fr = (ds, frames) if name == ds.name else load(name, args.frames)
        rows = []
        for _, params in variants:
            obj = stage("reconstruction", {"name": "visual_hull", "resolution": res, **params},
                        dn)
            sc = [hull_scores(obj(FrameResult(frame=f, silhouettes=f.silhouettes)),
                              f.gt.label_points) for f in fr]
            rows.append((np.nanmean([s["reconstruction.completeness"] for s in sc]),
                         np.nanmean([s["reconstruction.excess"] for s in sc])))
        print(f" {name:26s} " + "  ".join(f"{c:18.4f} {e:7.3f}" for c, e in rows))


if __name__ == "__main__":
    main()
