"""Connected components of a voxel volume's occupied voxels, labelled once per volume.

The blob stage's identity tracker and the ``connected_components`` segmenter both split
a frame's voxels into components; ``volume_components`` keeps its result in the
volume's ``cache``, so the stages of a frame share one labelling per connectivity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from framework.data import VoxelVolume

CONNECTIVITY = (6, 18, 26)
"""Voxel neighbourhoods that connect a component: faces, also edges, also corners."""


def label_grid(occupied: np.ndarray, connectivity: int = 26) -> tuple[np.ndarray, int]:
    """Connected components of a bool grid [X,Y,Z]: (labels int32 [X,Y,Z], 0 = empty,
    1..n; n). Voxels touch by faces (6), also edges (18) or also corners (26). The labels
    are numbered in the C raster order of each component's first voxel, as
    ``scipy.ndimage.label`` numbers them; ``cc3d`` is about 8x faster here."""
    import cc3d

    if connectivity not in CONNECTIVITY:
        raise ValueError(f"label_grid: connectivity must be 6, 18 or 26, got {connectivity!r}")
    occ = np.ascontiguousarray(occupied, dtype=bool)
    if occ.ndim != 3:
        raise ValueError(f"label_grid: need a 3D grid, got shape {occ.shape}")
    lab, n = cc3d.connected_components(occ, connectivity=connectivity, return_N=True)
    return lab.astype(np.int32, copy=False), int(n)


@dataclass(frozen=True)
class Components:
    """Connected components of a volume's occupied voxels (``volume_components``).

    Attributes:
        grid: [bx,by,bz] int32 labels over the occupied index box (0 = empty, 1..n).
        lo: [3] int64 voxel index of the box's min corner.
        labels: [M] int32 label of each occupied voxel, 1..n.
        count: n.
    """

    grid: np.ndarray
    lo: np.ndarray
    labels: np.ndarray
    count: int


def volume_components(volume: VoxelVolume, connectivity: int = 26,
                      dense: np.ndarray | None = None) -> Components:
    """Connected components of the occupied voxels of ``volume``.

    ``label_grid`` runs on the occupied index box only; the result is cached in
    ``volume.cache`` per connectivity, so later calls for the same volume return the
    same object.

    Args:
        volume: the occupied voxels (M >= 1).
        connectivity: 6, 18 or 26.
        dense: ``volume.dense()`` [X,Y,Z] bool, if the caller has it (saves a scatter).

    Raises:
        ValueError: the volume is empty, or an unknown connectivity.
    """
    key = ("components", connectivity)
    comp = volume.cache.get(key)
    if comp is None:
        lo, hi = volume.box()
        idx = volume.indices
        if dense is not None:
            occ = dense[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        else:
            occ = np.zeros(tuple(hi - lo), dtype=bool)
            occ[tuple((idx - lo).T)] = True
        grid, n = label_grid(occ, connectivity)
        size = grid.shape
        flat = ((idx[:, 0] - lo[0]) * size[1] + (idx[:, 1] - lo[1])) * size[2] \
            + (idx[:, 2] - lo[2])
        comp = Components(grid, lo, np.take(grid.ravel(), flat), n)
        volume.cache[key] = comp
    return comp
