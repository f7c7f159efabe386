"""Plumbing shared by the experiment and benchmark scripts (no algorithm here)."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from framework.data import MultiViewFrame
from framework.stages import Dataset


class CachedFrames(Dataset):
    """Frames ``positions`` of ``base``, decoded or rendered once and kept in memory, so
    that timing runs exclude the dataset and repeated runs see the same frames.

    Attributes:
        frames: the cached frames, with their original ``index``.
        render_ms: mean time to produce one frame of ``base``, milliseconds.
    """

    def __init__(self, base: Dataset, positions: Sequence[int]) -> None:
        self.base, self.rig, self.name = base, base.rig, base.name
        self.fps, self.num_persons = base.fps, base.num_persons
        t0 = time.perf_counter()
        self.frames: list[MultiViewFrame] = [base[i] for i in positions]
        self.render_ms = (time.perf_counter() - t0) * 1e3 / max(1, len(self.frames))

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> MultiViewFrame:
        return self.frames[i]

    def bounds(self) -> np.ndarray:
        return self.base.bounds()

    def background(self) -> np.ndarray | None:
        return self.base.background()


def machine() -> str:
    """One line naming the CPU model, the logical core count and the current load."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    return f"{model}, {os.cpu_count()} logical cores, load average {load:.1f} at start"
