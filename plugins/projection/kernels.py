"""Compiled kernels of the ``visible`` projection (``kernels: numba``).

Each kernel computes what a vectorised numpy / Open3D step of ``visible.py`` computes, on
the same inputs, without its per-call overhead, and releases the GIL so that views can run
on two threads:

- ``person_boxes``: each person's projected pixel box in one view (``_person_boxes``).
- ``voxel_grid``: the occupied voxels on a padded index grid, with each voxel's exposed
  faces as six bits (the faces ``surface_mesh`` turns into triangles).
- ``cast_rays_grid``: per ray, the voxel its ray meets first and the lowest other person
  whose voxels it crosses, by a 3D DDA through that grid testing each occupied cell's
  inset faces (Open3D's ``cast_rays`` + ``list_intersections`` on the face mesh; the test
  compares the two). An inset face lies inside its own cell, so the first cell along the
  ray with a hit holds the first hit.
- ``colour_hist``: colour histograms of masked pixels (``np.bincount(_codes(...))``).
- ``graph_arrays``, ``apply_cut_nodes``: the refinement's graph cut (``_refine``'s grid
  graph less the nodes and edges its max flow never reads) and writing its result.
- ``*_rows``, ``crossed_count_box``, ``refine_band_win``: a view crop's wholesale labels
  and the silhouette pixels off the boxes (with ``scatter_hits``' unlabelled cast pixels,
  the missed pixels), sole holders, sure-pixel histograms, refinement band and crossed
  labels (the numpy steps of ``_masks_reference`` / ``_refine_all`` / ``_refine``; the
  tests compare them with those steps bit for bit), row by row over the boxes and
  windows where their pixels lie.
- ``pixel_directions``: the undistorted ray directions of ``Visible._directions``.
- ``view_crop``: a view's person boxes, crop and row labels in one call; ``fill_sources``,
  ``fill_apply``: ``Visible._fill`` around cv2's distance transforms.
- ``chamfer_windows``: ``Visible._distances``' windowed 3x3 chamfer distances in exact
  integers (the same comparisons with an integer band up to ``CHAMFER_EXACT_BAND`` as
  cv2's float32 ones).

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


@numba.njit(**_JIT, error_model="numpy")  # a division by z = 0 gives inf, no raise
def person_boxes(centers: np.ndarray, labels: np.ndarray, secondary: np.ndarray,
                 persons: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                 dist: np.ndarray, width: int, height: int, pad: int) -> np.ndarray:
    """int64 [P,4] (x0, y0, x1, y1) pixel box (exclusive end, clipped) of each person's
    voxel centres [M,3] (metres) in one camera, grown by ``pad`` pixels; a person with no
    voxel in the image gets x1 = -1. ``labels``/``secondary`` [M] int16 (secondary all 0
    when there is none), ``persons`` [P] int64. Same formula as ``camera_pixels``."""
    P = persons.shape[0]
    M = centers.shape[0]
    distorted = False
    for i in range(5):
        if dist[i] != 0.0:
            distorted = True
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    # pass 1, per voxel without branches on the data (so it vectorises): its pixel, or
    # NaN when behind the camera or off the image (then no comparison below holds)
    uu = np.empty(M)
    vv = np.empty(M)
    r00, r01, r02, r10, r11, r12 = R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22, t0, t1, t2 = R[2, 0], R[2, 1], R[2, 2], t[0], t[1], t[2]
    f0, s01, e0, f1, e1 = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    for m in range(M):
        c0, c1, c2 = centers[m, 0], centers[m, 1], centers[m, 2]
        pc0 = c0 * r00 + c1 * r01 + c2 * r02 + t0
        pc1 = c0 * r10 + c1 * r11 + c2 * r12 + t1
        z = c0 * r20 + c1 * r21 + c2 * r22 + t2
        uu[m] = pc0 / z
        vv[m] = pc1 / z
        ok = z > 1e-9
        uu[m] = uu[m] if ok else np.nan
    if distorted:
        for m in range(M):
            x, y = uu[m], vv[m]
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            uu[m] = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            vv[m] = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    for m in range(M):
        x, y = uu[m], vv[m]
        u = f0 * x + s01 * y + e0
        v = f1 * y + e1
        ok = (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
        uu[m] = u if ok else np.nan
        vv[m] = v if ok else np.nan
    # pass 2, per person: the extremes of its voxels' pixels (NaN never wins a comparison)
    lo = np.full((P, 2), np.inf)
    hi = np.full((P, 2), -np.inf)
    for k in range(P):
        pk = persons[k]
        a0, a1, b0, b1 = np.inf, np.inf, -np.inf, -np.inf
        for m in range(M):
            if labels[m] == pk or secondary[m] == pk:
                u, v = uu[m], vv[m]
                a0 = u if u < a0 else a0
                a1 = v if v < a1 else a1
                b0 = u if u > b0 else b0
                b1 = v if v > b1 else b1
        lo[k, 0], lo[k, 1], hi[k, 0], hi[k, 1] = a0, a1, b0, b1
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
def _face_t(plane: float, qa: float, da: float, qb: float, db: float, qc: float, dc: float,
            cb: int, cc: int, best: float) -> float:
    """Ray parameter where q + t d meets the axis-aligned square face at ``plane`` spanning
    cells cb..cb+1 and cc..cc+1 of the other two axes, if >= 0 and below ``best``; else
    ``best``."""
    t = (plane - qa) / da
    if t < 0.0 or t >= best:
        return best
    hb = qb + t * db
    hc = qc + t * dc
    if cb <= hb <= cb + 1 and cc <= hc <= cc + 1:
        return t
    return best


@numba.njit(**_JIT)
def _cell_hit(qx: float, qy: float, qz: float, dx: float, dy: float, dz: float,
              i: int, j: int, k: int, f: int, inset: float) -> float:
    """Smallest ray parameter t >= 0 at which the ray q + t d (grid units) meets one of
    the exposed inset faces (bits ``f``, ``voxel_grid``) of cell (i, j, k); inf = none."""
    best = np.inf
    if dx != 0.0:
        if f & 2:
            best = _face_t(i + 1.0 - inset, qx, dx, qy, dy, qz, dz, j, k, best)
        if f & 1:
            best = _face_t(i + inset, qx, dx, qy, dy, qz, dz, j, k, best)
    if dy != 0.0:
        if f & 8:
            best = _face_t(j + 1.0 - inset, qy, dy, qz, dz, qx, dx, k, i, best)
        if f & 4:
            best = _face_t(j + inset, qy, dy, qz, dz, qx, dx, k, i, best)
    if dz != 0.0:
        if f & 32:
            best = _face_t(k + 1.0 - inset, qz, dz, qx, dx, qy, dy, i, j, best)
        if f & 16:
            best = _face_t(k + inset, qz, dz, qx, dx, qy, dy, i, j, best)
    return best


@numba.njit(**_JIT)
def _slab(q: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """(t_in, t_out) of the ray q + t d, t >= 0, inside the box lo..hi [3] (grid units);
    t_in > t_out = missed."""
    t_in, t_out = 0.0, np.inf
    for a in range(3):
        if d[a] == 0.0:
            if q[a] < lo[a] or q[a] > hi[a]:
                return np.inf, -np.inf
            continue
        ta = (lo[a] - q[a]) / d[a]
        tb = (hi[a] - q[a]) / d[a]
        if ta > tb:
            ta, tb = tb, ta
        t_in = max(t_in, ta)
        t_out = min(t_out, tb)
    return t_in, t_out


@numba.njit(**_JIT)
def label_boxes(local: np.ndarray, labels: np.ndarray, persons: np.ndarray) -> np.ndarray:
    """float64 [P,6]: (lo xyz, hi xyz) of each person's voxels (primary label) on the
    padded grid of ``voxel_grid``, in grid units (hi exclusive); lo > hi = none."""
    out = np.empty((persons.shape[0], 6))
    out[:, :3] = np.inf
    out[:, 3:] = -np.inf
    for m in range(local.shape[0]):
        for p in range(persons.shape[0]):
            if labels[m] == persons[p]:
                for a in range(3):
                    out[p, a] = min(out[p, a], local[m, a] + 1.0)
                    out[p, 3 + a] = max(out[p, 3 + a], local[m, a] + 2.0)
    return out


@numba.njit(**_JIT)
def cast_rays_grid(origin: np.ndarray, dirs: np.ndarray, grid_origin: np.ndarray,
                   voxel_size: float, rows: np.ndarray, fgrid: np.ndarray,
                   labels: np.ndarray, secondary: np.ndarray, persons: np.ndarray,
                   boxes: np.ndarray, inset: float, crossing: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast rays from ``origin`` [3] (metres) along unit ``dirs`` [K,3] into the inset
    exposed faces of the voxels of ``voxel_grid`` (``grid_origin`` [3]: world position of
    the padded grid's corner; ``rows``: its rows grid; ``boxes``: ``label_boxes``).

    The exposed-face bits come from fgrid [X+2,Y+2,Z+2] uint8 (``face_grid``: the bits of
    ``voxel_grid``'s faces at each voxel's cell, 0 elsewhere), one byte per cell visited
    (a grid a quarter the size of ``rows``, which is read only at the cells with faces).

    Returns int16 [K] each: the primary and secondary label of the first voxel hit (0 =
    miss), and with ``crossing`` the lowest person other than that primary label whose
    voxels' faces the ray meets anywhere (0 = none; ``_crossing``), else zeros. Past the
    first hit only the other persons' boxes are walked.
    """
    n = dirs.shape[0]
    prim = np.zeros(n, np.int16)
    sec = np.zeros(n, np.int16)
    amb = np.zeros(n, np.int16)
    nx, ny, nz = rows.shape
    fflat = fgrid.ravel()
    rflat = rows.ravel()
    q = np.empty(3)
    d = np.empty(3)
    for a in range(3):
        q[a] = (np.float64(origin[a]) - grid_origin[a]) / voxel_size
    qx, qy, qz = q[0], q[1], q[2]
    # occupied cells are 1..n-2 on each axis
    glo = np.ones(3)
    ghi = np.array([nx - 1.0, ny - 1.0, nz - 1.0])
    for r in range(n):
        for a in range(3):
            d[a] = np.float64(dirs[r, a])
        dx, dy, dz = d[0], d[1], d[2]
        t_in, t_out = _slab(q, d, glo, ghi)
        if not t_in <= t_out:
            continue
        first = -1
        other = 0
        target = -1
        t_stop = t_out
        while True:  # one DDA walk from t_in to t_stop
            # start cell and Amanatides-Woo steps at t_in
            i = min(max(int(np.floor(qx + t_in * dx)), 1), nx - 2)
            j = min(max(int(np.floor(qy + t_in * dy)), 1), ny - 2)
            k = min(max(int(np.floor(qz + t_in * dz)), 1), nz - 2)
            si = 1 if dx > 0 else (-1 if dx < 0 else 0)
            sj = 1 if dy > 0 else (-1 if dy < 0 else 0)
            sk = 1 if dz > 0 else (-1 if dz < 0 else 0)
            tx = (i + (si > 0) - qx) / dx if si != 0 else np.inf
            ty = (j + (sj > 0) - qy) / dy if sj != 0 else np.inf
            tz = (k + (sk > 0) - qz) / dz if sk != 0 else np.inf
            ddx = abs(1.0 / dx) if si != 0 else np.inf
            ddy = abs(1.0 / dy) if sj != 0 else np.inf
            ddz = abs(1.0 / dz) if sk != 0 else np.inf
            restart = False
            flat = (i * ny + j) * nz + k  # of (i, j, k) in the flat grids
            fsi, fsj, fsk = si * ny * nz, sj * nz, sk
            while True:
                fb = fflat[flat]
                if fb != 0:
                    row = rflat[flat]
                    t = _cell_hit(qx, qy, qz, dx, dy, dz, i, j, k, fb, inset)
                    if t < np.inf:
                        if first < 0:
                            first = row
                            if not crossing:
                                break
                            target = persons[0] if persons[0] != labels[row] else (
                                persons[1] if persons.shape[0] > 1 else -1)
                            # from here on only the other persons' boxes matter
                            t_in, t_stop = np.inf, -np.inf
                            for p in range(persons.shape[0]):
                                if persons[p] == labels[row]:
                                    continue
                                a_in, a_out = _slab(q, d, boxes[p, :3], boxes[p, 3:])
                                if a_in <= a_out and a_out > t:
                                    t_in = min(t_in, max(a_in, t))
                                    t_stop = max(t_stop, a_out)
                            if not t_in <= t_stop:
                                break
                            restart = True
                            break
                        lab = labels[row]
                        if lab != 0 and lab != labels[first] and (other == 0 or lab < other):
                            other = lab
                            if other == target:
                                break  # the lowest possible
                # next cell: across the nearest cell wall
                if tx <= ty and tx <= tz:
                    if tx > t_stop:
                        break
                    i += si
                    if i < 1 or i > nx - 2:
                        break
                    flat += fsi
                    tx += ddx
                elif ty <= tz:
                    if ty > t_stop:
                        break
                    j += sj
                    if j < 1 or j > ny - 2:
                        break
                    flat += fsj
                    ty += ddy
                else:
                    if tz > t_stop:
                        break
                    k += sk
                    if k < 1 or k > nz - 2:
                        break
                    flat += fsk
                    tz += ddz
            if not restart:
                break
        if first >= 0:
            prim[r] = labels[first]
            sec[r] = secondary[first]
            amb[r] = other
    return prim, sec, amb


@numba.njit(**_JIT)
def face_grid(local: np.ndarray, faces: np.ndarray, shape: tuple) -> np.ndarray:
    """uint8 grid of ``voxel_grid``'s rows' shape: faces[m] at the cell of voxel m
    (local [M,3], as for ``voxel_grid``), 0 elsewhere."""
    out = np.zeros(shape, np.uint8)
    for m in range(local.shape[0]):
        out[local[m, 0] + 1, local[m, 1] + 1, local[m, 2] + 1] = faces[m]
    return out


@numba.njit(**_JIT)
def scatter_hits(crops: np.ndarray, px: np.ndarray, prim: np.ndarray, sec: np.ndarray,
                 amb: np.ndarray, ambiguous: np.ndarray, persons: np.ndarray) -> np.ndarray:
    """Set crops [P,h,w] uint8 at the cast pixels px [K,2] (x, y) to 1 for the persons
    of their hit labels ``prim``/``sec`` [K], and ambiguous [h,w] to ``amb`` [K].

    Returns the rows of px [K',2] that no person took (their rays missed): with the
    silhouette pixels in no box (``crop_labels_rows``), the missed pixels of the crop
    (a cast pixel is held by nobody before: ``crop_labels_rows`` labels only pixels of
    one box)."""
    miss = np.empty(px.shape[0], np.bool_)
    nm = 0
    for r in range(px.shape[0]):
        x, y = px[r, 0], px[r, 1]
        ambiguous[y, x] = amb[r]
        taken = False
        for k in range(persons.shape[0]):
            if prim[r] == persons[k] or sec[r] == persons[k]:
                crops[k, y, x] = 1
                taken = True
        miss[r] = not taken
        nm += not taken
    out = np.empty((nm, 2), np.int64)
    i = 0
    for r in range(px.shape[0]):
        if miss[r]:
            out[i, 0], out[i, 1] = px[r, 0], px[r, 1]
            i += 1
    return out


@numba.njit(**_JIT, inline="always")
def colour_bin(rgb: np.ndarray, y: int, x: int, bins: int) -> int:
    """The colour bin of pixel (y, x) of rgb [h,w,3] uint8: (r*bins + g)*bins + b, each
    channel quantised by ``c * bins >> 8`` (``Visible._codes``)."""
    r = (np.int64(rgb[y, x, 0]) * bins) >> 8
    g = (np.int64(rgb[y, x, 1]) * bins) >> 8
    b = (np.int64(rgb[y, x, 2]) * bins) >> 8
    return (r * bins + g) * bins + b


@numba.njit(**_JIT)
def colour_hist(rgb: np.ndarray, mask: np.ndarray, bins: int, hist: np.ndarray) -> None:
    """Add to hist [bins^3] float64 one count per pixel of rgb [h,w,3] uint8 where
    mask [h,w] is set, in its colour bin ((r*bins + g)*bins + b, channels quantised by
    ``c * bins >> 8``; ``Visible._codes``)."""
    for y in range(mask.shape[0]):
        for x in range(mask.shape[1]):
            if mask[y, x]:
                hist[colour_bin(rgb, y, x, bins)] += 1.0


@numba.njit(**_JIT)
def graph_arrays(rgb: np.ndarray, band: np.ndarray, ma: np.ndarray, mb: np.ndarray,
                 r0: int, r1: int, c0: int, c1: int, nll_a: np.ndarray, nll_b: np.ndarray,
                 bins: int, colour_weight: float, prior_weight: float, big: float,
                 prune: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                       np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                       np.ndarray, int]:
    """The nodes and terms of ``Visible._refine``'s graph on the sub-crop rows r0:r1,
    columns c0:c1 of one view crop (band, ma, mb [h,w] bool; rgb [r1-r0,c1-c0,3] uint8
    the sub-crop's colours; nll_a/b [bins^3] float64), without the nodes and edges its
    max flow never reads.

    ``_refine``'s grid graph has a node per sub-crop pixel and an edge from each pixel to
    its right and lower neighbour, weighted by ``keep`` (the pixels of the two people) at
    the tail; a pixel off ``keep`` has no terminal cost. Boykov-Kolmogorov (the maxflow
    library) visits only nodes with a terminal capacity or reached through an arc with
    residual capacity, so it never reads:

    - an edge from a pixel off ``keep`` (no capacity either way), nor a node off ``keep``
      that heads no edge from a ``keep`` pixel (isolated);
    - with ``prune``, a *deep* fixed pixel: one outside the band, of one person, all of
      whose graph neighbours are fixed to the same side. A fixed pixel's terminal
      capacity (``big`` minus a cost) exceeds the net flow its four edges can carry
      (``prune`` is the caller's check of that), so it hangs on its terminal with
      distance 1 from the start and is never orphaned. Processing a deep pixel then
      finds no free neighbour, no other tree and no shorter path, and no node ever
      takes it as parent: it and its edges only advance the library's time stamp
      counter, whose order relations stay the same, so they are inert.

    What is kept keeps the grid's relative order (nodes in C order; the right edges,
    then the lower ones, each by tail in C order), so the library's trees grow, and its
    float sums round, as on the full grid: the same cut.

    Returns, node ids 0..n-1 being the kept pixels in C order:
        tails, heads [E] int64 and diff2 [E] float32 (squared colour difference along the
        edge, in float32 as ``_refine``'s einsum): the right edges, then the lower ones;
        tnodes [K] int64, cost_a, cost_b [K] float64: the kept ``keep`` nodes and their
        terminal costs (``big`` outside the band, against the pixel's own person);
        vals0, vals1 [V] float32: the squared differences to the right / lower neighbour
        at every ``keep`` pixel, in C order (0 on the sub-crop's last column / row),
        whose means set the contrast; bnodes [B] int64: the band pixels' nodes, in C
        order; and n.
    """
    h, w = r1 - r0, c1 - c0
    # per pixel: 0 off keep, 1 in the band, 2 fixed to b (source side), 3 fixed to a
    cls = np.zeros((h, w), np.uint8)
    V = 0
    B = 0
    for y in range(h):
        bs, sa, sb = band[r0 + y, c0:c1], ma[r0 + y, c0:c1], mb[r0 + y, c0:c1]
        cr = cls[y]
        for x in range(w):
            c = 1 if bs[x] else (2 if sb[x] else (3 if sa[x] else 0))
            cr[x] = c
            V += c != 0
            B += c == 1
    nid = np.full((h, w), -1, np.int64)
    n = 0
    K = 0
    E0 = 0
    E1 = 0
    for y in range(h):
        for x in range(w):
            c = cls[y, x]
            if c == 0:
                # a node only when it heads an edge of a kept tail (a deep tail's
                # neighbours are all fixed)
                if (x > 0 and cls[y, x - 1] != 0) or (y > 0 and cls[y - 1, x] != 0):
                    nid[y, x] = n
                    n += 1
                continue
            if c >= 2 and prune:
                deep = ((x + 1 >= w or cls[y, x + 1] == c)
                        and (y + 1 >= h or cls[y + 1, x] == c)
                        and (x == 0 or cls[y, x - 1] == c or cls[y, x - 1] == 0)
                        and (y == 0 or cls[y - 1, x] == c or cls[y - 1, x] == 0))
                if deep:
                    continue
            nid[y, x] = n
            n += 1
            K += 1
    # edges from kept tails to kept heads (a deep head's kept tails are fixed alike)
    for y in range(h):
        for x in range(w):
            if cls[y, x] != 0 and nid[y, x] >= 0:
                E0 += x + 1 < w and nid[y, x + 1] >= 0
                E1 += y + 1 < h and nid[y + 1, x] >= 0
    tails = np.empty(E0 + E1, np.int64)
    heads = np.empty(E0 + E1, np.int64)
    diff2 = np.empty(E0 + E1, np.float32)
    tnodes = np.empty(K, np.int64)
    cost_a = np.empty(K)
    cost_b = np.empty(K)
    vals0 = np.empty(V, np.float32)
    vals1 = np.empty(V, np.float32)
    bnodes = np.empty(B, np.int64)
    e0, e1, k, v, b = 0, E0, 0, 0, 0
    for y in range(h):
        yy = r0 + y
        for x in range(w):
            c = cls[y, x]
            if c == 0:
                continue
            xx = c0 + x
            # squared colour difference to the right and lower neighbour (float32)
            s0 = np.float32(0.0)
            s1 = np.float32(0.0)
            if x + 1 < w:
                for ch in range(3):
                    dv = np.float32(rgb[y, x + 1, ch]) - np.float32(rgb[y, x, ch])
                    s0 += dv * dv
            if y + 1 < h:
                for ch in range(3):
                    dv = np.float32(rgb[y + 1, x, ch]) - np.float32(rgb[y, x, ch])
                    s1 += dv * dv
            vals0[v] = s0
            vals1[v] = s1
            v += 1
            me = nid[y, x]
            if me < 0:  # deep
                continue
            if x + 1 < w and nid[y, x + 1] >= 0:
                tails[e0], heads[e0], diff2[e0] = me, nid[y, x + 1], s0
                e0 += 1
            if y + 1 < h and nid[y + 1, x] >= 0:
                tails[e1], heads[e1], diff2[e1] = me, nid[y + 1, x], s1
                e1 += 1
            sa, sb = ma[yy, xx], mb[yy, xx]
            qr = (np.int64(rgb[y, x, 0]) * bins) >> 8
            qg = (np.int64(rgb[y, x, 1]) * bins) >> 8
            qb = (np.int64(rgb[y, x, 2]) * bins) >> 8
            code = (qr * bins + qg) * bins + qb
            ca = colour_weight * nll_a[code] + prior_weight * (1.0 if sb else 0.0)
            cb = colour_weight * nll_b[code] + prior_weight * (1.0 if sa else 0.0)
            if c == 2:  # outside the band the label is fixed
                ca = big
            if c == 3:
                cb = big
            tnodes[k] = me
            cost_a[k] = ca
            cost_b[k] = cb
            k += 1
            if c == 1:
                bnodes[b] = me
                b += 1
    return tails, heads, diff2, tnodes, cost_a, cost_b, vals0, vals1, bnodes, n


@numba.njit(**_JIT)
def apply_cut_nodes(crop_a: np.ndarray, crop_b: np.ndarray, band: np.ndarray,
                    sink: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> None:
    """Write the cut into crops a, b [h,w] uint8: the band pixels (band [h,w] bool) of
    rows r0:r1, columns c0:c1, in C order, take sink [B] bool (``graph_arrays``' band
    nodes on the sink side) and become a's where it is set, b's elsewhere."""
    i = 0
    for y in range(r0, r1):
        for x in range(c0, c1):
            if band[y, x]:
                to_a = sink[i]
                crop_a[y, x] = 1 if to_a else 0
                crop_b[y, x] = 0 if to_a else 1
                i += 1


@numba.njit(**_JIT)
def disc_window(px: np.ndarray, ok: np.ndarray, mine: np.ndarray, y0: int, x0: int, h: int,
                w: int, disc: np.ndarray, sil: np.ndarray, clip: bool) -> np.ndarray:
    """bool [h,w]: the window at (y0, x0) of one person's amodal mask in one view
    (``amodal.project_person_masks``: ``cv2.dilate`` of the voxel pixels by ``disc``,
    clipped to the silhouette) by stamping the disc at each of the person's voxel pixels
    that can reach the window: each element row that is a run of ones adds its run's two
    ends to a per-row difference array (the discs overlap a lot: two writes instead of
    the run's cells), summed along the row once at the end.

    Args:
        px: [M,2] int64 (x, y) pixels of the voxels (rounded projections; ``view_pixels``).
        ok: [M] bool, the voxels in the image (the others are skipped).
        mine: [K] int64 rows of the person's voxels (primary or secondary label).
        disc: [2r+1,2r+1] uint8 structuring element (centre anchor).
        sil: [h,w] bool silhouette window (read only with ``clip``).
    Integer arithmetic only: the same pixels as the dilation (the element is flipped, as
    ``dilate`` reads it, so no symmetry is assumed).
    """
    r = disc.shape[0] // 2
    n = 2 * r + 1
    out = np.zeros((h, w), np.bool_)
    # each element row's ones as one run [lo, hi] (an ellipse's rows are runs; a row that
    # is not, or is empty, is marked lo = n and stamped cell by cell)
    lo = np.full(n, n, np.int64)
    hi = np.full(n, -1, np.int64)
    for oy in range(n):
        first, last, ones = n, -1, 0
        for ox in range(n):
            if disc[oy, ox] != 0:
                first, last = min(first, ox), ox
                ones += 1
        if ones > 0 and ones == last - first + 1:
            lo[oy], hi[oy] = first, last
    # runs[qy * (w + 1) + qx]: runs starting at qx minus runs ending before qx, in output
    # row qy (flat: one index computation per write)
    runs = np.zeros(h * (w + 1), np.int32)
    for i in range(mine.shape[0]):
        m = mine[i]
        if not ok[m]:
            continue
        x, y = px[m, 0], px[m, 1]
        if x < x0 - r or x >= x0 + w + r or y < y0 - r or y >= y0 + h + r:
            continue
        # dst(q) = max over element offsets o of src(q + o - r): q = p - o + r; the element
        # rows whose output row qy = y - oy + r - y0 lies in the window
        for oy in range(max(y + r - y0 - h + 1, 0), min(y + r - y0, n - 1) + 1):
            qy = y - oy + r - y0
            if lo[oy] < n:  # the run: q from p - hi + r to p - lo + r
                qa = max(x - hi[oy] + r - x0, 0)
                qb = min(x - lo[oy] + r - x0, w - 1)
                if qa <= qb:
                    base = qy * (w + 1)
                    runs[base + qa] += 1
                    runs[base + qb + 1] -= 1
                continue
            for ox in range(n):
                if disc[oy, ox] == 0:
                    continue
                qx = x - ox + r - x0
                if 0 <= qx < w:
                    out[qy, qx] = True
    for yy in range(h):
        row, rr = out[yy], runs[yy * (w + 1):(yy + 1) * (w + 1)]
        cover = 0  # runs covering xx
        for xx in range(w):
            cover += rr[xx]
            on = row[xx] or cover > 0
            row[xx] = on and sil[yy, xx] if clip else on
    return out


@numba.njit(**_JIT)
def view_pixels(uv: np.ndarray, depth: np.ndarray, width: int, height: int
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """For projections uv [M,2] (NaN behind the camera) with depths [M]: the rounded
    pixels px [M,2] int64 (``np.rint``; 0 off the image), ok [M] bool
    (``Camera.in_image``) and the smallest depth of an in-image point (inf: none).
    Comparisons and round-half-even only: the same values as the numpy steps."""
    n = uv.shape[0]
    px = np.zeros((n, 2), np.int64)
    ok = np.zeros(n, np.bool_)
    near = np.inf
    for m in range(n):
        u, v = uv[m, 0], uv[m, 1]
        if u >= -0.5 and u < width - 0.5 and v >= -0.5 and v < height - 0.5:
            ok[m] = True
            px[m, 0] = np.int64(np.rint(u))
            px[m, 1] = np.int64(np.rint(v))
            if depth[m] < near:
                near = depth[m]
    return px, ok, near


@numba.njit(**_JIT)
def rotated_view_pixels(rot: np.ndarray, t: np.ndarray, K: np.ndarray, dist: np.ndarray,
                        width: int, height: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``framework.geometry.camera_pixels(rot + t, K, dist)`` with ``Camera.in_image``,
    rint and the nearest in-image depth, in one pass: ``rot`` [M,3] the rotated points
    ``points @ R.T`` (numpy's product, as in ``Camera.to_camera``), ``t`` [3] the
    translation (metres), added here point by point (numpy's broadcast ``+ t`` has an
    inner loop of 3 that cost more than the matrix product) -> rounded pixels px [M,2]
    int64 (0 off the image), ok [M] bool (in the image, in front of the camera) and the
    smallest depth of an in-image point (inf: none).

    The same float64 operations in the same order as ``to_camera``'s ``+ t`` and
    ``camera_pixels``' numpy expressions (elementwise IEEE arithmetic, no fastmath, so no
    fused multiply-adds): the same bits, without their dozen [M] temporaries. Points with
    z <= 1e-9 are the reference's NaN pixels (never in the image)."""
    n = rot.shape[0]
    px = np.zeros((n, 2), np.int64)
    ok = np.zeros(n, np.bool_)
    near = np.inf
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    distorted = k1 != 0.0 or k2 != 0.0 or p1 != 0.0 or p2 != 0.0 or k3 != 0.0
    for m in range(n):
        z = rot[m, 2] + t[2]
        if not z > 1e-9:
            continue
        x = (rot[m, 0] + t[0]) / z
        y = (rot[m, 1] + t[1]) / z
        if distorted:
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x, y = xd, yd
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        if u >= -0.5 and u < width - 0.5 and v >= -0.5 and v < height - 0.5:
            ok[m] = True
            px[m, 0] = np.int64(np.rint(u))
            px[m, 1] = np.int64(np.rint(v))
            if z < near:
                near = z
    return px, ok, near


# Row kernels: per-pixel steps of a view crop computed row by row on row slices whose
# loops start at 0 (so LLVM drops numba's negative-index wraparound and vectorises the
# byte loops) and only over the boxes where their pixels can lie.


@numba.njit(**_JIT)
def crop_labels_rows(inside: np.ndarray, silhouettes: bool, boxes: np.ndarray,
                     persons: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The wholesale labels of one view crop and the pixels to cast.

    Args:
        inside: [h,w] bool silhouette crop (ignored without ``silhouettes``).
        boxes: [P,4] int64 each person's box in crop coordinates (x0, y0, x1, y1), x1 < 0
            for a person not in view.
        persons: [P] int64.

    Returns crops [P,h,w] uint8 (1 = the pixel lies in that person's box only, inside the
    silhouette; none without silhouettes), px [K,2] int64 (x, y) of the silhouette
    pixels in two or more boxes (without silhouettes: of every box pixel), row-major,
    and free [F,2] int64 (x, y) of the silhouette pixels in no box (none without
    silhouettes), row-major: with the cast pixels no ray labels (``scatter_hits``), the
    pixels the fill looks at.

    Row by row: a one-row count of the boxes over the row, each box's row of its plane
    set where the count is 1 (inside the silhouette), the pixels counted twice or more
    collected from the span where two boxes meet, and the silhouette pixels off the
    boxes collected outside the boxes' span (and inside it where the count is 0).
    """
    h, w = inside.shape
    P = persons.shape[0]
    crops = np.zeros((P, h, w), np.uint8)
    # at most: pixels in two boxes (with silhouettes; every box pixel without)
    bound = 0
    for k in range(P):
        if boxes[k, 2] < 0:
            continue
        if not silhouettes:
            bound += (boxes[k, 2] - boxes[k, 0]) * (boxes[k, 3] - boxes[k, 1])
            continue
        for j in range(k + 1, P):
            if boxes[j, 2] < 0:
                continue
            bw = min(boxes[k, 2], boxes[j, 2]) - max(boxes[k, 0], boxes[j, 0])
            bh = min(boxes[k, 3], boxes[j, 3]) - max(boxes[k, 1], boxes[j, 1])
            if bw > 0 and bh > 0:
                bound += bw * bh
    px = np.empty((bound, 2), np.int64)
    cover = np.zeros(w, np.int32)
    r = 0
    free = np.empty((16, 2), np.int64)  # grown by doubling: usually few pixels
    nf = 0
    for y in range(h):
        lo, hi, nk = w, 0, 0
        # where two boxes of this row meet: from the lowest pairwise start to the
        # highest pairwise end
        mlo, mhi = w, 0
        for k in range(P):
            if boxes[k, 2] >= 0 and boxes[k, 1] <= y < boxes[k, 3]:
                nk += 1
                lo, hi = min(lo, boxes[k, 0]), max(hi, boxes[k, 2])
                for j in range(k + 1, P):
                    if boxes[j, 2] >= 0 and boxes[j, 1] <= y < boxes[j, 3]:
                        a0 = max(boxes[k, 0], boxes[j, 0])
                        a1 = min(boxes[k, 2], boxes[j, 2])
                        if a0 < a1:
                            mlo, mhi = min(mlo, a0), max(mhi, a1)
        # silhouette pixels off the boxes: left of their span [lo, hi), then (below)
        # between boxes apart and right of it; counted first (few have any)
        row_in = inside[y]
        if silhouettes:
            n = 0
            for x in range(min(lo, w)):
                n += row_in[x]
            if n:
                free, nf = _collect_free(row_in, cover, 0, min(lo, w), False, y, free, nf)
        if nk == 0:
            continue
        if not silhouettes:
            for x in range(lo, hi):
                cover[x] = 0
            for k in range(P):
                if boxes[k, 2] >= 0 and boxes[k, 1] <= y < boxes[k, 3]:
                    c = cover[boxes[k, 0]:boxes[k, 2]]
                    for x in range(c.shape[0]):
                        c[x] = 1
            for x in range(lo, hi):
                if cover[x] > 0:
                    px[r, 0] = x
                    px[r, 1] = y
                    r += 1
            continue
        if nk == 1:  # one box: its row is the silhouette's
            for k in range(P):
                if boxes[k, 2] >= 0 and boxes[k, 1] <= y < boxes[k, 3]:
                    x0, x1 = boxes[k, 0], boxes[k, 2]
                    c = crops[k, y, x0:x1]
                    ins = inside[y, x0:x1]
                    for x in range(c.shape[0]):
                        c[x] = ins[x]
            n = 0
            for x in range(hi, w):
                n += row_in[x]
            if n:
                free, nf = _collect_free(row_in, cover, hi, w, False, y, free, nf)
            continue
        cv = cover[lo:hi]
        for x in range(cv.shape[0]):
            cv[x] = 0
        for k in range(P):
            if boxes[k, 2] >= 0 and boxes[k, 1] <= y < boxes[k, 3]:
                c = cover[boxes[k, 0]:boxes[k, 2]]
                for x in range(c.shape[0]):
                    c[x] += 1
        for k in range(P):
            if boxes[k, 2] >= 0 and boxes[k, 1] <= y < boxes[k, 3]:
                x0, x1 = boxes[k, 0], boxes[k, 2]
                c = crops[k, y, x0:x1]
                ins = inside[y, x0:x1]
                cb = cover[x0:x1]
                for x in range(c.shape[0]):
                    c[x] = ins[x] & (cb[x] == 1)
        if mlo < mhi:
            ins = inside[y, mlo:mhi]
            cb = cover[mlo:mhi]
            for x in range(cb.shape[0]):
                if ins[x] and cb[x] > 1:
                    px[r, 0] = mlo + x
                    px[r, 1] = y
                    r += 1
        if not (nk == 2 and mlo < mhi):  # boxes apart in this row: pixels between them
            n = 0
            for x in range(lo, hi):
                n += row_in[x] & (cover[x] == 0)
            if n:
                free, nf = _collect_free(row_in, cover, lo, hi, True, y, free, nf)
        n = 0
        for x in range(hi, w):
            n += row_in[x]
        if n:
            free, nf = _collect_free(row_in, cover, hi, w, False, y, free, nf)
    return crops, px[:r], free[:nf]


@numba.njit(**_JIT)
def _collect_free(ins: np.ndarray, cover: np.ndarray, x0: int, x1: int, uncovered: bool,
                  y: int, free: np.ndarray, nf: int) -> tuple[np.ndarray, int]:
    """Append to free [n,2] (x, y; nf rows used, doubled when full) the pixels x0 <= x <
    x1 of row y set in ins [w] bool (and with ``uncovered``, 0 in cover [w])."""
    for x in range(x0, x1):
        if ins[x] and (not uncovered or cover[x] == 0):
            if nf == free.shape[0]:
                grown = np.empty((2 * nf, 2), np.int64)
                grown[:nf] = free
                free = grown
            free[nf, 0] = x
            free[nf, 1] = y
            nf += 1
    return free, nf


@numba.njit(**_JIT)
def _note_row(boxes: np.ndarray, spans: np.ndarray, k: int, y: int, first: int,
              last: int) -> None:
    """Person k's sole pixels of row y run from column ``first`` to ``last``: grow its
    box [r0, r1, c0, c1] and record the row's span."""
    boxes[k, 0] = min(boxes[k, 0], y)
    boxes[k, 1] = max(boxes[k, 1], y + 1)
    boxes[k, 2] = min(boxes[k, 2], first)
    boxes[k, 3] = max(boxes[k, 3], last + 1)
    spans[k, y, 0] = first
    spans[k, y, 1] = last + 1


@numba.njit(**_JIT)
def owners_rows(crops: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pass over a view crop crops [P,h,w] uint8: single [P,h,w] bool (the pixels
    exactly one person holds), boxes [P,4] int64 (r0, r1, c0, c1; r1 exclusive, r1 = 0
    = no pixel) of each person's own pixels and spans [P,h,2] int64 (c0, c1: the
    columns of each row's own pixels, c1 exclusive; 0, 0 = none). (The distance
    transform's input, 0 at a person's own pixels, is ``~single[k]`` on its window: no
    crop-sized complement is written.) Per row, the holder count, then each person's
    sole pixels and their first and last column."""
    P, h, w = crops.shape
    single = np.empty((P, h, w), np.bool_)
    boxes = np.zeros((P, 4), np.int64)
    boxes[:, 0] = h
    boxes[:, 2] = w
    spans = np.zeros((P, h, 2), np.int64)
    if P == 2:  # two persons (the usual case): each pixel's sole holder in one pass
        for y in range(h):
            ca, cb = crops[0, y], crops[1, y]
            sa, sb = single[0, y], single[1, y]
            fa, la, fb, lb = w, -1, w, -1
            for x in range(w):
                a = ca[x] != 0
                b = cb[x] != 0
                va = a & (not b)
                vb = b & (not a)
                sa[x] = va
                sb[x] = vb
                fa = min(fa, x if va else w)
                la = max(la, x if va else -1)
                fb = min(fb, x if vb else w)
                lb = max(lb, x if vb else -1)
            for k, first, last in ((0, fa, la), (1, fb, lb)):
                if last >= 0:
                    _note_row(boxes, spans, k, y, first, last)
        return single, boxes, spans
    cnt = np.empty(w, np.int32)
    for y in range(h):
        for x in range(w):
            cnt[x] = 0
        for k in range(P):
            c = crops[k, y]
            for x in range(w):
                cnt[x] += c[x] != 0
        for k in range(P):
            c = crops[k, y]
            s = single[k, y]
            first, last = w, -1
            for x in range(w):
                v = (c[x] != 0) & (cnt[x] == 1)
                s[x] = v
                first = min(first, x if v else w)
                last = max(last, x if v else -1)
            if last >= 0:
                _note_row(boxes, spans, k, y, first, last)
    return single, boxes, spans


@numba.njit(**_JIT)
def sure_hists_rows(image: np.ndarray, y0: int, x0: int, single: np.ndarray,
                    ambiguous: np.ndarray, dist: np.ndarray, windows: np.ndarray,
                    present: np.ndarray, boxes: np.ndarray, spans: np.ndarray,
                    band: float, bins: int, hist: np.ndarray) -> None:
    """Add to hist [P,bins^3] the ``colour_hist`` of every present person's sure pixels
    in the crop at (y0, x0) of image [H,W,3] uint8: pixels person k holds alone (single
    [P,h,w]), whose rays cross nobody behind (ambiguous [h,w] == 0) and farther than
    ``band`` from every other present person's own pixels (dist [P,h,w] float32,
    present [P] bool). Counts add exactly in any order.

    Over each present person's own-pixel box only, each row over its own pixels' span
    (boxes [P,4] r0, r1, c0, c1 and spans [P,h,2] c0, c1 of ``owners_rows``: no pixel of
    ``single[k]`` lies outside them; the spans cover about half the boxes), reading
    dist[j] only inside person j's window (windows [P,4] r0, r1, c0, c1, crop
    coordinates: dist is taken as inf outside it, farther than any finite ``band``).
    The sure test of a row
    goes into a one-row buffer, then the sure pixels' bins are counted, by per-channel
    tables of ``colour_bin``'s terms, into int32 counts by column parity (added to hist
    at the end: exact)."""
    P = single.shape[0]
    ok = np.empty(single.shape[2], np.bool_)
    lut = np.empty((3, 256), np.int64)
    for c in range(256):
        q = (np.int64(c) * bins) >> 8
        lut[0, c] = q * bins * bins
        lut[1, c] = q * bins
        lut[2, c] = q
    for k in range(P):
        if not present[k]:
            continue
        r0, r1 = boxes[k, 0], boxes[k, 1]
        if r1 <= r0:
            continue
        hk = hist[k]
        # counts by column parity, added unconditionally (0 or 1): no branch on the sure
        # test and no chain of loads and stores to one cell when neighbours share a bin
        loc = np.zeros((2, hk.shape[0]), np.int32)
        for y in range(r0, r1):
            c0, c1 = spans[k, y, 0], spans[k, y, 1]
            n = c1 - c0
            if n <= 0:
                continue
            okv = ok[:n]
            s = single[k, y, c0:c1]
            a = ambiguous[y, c0:c1]
            for x in range(n):
                okv[x] = s[x] & (a[x] == 0)
            for j in range(P):
                if j == k or not present[j]:
                    continue
                if not (windows[j, 0] <= y < windows[j, 1]):
                    continue
                w0, w1 = max(windows[j, 2], c0), min(windows[j, 3], c1)
                if w0 >= w1:
                    continue
                d = dist[j, y, w0:w1]
                o = ok[w0 - c0:w1 - c0]
                for x in range(w1 - w0):
                    o[x] = o[x] & (d[x] > band)
            row = image[y0 + y]
            xs = x0 + c0
            for x in range(n):
                code = lut[0, row[xs + x, 0]] + lut[1, row[xs + x, 1]] + lut[2, row[xs + x, 2]]
                loc[x & 1, code] += okv[x]
        for b in range(hk.shape[0]):
            hk[b] += loc[0, b] + loc[1, b]


@numba.njit(**_JIT)
def refine_band_win(crop_a: np.ndarray, crop_b: np.ndarray, ma: np.ndarray, mb: np.ndarray,
                    dist_a: np.ndarray, dist_b: np.ndarray, win_a: np.ndarray,
                    win_b: np.ndarray, ambiguous: np.ndarray, a: int, b: int,
                    band_px: float) -> tuple[np.ndarray, int, int, int, int]:
    """The pixels ``Visible._refine`` may relabel between persons a and b: bool [h,w],
    the own pixels of a or b (ma, mb [h,w] bool) that lie near both or whose rays cross
    a or b behind (ambiguous [h,w] int16), and the pixels both crops (crop_a, crop_b
    [h,w] uint8) claim; and its box (r0, r1, c0, c1), r1 exclusive; r1 = 0 when empty.

    "Near both": dist_a, dist_b [h,w] float32 <= ``band_px``, read only inside the
    windows win_a, win_b [4] (r0, r1, c0, c1; ``_distances``: inf outside them, farther
    than any finite ``band_px``, so no pixel outside both is near both; their values
    there are not read)."""
    h, w = ma.shape
    band = np.empty((h, w), np.bool_)
    r0, r1, c0, c1 = h, 0, w, 0
    n0, n1 = max(win_a[2], win_b[2]), min(win_a[3], win_b[3])
    for y in range(h):
        ca, cb, sa, sb, am = crop_a[y], crop_b[y], ma[y], mb[y], ambiguous[y]
        out = band[y]
        for x in range(w):
            dual = (ca[x] != 0) & (cb[x] != 0)
            out[x] = ((sa[x] | sb[x]) & ((am[x] == a) | (am[x] == b))) | dual
        if win_a[0] <= y < win_a[1] and win_b[0] <= y < win_b[1] and n0 < n1:
            o = out[n0:n1]
            s0, s1 = sa[n0:n1], sb[n0:n1]
            da, db = dist_a[y, n0:n1], dist_b[y, n0:n1]
            for x in range(n1 - n0):
                o[x] = o[x] | ((s0[x] | s1[x]) & (da[x] <= band_px) & (db[x] <= band_px))
        first, last = w, -1
        for x in range(w):
            v = out[x]
            first = min(first, x if v else w)
            last = max(last, x if v else -1)
        if last >= 0:
            r0, r1 = min(r0, y), y + 1
            c0, c1 = min(c0, first), max(c1, last + 1)
    return band, r0, r1, c0, c1


@numba.njit(**_JIT)
def crossed_count_box(ambiguous: np.ndarray, mask: np.ndarray, n: int, box: np.ndarray
                      ) -> np.ndarray:
    """int64 [n]: ``np.bincount(ambiguous[mask], minlength=n)`` (values < n) for a mask
    [h,w] bool set only inside box [4] (r0, r1, c0, c1), which alone is read."""
    out = np.zeros(n, np.int64)
    r0, r1, c0, c1 = box[0], box[1], box[2], box[3]
    for y in range(r0, r1):
        m = mask[y, c0:c1]
        a = ambiguous[y, c0:c1]
        for x in range(m.shape[0]):
            if m[x]:
                out[a[x]] += 1
    return out


@numba.njit(**_JIT)
def pixel_directions(px: np.ndarray, x0: int, y0: int, K: np.ndarray, R: np.ndarray
                     ) -> np.ndarray:
    """float32 [K,3]: R^T (x, y, 1) (not normalised) of the pixels px [K,2] (x, y) of a
    crop at (x0, y0) in an undistorted camera (K [3,3] float64, R [3,3] float32): the
    operations of ``Visible._directions``' numpy expressions in their order and types
    (x, y in float64, rounded to float32; the rotation in float32)."""
    n = px.shape[0]
    d = np.empty((n, 3), np.float32)
    for r in range(n):
        u = np.float64(px[r, 0] + x0)
        v = np.float64(px[r, 1] + y0)
        y = np.float32((v - K[1, 2]) / K[1, 1])
        x = np.float32((u - K[0, 2] - K[0, 1] * np.float64(y)) / K[0, 0])
        for c in range(3):
            d[r, c] = x * R[0, c] + y * R[1, c] + R[2, c]
    return d


# cv2's 3x3 chamfer steps for DIST_L2 (0.955 along an axis, 1.3693 diagonally) in units
# of 1e-4 px: exact integers
CHAMFER_HV = 9550
CHAMFER_DIAG = 13693
# the largest integer band for which ``chamfer_windows``' exact distances and cv2's
# float32 ones compare alike with the band: no sum of the two steps equals such a band,
# and below it the nearest sum lies farther from the band than float32 rounding moves
# cv2's sums (up to ~band/0.955 additions): checked for every band up to 65
CHAMFER_EXACT_BAND = 64


@numba.njit(**_JIT)
def _chamfer_window(single: np.ndarray, r0: int, r1: int, c0: int, c1: int,
                    dlo: np.ndarray, dhi: np.ndarray, temp: np.ndarray,
                    out: np.ndarray) -> None:
    """out[r0:r1, c0:c1] = the 3x3 chamfer distance (``CHAMFER_HV``, ``CHAMFER_DIAG``:
    exact integers, then * 1e-4 rounded to float32) of each pixel of that window of
    single [h,w] bool to the nearest set pixel of single, by Borgefors' two raster
    passes over the domain that is, in window row y, the columns dlo[y] <= x < dhi[y]
    (window coordinates; [r1-r0] int64 each): pixels off it count as infinitely far,
    as cv2's border does beyond the window, and take 2^29 * 1e-4 (over 53000) px;
    temp: an int32 scratch of at least (r1-r0+2) * (c1-c0+2) cells.

    On the whole window (dlo 0, dhi c1-c0) that is cv2's transform of the window. On a
    smaller domain it is the distance along paths inside it, which is the window's at
    every pixel p whose nearest set pixel q has an optimal path inside it: Borgefors'
    passes take an optimal chamfer path that stays in the bounding box of p and q (one
    kind of step done by one pass, then the other kind by the other pass)."""
    h, w = r1 - r0, c1 - c0
    W = w + 2
    big = np.int32(1 << 29)
    hv, dg = np.int32(CHAMFER_HV), np.int32(CHAMFER_DIAG)
    for x in range(W):
        temp[x] = big
        temp[(h + 1) * W + x] = big
    for y in range(h):  # forward: from the row above, then from the left
        up = temp[y * W:(y + 1) * W]
        row = temp[(y + 1) * W:(y + 2) * W]
        for x in range(W):
            row[x] = big
        a, b = max(dlo[y], 0), min(dhi[y], w)
        if a >= b:
            continue
        s = single[r0 + y, c0 + a:c0 + b]
        ur = up[a:b + 2]
        rr = row[a + 1:b + 1]
        for x in range(b - a):
            t = min(ur[x] + dg, ur[x + 1] + hv, ur[x + 2] + dg)
            rr[x] = 0 if s[x] else t
        run = big  # the running value in a register: no store-to-load chain
        for x in range(b - a):
            run = min(rr[x], run + hv)
            rr[x] = run
    for y in range(h - 1, -1, -1):  # backward: from the row below, then from the right
        row = temp[(y + 1) * W:(y + 2) * W]
        a, b = max(dlo[y], 0), min(dhi[y], w)
        if a < b:
            dr = temp[(y + 2) * W + a:(y + 2) * W + b + 2]
            rr = row[a + 1:b + 1]
            for x in range(b - a):
                rr[x] = min(rr[x], dr[x] + dg, dr[x + 1] + hv, dr[x + 2] + dg)
            run = big
            for x in range(b - a - 1, -1, -1):
                run = min(rr[x], run + hv)
                rr[x] = run
        o = out[r0 + y, c0:c1]
        for x in range(w):
            # x * 1e-4 is monotone and gives an integer band exactly: the comparisons
            # with it are the integers'
            o[x] = np.float32(row[x + 1] * 1e-4)


@numba.njit(**_JIT)
def _near_rows(spans: np.ndarray, k: int, reach: int, r0: int, r1: int, lo: np.ndarray,
               hi: np.ndarray) -> None:
    """lo, hi [r1-r0] int64 (lo > hi: none), per crop row r0 <= y < r1: columns that hold
    every pixel within ``reach`` (in each axis) of person k's own pixels, from their rows'
    spans [P,h,2] (``owners_rows``): the least span start less ``reach`` and the largest
    span end plus ``reach`` over (at least) rows y - reach .. y + reach, by running
    extremes over blocks of 2 reach + 1 rows, forwards and backwards (van Herk /
    Gil-Werman; near the crop's first and last rows the rows taken may be more: a wider
    domain, as good for ``chamfer_windows``)."""
    h = spans.shape[1]
    none = 1 << 40
    a0, a1 = max(r0 - reach, 0), min(r1 + reach, h)  # the rows read
    n = a1 - a0
    L = 2 * reach + 1
    s0 = np.empty(n, np.int64)
    s1 = np.empty(n, np.int64)
    for y in range(n):
        c0, c1 = spans[k, a0 + y, 0], spans[k, a0 + y, 1]
        s0[y] = c0 if c1 > c0 else none
        s1[y] = c1 if c1 > c0 else -none
    f0 = np.empty(n, np.int64)  # extremes from each block's start to y
    f1 = np.empty(n, np.int64)
    b0 = np.empty(n, np.int64)  # extremes from y to its block's end
    b1 = np.empty(n, np.int64)
    for y in range(n):
        if y % L == 0:
            f0[y], f1[y] = s0[y], s1[y]
        else:
            f0[y], f1[y] = min(f0[y - 1], s0[y]), max(f1[y - 1], s1[y])
    for y in range(n - 1, -1, -1):
        if y == n - 1 or (y + 1) % L == 0:
            b0[y], b1[y] = s0[y], s1[y]
        else:
            b0[y], b1[y] = min(b0[y + 1], s0[y]), max(b1[y + 1], s1[y])
    for y in range(r0, r1):
        u, v = max(y - reach, 0) - a0, min(y + reach, h - 1) - a0  # rows u..v
        # u..v spans at most two blocks: the end of u's and the start of v's
        lo[y - r0] = min(b0[u], f0[v]) - reach
        hi[y - r0] = max(b1[u], f1[v]) + reach


@numba.njit(**_JIT)
def chamfer_windows(single: np.ndarray, own: np.ndarray, spans: np.ndarray,
                    has: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:
    """``Visible._distances`` with the chamfer distance of ``_chamfer_window`` in place of
    cv2's: dist [P,h,w] float32 (written only inside each person's window) and windows
    [P,4] int64 (r0, r1, c0, c1; all 0 = none), for single [P,h,w] bool, own [P,4] the
    own-pixel boxes and spans [P,h,2] the rows' own-pixel spans (``owners_rows``), has
    [P] bool and ``reach`` (pixels, > band_px / 0.955).

    The distances are cv2's (``DIST_L2``, mask 3) up to float32 rounding of cv2's sums
    wherever they are read, i.e. at a pixel of another person (``sure_hists_rows``,
    ``refine_band_win``), and there compared with an integer band up to
    ``CHAMFER_EXACT_BAND`` they give the same answers. Person k's transform runs only
    over the window's pixels within ``reach`` of both k's own pixels and another
    person's, row by row (``_near_rows``; elsewhere in the window it is over the band):
    where k's distance at another's pixel p is at most the band, p's nearest pixel q of
    k lies within ``reach`` of p, and so does the bounding box of p and q, in which an
    optimal path runs (``_chamfer_window``); beyond, the distance stays over the band."""
    P, h, w = single.shape
    dist = np.empty((P, h, w), np.float32)
    windows = np.zeros((P, 4), np.int64)
    temp = np.empty(0, np.int32)
    for k in range(P):
        if not has[k]:
            continue
        lo0, hi0, lo1, hi1 = h, -1, w, -1  # hull of the others' boxes
        rest = False
        for j in range(P):
            if j != k and has[j]:
                rest = True
                lo0, hi0 = min(lo0, own[j, 0]), max(hi0, own[j, 1])
                lo1, hi1 = min(lo1, own[j, 2]), max(hi1, own[j, 3])
        if not rest:
            continue
        r0 = max(max(own[k, 0] - reach, lo0) - reach, 0)
        r1 = min(min(own[k, 1] + reach, hi0) + reach, h)
        c0 = max(max(own[k, 2] - reach, lo1) - reach, 0)
        c1 = min(min(own[k, 3] + reach, hi1) + reach, w)
        if r0 >= r1 or c0 >= c1:
            continue
        need = (r1 - r0 + 2) * (c1 - c0 + 2)
        if temp.shape[0] < need:
            temp = np.empty(need, np.int32)
        # the domain: near k's pixels and near another person's, in window columns
        dlo = np.empty(r1 - r0, np.int64)
        dhi = np.empty(r1 - r0, np.int64)
        _near_rows(spans, k, reach, r0, r1, dlo, dhi)
        olo = np.full(r1 - r0, 1 << 40, np.int64)
        ohi = np.full(r1 - r0, -(1 << 40), np.int64)
        jlo = np.empty(r1 - r0, np.int64)
        jhi = np.empty(r1 - r0, np.int64)
        for j in range(P):
            if j != k and has[j]:
                _near_rows(spans, j, reach, r0, r1, jlo, jhi)
                for y in range(r1 - r0):
                    olo[y] = min(olo[y], jlo[y])
                    ohi[y] = max(ohi[y], jhi[y])
        for y in range(r1 - r0):
            dlo[y] = max(dlo[y], olo[y]) - c0
            dhi[y] = min(dhi[y], ohi[y]) - c0
        _chamfer_window(single[k], r0, r1, c0, c1, dlo, dhi, temp, dist[k])
        windows[k, 0], windows[k, 1], windows[k, 2], windows[k, 3] = r0, r1, c0, c1
    return dist, windows


@numba.njit(**_JIT)
def fill_sources(crops: np.ndarray, miss: np.ndarray, pad: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The inputs of ``Visible._fill``'s distance transforms: the box (r0, r1, c0, c1)
    [4] int64 of the missed pixels miss [K,2] (x, y; K >= 1) grown by ``pad`` and
    clipped to the crop, and src [P,r1-r0,c1-c0] uint8 = 1 - crops [P,h,w] there (0 at
    each person's hits)."""
    P, h, w = crops.shape
    r0, r1, c0, c1 = h, -1, w, -1
    for i in range(miss.shape[0]):
        r0, r1 = min(r0, miss[i, 1]), max(r1, miss[i, 1])
        c0, c1 = min(c0, miss[i, 0]), max(c1, miss[i, 0])
    box = np.empty(4, np.int64)
    box[0], box[1] = max(r0 - pad, 0), min(r1 + pad + 1, h)
    box[2], box[3] = max(c0 - pad, 0), min(c1 + pad + 1, w)
    src = np.empty((P, box[1] - box[0], box[3] - box[2]), np.uint8)
    for k in range(P):
        for y in range(box[1] - box[0]):
            s = src[k, y]
            c = crops[k, box[0] + y, box[2]:box[3]]
            for x in range(s.shape[0]):
                s[x] = 1 - c[x]
    return box, src


@numba.njit(**_JIT)
def fill_apply(crops: np.ndarray, miss: np.ndarray, box: np.ndarray, dist: np.ndarray,
               fill_px: float) -> None:
    """The end of ``Visible._fill``: each missed pixel miss [K,2] (x, y) whose nearest
    hit lies within ``fill_px`` (dist [P,r1-r0,c1-c0] float32: each person's distance
    transform over ``fill_sources``' box) goes to every person at that least distance
    (crops [P,h,w] uint8 set to 1). The reference's comparisons, pixel by pixel."""
    P = crops.shape[0]
    r0, c0 = box[0], box[2]
    for i in range(miss.shape[0]):
        x, y = miss[i, 0], miss[i, 1]
        best = dist[0, y - r0, x - c0]
        for k in range(1, P):
            best = min(best, dist[k, y - r0, x - c0])
        if best <= fill_px:
            for k in range(P):
                if dist[k, y - r0, x - c0] <= best:
                    crops[k, y, x] = 1


@numba.njit(**_JIT)
def view_crop(centers: np.ndarray, labels: np.ndarray, secondary: np.ndarray,
              persons: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
              dist: np.ndarray, width: int, height: int, pad: int,
              silhouettes: np.ndarray, v: int, use_silhouettes: bool
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The start of a view of ``Visible._view_compiled`` in one call: ``person_boxes``,
    the crop (x0, y0, x1, y1) spanning the boxes of the persons in view, their boxes in
    crop coordinates, and ``crop_labels_rows`` on a contiguous copy of view v's
    silhouette crop (silhouettes [N,H,W] bool, read only with ``use_silhouettes``).

    Returns box [4] int64 (x0, y0, x1, y1; x1 = -1 when nobody is in view, the rest then
    empty), crops, px and miss of ``crop_labels_rows``, and a zero ambiguous map [h,w]
    int16."""
    boxes = person_boxes(centers, labels, secondary, persons, R, t, K, dist, width,
                         height, pad)
    P = persons.shape[0]
    box = np.full(4, -1, np.int64)
    x0, y0, x1, y1 = width, height, -1, -1
    for k in range(P):
        if boxes[k, 2] >= 0:
            x0, y0 = min(x0, boxes[k, 0]), min(y0, boxes[k, 1])
            x1, y1 = max(x1, boxes[k, 2]), max(y1, boxes[k, 3])
    if x1 < 0:
        return (box, np.zeros((P, 0, 0), np.uint8), np.zeros((0, 2), np.int64),
                np.zeros((0, 2), np.int64), np.zeros((0, 0), np.int16))
    box[0], box[1], box[2], box[3] = x0, y0, x1, y1
    local = np.full((P, 4), -1, np.int64)
    for k in range(P):
        if boxes[k, 2] >= 0:
            local[k, 0], local[k, 1] = boxes[k, 0] - x0, boxes[k, 1] - y0
            local[k, 2], local[k, 3] = boxes[k, 2] - x0, boxes[k, 3] - y0
    inside = np.zeros((y1 - y0, x1 - x0), np.bool_)
    if use_silhouettes:
        for y in range(y1 - y0):
            dst = inside[y]
            src = silhouettes[v, y0 + y, x0:x1]
            for x in range(x1 - x0):
                dst[x] = src[x]
    crops, px, miss = crop_labels_rows(inside, use_silhouettes, local, persons)
    return box, crops, px, miss, np.zeros((y1 - y0, x1 - x0), np.int16)
