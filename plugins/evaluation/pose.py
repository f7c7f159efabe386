"""Pose metrics against the ground-truth evaluation joints (``gt.joints`` [P,15,3]).

``pose.mpjpe_mm``: mean per-joint position error over the 15 joints, mean over persons
(person id p is gt index p - 1; estimates are matched by id, never re-assigned);
``pose.mpjpe_mm_touching`` / ``pose.mpjpe_mm_not_touching``: the same, NaN unless
``gt.touching`` is True / False; ``pose.pck50`` / ``pose.pck100``: share of joints within
50 / 100 mm. A person without an estimate (NaN joints), or marked absent
(``PersonPose.present`` False: his pose is the held last one, not an estimate), is left
out of the means.
"""

from __future__ import annotations

import math

import numpy as np

from framework.registry import hookimpl


def pose_errors(poses, gt_joints: np.ndarray) -> np.ndarray:
    """Per-joint errors [K,15] in mm for the estimated persons that have ground truth."""
    rows = []
    for pose in poses:
        k = int(pose.person) - 1
        if 0 <= k < len(gt_joints) and getattr(pose, "present", True):
            est = np.asarray(pose.joints, dtype=float)
            if np.all(np.isfinite(est)):
                rows.append(np.linalg.norm(est - gt_joints[k], axis=1) * 1e3)
    return np.array(rows).reshape(-1, gt_joints.shape[1])


@hookimpl
def mvmocap_evaluate(result) -> dict[str, float] | None:
    gt = result.frame.gt
    if gt is None or gt.joints is None or not result.poses:
        return None
    err = pose_errors(result.poses, np.asarray(gt.joints, dtype=float))
    if err.size == 0:
        return None
    mpjpe = float(err.mean(axis=1).mean())
    return {
        "pose.mpjpe_mm": mpjpe,
        "pose.mpjpe_mm_touching": mpjpe if gt.touching is True else math.nan,
        "pose.mpjpe_mm_not_touching": mpjpe if gt.touching is False else math.nan,
        "pose.pck50": float(np.mean(err < 50.0)),
        "pose.pck100": float(np.mean(err < 100.0)),
    }
