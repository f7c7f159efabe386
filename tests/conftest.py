"""Shared fixtures: small real scenes built in the test."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def ring_cameras(n: int = 6, radius: float = 3.0, height: float = 1.5, size=(160, 120),
                 focal: float = 150.0, dist=(0, 0, 0, 0, 0), target=(0, 0, 1.0)):
    """n cameras on a circle looking at ``target`` (OpenCV convention)."""
    from framework.geometry import Camera, CameraRig

    w, h = size
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = np.array([radius * np.cos(a), radius * np.sin(a), height])
        fwd = np.asarray(target, float) - c
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd])
        K = np.array([[focal, 0, (w - 1) / 2], [0, focal, (h - 1) / 2], [0, 0, 1]])
        cams.append(Camera(f"cam{i}", K, np.asarray(dist, float), R, -R @ c, w, h))
    return CameraRig(cams)


@pytest.fixture
def rig():
    return ring_cameras()
