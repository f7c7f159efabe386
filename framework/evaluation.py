"""Evaluation plumbing: align estimated person ids with ground-truth ids.

Person ids of an estimate are arbitrary (the blob stage numbers people by the connected
components of the first frame), while a dataset numbers its people its own way. Before
the metrics run, the runner fixes one correspondence per sequence, on the first frame
that allows it (people are apart there), and renumbers the ground truth into the
estimate's ids for every later frame. An identity swap later in the sequence is
therefore *not* forgiven: it shows up as errors, as it should.

The correspondence maximises voxel overlap (segmentation vs ``gt.label_points``); without
a segmentation it minimises 3D blob distances, then pose (pelvis) distances.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from framework.data import GroundTruth
from framework.stages import FrameResult


def match_persons(result: FrameResult, num_persons: int) -> np.ndarray | None:
    """perm [P+1] int: ``perm[e]`` = ground-truth id of estimated person e (perm[0] = 0),
    or None when this frame cannot tell (no ground truth or no estimate yet)."""
    gt, P = result.frame.gt, num_persons
    if gt is None or P < 1:
        return None
    score = None  # [P,P] benefit of pairing estimated e+1 with truth g+1
    seg, vol = result.segmentation, result.volume
    if seg is not None and vol is not None and len(vol) and gt.label_points is not None:
        truth = np.asarray(gt.label_points(vol.centers), dtype=np.int64)
        lab = seg.labels.astype(np.int64)
        ok = (truth > 0) & (truth <= P) & (lab > 0) & (lab <= P)
        if ok.any():
            score = np.zeros((P, P))
            np.add.at(score, (lab[ok] - 1, truth[ok] - 1), 1.0)
    if score is None and result.blobs is not None and gt.blobs is not None:
        est = np.full((P, 3), np.nan)
        for e in range(1, P + 1):
            pts = [b.position for b in result.blobs.blobs3d if b.persons == {e} and b.observed]
            if pts:
                est[e - 1] = np.mean(pts, axis=0)
        truth_c = np.asarray(gt.blobs, dtype=np.float64)[:P].mean(axis=1)
        if np.isfinite(est).all() and len(truth_c) == P:
            score = -np.linalg.norm(est[:, None] - truth_c[None], axis=2)
    if score is None and result.poses and gt.joints is not None:
        est = np.full((P, 3), np.nan)
        for pose in result.poses:
            if 1 <= pose.person <= P:
                est[pose.person - 1] = pose.joints[2]  # pelvis
        truth_c = np.asarray(gt.joints, dtype=np.float64)[:P, 2]
        if np.isfinite(est).all() and len(truth_c) == P:
            score = -np.linalg.norm(est[:, None] - truth_c[None], axis=2)
    if score is None:
        return None
    rows, cols = linear_sum_assignment(score, maximize=True)
    perm = np.zeros(P + 1, dtype=np.int64)
    perm[rows + 1] = cols + 1
    return perm


def relabel_ground_truth(gt: GroundTruth, perm: np.ndarray) -> GroundTruth:
    """Ground truth renumbered into estimated ids (``perm`` from ``match_persons``)."""
    if np.array_equal(perm, np.arange(len(perm))):
        return gt
    P = len(perm) - 1
    to_est = np.arange(256, dtype=np.int64)  # ground-truth id -> estimated id
    to_est[perm[1:]] = np.arange(1, P + 1)
    order = perm[1:] - 1  # estimated person e+1 takes truth row perm[e+1]-1

    def rows(a):
        if a is None:
            return None
        a = np.asarray(a)
        return np.concatenate([a[order], a[P:]]) if len(a) >= P else a

    label_maps = None if gt.label_maps is None else to_est[gt.label_maps].astype(np.uint8)
    label_points = None
    if gt.label_points is not None:
        orig = gt.label_points

        def label_points(points: np.ndarray) -> np.ndarray:
            return to_est[np.asarray(orig(points), dtype=np.int64)]

    return replace(gt, label_maps=label_maps, joints=rows(gt.joints), blobs=rows(gt.blobs),
                   params=rows(gt.params), label_points=label_points)
