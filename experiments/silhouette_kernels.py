"""Per-frame cost of ``silhouette=background`` with the compiled kernels against the numpy
reference (``silhouette.kernels=numba|numpy``), in one process (issue 20).

On ``dataset=synthetic_handshake`` (8 cameras 640x480, two people, plates), for
``silhouette.method`` ``plate`` (the dataset's plates) and ``estimate`` (plates estimated
at ``prepare``; only the per-frame cost is timed), three stages are built from the same
config: ``numpy`` (the reference), ``numba`` on one thread (the default) and ``numba``
with the views on two threads. Every frame runs through the three in turn (interleaved,
``--repeats`` times), so the machine's load hits them alike; per variant the minimum and the median
ms per 8-view frame set are reported, and the ratios of the minima. The masks of the
three are compared pixel for pixel, and their mean IoU against the true masks is given.

    python experiments/silhouette_kernels.py                  # ~2 min on 2 cores
    python experiments/silhouette_kernels.py --methods plate --repeats 2

Writes experiments/results/silhouette_kernels.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

VARIANTS = ("numpy", "numba 1 thread", "numba 2 threads")


def run(method: str, frames: list, ds, repeats: int) -> dict:
    """ms per frame set and IoU of every variant for one method."""
    from framework.cli import compose
    from framework.registry import default_registry
    from framework.stages import FrameResult

    reg = default_registry()
    cfg = compose(["dataset=synthetic_handshake", "silhouette=background",
                   f"silhouette.method={method}"])
    info = ds.info(0)
    stages = {}
    for v in VARIANTS:
        kern = v.split()[0]
        st = reg.build("silhouette", dict(cfg["silhouette"], kernels=kern), seed=0)
        st._threads = 2 if v.endswith("2 threads") else 1
        st.prepare(ds.rig, info)
        st.reset()
        st(FrameResult(frame=frames[0]))  # compile / warm up
        st.reset()
        stages[v] = st
    ms = {v: [] for v in VARIANTS}
    iou = {v: [] for v in VARIANTS}
    differ = {v: 0 for v in VARIANTS}
    for rep in range(repeats):
        for st in stages.values():
            st.reset()
        for f in frames:
            out = {}
            for v, st in stages.items():
                t0 = time.perf_counter()
                out[v] = st(FrameResult(frame=f))
                ms[v].append((time.perf_counter() - t0) * 1e3)
            for v in VARIANTS:
                differ[v] += int(np.count_nonzero(out[v] != out["numpy"]))
                if rep == 0:
                    truth = np.asarray(f.silhouettes, dtype=bool)
                    inter = np.logical_and(out[v], truth).sum((1, 2))
                    union = np.logical_or(out[v], truth).sum((1, 2))
                    iou[v].append(float(np.mean(inter / np.maximum(union, 1))))
    return {v: {"ms_min": float(np.min(ms[v])), "ms_median": float(np.median(ms[v])),
                "iou": float(np.mean(iou[v])), "differing_pixels": differ[v]}
            for v in VARIANTS}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", nargs="+", default=["plate", "estimate"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "experiments" / "results")
    args = ap.parse_args(argv)
    from framework.cli import compose
    from framework.registry import default_registry

    cfg = compose(["dataset=synthetic_handshake"])
    ds = default_registry().build("dataset", cfg["dataset"], seed=0)
    frames = [ds[i] for i in range(len(ds))]
    load0 = os.getloadavg()[0]
    rows = {m: run(m, frames, ds, args.repeats) for m in args.methods}
    load1 = os.getloadavg()[0]
    cmd = "python experiments/silhouette_kernels.py " + " ".join(argv or sys.argv[1:])
    lines = [
        "# silhouette=background: compiled kernels vs the numpy reference",
        "",
        f"Command: `{cmd.strip()}`; dataset=synthetic_handshake ({len(frames)} frames, "
        f"{len(ds.rig)} cameras {ds.rig[0].width}x{ds.rig[0].height}), {args.repeats} "
        f"repeats, variants interleaved frame by frame in one process; {os.cpu_count()} "
        f"cores, load average {load0:.1f} -> {load1:.1f} (a shared machine: read the "
        "ratios, not the absolute ms).",
        "",
        "| method | variant | ms / 8-view set (min) | median | ratio of minima vs numpy "
        "| mask IoU vs truth | pixels differing from numpy |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, r in rows.items():
        for v in VARIANTS:
            x = r[v]
            lines.append(f"| {m} | {v} | {x['ms_min']:.1f} | {x['ms_median']:.1f} | "
                         f"{r['numpy']['ms_min'] / x['ms_min']:.2f}x | {x['iou']:.5f} | "
                         f"{x['differing_pixels']} |")
    text = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "silhouette_kernels.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
