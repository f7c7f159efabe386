"""Export of a pose run: ``poses.json`` (params, joints, proportions) and a BVH per person."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from framework.atomic import strict_json, write_text_atomic
from framework.bvh import write_bvh
from framework.skeleton import DOF_NAMES
from plugins.pose.kinematics import Skeleton


def write_sequence(out_dir: Path, skeletons: dict[int, Skeleton],
                   history: dict[int, list[np.ndarray]], frames: list[int], fps: float,
                   estimator: str) -> None:
    """Write ``poses.json`` and a ``pose_person<p>.bvh`` per person (ZYX Euler, metres, Z up).

    Args:
        out_dir: output folder (created if missing).
        skeletons: {person: skeleton}; its proportions go into poses.json and the BVH.
        history: {person: per-frame params [33], radians / metres, NaN = no estimate},
            aligned with ``frames``. In the BVH a missing estimate repeats the nearest
            earlier one (the first estimate before any).
        frames: the run's frame indices.
        fps: frames per second (the BVH frame time is 1 / fps).
        estimator: the pose plugin's name, stored in poses.json.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc: dict = {"estimator": estimator, "fps": fps, "dof_names": list(DOF_NAMES),
                 "heights": {str(p): skeletons[p].height for p in skeletons},
                 "segment_scale": {str(p): dict(skeletons[p].segment_scale) for p in skeletons},
                 "frames": []}
    for p, hist in history.items():
        if not hist:
            continue
        params = np.stack(hist)
        good = np.all(np.isfinite(params), axis=1)
        if good.any():  # frames without an estimate repeat the nearest earlier one
            params = params.copy()
            last = params[np.argmax(good)]
            for i in range(len(params)):
                if good[i]:
                    last = params[i]
                else:
                    params[i] = last
            write_bvh(out_dir / f"pose_person{p}.bvh", skeletons[p], params, 1.0 / fps)
    for k, fi in enumerate(frames):
        persons = {}
        for p, hist in history.items():
            par = hist[k]
            joints = skeletons[p].eval_joints(par) if np.all(np.isfinite(par)) else \
                np.full((15, 3), np.nan)
            persons[str(p)] = {"params": _listify(par), "joints": _listify(joints)}
        doc["frames"].append({"frame": int(fi), "persons": persons})
    write_text_atomic(out_dir / "poses.json", json.dumps(strict_json(doc)))


def _listify(a: np.ndarray) -> list:
    """Nested lists of ``a`` (any rank) rounded to 6 decimals; NaN / inf -> None (JSON)."""
    return [None if not np.isfinite(x) else round(float(x), 6) for x in np.ravel(a)] \
        if np.ndim(a) == 1 else [_listify(r) for r in a]
