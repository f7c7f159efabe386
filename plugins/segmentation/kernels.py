"""Compiled (numba) kernels of the Potts segmenters: the blob data term, the voxel
neighbour graph and the energy, each with the arithmetic (and so the bits) of its numpy
reference (``blob_term.inverse_distance_term``, ``potts.VoxelGrid.build``,
``potts.potts_energy``, ``blob_term.blob_components``; ``tests/test_segmentation_kernels.py``
and ``tests/test_segmentation.py`` compare them).
"""

from __future__ import annotations

import numba
import numpy as np

from plugins.blobs.kernels import pairwise_sum  # numpy's summation order


# error_model="numpy": IEEE division (no zero test per division), so the loop vectorises
@numba.njit(cache=True, nogil=True, error_model="numpy")
def inverse_distance_term(centers: np.ndarray, positions: np.ndarray, member: np.ndarray,
                          eps: float) -> np.ndarray:
    """``blob_term.inverse_distance_term``: g [M,P], ``g[v, j]`` = sum over the sources s
    not of person j of ``1 / max(|centers[v] - positions[s]|, eps)`` (metres), summed in
    source order (what the matrix product gives at these sizes; the tests check).

    The loop runs over the voxels innermost, on coordinate columns, so that the
    compiler vectorises the square roots and divisions (exact operations: the same
    bits in vector lanes).

    Args:
        centers: [M,3] voxel centres, metres; positions: [S,3] sources, metres.
        member: [S,P] bool; eps: distance floor, metres.
    """
    m, s_n, p_n = centers.shape[0], positions.shape[0], member.shape[1]
    cx = np.ascontiguousarray(centers[:, 0])
    cy = np.ascontiguousarray(centers[:, 1])
    cz = np.ascontiguousarray(centers[:, 2])
    gt = np.zeros((p_n, m))
    inv = np.empty(m)
    for s in range(s_n):
        px, py, pz = positions[s, 0], positions[s, 1], positions[s, 2]
        for v in range(m):
            dx = cx[v] - px
            dy = cy[v] - py
            dz = cz[v] - pz
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            inv[v] = 1.0 / (eps if d < eps else d)  # np.maximum (a NaN stays NaN)
        for p in range(p_n):
            if member[s, p]:  # adds 0.0 in the matrix product: no change (g >= 0)
                continue
            row = gt[p]
            for v in range(m):
                row[v] += inv[v]
    return np.ascontiguousarray(gt.T)


@numba.njit(cache=True, nogil=True)
def neighbour_pairs(indices: np.ndarray, offsets: np.ndarray, weights: np.ndarray):
    """``potts.VoxelGrid.build`` of voxel indices [M,3] (M >= 1) and the half
    neighbourhood ``offsets`` [K,3] with ``weights`` [K]: (shape [3] of the padded box,
    keys [M], pairs_u [E], pairs_v [E], pairs_w [E], blocks [K+1])."""
    m = indices.shape[0]
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for a in range(3):
        lo[a] = indices[0, a]
        hi[a] = indices[0, a]
    for i in range(m):
        for a in range(3):
            lo[a] = min(lo[a], indices[i, a])
            hi[a] = max(hi[a], indices[i, a])
    shape = hi - lo + 3
    strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
    keys = np.empty(m, dtype=np.int64)
    lin = np.full(shape[0] * shape[1] * shape[2], -1, dtype=np.int64)
    for i in range(m):
        keys[i] = ((indices[i, 0] - (lo[0] - 1)) * strides[0]
                   + (indices[i, 1] - (lo[1] - 1)) * strides[1] + (indices[i, 2] - (lo[2] - 1)))
        lin[keys[i]] = i
    n_off = offsets.shape[0]
    u = np.empty(m * n_off, dtype=np.int64)
    v = np.empty(m * n_off, dtype=np.int64)
    w = np.empty(m * n_off)
    blocks = np.zeros(n_off + 1, dtype=np.int64)
    e = 0
    for k in range(n_off):
        step = offsets[k, 0] * strides[0] + offsets[k, 1] * strides[1] + offsets[k, 2]
        for i in range(m):
            nb = lin[keys[i] + step]
            if nb >= 0:
                u[e] = i
                v[e] = nb
                w[e] = weights[k]
                e += 1
        blocks[k + 1] = e
    return shape, keys, u[:e], v[:e], w[:e], blocks


@numba.njit(cache=True, nogil=True)
def potts_energy(pairs_u: np.ndarray, pairs_v: np.ndarray, pairs_w: np.ndarray,
                 unary: np.ndarray, labels: np.ndarray, k: float) -> float:
    """``potts.potts_energy``: k * sum_v unary[v, labels[v]] + the weights of the pairs
    with different labels, both summed in numpy's order."""
    m = labels.shape[0]
    if m == 0:
        return 0.0
    data = np.empty(m)
    for i in range(m):
        data[i] = unary[i, labels[i]]
    cut = np.empty(pairs_u.shape[0])
    n = 0
    for e in range(pairs_u.shape[0]):
        if labels[pairs_u[e]] != labels[pairs_v[e]]:
            cut[n] = pairs_w[e]
            n += 1
    return k * pairwise_sum(data) + pairwise_sum(cut[:n])


@numba.njit(cache=True, nogil=True)
def blob_components(labels: np.ndarray, centers: np.ndarray, pos: np.ndarray, near: float,
                    reach: float, count: int) -> np.ndarray:
    """``blob_term.blob_components``: sorted unique keys ``s * (count + 1) + label`` of
    the component labels [M] (int64) within ``near`` metres of blob s of ``pos`` [S,3],
    and of its nearest voxel (the first of equals, as ``np.argmin``) within ``reach``;
    ``centers`` [M,3] metres. One pass over the voxels per blob, no [S,M] matrix, on
    squared distances (the same pairs but for a distance within an ulp of a bound)."""
    m, s_n = centers.shape[0], pos.shape[0]
    cx = np.ascontiguousarray(centers[:, 0])
    cy = np.ascontiguousarray(centers[:, 1])
    cz = np.ascontiguousarray(centers[:, 2])
    near2 = near * near
    keys = np.empty(s_n * (count + 1), dtype=np.int64)
    n = 0
    seen = np.zeros(count + 1, dtype=np.bool_)
    for s in range(s_n):
        seen[:] = False
        px, py, pz = pos[s, 0], pos[s, 1], pos[s, 2]
        best, arg = np.inf, -1
        for v in range(m):
            dx = px - cx[v]
            dy = py - cy[v]
            dz = pz - cz[v]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 <= near2:
                seen[labels[v]] = True
            if d2 < best:
                best, arg = d2, v
        if arg >= 0 and np.sqrt(best) <= reach:
            seen[labels[arg]] = True
        for q in range(count + 1):
            if seen[q]:
                keys[n] = s * (count + 1) + q
                n += 1
    return keys[:n].copy()
