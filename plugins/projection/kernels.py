"""Compiled kernels of the ``visible`` projection (``kernels: numba``).

Each kernel computes what a vectorised numpy / Open3D step of ``visible.py`` computes, on
the same inputs, without its per-call overhead, and releases the GIL so that views can run
on two threads:

- ``person_boxes``: each person's projected pixel box in one view (``_person_boxes``).
- ``voxel_grid``: the occupied voxels on a padded index grid, with each voxel's exposed
  faces as six bits (the faces ``surface_mesh`` turns into triangles).
- ``cast_rays``: per ray, the voxel its ray meets first and the lowest other person whose
  voxels it crosses, by a 3D DDA through that grid testing each occupied cell's inset
  faces (Open3D's ``cast_rays`` + ``list_intersections`` on the face mesh). An inset face
  lies inside its own cell, so the first cell along the ray with a hit holds the first hit.
- ``single_owner``, ``colour_hist``: the pixels one person holds alone, and colour
  histograms of masked pixels (``_single``, ``np.bincount(_codes(...))``).

Arithmetic: the boxes repeat ``Camera.project_with_depth``'s formula in float64 (the
numpy matrix product may sum in another order, so a box edge can move only where a
projection lands within ~1e-15 px of an integer); the ray cast runs in float64 on the
reference's float32 rays, where Open3D (Embree) runs in float32, so the first hit can
differ only for rays passing within float32 rounding of a face edge.
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True}


@numba.njit(**_JIT)
def person_boxes(centers: np.ndarray, labels: np.ndarray, secondary: np.ndarray,
                 persons: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                 dist: np.ndarray, width: int, height: int, pad: int) -> np.ndarray:
    """int64 [P,4] (x0, y0, x1, y1) pixel box (exclusive end, clipped) of each person's
    voxel centres [M,3] (metres) in one camera, grown by ``pad`` pixels; a person with no
    voxel in the image gets x1 = -1. ``labels``/``secondary`` [M] int16 (secondary all 0
    when there is none), ``persons`` [P] int64. Same formula as ``camera_pixels``."""
    P = persons.shape[0]
    lo = np.full((P, 2), np.inf)
    hi = np.full((P, 2), -np.inf)
    distorted = False
    for i in range(5):
        if dist[i] != 0.0:
            distorted = True
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    for m in range(centers.shape[0]):
        c0, c1, c2 = centers[m, 0], centers[m, 1], centers[m, 2]
        pc0 = c0 * R[0, 0] + c1 * R[0, 1] + c2 * R[0, 2] + t[0]
        pc1 = c0 * R[1, 0] + c1 * R[1, 1] + c2 * R[1, 2] + t[1]
        z = c0 * R[2, 0] + c1 * R[2, 1] + c2 * R[2, 2] + t[2]
        if z <= 1e-9:  # behind the camera: NaN pixel, never in the image
            continue
        x = pc0 / z
        y = pc1 / z
        if distorted:
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x, y = xd, yd
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        if not (u >= -0.5 and u < width - 0.5 and v >= -0.5 and v < height - 0.5):
            continue
        for k in range(P):
            if labels[m] == persons[k] or secondary[m] == persons[k]:
                lo[k, 0] = min(lo[k, 0], u)
                lo[k, 1] = min(lo[k, 1], v)
                hi[k, 0] = max(hi[k, 0], u)
                hi[k, 1] = max(hi[k, 1], v)
    out = np.full((P, 4), -1, np.int64)
    for k in range(P):
        if lo[k, 0] == np.inf:
            continue
        out[k, 0] = max(int(np.floor(lo[k, 0])) - pad, 0)
        out[k, 1] = max(int(np.floor(lo[k, 1])) - pad, 0)
        out[k, 2] = min(int(np.ceil(hi[k, 0])) + pad + 1, width)
        out[k, 3] = min(int(np.ceil(hi[k, 1])) + pad + 1, height)
    return out


@numba.njit(**_JIT)
def voxel_grid(local: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The occupied voxels local [M,3] (index offsets from the volume's box corner,
    within ``size`` [3]) on a grid padded by one empty cell per side.

    Returns rows int32 [X+2,Y+2,Z+2] (row of the voxel in ``local``, -1 = empty) and
    faces uint8 [M]: bit 2*axis + side set when the voxel's face on that side (side 1 =
    +axis) borders an empty cell, i.e. is exposed.
    """
    rows = np.full((size[0] + 2, size[1] + 2, size[2] + 2), -1, np.int32)
    for m in range(local.shape[0]):
        rows[local[m, 0] + 1, local[m, 1] + 1, local[m, 2] + 1] = m
    faces = np.zeros(local.shape[0], np.uint8)
    for m in range(local.shape[0]):
        i, j, k = local[m, 0] + 1, local[m, 1] + 1, local[m, 2] + 1
        f = 0
        if rows[i + 1, j, k] < 0:
            f |= 1 << 1
        if rows[i - 1, j, k] < 0:
            f |= 1 << 0
        if rows[i, j + 1, k] < 0:
            f |= 1 << 3
        if rows[i, j - 1, k] < 0:
            f |= 1 << 2
        if rows[i, j, k + 1] < 0:
            f |= 1 << 5
        if rows[i, j, k - 1] < 0:
            f |= 1 << 4
        faces[m] = f
    return rows, faces


@numba.njit(**_JIT)
def _cell_hit(q: np.ndarray, d: np.ndarray, cell: np.ndarray, f: int, inset: float) -> float:
    """Smallest ray parameter t >= 0 at which the ray q + t d (grid units) meets one of
    the exposed inset faces (bits ``f``) of ``cell``; inf = none."""
    best = np.inf
    for axis in range(3):
        if d[axis] == 0.0:
            continue
        b, c = (axis + 1) % 3, (axis + 2) % 3
        for side in range(2):
            if not (f >> (2 * axis + side)) & 1:
                continue
            plane = cell[axis] + (1.0 - inset if side else inset)
            t = (plane - q[axis]) / d[axis]
            if t < 0.0 or t >= best:
                continue
            hb = q[b] + t * d[b]
            hc = q[c] + t * d[c]
            if cell[b] <= hb <= cell[b] + 1 and cell[c] <= hc <= cell[c] + 1:
                best = t
    return best


@numba.njit(**_JIT)
def cast_rays(origin: np.ndarray, dirs: np.ndarray, grid_origin: np.ndarray,
              voxel_size: float, rows: np.ndarray, faces: np.ndarray, labels: np.ndarray,
              secondary: np.ndarray, persons: np.ndarray, inset: float, crossing: bool
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast rays from ``origin`` [3] (metres) along unit ``dirs`` [K,3] into the inset
    exposed faces of the voxels of ``voxel_grid`` (``grid_origin`` [3]: world position of
    the padded grid's corner).

    Returns int16 [K] each: the primary and secondary label of the first voxel hit (0 =
    miss), and with ``crossing`` the lowest person other than that primary label whose
    voxels' faces the ray meets anywhere (0 = none; ``_crossing``), else zeros.
    """
    n = dirs.shape[0]
    prim = np.zeros(n, np.int16)
    sec = np.zeros(n, np.int16)
    amb = np.zeros(n, np.int16)
    dims = np.array(rows.shape, np.int64)
    q = np.empty(3)
    d = np.empty(3)
    cell = np.empty(3, np.int64)
    step = np.empty(3, np.int64)
    tmax = np.empty(3)
    tdelta = np.empty(3)
    for r in range(n):
        t_in, t_out = 0.0, np.inf
        for a in range(3):
            q[a] = (np.float64(origin[a]) - grid_origin[a]) / voxel_size
            d[a] = np.float64(dirs[r, a])
            # occupied cells are 1..dims-2: clip the ray to that slab
            if d[a] == 0.0:
                if q[a] < 1.0 or q[a] > dims[a] - 1.0:
                    t_in = np.inf
                continue
            ta = (1.0 - q[a]) / d[a]
            tb = (dims[a] - 1.0 - q[a]) / d[a]
            if ta > tb:
                ta, tb = tb, ta
            t_in = max(t_in, ta)
            t_out = min(t_out, tb)
        if not t_in <= t_out:
            continue
        for a in range(3):
            p = q[a] + t_in * d[a]
            cell[a] = min(max(int(np.floor(p)), 1), dims[a] - 2)
            if d[a] > 0:
                step[a] = 1
                tmax[a] = (cell[a] + 1 - q[a]) / d[a]
                tdelta[a] = 1.0 / d[a]
            elif d[a] < 0:
                step[a] = -1
                tmax[a] = (cell[a] - q[a]) / d[a]
                tdelta[a] = -1.0 / d[a]
            else:
                step[a] = 0
                tmax[a] = np.inf
                tdelta[a] = np.inf
        first = -1
        other = 0
        target = 0  # the lowest person that can be ``other``: stop once it is found
        while True:
            row = rows[cell[0], cell[1], cell[2]]
            if row >= 0 and faces[row] != 0:
                t = _cell_hit(q, d, cell, faces[row], inset)
                if t < np.inf:
                    if first < 0:
                        first = row
                        if not crossing:
                            break
                        target = persons[0] if persons[0] != labels[row] else (
                            persons[1] if persons.shape[0] > 1 else -1)
                    lab = labels[row]
                    if lab != 0 and lab != labels[first] and (other == 0 or lab < other):
                        other = lab
                        if other == target:
                            break
            a = 0
            if tmax[1] < tmax[a]:
                a = 1
            if tmax[2] < tmax[a]:
                a = 2
            cell[a] += step[a]
            if cell[a] < 1 or cell[a] > dims[a] - 2:
                break
            tmax[a] += tdelta[a]
        if first >= 0:
            prim[r] = labels[first]
            sec[r] = secondary[first]
            amb[r] = other
    return prim, sec, amb


@numba.njit(**_JIT)
def scatter_hits(crops: np.ndarray, px: np.ndarray, prim: np.ndarray, sec: np.ndarray,
                 amb: np.ndarray, ambiguous: np.ndarray, persons: np.ndarray) -> None:
    """Set crops [P,h,w] uint8 at the cast pixels px [K,2] (x, y) to 1 for the persons
    of their hit labels ``prim``/``sec`` [K], and ambiguous [h,w] to ``amb`` [K]."""
    for r in range(px.shape[0]):
        x, y = px[r, 0], px[r, 1]
        ambiguous[y, x] = amb[r]
        for k in range(persons.shape[0]):
            if prim[r] == persons[k] or sec[r] == persons[k]:
                crops[k, y, x] = 1


@numba.njit(**_JIT)
def single_owner(crops: np.ndarray) -> np.ndarray:
    """bool [P,h,w]: the pixels of crops [P,h,w] uint8 that exactly one person holds."""
    P, h, w = crops.shape
    out = np.zeros((P, h, w), np.bool_)
    for y in range(h):
        for x in range(w):
            count = 0
            for k in range(P):
                count += crops[k, y, x]
            if count == 1:
                for k in range(P):
                    out[k, y, x] = crops[k, y, x] != 0
    return out


@numba.njit(**_JIT)
def colour_hist(rgb: np.ndarray, mask: np.ndarray, bins: int, hist: np.ndarray) -> None:
    """Add to hist [bins^3] float64 one count per pixel of rgb [h,w,3] uint8 where
    mask [h,w] is set, in its colour bin ((r*bins + g)*bins + b, channels quantised by
    ``c * bins >> 8``; ``Visible._codes``)."""
    for y in range(mask.shape[0]):
        for x in range(mask.shape[1]):
            if mask[y, x]:
                r = (np.int64(rgb[y, x, 0]) * bins) >> 8
                g = (np.int64(rgb[y, x, 1]) * bins) >> 8
                b = (np.int64(rgb[y, x, 2]) * bins) >> 8
                hist[(r * bins + g) * bins + b] += 1.0


@numba.njit(**_JIT)
def sure_mask(single: np.ndarray, ambiguous: np.ndarray, dist: np.ndarray, present: np.ndarray,
              k: int, band: float) -> np.ndarray:
    """bool [h,w]: pixels person k holds alone (single [P,h,w]), whose rays cross nobody
    behind (ambiguous [h,w] == 0) and farther than ``band`` from every other present
    person's own pixels (dist [P,h,w] float32, present [P] bool)."""
    h, w = ambiguous.shape
    out = np.zeros((h, w), np.bool_)
    for y in range(h):
        for x in range(w):
            if not single[k, y, x] or ambiguous[y, x] != 0:
                continue
            ok = True
            for j in range(present.shape[0]):
                if j != k and present[j] and not dist[j, y, x] > band:
                    ok = False
                    break
            out[y, x] = ok
    return out
