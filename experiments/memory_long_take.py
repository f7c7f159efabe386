"""Memory of a long take: does the resident set stay flat over 10,000 frames? (issue 15
item 19)

Builds a video take in the on-disk format (``framework.dataset_io``): a short synthetic
studio loop (two people, ``--loop`` distinct frames at reduced size) rendered once and
written ``--frames`` long as one MP4 per camera (``framework.video.write_video``, one
frame in memory at a time), with the calibration, ``dataset.toml`` and the clean
background plates. Then runs it through the pipeline in this process with a cheap
config (background subtraction, a 32^3 visual hull, skin-colour blobs, graph cut; no
projection; pose ``--pose``, default none) and samples the resident set size every
``--every`` frames: VmRSS and VmHWM (the peak) from ``/proc/self/status``
(``resource.getrusage`` where there is no /proc).

Writes ``experiments/results/memory_long_take.md`` (peak RSS at 1k and at the last
frame, the growth per 1,000 frames after warm-up), ``memory_long_take.png`` (RSS and
peak vs frames) and ``memory_long_take.csv`` (the samples, appended as they are taken).
Ctrl-C stops the run after the current frame and reports the frames done.

    nice -n 10 .venv/bin/python experiments/memory_long_take.py              # 10,000 frames
    .venv/bin/python experiments/memory_long_take.py --frames 2000 --pose voxel_fit
"""

from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from framework.calibration import write_calibration_toml  # noqa: E402
from framework.dataset_io import write_png  # noqa: E402
from framework.pipeline import run_pipeline  # noqa: E402
from framework.registry import Registry, hookimpl  # noqa: E402
from framework.toml_io import write_toml  # noqa: E402
from framework.video import write_video  # noqa: E402
from plugins.dataset.folder import FolderDataset  # noqa: E402

RESULTS = ROOT / "experiments" / "results"


def rss_mb() -> tuple[float, float]:
    """(current, peak) resident set size of this process, MB (VmRSS, VmHWM)."""
    try:
        fields = {}
        for line in Path("/proc/self/status").read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                fields[key] = float(value.split()[0]) / 1024.0  # kB -> MB
        return fields["VmRSS"], fields["VmHWM"]
    except (OSError, KeyError, ValueError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB
        return peak, peak


def build_take(out: Path, frames: int, loop: int, cameras: int, width: int, height: int,
               seed: int) -> Path:
    """A ``frames``-long video take of the studio handshake, ``loop`` distinct frames
    rendered once (ping-pong, so the motion has no jump) and repeated."""
    from plugins.dataset.synthetic import synthetic_handshake

    ds = synthetic_handshake(num_frames=loop, num_cameras=cameras, width=width,
                             height=height, focal=650.0 * width / 640.0, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    write_calibration_toml(ds.rig, out / "calibration.toml")
    (out / "background").mkdir(exist_ok=True)
    for name, plate in zip(ds.rig.names, ds.background(), strict=True):
        write_png(out / "background" / f"{name}.png", plate)
    rendered = [ds[i].images for i in range(len(ds))]  # [loop][N,H,W,3]
    order = list(range(loop)) + list(range(loop - 2, 0, -1))  # ping-pong
    for v, name in enumerate(ds.rig.names):
        write_video((rendered[order[i % len(order)]][v] for i in range(frames)),
                    out / "videos" / f"{name}.mp4", fps=ds.fps)
    write_toml({"name": "memory_long_take", "fps": float(ds.fps), "num_persons": 2,
                "bounds": [[float(x) for x in row] for row in ds.bounds()]},
               out / "dataset.toml")
    return out


class MeteredFolder(FolderDataset):
    """The folder dataset, sampling this process's RSS when frame ``i`` is read."""

    samples: list[tuple[int, float, float, float]] = []
    every = 100
    t0 = 0.0
    trace_from: int | None = None  # tracemalloc snapshot when this frame is read
    snapshot = None
    log: Path | None = None  # each sample is also appended here as it is taken

    def __getitem__(self, i: int):
        if i % self.every == 0 or i == len(self) - 1:
            rss, peak = rss_mb()
            sample = (i, rss, peak, time.perf_counter() - self.t0)
            MeteredFolder.samples.append(sample)
            if self.log is not None:
                with open(self.log, "a") as fh:
                    fh.write(",".join(f"{v:.3f}" for v in sample) + "\n")
        if self.trace_from is not None and i == self.trace_from:
            MeteredFolder.snapshot = tracemalloc.take_snapshot()
        return super().__getitem__(i)


class MeterPlugin:
    @hookimpl
    def mvmocap_register(self, registry):
        registry.add("dataset", "metered_folder", MeteredFolder,
                     "folder dataset that samples the process RSS")


def run(take: Path, frames: int, pose: str, every: int, out_dir: Path,
        trace: bool = False, log: Path | None = None) -> tuple[list, list[str]]:
    """Run the take; returns the RSS samples (frame, RSS MB, peak MB, seconds) and, with
    ``trace``, the ten source lines whose Python allocations grew most from the middle
    of the run to its end (tracemalloc; slows the run)."""
    reg = Registry(builtins=True, entry_points=False)
    reg.register_plugin(MeterPlugin(), name="meter")
    pose_cfg = {"name": pose}
    if pose == "voxel_fit":
        pose_cfg.update(max_nfev=5, calibrate=False, head_refine=False)
    cfg = {"seed": 0, "frames": {"start": 0, "stop": frames, "step": 1},
           "dataset": {"name": "metered_folder", "path": str(take)},
           "silhouette": {"name": "background"},
           "reconstruction": {"name": "visual_hull", "resolution": 32},
           "blobs": {"name": "skin_color"}, "segmentation": {"name": "graph_cut"},
           "projection": {"name": "none"}, "pose": pose_cfg,
           "output": {"artefacts": False}}
    MeteredFolder.samples = []
    MeteredFolder.every = every
    MeteredFolder.trace_from = frames // 2 if trace else None
    MeteredFolder.snapshot = None
    MeteredFolder.log = log
    if log is not None:
        log.write_text("frame,rss_mb,peak_mb,seconds\n")
    if trace:
        tracemalloc.start()
    MeteredFolder.t0 = time.perf_counter()
    summary = run_pipeline(cfg, out_dir=out_dir, registry=reg, progress=False,
                           save_artefacts=False)
    rss, peak = rss_mb()  # after the run wrote its files
    sample = (len(summary.rows), rss, peak, time.perf_counter() - MeteredFolder.t0)
    MeteredFolder.samples.append(sample)
    if log is not None:
        with open(log, "a") as fh:
            fh.write(",".join(f"{v:.3f}" for v in sample) + "\n")
    growth: list[str] = []
    if trace and MeteredFolder.snapshot is not None:
        end = tracemalloc.take_snapshot()
        stats = end.compare_to(MeteredFolder.snapshot, "lineno")
        growth = [str(st) for st in sorted(stats, key=lambda st: -st.size_diff)[:10]
                  if st.size_diff > 0]
        tracemalloc.stop()
    del summary
    return MeteredFolder.samples, growth


def rows_cost(n_rows: int, n_cols: int) -> tuple[float, float]:
    """MB that ``n_rows`` per-frame rows of ``n_cols`` numbers take as a list of dicts
    (what the runner kept before) and as a ``RowStore`` (what it keeps), by tracemalloc."""
    from framework.rows import RowStore

    keys = [f"c{i}" for i in range(n_cols)]
    out = []
    for store in (list, RowStore):
        tracemalloc.start()
        rows = store()
        for i in range(n_rows):
            rows.append({k: float(i) + 0.5 for k in keys})
        out.append(tracemalloc.get_traced_memory()[0] / 1e6)
        tracemalloc.stop()
        del rows
    return out[0], out[1]


def report(samples: list, growth: list[str], args, build_s: float, out_dir: Path) -> str:
    s = np.array(samples, dtype=np.float64)  # frame, rss, peak, seconds
    frames = int(s[-1, 0])

    def at(f: int) -> tuple[float, float] | None:
        k = np.flatnonzero(s[:, 0] >= f)
        return (float(s[k[0], 1]), float(s[k[0], 2])) if len(k) else None

    warm = min(1000, frames // 2)
    tail = s[s[:, 0] >= warm]
    slope = float(np.polyfit(tail[:, 0], tail[:, 1], 1)[0]) * 1000 if len(tail) > 2 else \
        float("nan")
    one_k = at(1000)
    lines = [
        "# Memory of a long take (issue 15 item 19)",
        "",
        f"Command: `nice -n 10 .venv/bin/python experiments/memory_long_take.py "
        f"--frames {args.frames} --pose {args.pose}` ("
        + (f"take built in {build_s:.0f} s: " if np.isfinite(build_s) else "take: ")
        + f"{args.cameras} cameras {args.width}x{args.height}, {args.loop} distinct studio "
        f"handshake frames looped, MP4; run: silhouette=background, visual_hull 32^3, "
        f"skin_color blobs, graph_cut, projection=none, pose={args.pose}).",
        "",
        f"Frames processed: {frames} in {s[-1, 3]:.0f} s "
        f"({1e3 * s[-1, 3] / max(frames, 1):.0f} ms/frame on the shared machine, under "
        f"load: not a benchmark).",
        "",
        "| at frame | RSS (MB) | peak RSS so far (MB) |",
        "|---:|---:|---:|",
    ]
    for f in (0, 1000, 2000, 5000, frames):
        v = at(f)
        if v is not None and (f <= frames):
            lines.append(f"| {f} | {v[0]:.1f} | {v[1]:.1f} |")
    lines += [
        "",
        f"Peak RSS at 1k frames: {one_k[1]:.1f} MB; at {frames} frames: "
        f"{s[-1, 2]:.1f} MB." if one_k else
        f"Peak RSS at {frames} frames: {s[-1, 2]:.1f} MB.",
        f"RSS growth after frame {warm}: {slope:+.2f} MB per 1,000 frames (least squares "
        f"over the samples every {args.every} frames).",
        "",
        f"Run directory of the last run: `{out_dir}` (deleted unless --keep).",
    ]
    as_dicts, as_columns = rows_cost(max(frames, 1), args.columns)
    lines += ["", f"The runner's per-frame rows ({args.columns} numbers each, `frames.csv`) "
              f"for {frames} frames: {as_dicts:.1f} MB as a list of dicts (before), "
              f"{as_columns:.1f} MB as columns (`framework.rows.RowStore`, now)."]
    if growth:
        lines += ["", f"Largest growth of Python allocations from frame {frames // 2} to the "
                  "end (tracemalloc, `--trace`):", "", "```", *growth, "```"]
    return "\n".join(lines) + "\n"


def plot(samples: list, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = np.array(samples, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(s[:, 0], s[:, 1], label="RSS (VmRSS)")
    ax.plot(s[:, 0], s[:, 2], "--", label="peak (VmHWM)")
    ax.set_xlabel("frames processed")
    ax.set_ylabel("MB")
    ax.set_ylim(0, max(1.0, float(s[:, 2].max())) * 1.15)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--loop", type=int, default=40, help="distinct rendered frames")
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--pose", default="none", choices=("none", "voxel_fit", "particle_filter"))
    ap.add_argument("--every", type=int, default=100, help="sample RSS every N frames")
    ap.add_argument("--take", type=Path, default=None, help="reuse / keep the take here")
    ap.add_argument("--keep", action="store_true", help="keep the take and run directory")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--from-csv", action="store_true",
                    help="only rebuild the .md / .png from --out's memory_long_take.csv")
    ap.add_argument("--columns", type=int, default=22,
                    help="numbers per frames.csv row (for the rows' cost; 22 in this config)")
    ap.add_argument("--trace", action="store_true",
                    help="report where Python allocations grow (tracemalloc; slower)")
    args = ap.parse_args(argv)

    if args.from_csv:
        data = np.loadtxt(args.out / "memory_long_take.csv", delimiter=",", skiprows=1,
                          ndmin=2)
        samples = [tuple(r) for r in data]
        md = report(samples, [], args, float("nan"), Path("(not kept)"))
        (args.out / "memory_long_take.md").write_text(md)
        plot(samples, args.out / "memory_long_take.png",
             f"RSS over a {int(samples[-1][0])}-frame take (pose={args.pose})")
        print(md)
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="mvmocap_memory_"))
    take = args.take or tmp / "take"
    t0 = time.perf_counter()
    if not (take / "dataset.toml").is_file():
        build_take(take, args.frames, args.loop, args.cameras, args.width, args.height, 0)
    build_s = time.perf_counter() - t0
    out_dir = tmp / "run"
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        samples, growth = run(take, args.frames, args.pose, args.every, out_dir, args.trace,
                              args.out / "memory_long_take.csv")
        args.out.mkdir(parents=True, exist_ok=True)
        md = report(samples, growth, args, build_s, out_dir)
        (args.out / "memory_long_take.md").write_text(md)
        plot(samples, args.out / "memory_long_take.png",
             f"RSS over a {int(samples[-1][0])}-frame take (pose={args.pose})")
        print(md)
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
