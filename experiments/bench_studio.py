"""Render time of the synthetic studio: ms per frame for 8 views at 640x480, per sequence.

Run: python experiments/bench_studio.py [--frames N]
Also prints the touching frame ranges (geometric contact flag) of every sequence.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from plugins.dataset import synthetic

SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_three", "synthetic_cmu_handshake")


def ranges(flags: np.ndarray) -> str:
    idx = np.flatnonzero(flags)
    if idx.size == 0:
        return "none"
    runs, start = [], idx[0]
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if b != a + 1:
            runs.append((start, a))
            start = b
    runs.append((start, idx[-1]))
    return ", ".join(f"{s}-{e}" for s, e in runs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=8, help="frames rendered per sequence")
    args = ap.parse_args()
    for name in SEQUENCES:
        t0 = time.perf_counter()
        ds = getattr(synthetic, name)()
        init = (time.perf_counter() - t0) * 1e3
        touching = np.array([ds.touching(i) for i in range(len(ds))])
        ds[0]  # warm-up (Open3D first call)
        sel = np.linspace(0, len(ds) - 1, min(args.frames, len(ds))).astype(int)
        times = []
        for i in sel:
            t = time.perf_counter()
            ds[int(i)]
            times.append((time.perf_counter() - t) * 1e3)
        b = ds.bounds()
        print(f"{name:26s} frames {len(ds):3d}  persons {ds.num_persons}  "
              f"render {np.median(times):6.1f} ms/frame (median, max {np.max(times):6.1f})  "
              f"setup {init:7.0f} ms  touching frames {ranges(touching)}  "
              f"64^3 voxel {(b[1] - b[0]).max() / 64 * 100:.1f} cm")


if __name__ == "__main__":
    main()
