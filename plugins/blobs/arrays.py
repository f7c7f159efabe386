"""Numpy helpers shared by the blob modules: row norms and voxel neighbourhoods."""

from __future__ import annotations

import functools

import numpy as np


def norm(x: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """Euclidean norm along ``axis``: the arithmetic of ``np.linalg.norm(x, axis=axis)``
    (same bits) without its argument handling, which dominates on the small arrays of
    the per-blob loops."""
    return np.sqrt(np.add.reduce(x * x, axis=axis, keepdims=keepdims))


@functools.lru_cache(maxsize=8)
def voxel_offsets(margin: int) -> np.ndarray:
    """[(2m+1)^3, 3] int64 index offsets of the voxel cube within ``margin`` = m voxels
    of a voxel (the voxel itself included)."""
    r = np.arange(-margin, margin + 1)
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
