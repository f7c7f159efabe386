"""Metrics of the cue stages: silhouette IoU and visual-hull completeness / excess.

- ``silhouette.iou``: IoU of ``result.silhouettes`` against ground truth
  ``label_maps > 0``, mean over the valid views (a view where both are empty counts 1).
- ``reconstruction.completeness``: share of ground-truth body voxels kept by the hull,
  where the body voxels are the voxels of the hull's own grid whose centre
  ``gt.label_points`` places inside a body (≈ 1 with ground-truth masks: a visual hull
  contains the bodies).
- ``reconstruction.excess``: hull voxels outside every body / body voxels.
- ``reconstruction.voxels``: number of hull voxels.
"""

from __future__ import annotations

import math

import numpy as np

from framework.data import VoxelVolume
from framework.registry import hookimpl
from framework.stages import FrameResult

_GRID_CACHE: dict[tuple, np.ndarray] = {}


def silhouette_iou(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean over views of IoU(pred[v], truth[v]); pred, truth [N,H,W] bool."""
    p = np.asarray(pred, dtype=bool).reshape(pred.shape[0], -1)
    t = np.asarray(truth, dtype=bool).reshape(truth.shape[0], -1)
    if p.shape != t.shape:
        return math.nan
    inter = np.count_nonzero(p & t, axis=1)
    union = np.count_nonzero(p | t, axis=1)
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    if valid is not None:
        iou = iou[np.asarray(valid, dtype=bool)]
    return float(iou.mean()) if iou.size else math.nan


def _grid_centers(volume: VoxelVolume) -> np.ndarray:
    """[X*Y*Z,3] centres of the volume's full grid in C order (cached per grid)."""
    key = (tuple(volume.origin.round(9)), round(volume.voxel_size, 12), volume.shape)
    if key not in _GRID_CACHE:
        _GRID_CACHE.clear()  # one grid per run: keep memory bounded
        ijk = np.indices(volume.shape).reshape(3, -1).T
        _GRID_CACHE[key] = volume.origin + (ijk + 0.5) * volume.voxel_size
    return _GRID_CACHE[key]


def hull_scores(volume: VoxelVolume, label_points) -> dict[str, float]:
    """Completeness and excess of ``volume`` against ``label_points`` (see module doc)."""
    body = np.asarray(label_points(_grid_centers(volume))).reshape(-1) > 0
    hull = np.zeros(body.size, dtype=bool)
    if len(volume):
        hull[np.ravel_multi_index(tuple(volume.indices.T), volume.shape)] = True
    n_body = int(np.count_nonzero(body))
    if n_body == 0:
        return {"reconstruction.completeness": math.nan, "reconstruction.excess": math.nan,
                "reconstruction.voxels": float(len(volume))}
    return {
        "reconstruction.completeness": np.count_nonzero(hull & body) / n_body,
        "reconstruction.excess": np.count_nonzero(hull & ~body) / n_body,
        "reconstruction.voxels": float(len(volume)),
    }


@hookimpl
def mvmocap_evaluate(result: FrameResult) -> dict[str, float] | None:
    gt = result.frame.gt
    if gt is None:
        return None
    out: dict[str, float] = {}
    if result.silhouettes is not None and gt.label_maps is not None:
        out["silhouette.iou"] = silhouette_iou(
            result.silhouettes, np.asarray(gt.label_maps) > 0, result.frame.valid_views
        )
    if result.volume is not None and gt.label_points is not None:
        out.update(hull_scores(result.volume, gt.label_points))
    return out or None
