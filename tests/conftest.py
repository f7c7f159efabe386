"""Shared fixtures: small real scenes built in the test."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def small_studio_until_pose(start: int, stop: int):
    """Frames ``start``..``stop``-1 of a small studio handshake (4 cameras 160x120) through
    the real stages up to the pose stage: (FrameResults, rig, sequence info with the
    stages' plugin names)."""
    from framework.cli import compose
    from framework.pipeline import run_pipeline
    from framework.registry import default_registry

    over = ["dataset=synthetic_handshake", "dataset.num_cameras=4", "dataset.width=160",
            "dataset.height=120", "dataset.focal=162.5", "pose=none",
            f"frames.start={start}", f"frames.stop={stop}", "output.progress=false",
            "output.artefacts=false"]
    cfg = dict(compose(over))
    summary = run_pipeline(cfg, None, progress=False, keep_results=True)
    ds = default_registry().build("dataset", cfg["dataset"], seed=0)
    info = ds.info(seed=0)
    info.plugins = {k: str(cfg[k]["name"]) for k in
                    ("silhouette", "reconstruction", "blobs", "segmentation", "projection")}
    return summary.results, ds.rig, info


def cli_env() -> dict[str, str]:
    """The environment of a ``mvmocap`` subprocess: this checkout on PYTHONPATH."""
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def mvmocap(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``python -m framework.cli ARGS`` in ``cwd``; stdout and stderr captured."""
    return subprocess.run([sys.executable, "-m", "framework.cli", *args], cwd=cwd,
                          capture_output=True, text=True, env=cli_env(), timeout=timeout)


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """{relative path: (bytes, mtime_ns)} of every file under ``folder``."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def one_error_line(r: subprocess.CompletedProcess, *words: str) -> str:
    """Assert a CLI run failed with exit 2 and one ``error:`` line holding ``words``."""
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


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
