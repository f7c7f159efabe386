"""Capture-to-pose latency and dropped frame sets of ``mvmocap live`` on a replayed
8-camera studio take at 30 frames per second (issue 20, items 4 and 5).

1. The take: ``synthetic_handshake`` with ``dataset.fps=30`` and ``--frames`` frames
   (8 cameras 640x480, two people), written by ``write_dataset`` (what ``mvmocap
   generate`` writes) into ``--take`` once, and its frames as one MP4 per camera
   (``TAKE/videos/<camera>.mp4``, ``framework.video.write_video``); reused when present.
2. The live runs (``framework.live.LiveRunner``, default configuration, the take's
   plates, ``smoothing=one_euro``), the eight files replayed at 30 fps, ``--warmup``
   frame sets run before the clock starts (the pose stage's first-frame initialisation
   and body calibration take seconds; a rig is started before the performance), once
   per mode of ``--modes``:
   ``inprocess`` (silhouettes in the pipeline thread), ``process`` (silhouettes in
   ``--workers`` worker processes, ``framework.live_workers``) and ``ray`` (the same in
   Ray actors, when ray is importable).
3. Reported per mode: latency median / 95th percentile (publish time minus the set's
   oldest frame timestamp), the share of frame sets dropped (busy + incomplete, of the
   reference camera's frames), the pipeline's service time per set (sum of the stages),
   and the per-stage medians; every mode ``--passes`` times, interleaved.
4. The background models without look-ahead (``plate``, ``online``, ``mog2``) on the
   same take: mask IoU against the true masks and ms per frame.

    python experiments/live_latency.py                       # ~15 min on 2 cores
    python experiments/live_latency.py --modes inprocess --frames 90

Writes experiments/results/live_latency.md. The machine is shared: read the numbers as
what this box gave at that time; re-run after the speed-ups land.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from framework.experiment_tools import machine

RESULTS = Path(__file__).resolve().parent / "results"
COMMAND = "python experiments/live_latency.py"


def make_take(folder: Path, frames: int, fps: float) -> Path:
    """The studio take (PNG frames, calibration, plates) and one MP4 per camera."""
    from framework.dataset_io import write_dataset
    from framework.registry import default_registry
    from framework.video import write_video

    done = folder / "videos" / ".complete"
    if done.is_file() and json.loads(done.read_text()) == {"frames": frames, "fps": fps}:
        return folder
    if not (folder / "dataset.toml").is_file() or \
            len(list((folder / "images").glob("*/*.png"))) != 8 * frames:
        ds = default_registry().build("dataset", {"name": "synthetic_handshake",
                                                  "num_frames": frames, "fps": fps}, seed=0)
        print(f"rendering {frames} frames x 8 cameras into {folder} ...", flush=True)
        write_dataset(ds, folder, progress=True)
    from framework.calibration import read_calibration
    from framework.dataset_io import read_png

    rig = read_calibration(folder / "calibration.toml")
    for name in rig.names:
        pngs = sorted((folder / "images" / name).glob("*.png"))
        write_video((read_png(p) for p in pngs), folder / "videos" / f"{name}.mp4", fps)
    done.write_text(json.dumps({"frames": frames, "fps": fps}))
    return folder


def run_mode(take: Path, mode: str, workers: int, warmup: int) -> dict:
    """One live session on the take's videos; its summary plus the service time."""
    from omegaconf import OmegaConf

    from framework.calibration import read_calibration
    from framework.cli import compose
    from framework.live import LiveRunner, read_plates
    from framework.toml_io import read_toml

    rig = read_calibration(take / "calibration.toml")
    meta = read_toml(take / "dataset.toml")
    cfg = OmegaConf.to_container(compose(["smoothing=one_euro"]), resolve=True)
    videos = [str(take / "videos" / f"{n}.mp4") for n in rig.names]
    runner = LiveRunner(cfg, rig, videos, np.asarray(meta["bounds"]),
                        int(meta.get("num_persons", 2)), read_plates(take / "background", rig),
                        warmup=warmup, workers=0 if mode == "inprocess" else workers,
                        worker_backend="ray" if mode == "ray" else "process")
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    stats = runner.run()
    out = stats.summary()
    stages = [s for s in ("silhouette", "reconstruction", "blobs", "segmentation",
                          "projection", "pose")]
    service = [sum(row.get(s, 0.0) for s in stages) for row in stats.stage_ms]
    out["service_ms"] = {"median": round(float(np.median(service)), 1),
                         "p95": round(float(np.percentile(service, 95)), 1)} \
        if service else None
    out["worker_ms"] = round(float(np.median([r["silhouette.worker"] for r in stats.stage_ms
                                              if "silhouette.worker" in r])), 2) \
        if mode != "inprocess" and stats.stage_ms else None
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    out["_latencies"], out["_service"] = list(stats.latency_ms), service
    out["load"] = [round(load0, 1), round(os.getloadavg()[0], 1)]
    return out


def silhouette_quality(take: Path, methods: list[str], every: int = 1) -> dict[str, dict]:
    """Mean mask IoU against the take's true masks of ``silhouette=background`` with
    each method, run as the live mode runs it (no look-ahead: the take's frame accessor
    raises if called; ``online`` then estimates in the frame loop, so the numbers are
    reproducible), and its median ms per 8-view frame."""
    from framework.calibration import read_calibration
    from framework.data import MultiViewFrame
    from framework.dataset_io import read_png
    from framework.live import read_plates
    from framework.registry import default_registry
    from framework.stages import FrameResult, SequenceInfo
    from framework.toml_io import read_toml

    rig = read_calibration(take / "calibration.toml")
    meta = read_toml(take / "dataset.toml")
    plates = read_plates(take / "background", rig)
    n = int(meta.get("num_frames", len(list((take / "images" / rig.names[0]).glob("*.png")))))

    def no_look_ahead(i: int):
        raise AssertionError(f"frame {i} of the take was read ahead")

    out = {}
    for method in methods:
        stage = default_registry().build("silhouette", {"name": "background",
                                                        "method": method})
        info = SequenceInfo("take", 2, float(meta.get("fps", 30.0)),
                            np.asarray(meta["bounds"]), background=plates
                            if method == "plate" else None, num_frames=n,
                            frame=no_look_ahead)
        stage.prepare(rig, info)
        stage.reset()
        ious, ms = [], []
        for i in range(n):
            images = np.stack([read_png(take / "images" / c / f"{i:06d}.png")
                               for c in rig.names])
            t0 = time.perf_counter()
            masks = stage(FrameResult(frame=MultiViewFrame(i, i / 30.0, images)))
            ms.append((time.perf_counter() - t0) * 1e3)
            if i % every:
                continue
            truth = np.stack([read_png(take / "masks" / c / f"{i:06d}.png", color=False) > 0
                              for c in rig.names])
            inter = np.logical_and(masks, truth).sum((1, 2))
            union = np.logical_or(masks, truth).sum((1, 2))
            ious.append(float(np.mean(inter / np.maximum(union, 1))))
        ious = np.asarray(ious)
        half = len(ious) // 2
        out[method] = {"iou_mean": round(float(ious.mean()), 4),
                       "iou_first_30": round(float(ious[:30 // every].mean()), 4),
                       "iou_second_half": round(float(ious[half:].mean()), 4),
                       "ms_median": round(float(np.median(ms)), 1),
                       "ms_max": round(float(np.max(ms)), 1)}
        print(method, out[method], flush=True)
    return out


def _pooled(rows: dict[str, dict]) -> list[str]:
    """One table row per mode over its passes."""
    modes: dict[str, list[dict]] = {}
    for label, r in rows.items():
        modes.setdefault(label.split(" (pass")[0], []).append(r)
    out = []
    for mode, rs in modes.items():
        lat = np.concatenate([r["_latencies"] for r in rs]) if rs else np.zeros(0)
        svc = np.concatenate([r["_service"] for r in rs])
        ref = sum(r["counts"]["sets_assembled"] + r["counts"]["sets_incomplete"] for r in rs)
        lost = sum(r["counts"]["sets_dropped_busy"] + r["counts"]["sets_incomplete"]
                   for r in rs)
        if lat.size == 0:
            out.append(f"| {mode} | 0 | - | - | {lost / max(ref, 1):.4f} | - |")
            continue
        out.append(f"| {mode} | {lat.size} | {np.median(lat):.1f} | "
                   f"{np.percentile(lat, 95):.1f} | {lost / max(ref, 1):.4f} | "
                   f"{np.median(svc):.1f} |")
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:g}" if isinstance(v, float) else str(v)


def write_report(rows: dict[str, dict], args: argparse.Namespace, path: Path,
                 quality: dict[str, dict] | None = None) -> None:
    lines = [
        "# Live mode: capture-to-pose latency and dropped frame sets",
        "",
        f"Command: `{COMMAND} {' '.join(sys.argv[1:])}`".rstrip(),
        "",
        f"Machine: {machine()}. Take: synthetic_handshake, 8 cameras 640x480, 2 people, "
        f"{args.frames} frames written as 8 MP4 files, replayed at {args.fps:g} fps "
        f"(all eight from one start time, frames stamped with their scheduled time); "
        f"default configuration (given plates, visual_hull 64^3, skin_color, graph_cut, "
        f"visible, particle_filter) + smoothing=one_euro; {args.warmup} warm-up frame "
        f"sets before the clock starts; busy policy `newest` (a set completed while the "
        f"pipeline is busy waits in a one-slot mailbox; a newer one replaces it and the "
        f"replaced set counts as dropped).",
        "",
        "Latency = time the poses are published minus the oldest timestamp of the set's "
        "frames. Dropped share = (sets dropped busy + incomplete sets) / reference-camera "
        "frames. Service = the pipeline's own time per set (sum of the stages).",
        "",
        "Load = the machine's 1-minute load average before / after the run (2 cores; "
        "other sessions share the machine, so every time here is inflated by that load).",
        "",
        "Pooled over the passes of each mode (every processed set of every pass):",
        "",
        "| mode | sets processed | latency median ms | latency p95 ms | dropped share | "
        "service median ms |",
        "|---|---|---|---|---|---|",
        *_pooled(rows),
        "",
        "Each pass:",
        "",
        "| mode | load | latency median ms | latency p95 ms | dropped share | sets processed / "
        "assembled | late frames | service median ms | service p95 ms | silhouette ms "
        "(pipeline / worker) | pose ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for mode, r in rows.items():
        c, lat, st = r["counts"], r["latency_ms"], r["stage_ms_median"]
        svc = r["service_ms"] or {}
        lines.append(
            f"| {mode} | {r['load'][0]:g} / {r['load'][1]:g} | {_fmt(lat['median'])} | "
            f"{_fmt(lat['p95'])} | "
            f"{_fmt(r['dropped_share'])} | {c['sets_processed']} / {c['sets_assembled']} | "
            f"{c['frames_late']} | {_fmt(svc.get('median'))} | {_fmt(svc.get('p95'))} | "
            f"{_fmt(st.get('silhouette'))} / {_fmt(r['worker_ms'])} | "
            f"{_fmt(st.get('pose'))} |")
    lines += ["", "Per-stage medians (ms) and counts per mode:", "", "```"]
    for mode, r in rows.items():
        lines.append(f"{mode}: " + json.dumps({"stage_ms_median": r["stage_ms_median"],
                                               "counts": r["counts"],
                                               "warmup_ms": r["warmup_ms"],
                                               "wall_s": r["wall_s"]}))
    lines += ["```", ""]
    if quality:
        lines += ["## Background models without look-ahead", "",
                  "`silhouette=background` on the same take's PNG frames, frame by frame as "
                  "the live mode runs it (the take's frame accessor raises if called): "
                  "mean mask IoU against the true masks over all frames, over the first "
                  "30 frames (1 s: the online models are still learning) and over the "
                  "second half; ms per 8-view frame (median, max: `online` re-estimates "
                  "its plates in the frame loop here, in a background thread live).", "",
                  "| method | IoU mean | IoU first 30 | IoU second half | ms median | "
                  "ms max |", "|---|---|---|---|---|---|"]
        for m, q in quality.items():
            lines.append(f"| {m} | {q['iou_mean']} | {q['iou_first_30']} | "
                         f"{q['iou_second_half']} | {q['ms_median']} | {q['ms_max']} |")
        lines.append("")
    lines += NOTES
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


NOTES = [
    "## Reading the numbers",
    "",
    "- At 30 fps a set arrives every 33 ms. With a pipeline service time above that, the "
    "newest-kept policy processes about one set per service time and drops the rest: the "
    "dropped share is about 1 - 33 ms / service, and the latency is about one service "
    "time plus the wait for the set in the mailbox (up to one more). The issue's target "
    "(median <= 50 ms, <= 1 % dropped at 30 fps) needs a service time under ~30 ms with "
    "some slack; this script measures it again once the compiled kernels land.",
    "- The live pipeline's largest stage is the silhouette: background subtraction "
    "against the plates in 8 views (the offline benchmark runs on the dataset's own masks, "
    "`silhouette=given`, so the speed issue's per-stage targets leave it out). A profile of "
    "one 8-view frame: the chroma-aware plate test is ~78 % of it (its shadow texture "
    "check `PlateTest.texture_ncc` ~36 %), the clean-up and capture-volume regions ~18 %; "
    "a compiled per-pixel kernel there (plugins/silhouette/plates.py) is the next "
    "speed-up the live mode needs.",
    "- Worker processes (item 5) compute each set's silhouettes in K processes while "
    "the pipeline thread runs the previous set's later stages (a two-stage pipeline, one "
    "set in flight; the masks equal the in-process ones, tests/test_live.py). That raises "
    "the throughput (more sets processed, fewer dropped) but not the latency: a set whose "
    "masks are ready waits for the pipeline thread to finish the previous set, so its "
    "latency is the silhouette time plus up to one service time. Replacing the waiting set "
    "by newer ones (masks for sets that are then dropped) would cut that wait at the "
    "price of cores this 2-core machine does not have. Here the pipeline thread, the "
    "eight decoders, the workers and the other sessions share two cores (load ~20), so "
    "the stages of the pipeline thread slow down about as much as the silhouettes save; "
    "the process and ray rows are the shape, not the gain of a machine with free cores.",
    "",
    "## What a cluster would change",
    "",
    "- Per-camera work (decode, silhouette; later the 2D blob labelling once it is "
    "separable from the identity tracker) is independent: on a cluster it runs next to "
    "the cameras (a capture node per 2-4 cameras, e.g. Ray actors pinned to nodes with "
    "`ray.init(address=...)`), so the central node receives masks (1 bit per pixel, "
    "~38 kB per 640x480 view run-length encoded far less) instead of images (900 kB raw).",
    "- What is sent then: the images are still needed centrally by the colour blobs "
    "(skin/shoe look-ups) unless the blob detection moves to the capture nodes too; with "
    "it moved, the central node gets masks + 2D blobs (a few hundred bytes), and a "
    "16-camera rig at 30 fps needs ~20 MB/s instead of ~440 MB/s.",
    "- Clocks: frames from different machines need a common time base (PTP / hardware "
    "sync, or NTP to ~1 ms) for the nearest-timestamp assembly; the assembler's tolerance "
    "(half a frame period) must cover the residual offsets.",
    "- Network latency adds a round trip (~0.1-1 ms on a LAN, more through Ray's object "
    "store for large arrays) per frame, small against the per-frame budget; the "
    "centralised stages (hull, segmentation, pose) stay on one node, so their service "
    "time still bounds the frame rate unless the two people's pose estimation is split "
    "across nodes, or frames are pipelined (frame t+1's hull while frame t's pose runs).",
    "",
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--take", type=Path, default=Path("/tmp/mvmocap_live_take"))
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--modes", default="inprocess,process",
                    help="comma list of inprocess, process, ray")
    ap.add_argument("--passes", type=int, default=2,
                    help="runs per mode, interleaved (the machine is shared)")
    ap.add_argument("--silhouettes", default="plate,online,mog2",
                    help="background methods to compare on the take ('' = skip)")
    ap.add_argument("--out", type=Path, default=RESULTS / "live_latency.md",
                    help="the report's path, or a directory to write live_latency.md into")
    args = ap.parse_args(argv)
    if args.out.is_dir() or not args.out.suffix:  # a folder, as the other scripts take
        args.out = args.out / "live_latency.md"
    if not args.out.parent.is_dir():
        print(f"error: --out {args.out}: its folder {args.out.parent} does not exist; "
              "create it or pass another path", file=sys.stderr)
        return 2
    take = make_take(args.take, args.frames, args.fps)
    rows = {}
    modes = []
    for mode in args.modes.split(","):
        if mode == "ray":
            try:
                import ray  # noqa: F401
            except ImportError:
                print("ray is not importable: skipping the ray mode")
                continue
        modes.append(mode)
    for k in range(args.passes):  # interleaved: each mode sees the same load drift
        for mode in modes:
            label = mode if mode == "inprocess" else f"{mode} x{args.workers}"
            label += f" (pass {k + 1})"
            print(f"live run: {label} ...", flush=True)
            rows[label] = run_mode(take, mode, args.workers, args.warmup)
            print(json.dumps({k: v for k, v in rows[label].items()
                              if not k.startswith("_")}), flush=True)
    quality = silhouette_quality(take, [m for m in args.silhouettes.split(",") if m]) \
        if args.silhouettes else None
    write_report(rows, args, args.out, quality)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
