"""Test scenes from capsule skeletons: their bodies voxelised on a grid, and their blobs.

These stand in for the reconstruction and blob stages in the pose tests: the ground truth
that a perfect visual hull, segmentation and blob fusion would deliver.
"""

from __future__ import annotations

import numpy as np

from framework.data import PARTS, Blob3D, Segmentation, VoxelVolume
from plugins.pose.kinematics import Skeleton, point_segment_distance


def voxelize_skeletons(skeletons: list[Skeleton], params: list[np.ndarray],
                       voxel_size: float, bounds: np.ndarray
                       ) -> tuple[VoxelVolume, Segmentation]:
    """Voxelise the capsule bodies of several people (person id = list position + 1).

    A voxel is occupied when its centre lies inside a capsule (vectorised point-to-segment
    distance over the voxels of each person's bounding box). Overlapping voxels go to the
    person whose capsule surface is deepest. ``bounds`` [2,3] grid corners, metres.
    """
    bounds = np.asarray(bounds, dtype=float)
    shape = np.ceil((bounds[1] - bounds[0]) / voxel_size).astype(int)
    best = np.full(tuple(shape), np.inf, dtype=np.float32)
    label = np.zeros(tuple(shape), dtype=np.int16)
    for pid, (sk, par) in enumerate(zip(skeletons, params, strict=True), start=1):
        a, b, r, _ = sk.capsules(np.asarray(par, dtype=float))
        lo = np.floor((np.minimum(a, b).min(0) - r.max() - bounds[0]) / voxel_size).astype(int)
        hi = np.ceil((np.maximum(a, b).max(0) + r.max() - bounds[0]) / voxel_size).astype(int)
        lo, hi = np.clip(lo, 0, shape), np.clip(hi, 0, shape)
        ix = np.stack(np.meshgrid(*[np.arange(lo[k], hi[k]) for k in range(3)],
                                  indexing="ij"), -1).reshape(-1, 3)
        pts = bounds[0] + (ix + 0.5) * voxel_size
        d = point_segment_distance(pts, a, b) - r  # [M,B]
        depth = d.min(axis=1)
        cur = best[tuple(ix.T)]
        take = (depth <= 0) & (depth < cur)
        best[tuple(ix[take].T)] = depth[take]
        label[tuple(ix[take].T)] = pid
    occ = label > 0
    vol = VoxelVolume.from_dense(occ, bounds[0], voxel_size)
    seg = Segmentation(label[occ], tuple(range(1, len(skeletons) + 1)))
    return vol, seg


def skeleton_blobs(skeletons: list[Skeleton], params: list[np.ndarray]) -> list[Blob3D]:
    """Ground-truth 3D blobs (one per part and person) from ``Skeleton.blob_points``."""
    out = []
    for pid, (sk, par) in enumerate(zip(skeletons, params, strict=True), start=1):
        pts = sk.blob_points(np.asarray(par, dtype=float))
        for k, part in enumerate(PARTS):
            kind = "shoe" if part.endswith("foot") else "skin"
            out.append(Blob3D(position=pts[k], part=part, persons={pid}, kind=kind))
    return out
