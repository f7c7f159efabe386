"""Compiled (numba) kernels of the particle filter's hot path, and their lookup tables.

The numpy code (``BodyModel.evaluate``/``bone_points``/``collisions``,
``DistanceField.__call__``, ``VoxelTerm``, ``annealing_weights``) stays the reference
(``pose.kernels=numpy``); these kernels redo the same arithmetic in the same order, one
particle at a time, so that a level's round is three kernel calls instead of hundreds of
small numpy operations (the numpy path is bound by per-call overhead on ~100 particles):

* :func:`body_points`: forward kinematics of the joints a level needs, capsule ends, blob
  points and bone sample points [n, K, 3];
* :func:`voxel_point_costs`: the trilinear SDF look-up and the voxel term
  ``max(sdf, -cap) / voxel`` per point [n, K];
* :func:`group_costs`: per group the mean over its points (numpy's pairwise summation, so
  the same bits), the Huber blob term and the capsule collision verdicts;
* :func:`annealing_weights`, :func:`anneal_resample`, :func:`perturb`, :func:`clip_rows`:
  the rest of a round (the random draws stay numpy Generators, consumed in the same order);
* :func:`perturb_groups` and :func:`level_round`: a whole round of a voxel-only level in
  two calls (every group's random walk; then clip, the three cost kernels, the best
  particle, resampling with :func:`mt_first_double`, the systematic offset without
  reseeding a RandomState), so that the Python between the kernels is a few draws a round
  (``ParticleFilterPose._search_fused``; other terms keep the per-step calls);
* :func:`signed_distance`: the person's distance field (exact EDT in int16 where the box's
  squared distances fit, else int32: a sweep along z, vectorised minima along y and x) in
  one call; :func:`joint_frames`: one pose's joint frames (IK, sides),
  :func:`joint_frames_batch` a few poses' and :func:`frame_points` their capsule ends and
  blob points (the proportion fit).

Not compiled: ``limb_ik`` (its 3x3 products go through BLAS, whose summation order a
kernel cannot promise to match) and the Hough head refinement (OpenCV). The amodal masks
the head refinement reads are computed only in its windows (``AmodalWindows``, the
``rotated_view_pixels`` kernel of ``plugins.projection`` and :func:`amodal_window` here,
the dilation by shifted row ORs; :func:`voxel_centers` the volume's centres; the voxel
rotation stays numpy, whose matrix product a kernel cannot match bit for bit either).

Bit-identity: the elementary operations (and the summation order of numpy's reductions,
:func:`pairwise_sum`) are the numpy path's, and numba is used without ``fastmath``, so the
results are equal bit for bit where ``math.cos``/``sin``/``exp`` equal numpy's (measured
on this x86-64 AVX2 machine: always; numpy's AVX512 builds have their own SIMD
transcendentals, which differ by an ulp now and then: tests/test_pose_kernels.py compares
to a tight tolerance and counts exact matches). Every kernel is ``nogil``, so two persons
can be searched in two threads (``pose.threads``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from framework.skeleton import JOINT_DOFS, JOINT_PARENTS

KERNELS = ("numba", "numpy")
"""Values of the pose plugins' ``kernels`` config key (``numpy`` = the reference path)."""

_JIT = {"cache": True, "nogil": True}


# ----------------------------------------------------------------------- reductions
@numba.njit(**_JIT)
def _pairwise_block(a: np.ndarray, start: int, n: int) -> float:
    """numpy's ``pairwise_sum`` of ``a[start:start + n]`` for n <= 128 (no split)."""
    if n < 8:
        res = 0.0
        for i in range(start, start + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        j = start + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i]
        i += 1
    return res


@numba.njit(**_JIT)
def pairwise_sum(a: np.ndarray, start: int, n: int) -> float:
    """Sum of ``a[start:start + n]`` (1-D float64) in numpy's order (``pairwise_sum``:
    sequential below 8 values, 8 accumulators up to 128, split in halves beyond), so the
    bits of ``a[start:start + n].sum()``. The halving runs on an explicit stack: numba's
    on-disk cache crashes on recursive functions."""
    if n <= 128:
        return _pairwise_block(a, start, n)
    ss = np.empty(64, np.int64)
    ns = np.empty(64, np.int64)
    phase = np.zeros(64, np.int64)
    vals = np.empty(64)
    top, nv = 0, 0
    ss[0], ns[0] = start, n
    while top >= 0:
        s, m = ss[top], ns[top]
        if m <= 128:
            vals[nv] = _pairwise_block(a, s, m)
            nv += 1
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if phase[top] == 0:  # the left half first
            phase[top] = 1
            top += 1
            ss[top], ns[top], phase[top] = s, n2, 0
        elif phase[top] == 1:  # then the right half
            phase[top] = 2
            top += 1
            ss[top], ns[top], phase[top] = s + n2, m - n2, 0
        else:  # left + right
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return vals[0]


# ----------------------------------------------------------------------- body points
@numba.njit(**_JIT, inline="always")
def joint_step(rot: np.ndarray, pos: np.ndarray, j: int, par: int, offsets: np.ndarray,
               prm: np.ndarray, dof_ptr: np.ndarray, dof_idx: np.ndarray,
               dof_axis: np.ndarray, dof_sign: np.ndarray) -> None:
    """Joint j's world rotation rot[j] [3,3] and position pos[j] [3] from its parent's
    (``par``; < 0: the root, at prm[0:3]) and the pose prm [33], in place: the parent's
    frame moved by the offset (only its nonzero axes, as the reference), then each
    elementary rotation applied to two columns (``BodyModel.frames``' arithmetic)."""
    if par < 0:
        for r in range(3):
            for c in range(3):
                rot[j, r, c] = 1.0 if r == c else 0.0
            pos[j, r] = prm[r]
    else:
        for r in range(3):
            v = pos[par, r]
            for c in range(3):
                o = offsets[j, c]
                if o != 0.0:
                    v += rot[par, r, c] * o
            pos[j, r] = v
            for c in range(3):
                rot[j, r, c] = rot[par, r, c]
    for q in range(dof_ptr[j], dof_ptr[j + 1]):
        idx = dof_idx[q]
        ax = dof_axis[q]
        ang = prm[idx]
        cs = math.cos(ang)
        sn = math.sin(ang) * dof_sign[idx - 3]
        ca, cb = (ax + 1) % 3, (ax + 2) % 3
        for r in range(3):
            va, vb = rot[j, r, ca], rot[j, r, cb]
            tmp = va * sn
            rot[j, r, ca] = va * cs + vb * sn
            rot[j, r, cb] = vb * cs - tmp


@numba.njit(**_JIT)
def body_points(params: np.ndarray, dof_sign: np.ndarray, parents: np.ndarray,
                offsets: np.ndarray, dof_ptr: np.ndarray, dof_idx: np.ndarray,
                dof_axis: np.ndarray, chain: np.ndarray, joints: np.ndarray,
                pt_frames: np.ndarray,
                pt_locs: np.ndarray, bone_a: np.ndarray, bone_b: np.ndarray,
                bone_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Attached points and bone sample points of a batch of poses, metres.

    ``params`` [n,33]; ``dof_sign`` [30]; ``parents`` [J], ``offsets`` [J,3] (the
    skeleton's); ``dof_ptr`` [J+1] / ``dof_idx`` / ``dof_axis`` the joints' rotation DOFs
    (``JOINT_DOFS`` flattened); ``chain`` [J,33] bool, the DOFs a joint's frame depends on
    (a frame whose chain DOFs are equal over the batch is computed once); ``joints`` the
    frames to compute, parents first (a level's closure); ``pt_frames`` [M] / ``pt_locs``
    [M,3] points rigidly attached to those frames (capsule ends, blob points); bone point
    k lies at ``a + t (b - a)``, ``a, b`` the attached points ``bone_a[k]``, ``bone_b[k]``,
    ``t = bone_t[k]``.
    Returns attached points [n,M,3] and bone points [n,K,3].

    The arithmetic of ``BodyModel.frames`` (each elementary rotation applied to two
    columns of the parent rotation) and of ``frame_points`` / ``bone_points``.
    """
    n = params.shape[0]
    nj = parents.shape[0]
    m = pt_frames.shape[0]
    k_pts = bone_a.shape[0]
    att = np.empty((n, m, 3))
    pts = np.empty((n, k_pts, 3))
    rot = np.zeros((nj, 3, 3))
    pos = np.zeros((nj, 3))
    # frames whose chain DOFs the batch does not vary (the torso while a limb level
    # samples): particle 0's frame serves every particle, as BodyModel.frames reuses it
    moving = np.zeros(params.shape[1], dtype=np.bool_)
    for p in range(1, n):
        for d in range(params.shape[1]):
            if params[p, d] != params[0, d]:
                moving[d] = True
    still = np.ones(nj, dtype=np.bool_)
    for j in range(nj):
        for d in range(params.shape[1]):
            if chain[j, d] and moving[d]:
                still[j] = False
                break
    for p in range(n):
        for jj in range(joints.shape[0]):
            j = joints[jj]
            if p > 0 and still[j]:
                continue
            joint_step(rot, pos, j, parents[j], offsets, params[p], dof_ptr, dof_idx,
                       dof_axis, dof_sign)
        for i in range(m):
            f = pt_frames[i]
            l0, l1, l2 = pt_locs[i, 0], pt_locs[i, 1], pt_locs[i, 2]
            for r in range(3):
                att[p, i, r] = pos[f, r] + (rot[f, r, 0] * l0 + rot[f, r, 1] * l1
                                            + rot[f, r, 2] * l2)
        for k in range(k_pts):
            ia, ib, t = bone_a[k], bone_b[k], bone_t[k]
            for r in range(3):
                va = att[p, ia, r]
                pts[p, k, r] = va + t * (att[p, ib, r] - va)
    return att, pts


@numba.njit(**_JIT)
def joint_frames(params: np.ndarray, dof_sign: np.ndarray, parents: np.ndarray,
                 offsets: np.ndarray, dof_ptr: np.ndarray, dof_idx: np.ndarray,
                 dof_axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Skeleton.forward_frames`` of one pose ``params`` [33]: world rotations [J,3,3]
    and positions [J,3] of every joint frame (the same arithmetic, so the same bits)."""
    nj = parents.shape[0]
    rot = np.zeros((nj, 3, 3))
    pos = np.zeros((nj, 3))
    for j in range(nj):
        joint_step(rot, pos, j, parents[j], offsets, params, dof_ptr, dof_idx, dof_axis,
                   dof_sign)
    return rot, pos


@numba.njit(**_JIT)
def joint_frames_batch(params: np.ndarray, dof_sign: np.ndarray, parents: np.ndarray,
                       offsets: np.ndarray, dof_ptr: np.ndarray, dof_idx: np.ndarray,
                       dof_axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Skeleton.forward_frames`` of a batch of poses ``params`` [K,33]: world rotations
    [K,J,3,3] and positions [K,J,3] (:func:`joint_frames` per pose: the same bits)."""
    n = params.shape[0]
    nj = parents.shape[0]
    rot = np.zeros((n, nj, 3, 3))
    pos = np.zeros((n, nj, 3))
    for k in range(n):
        for j in range(nj):
            joint_step(rot[k], pos[k], j, parents[j], offsets, params[k], dof_ptr,
                       dof_idx, dof_axis, dof_sign)
    return rot, pos


@numba.njit(**_JIT)
def frame_points(rot: np.ndarray, pos: np.ndarray, frames: np.ndarray, local: np.ndarray
                 ) -> np.ndarray:
    """``kinematics.frame_points(rot[:, frames], pos[:, frames], local)``: points [K,M,3]
    attached to joint frames ``frames`` [M] at offsets ``local`` [M,3] of poses with
    frames rot [K,J,3,3], pos [K,J,3] (the same sums in the same order)."""
    n, m = rot.shape[0], frames.shape[0]
    out = np.empty((n, m, 3))
    for k in range(n):
        for i in range(m):
            f = frames[i]
            l0, l1, l2 = local[i, 0], local[i, 1], local[i, 2]
            for r in range(3):
                out[k, i, r] = pos[k, f, r] + (rot[k, f, r, 0] * l0 + rot[k, f, r, 1] * l1
                                               + rot[k, f, r, 2] * l2)
    return out


# ----------------------------------------------------------------------- distance field
@numba.njit(**_JIT)
def sdf_lookup(points: np.ndarray, sdf: np.ndarray, origin: np.ndarray, voxel: float,
               hi: np.ndarray) -> np.ndarray:
    """Trilinear signed distance [N] at points [N,3] (metres), ``DistanceField.__call__``'s
    arithmetic: corners float32, ``+`` the distance to the box outside it (float64)."""
    npt = points.shape[0]
    out = np.empty(npt)
    for i in range(npt):
        out[i] = _sdf_at(points[i, 0], points[i, 1], points[i, 2], sdf, origin, voxel, hi)
    return out


@numba.njit(**_JIT, inline="always")
def _sdf_at(x: float, y: float, z: float, sdf: np.ndarray, origin: np.ndarray,
            voxel: float, hi: np.ndarray) -> float:
    gx = (x - origin[0]) / voxel
    gy = (y - origin[1]) / voxel
    gz = (z - origin[2]) / voxel
    cx = min(max(gx, 0.0), hi[0])  # np.clip = minimum(maximum(g, lo), hi)
    cy = min(max(gy, 0.0), hi[1])
    cz = min(max(gz, 0.0), hi[2])
    ox, oy, oz = gx - cx, gy - cy, gz - cz
    beyond = math.sqrt(ox * ox + oy * oy + oz * oz) * voxel
    ix, iy, iz = int(math.floor(cx)), int(math.floor(cy)), int(math.floor(cz))
    one = np.float32(1.0)
    fx = np.float32(cx - ix)
    fy = np.float32(cy - iy)
    fz = np.float32(cz - iz)
    # hi = shape - 1.000001: the cell's 8 corners always lie inside the grid
    v0, v1 = sdf[ix, iy, iz], sdf[ix, iy, iz + 1]
    v2, v3 = sdf[ix, iy + 1, iz], sdf[ix, iy + 1, iz + 1]
    v4, v5 = sdf[ix + 1, iy, iz], sdf[ix + 1, iy, iz + 1]
    v6, v7 = sdf[ix + 1, iy + 1, iz], sdf[ix + 1, iy + 1, iz + 1]
    c00 = v0 * (one - fz) + v1 * fz
    c01 = v2 * (one - fz) + v3 * fz
    c10 = v4 * (one - fz) + v5 * fz
    c11 = v6 * (one - fz) + v7 * fz
    c0 = c00 * (one - fy) + c01 * fy
    c1 = c10 * (one - fy) + c11 * fy
    res = c0 * (one - fx) + c1 * fx
    return np.float64(res) + beyond


@numba.njit(**_JIT)
def voxel_point_costs(pts: np.ndarray, sdf: np.ndarray, origin: np.ndarray, voxel: float,
                      hi: np.ndarray, depth_cap: np.ndarray) -> np.ndarray:
    """``VoxelTerm``: ``max(sdf, -cap) / voxel`` [n,K] at bone points [n,K,3]; ``depth_cap``
    [K] metres (inf = unbounded)."""
    n, k_pts = pts.shape[0], pts.shape[1]
    out = np.empty((n, k_pts))
    for p in range(n):
        for k in range(k_pts):
            d = _sdf_at(pts[p, k, 0], pts[p, k, 1], pts[p, k, 2], sdf, origin, voxel, hi)
            out[p, k] = max(d, -depth_cap[k]) / voxel
    return out


@numba.njit(**_JIT)
def _edt_line(f: np.ndarray, n: int, out: np.ndarray, v: np.ndarray, z: np.ndarray) -> None:
    """Squared distance transform of one line (Felzenszwalb & Huttenlocher's lower
    envelope of parabolas): ``out[q] = min_p (q - p)^2 + f[p]`` over the first ``n``
    entries of ``f`` (exact integers in float64; ``inf`` = no feature). The envelope's
    breakpoints are rationals with denominators < 2n, so rounding never moves an integer
    ``q`` to the wrong parabola: the result is exact."""
    k = -1
    for q in range(n):
        fq = f[q]
        if fq == np.inf:
            continue
        s = 0.0
        while k >= 0:
            p = v[k]
            s = ((fq + q * q) - (f[p] + p * p)) / (2.0 * q - 2.0 * p)
            if s <= z[k]:
                k -= 1
            else:
                break
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -np.inf
        else:
            k += 1
            v[k] = q
            z[k] = s
        z[k + 1] = np.inf
    if k < 0:
        for q in range(n):
            out[q] = np.inf
        return
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        d = q - v[k]
        out[q] = d * d + f[v[k]]


# squared distances are exact small integers (int32); "no feature on this line / plane"
# is a sentinel far above any real one (a box's squared diagonal) that sums cannot overflow
_NO_FEATURE = 1 << 29
# passes along axes up to this long take the direct minimum over the axis (n^2 per line,
# in contiguous loops LLVM vectorises); longer ones the lower envelope (n per line)
_DIRECT_MAX = 64


@numba.njit(**_JIT)
def _min_pass(g: np.ndarray, out: np.ndarray) -> None:
    """``out[q, j] = min_p g[p, j] + (q - p)^2`` for g, out [n, m] int32 (one exact EDT
    pass along axis 0, every column j at once: the inner loops run along contiguous j)."""
    n, m = g.shape
    for q in range(n):
        o = out[q]
        g0 = g[0]
        d0 = np.int32(q * q)
        for j in range(m):
            o[j] = g0[j] + d0
        for p in range(1, n):
            gp = g[p]
            d = np.int32((q - p) * (q - p))
            for j in range(m):
                # int32 throughout (numba would widen the sum to int64) and a select, not
                # a branch: LLVM vectorises this loop (8 lanes)
                c = np.int32(gp[j] + d)
                oj = o[j]
                o[j] = c if c < oj else oj


@numba.njit(**_JIT)
def _envelope_pass(g: np.ndarray, out: np.ndarray) -> None:
    """``_min_pass`` by ``_edt_line`` per column (long axes: linear in n)."""
    n, m = g.shape
    f = np.empty(n)
    line = np.empty(n)
    v = np.empty(n, dtype=np.int64)
    z = np.empty(n + 1)
    for j in range(m):
        for i in range(n):
            f[i] = np.inf if g[i, j] >= _NO_FEATURE else np.float64(g[i, j])
        _edt_line(f, n, line, v, z)
        for i in range(n):
            out[i, j] = _NO_FEATURE if line[i] == np.inf else np.int32(line[i])


@numba.njit(**_JIT)
def signed_distance(occ: np.ndarray, voxel: float) -> np.ndarray:
    """``DistanceField.from_indices``' field of an occupancy box ``occ`` [X,Y,Z] bool
    (float32 metres, negative inside; see :func:`_signed_distance32`), bit for bit.

    Boxes whose squared distances (and the passes' sums) fit int16, with x and y no
    longer than ``_DIRECT_MAX`` (a person's box: ~30 x 22 x 64 cells), take
    :func:`_signed_distance16`: the same exact integers in half the bytes (16 SIMD lanes
    instead of 8) and the y pass over whole [ny, nx * nz] planes rather than one short
    [ny, nz] plane per x (~2.5x faster); the others the int32 kernel."""
    nx, ny, nz = occ.shape
    # the largest squared distance, the "no surface cell" value above it, and the largest
    # sum a pass forms from it: all must fit int16
    far = (nx - 1) ** 2 + (ny - 1) ** 2 + (nz - 1) ** 2
    if nx <= _DIRECT_MAX and ny <= _DIRECT_MAX and far + 1 + max(nx - 1, ny - 1) ** 2 \
            <= 32767 and nz >= 1:
        return _signed_distance16(occ, voxel, np.int16(far + 1))
    return _signed_distance32(occ, voxel)


@numba.njit(**_JIT)
def _signed_distance16(occ: np.ndarray, voxel: float, none: np.int16) -> np.ndarray:
    """:func:`_signed_distance32` in int16 (``none``: the value of "no surface cell on
    this line / plane", above every real squared distance; the caller checks that the
    passes' sums fit): the surface cells and the z sweeps per (x, y) line, written
    transposed as g [ny, nx, nz] so that the y pass is one direct minimum over
    [ny, nx * nz]; its result transposed back to [nx, ny, nz] for the x pass over
    [nx, ny * nz]. Only exact integers until the root: the same field, bit for bit.
    Sentinel sums (``none`` + a square) only ever lose a minimum to a real distance,
    and every cell has one (``occ`` holds an occupied cell, so a surface cell)."""
    nx, ny, nz = occ.shape
    o8 = np.ascontiguousarray(occ).view(np.uint8)
    line = np.empty(nz, np.uint8)
    g = np.empty((ny, nx, nz), np.int16)
    # rows of the passes' inputs holding a real (not ``none``) value: the others are
    # skipped as candidates (their sums are >= none: they cannot win a minimum)
    yreal = np.zeros(ny, np.bool_)
    xreal = np.zeros(nx, np.bool_)
    big = nx + ny + nz + 1
    for x in range(nx):
        for y in range(ny):
            o = o8[x, y]
            gl = g[y, x]
            hit = np.uint8(0)
            if x == 0 or x == nx - 1 or y == 0 or y == ny - 1 or nz < 3:
                for zz in range(nz):
                    line[zz] = o[zz]
                    hit |= o[zz]
            else:
                a, b, c, e = o8[x - 1, y], o8[x + 1, y], o8[x, y - 1], o8[x, y + 1]
                line[0], line[nz - 1] = o[0], o[nz - 1]
                hit = o[0] | o[nz - 1]
                for zz in range(1, nz - 1):
                    inner = o[zz - 1] & o[zz + 1] & a[zz] & b[zz] & c[zz] & e[zz]
                    sv = o[zz] & (inner ^ np.uint8(1))
                    line[zz] = sv
                    hit |= sv
            if hit == 0:  # no surface cell on the line (most of a box): all ``none``
                for zz in range(nz):
                    gl[zz] = none
                continue
            yreal[y] = True
            xreal[x] = True
            d = big
            for zz in range(nz):  # forward: the distance to the last surface cell
                d = 0 if line[zz] else min(d + 1, big)
                gl[zz] = d
            d = big
            for zz in range(nz - 1, -1, -1):  # backward, and squared
                d = min(np.int64(gl[zz]), min(d + 1, big))
                gl[zz] = none if d >= big else np.int16(d * d)
    h = np.empty((ny, nx, nz), np.int16)
    _min_pass16(g.reshape(ny, nx * nz), h.reshape(ny, nx * nz), yreal)
    t = np.empty((nx, ny, nz), np.int16)
    for y in range(ny):
        for x in range(nx):
            src, dst = h[y, x], t[x, y]
            for zz in range(nz):
                dst[zz] = src[zz]
    f = g.reshape(nx, ny, nz)  # g is free: the x pass' output
    # an x row holds a real value after the y pass iff it held one before (a real value
    # spreads along y only)
    _min_pass16(t.reshape(nx, ny * nz), f.reshape(nx, ny * nz), xreal)
    return _signed_result(occ, f, voxel)


@numba.njit(**_JIT)
def _signed_result(occ: np.ndarray, sq: np.ndarray, voxel: float) -> np.ndarray:
    """[X,Y,Z] float32 signed distance, metres, from the squared voxel distances ``sq``
    to the nearest voxel of the other kind (negative inside ``occ``, half a voxel to
    the surface)."""
    nx, ny, nz = occ.shape
    res = np.empty((nx, ny, nz), dtype=np.float32)
    for x in range(nx):
        for y in range(ny):
            o = occ[x, y]
            gl = sq[x, y]
            r = res[x, y]
            for zz in range(nz):
                d = math.sqrt(np.float64(gl[zz]))
                if o[zz]:
                    r[zz] = np.float32(-(d + 0.5) * voxel)
                else:
                    r[zz] = np.float32((d - 0.5) * voxel)
    return res


@numba.njit(**_JIT)
def _min_pass16(g: np.ndarray, out: np.ndarray, real: np.ndarray) -> None:
    """:func:`_min_pass` in int16 (16 lanes; the caller guarantees the sums fit), over
    the candidate rows ``p`` with ``real[p]`` only (rows of sentinels are left out: the
    sums they form are sentinels, which lose every minimum to a real value; at least one
    row must be real)."""
    n, m = g.shape
    first = 0
    while not real[first]:
        first += 1
    for q in range(n):
        o = out[q]
        g0 = g[first]
        d0 = np.int16((q - first) * (q - first))
        for j in range(m):
            o[j] = g0[j] + d0
        for p in range(first + 1, n):
            if not real[p]:
                continue
            gp = g[p]
            d = np.int16((q - p) * (q - p))
            for j in range(m):
                c = np.int16(gp[j] + d)
                oj = o[j]
                o[j] = c if c < oj else oj


@numba.njit(**_JIT)
def _signed_distance32(occ: np.ndarray, voxel: float) -> np.ndarray:
    """``DistanceField.from_indices``' field of an occupancy box ``occ`` [X,Y,Z] bool:
    float32 metres, negative inside; the exact Euclidean distance (cells) of every cell to
    the nearest surface voxel (occupied with an empty or out-of-box 6-neighbour), then
    ``-(d + 0.5)`` inside and ``d - 0.5`` outside, times ``voxel``. ``occ`` must hold an
    occupied cell. Equal, bit for bit, to ``exact_edt(surface_voxels(occ))`` and the
    reference's arithmetic (tests/test_pose_kernels.py).

    The squared distances are exact integers whatever the algorithm, so it is chosen for
    speed: along z (the features are 0/1) the distance to the nearest surface cell by a
    forward and a backward sweep; along y and x the minimum over the axis of
    ``g + (q - p)^2`` taken for a whole plane (or row block) at once in int32 (contiguous,
    vectorised), or Felzenszwalb & Huttenlocher's envelope (``_edt_line``) on axes longer
    than ``_DIRECT_MAX``. Only the root ``sqrt(float64(d2))`` and the signed scaling are
    floating point, the reference's operations."""
    nx, ny, nz = occ.shape
    o8 = np.ascontiguousarray(occ).view(np.uint8)
    # surface cells, a z-row at a time (the six-neighbour AND; the box's faces are surface)
    surf = np.empty((nx, ny, nz), np.uint8)
    for x in range(nx):
        for y in range(ny):
            o = o8[x, y]
            sl = surf[x, y]
            if x == 0 or x == nx - 1 or y == 0 or y == ny - 1 or nz < 3:
                for zz in range(nz):
                    sl[zz] = o[zz]
                continue
            a, b, c, e = o8[x - 1, y], o8[x + 1, y], o8[x, y - 1], o8[x, y + 1]
            sl[0], sl[nz - 1] = o[0], o[nz - 1]
            for zz in range(1, nz - 1):
                inner = o[zz - 1] & o[zz + 1] & a[zz] & b[zz] & c[zz] & e[zz]
                sl[zz] = o[zz] & (inner ^ np.uint8(1))
    g = np.empty((nx, ny, nz), np.int32)
    big = nx + ny + nz + 1  # "no surface cell yet" along a line (beyond any distance)
    for x in range(nx):
        for y in range(ny):
            sl = surf[x, y]
            gl = g[x, y]
            d = big
            for zz in range(nz):  # forward: the distance to the last surface cell
                d = 0 if sl[zz] else min(d + 1, big)
                gl[zz] = d
            d = big
            for zz in range(nz - 1, -1, -1):  # backward, and squared
                d = min(gl[zz], min(d + 1, big))
                gl[zz] = _NO_FEATURE if d >= big else d * d
    h = np.empty((nx, ny, nz), np.int32)
    for x in range(nx):  # along y: one x-plane [ny, nz] at a time
        if ny <= _DIRECT_MAX:
            _min_pass(g[x], h[x])
        else:
            _envelope_pass(g[x], h[x])
    # along x: the box as [nx, ny * nz] (C order), into g (no longer needed)
    hf = h.reshape(nx, ny * nz)
    gf = g.reshape(nx, ny * nz)
    if nx <= _DIRECT_MAX:
        _min_pass(hf, gf)
    else:
        _envelope_pass(hf, gf)
    return _signed_result(occ, g, voxel)


@numba.njit(**_JIT)
def person_voxels(indices: np.ndarray, sel: np.ndarray, origin: np.ndarray, voxel: float
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """The selected voxels of a volume in one pass: ``indices[sel]`` (int [K,3]), their
    centres ``origin + (idx + 0.5) * voxel`` [K,3] metres (float64: the same IEEE
    operations in the same order as numpy's broadcast expression, whose inner loop of 3
    is slow) and the highest centre z (-inf for none). ``indices`` [M,3], ``sel`` [M]
    bool."""
    k = 0
    for m in range(sel.shape[0]):
        if sel[m]:
            k += 1
    idx = np.empty((k, 3), indices.dtype)
    centers = np.empty((k, 3))
    top = -np.inf
    i = 0
    for m in range(sel.shape[0]):
        if not sel[m]:
            continue
        for a in range(3):
            idx[i, a] = indices[m, a]
            centers[i, a] = origin[a] + (np.float64(indices[m, a]) + 0.5) * voxel
        top = max(top, centers[i, 2])
        i += 1
    return idx, centers, top


@numba.njit(**_JIT)
def voxel_centers(indices: np.ndarray, origin: np.ndarray, voxel: float) -> np.ndarray:
    """``VoxelVolume.centers``: ``origin + (indices + 0.5) * voxel`` [M,3] float64 for
    ``indices`` [M,3] (the same IEEE operations in the same order as numpy's broadcast
    expression, whose inner loop of 3 is slow; as :func:`person_voxels`)."""
    n = indices.shape[0]
    out = np.empty((n, 3))
    o0, o1, o2 = origin[0], origin[1], origin[2]
    for m in range(n):
        out[m, 0] = o0 + (np.float64(indices[m, 0]) + 0.5) * voxel
        out[m, 1] = o1 + (np.float64(indices[m, 1]) + 0.5) * voxel
        out[m, 2] = o2 + (np.float64(indices[m, 2]) + 0.5) * voxel
    return out


@numba.njit(**_JIT)
def occupancy_box(indices: np.ndarray, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """(lo [3] int64, occ bool [X,Y,Z]): the box of the voxels ``indices`` [M,3] (M >= 1)
    grown by ``margin`` empty cells per side (lo its first cell) and their occupancy,
    as ``DistanceField.from_indices`` builds them with ``index_box`` and a scatter."""
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    for a in range(3):
        lo[a] = indices[0, a]
        hi[a] = indices[0, a]
    for m in range(indices.shape[0]):
        for a in range(3):
            lo[a] = min(lo[a], indices[m, a])
            hi[a] = max(hi[a], indices[m, a])
    for a in range(3):
        lo[a] -= margin
        hi[a] += margin + 1
    occ = np.zeros((hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]), np.bool_)
    for m in range(indices.shape[0]):
        occ[indices[m, 0] - lo[0], indices[m, 1] - lo[1], indices[m, 2] - lo[2]] = True
    return lo, occ


# the 8 bits of every byte value as the 8 bytes (0/1, least significant first) of a
# uint64: a bit row unpacked 8 pixels a store
_BIT_BYTES = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1,
                           bitorder="little").copy().view(np.uint64).ravel()


@numba.njit(**_JIT)
def amodal_window(px: np.ndarray, ok: np.ndarray, mine: np.ndarray, y0: int, x0: int,
                  h: int, w: int, disc: np.ndarray, sil: np.ndarray, clip: bool,
                  on: np.uint8) -> tuple[np.ndarray, bool]:
    """(uint8 [h,w], any): the window at (y0, x0) of one person's amodal mask in one
    view, ``on`` where the mask is set and 0 elsewhere (``on`` = 1: the bool window's
    bytes; 255: the head refinement's image), and whether any pixel is set; the mask as
    ``plugins.projection.kernels.disc_window`` (the same pixels: the ``cv2.dilate`` by
    ``disc`` of the person's voxel pixels, clipped to the silhouette), by shifted ORs of
    bit rows instead of a stamp per voxel: the voxel pixels that can reach the window
    are set in a bitmap ``S`` of the window grown by the disc radius (64 pixels a word),
    each distinct element row's horizontal OR ``H_k[y] = OR_{ox in row k} S[y] >> ox`` is
    formed once, and an output row is ``OR_oy H_k(oy)[qy + oy]`` (OpenCV's dilation:
    ``dst(q) = max_o src(q + o - anchor)``), unpacked 8 pixels a store and clipped in
    contiguous byte loops; rows of ``S`` with no pixel are skipped. Boolean operations
    only: no rounding.

    Args:
        px: [M,2] int64 (x, y) rounded voxel pixels (0 off the image).
        ok: [M] bool, the voxels in the image (the others are skipped).
        mine: [K] int64 rows of the person's voxels.
        disc: [2r+1,2r+1] uint8 structuring element (centre anchor).
        sil: the view's whole silhouette [H,W] bool (C order), read at the window (which
            must then lie inside it) only with ``clip``.
    """
    n = disc.shape[0]
    r = n // 2
    gh, gw = h + 2 * r, w + 2 * r
    ow = (w + 63) >> 6  # words of an output row
    sw = ((gw + 63) >> 6) + 1  # words of a source row (+1: a shift reads one beyond)
    S = np.zeros((gh, sw), np.uint64)
    rows = np.zeros(gh, np.bool_)  # rows of S holding a pixel
    one = np.uint64(1)
    for i in range(mine.shape[0]):
        m = mine[i]
        if not ok[m]:
            continue
        x, y = px[m, 0] - (x0 - r), px[m, 1] - (y0 - r)
        if x < 0 or x >= gw or y < 0 or y >= gh:
            continue
        S[y, x >> 6] |= one << np.uint64(x & 63)
        rows[y] = True
    # the element's distinct rows (an ellipse has r + 1)
    kind = np.full(n, -1, np.int64)
    nk = 0
    for oy in range(n):
        for prev in range(oy):
            same = True
            for ox in range(n):
                if (disc[oy, ox] != 0) != (disc[prev, ox] != 0):
                    same = False
                    break
            if same:
                kind[oy] = kind[prev]
                break
        if kind[oy] < 0:
            kind[oy] = nk
            nk += 1
    H = np.zeros((nk, gh, ow), np.uint64)
    done = np.zeros(nk, np.bool_)
    for oy in range(n):
        k = kind[oy]
        if done[k]:
            continue
        done[k] = True
        for ox in range(n):
            if disc[oy, ox] == 0:
                continue
            wo, bo = ox >> 6, np.uint64(ox & 63)
            back = np.uint64(64 - (ox & 63))
            for y in range(gh):
                if not rows[y]:
                    continue
                src, dst = S[y], H[k, y]
                for j in range(ow):
                    v = src[j + wo] >> bo
                    if bo != 0:
                        v |= src[j + wo + 1] << back
                    dst[j] |= v
    acc = np.zeros((h, ow), np.uint64)
    for oy in range(n):
        k = kind[oy]
        for qy in range(h):
            if rows[qy + oy]:
                for j in range(ow):
                    acc[qy, j] |= H[k, qy + oy, j]
    out = np.empty((h, w), np.uint8)
    line = np.empty(ow * 64, np.uint8)
    line64 = line.view(np.uint64)
    hit = np.uint8(0)
    byte = np.uint64(255)
    for qy in range(h):
        for j in range(ow):
            word = acc[qy, j]
            for g in range(8):
                line64[8 * j + g] = _BIT_BYTES[(word >> np.uint64(8 * g)) & byte]
        row = out[qy]
        if clip:
            sr = sil[y0 + qy, x0:x0 + w].view(np.uint8)
            for x in range(w):
                v = np.uint8((line[x] & sr[x]) * on)
                row[x] = v
                hit |= v
        else:
            for x in range(w):
                v = np.uint8(line[x] * on)
                row[x] = v
                hit |= v
    return out, hit != 0


# ----------------------------------------------------------------------- capsule gaps
@numba.njit(**_JIT)
def capsule_gaps(q: np.ndarray, a: np.ndarray, b: np.ndarray, radii: np.ndarray
                 ) -> np.ndarray:
    """Distance [K,M] from points q [M,3] to the nearest capsule surface of each of K
    bodies (segments a, b [K,B,3], radii [B]; metres, negative inside), the arithmetic
    of ``(kinematics.point_segment_distance(q, a, b) - radii).min(-1)`` (the body
    calibration's *filled* term) without its [K,M,B,3] temporaries."""
    n_k, n_b, n_m = a.shape[0], a.shape[1], q.shape[0]
    out = np.empty((n_k, n_m))
    for k in range(n_k):
        for m in range(n_m):
            best = np.inf
            for j in range(n_b):
                abx = b[k, j, 0] - a[k, j, 0]
                aby = b[k, j, 1] - a[k, j, 1]
                abz = b[k, j, 2] - a[k, j, 2]
                den = max(abx * abx + aby * aby + abz * abz, 1e-12)
                aqx = q[m, 0] - a[k, j, 0]
                aqy = q[m, 1] - a[k, j, 1]
                aqz = q[m, 2] - a[k, j, 2]
                t = min(max((aqx * abx + aqy * aby + aqz * abz) / den, 0.0), 1.0)
                dx, dy, dz = aqx - t * abx, aqy - t * aby, aqz - t * abz
                d = math.sqrt(dx * dx + dy * dy + dz * dz) - radii[j]
                if d < best:
                    best = d
            out[k, m] = best
    return out


# ----------------------------------------------------------------------- group costs
@numba.njit(**_JIT, inline="always")
def _capsule_distance(att: np.ndarray, p: int, ia0: int, ia1: int, ib0: int, ib1: int,
                      skip: float) -> float:
    """``kinematics.capsule_distance`` of one pair of segments: from ``att[p, ia0]`` +
    ``skip`` of the way to ``att[p, ia1]``, and ``att[p, ib0]`` to ``att[p, ib1]``."""
    a0x = att[p, ia0, 0] + skip * (att[p, ia1, 0] - att[p, ia0, 0])
    a0y = att[p, ia0, 1] + skip * (att[p, ia1, 1] - att[p, ia0, 1])
    a0z = att[p, ia0, 2] + skip * (att[p, ia1, 2] - att[p, ia0, 2])
    b0x, b0y, b0z = att[p, ib0, 0], att[p, ib0, 1], att[p, ib0, 2]
    d1x, d1y, d1z = att[p, ia1, 0] - a0x, att[p, ia1, 1] - a0y, att[p, ia1, 2] - a0z
    d2x, d2y, d2z = att[p, ib1, 0] - b0x, att[p, ib1, 1] - b0y, att[p, ib1, 2] - b0z
    rx, ry, rz = a0x - b0x, a0y - b0y, a0z - b0z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    eps = 1e-12
    denom = a * e - b * b
    s = (b * f - c * e) / denom if denom > eps * max(a * e, eps) else 0.0
    s = min(max(s, 0.0), 1.0)
    t = (b * s + f) / e if e > eps else 0.0
    safe_a = a if a > eps else 1.0
    if t < 0.0:
        s = min(max(-c / safe_a, 0.0), 1.0)
    if t > 1.0:
        s = min(max((b - c) / safe_a, 0.0), 1.0)
    if not a > eps:
        s = 0.0
    t = min(max(t, 0.0), 1.0)
    dx = (a0x + d1x * s) - (b0x + d2x * t)
    dy = (a0y + d1y * s) - (b0y + d2y * t)
    dz = (a0z + d1z * s) - (b0z + d2z * t)
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@numba.njit(**_JIT)
def group_costs(per_point: np.ndarray, starts: np.ndarray, counts: np.ndarray,
                att: np.ndarray, blob_att: np.ndarray, targets: np.ndarray,
                blob_sigma: float, blob_weight: float, blob_cap: float,
                pair_a0: np.ndarray, pair_a1: np.ndarray, pair_b0: np.ndarray,
                pair_b1: np.ndarray, pair_skip: np.ndarray, pair_clear: np.ndarray,
                group_pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total cost, shape cost and blob distance [G,n] per group (``ParticleFilterPose._costs``).

    ``per_point`` [n,K]; group g's points are ``starts[g]:starts[g] + counts[g]``;
    ``att`` [n,M,3] attached points (:func:`body_points`); ``blob_att[g]`` the index of the
    group's blob point in ``att`` (-1: no observed blob, then gap is NaN) and ``targets``
    [G,3] its observed blob; pair q tests capsule (``att`` indices) ``pair_a0/a1`` (its
    proximal ``pair_skip`` fraction skipped) against ``pair_b0/b1``, a hit when
    ``pair_clear - distance > 0``; ``group_pairs`` [G,Q] bool: the pairs that veto group g
    (cost = inf).
    """
    n = per_point.shape[0]
    ng = starts.shape[0]
    nq = pair_a0.shape[0]
    costs = np.empty((ng, n))
    shapes = np.empty((ng, n))
    gaps = np.full((ng, n), np.nan)
    row = np.empty(per_point.shape[1])
    hit = np.zeros(nq, dtype=np.bool_)
    for p in range(n):
        for k in range(per_point.shape[1]):
            row[k] = per_point[p, k]
        for q in range(nq):
            dist = _capsule_distance(att, p, pair_a0[q], pair_a1[q], pair_b0[q], pair_b1[q],
                                     pair_skip[q])
            hit[q] = pair_clear[q] - dist > 0
        for g in range(ng):
            shape = pairwise_sum(row, starts[g], counts[g]) / counts[g]
            shapes[g, p] = shape
            cost = shape
            bi = blob_att[g]
            if bi >= 0:
                dx = att[p, bi, 0] - targets[g, 0]
                dy = att[p, bi, 1] - targets[g, 1]
                dz = att[p, bi, 2] - targets[g, 2]
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                gaps[g, p] = d
                x = abs(d / blob_sigma)
                hub = x * x if x <= blob_cap else blob_cap * blob_cap + 2.0 * blob_cap * (
                    x - blob_cap)
                cost = cost + blob_weight * hub
            for q in range(nq):
                if group_pairs[g, q] and hit[q]:
                    cost = np.inf
            costs[g, p] = cost
    return costs, shapes, gaps


# ----------------------------------------------------------------------- annealing
@numba.njit(**_JIT)
def annealing_weights(cost: np.ndarray, survival: float, betas: np.ndarray) -> np.ndarray:
    """``annealing.annealing_weights`` (same arithmetic and summation order): weights [N]
    exp(-beta * standardised cost), beta the largest of ``betas`` whose ESS / N_valid >=
    ``survival``; infinite cost -> 0; no finite cost -> uniform."""
    n = cost.shape[0]
    n_ok = 0
    cmin = np.inf
    for i in range(n):
        if np.isfinite(cost[i]):
            n_ok += 1
            cmin = min(cmin, cost[i])
    if n_ok == 0:
        return np.full(n, 1.0 / n)
    c = np.empty(n_ok)
    j = 0
    for i in range(n):
        if np.isfinite(cost[i]):
            c[j] = cost[i] - cmin
            j += 1
    mean = pairwise_sum(c, 0, n_ok) / n_ok
    dev = np.empty(n_ok)
    for i in range(n_ok):
        x = c[i] - mean
        dev[i] = x * x
    std = math.sqrt(pairwise_sum(dev, 0, n_ok) / n_ok)
    scale = max(std, 1e-12)
    s = np.empty(n_ok)
    for i in range(n_ok):
        s[i] = c[i] / scale
    e = np.empty(n_ok)
    e2 = np.empty(n_ok)
    beta = betas[0]
    # the reference keeps the largest beta whose ESS passes (good[-1]): scanning from the
    # largest down and stopping at the first that passes gives that same beta with fewer
    # exponentials
    for b in range(betas.shape[0] - 1, -1, -1):
        nb = -betas[b]
        for i in range(n_ok):
            v = math.exp(nb * s[i])
            e[i] = v
            e2[i] = v * v
        tot = pairwise_sum(e, 0, n_ok)
        ess = tot ** 2 / max(pairwise_sum(e2, 0, n_ok), 1e-300)
        if ess / n_ok >= survival:
            beta = betas[b]
            break
    w = np.zeros(n)
    j = 0
    nb = -beta
    for i in range(n):
        if np.isfinite(cost[i]):
            w[i] = math.exp(nb * s[j])
            j += 1
    tot = pairwise_sum(w, 0, n)
    for i in range(n):
        w[i] = w[i] / tot
    return w


@numba.njit(**_JIT)
def anneal_resample(P: np.ndarray, cost: np.ndarray, dofs: np.ndarray, survival: float,
                    betas: np.ndarray, offset: float) -> None:
    """One group's annealing weights and systematic resampling, in place on ``P`` [n,33]:
    the rows of the group's ``dofs`` are replaced by those of the drawn particles.

    ``annealing.resample(..., "systematic")``'s arithmetic: weights normalised again,
    positions ``(offset + i) / n`` against the running sum (``searchsorted`` right,
    clamped to n - 1); ``offset`` is the draw of ``annealing.systematic_offset``.
    """
    n = P.shape[0]
    w = annealing_weights(cost, survival, betas)
    tot = pairwise_sum(w, 0, n)
    acc = 0.0
    cum = np.empty(n)
    for i in range(n):
        acc += w[i] / tot  # np.cumsum(w / w.sum()): sequential
        cum[i] = acc
    idx = np.empty(n, dtype=np.int64)
    j = 0
    for i in range(n):
        pos = (offset + i) / n
        while j < n and cum[j] <= pos:  # first j with pos < cum[j] (positions increase)
            j += 1
        idx[i] = min(j, n - 1)
    rows = np.empty((n, dofs.shape[0]))
    for i in range(n):
        for k in range(dofs.shape[0]):
            rows[i, k] = P[idx[i], dofs[k]]
    for i in range(n):
        for k in range(dofs.shape[0]):
            P[i, dofs[k]] = rows[i, k]


@numba.njit(**_JIT)
def perturb(P: np.ndarray, z: np.ndarray, dofs: np.ndarray, std: np.ndarray, scale: float,
            n_wide: int, wide: float, best: np.ndarray) -> None:
    """A round's random walk of one group, in place: rows 1.. of ``P`` [n,33] move by
    ``z * (std * scale)`` on ``dofs`` (``z`` [n-1, D] standard normal draws; the first
    ``n_wide`` steps times ``wide``), row 0 takes the group's best so far ``best`` [D]."""
    for i in range(z.shape[0]):
        for k in range(dofs.shape[0]):
            step = z[i, k] * (std[k] * scale)
            if i < n_wide:
                step = step * wide
            P[i + 1, dofs[k]] += step
    for k in range(dofs.shape[0]):
        P[0, dofs[k]] = best[k]


@numba.njit(**_JIT)
def clip_rows(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """``np.clip(P, lo, hi, out=P)`` for P [n,D], bounds [D]."""
    for i in range(P.shape[0]):
        for k in range(P.shape[1]):
            P[i, k] = min(max(P[i, k], lo[k]), hi[k])


# ----------------------------------------------------------------------- fused rounds
_MT_N, _MT_M = 624, 397


@numba.njit(**_JIT)
def mt_first_double(seed: int) -> float:
    """The first ``random_sample()`` in [0, 1) of ``np.random.RandomState(seed)`` (legacy
    MT19937, ``0 <= seed < 2**32``): ``annealing.systematic_offset``'s draw without the
    RandomState's seeding (624 words in Python-level calls, most of that function's time).

    MT19937's ``init_genrand``, the twist of the first two words (only words 0-2, 397 and
    398 are read) and the 53-bit double of two tempered outputs: integer arithmetic, so
    numpy's bits."""
    key = np.empty(_MT_M + 2, np.int64)
    x = seed & 0xFFFFFFFF
    for i in range(_MT_M + 2):
        key[i] = x
        x = (1812433253 * (x ^ (x >> 30)) + i + 1) & 0xFFFFFFFF
    out = np.empty(2, np.int64)
    for i in range(2):
        y = (key[i] & 0x80000000) | (key[i + 1] & 0x7FFFFFFF)
        v = key[i + _MT_M] ^ (y >> 1)
        if y & 1:
            v ^= 0x9908B0DF
        v ^= v >> 11
        v ^= (v << 7) & 0x9D2C5680
        v ^= (v << 15) & 0xEFC60000
        v ^= v >> 18
        out[i] = v & 0xFFFFFFFF
    return ((out[0] >> 5) * 67108864.0 + (out[1] >> 6)) / 9007199254740992.0


@numba.njit(**_JIT)
def argmin(c: np.ndarray) -> int:
    """``np.argmin`` of c [n] (n >= 1): the index of the first NaN, else of the first
    minimum."""
    k = 0
    for i in range(1, c.shape[0]):
        if math.isnan(c[k]):
            break
        if c[i] < c[k] or math.isnan(c[i]):
            k = i
    return k


@numba.njit(**_JIT)
def perturb_groups(P: np.ndarray, z: np.ndarray, dof_flat: np.ndarray, dof_ptr: np.ndarray,
                   std_flat: np.ndarray, scale: float, n_wide: int, wide: float,
                   best_flat: np.ndarray) -> None:
    """:func:`perturb` of every group of a level in one call, in place on ``P`` [n,33].

    Group g owns ``dof_flat[dof_ptr[g]:dof_ptr[g + 1]]`` (D_g DOFs, their ``std_flat`` and
    best so far ``best_flat`` alike); ``z`` [(n-1) * sum D_g] is one standard normal draw,
    group g's [n-1, D_g] block starting at ``(n - 1) * dof_ptr[g]``: the same numbers as
    one ``standard_normal((n - 1, D_g))`` per group in turn (a Generator fills in order)."""
    m = P.shape[0] - 1
    for g in range(dof_ptr.shape[0] - 1):
        d0, d1 = dof_ptr[g], dof_ptr[g + 1]
        nd = d1 - d0
        z0 = m * d0
        for i in range(m):
            for k in range(nd):
                step = z[z0 + i * nd + k] * (std_flat[d0 + k] * scale)
                if i < n_wide:
                    step = step * wide
                P[i + 1, dof_flat[d0 + k]] += step
        for k in range(nd):
            P[0, dof_flat[d0 + k]] = best_flat[d0 + k]


@numba.njit(**_JIT)
def level_round(P: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                dof_sign: np.ndarray, parents: np.ndarray, offsets: np.ndarray,
                dof_ptr_j: np.ndarray, dof_idx: np.ndarray, dof_axis: np.ndarray,
                chain: np.ndarray, joints: np.ndarray, pt_frames: np.ndarray,
                pt_locs: np.ndarray, bone_a: np.ndarray, bone_b: np.ndarray,
                bone_t: np.ndarray, sdf: np.ndarray, origin: np.ndarray, voxel: float,
                box_hi: np.ndarray, depth_cap: np.ndarray, starts: np.ndarray,
                counts: np.ndarray, blob_att: np.ndarray, targets: np.ndarray,
                blob_sigma: float, blob_weight: float, blob_cap: float,
                pair_a0: np.ndarray, pair_a1: np.ndarray, pair_b0: np.ndarray,
                pair_b1: np.ndarray, pair_skip: np.ndarray, pair_clear: np.ndarray,
                group_pairs: np.ndarray, dof_flat: np.ndarray, dof_ptr: np.ndarray,
                best_flat: np.ndarray, best_cost: np.ndarray, best_shape: np.ndarray,
                resample: bool, survival: float, betas: np.ndarray,
                seeds: np.ndarray) -> np.ndarray:
    """The rest of one annealing round of a level after its perturbation (and IK
    proposals), in place: ``ParticleFilterPose._search``'s voxel-only path in one call.

    Clip ``P`` [n,33] to ``lo``/``hi`` [33]; :func:`body_points`, :func:`voxel_point_costs`
    and :func:`group_costs` (their tables: :class:`KinematicTables`, :class:`LevelTables`;
    ``box_hi`` the field's ``_hi``); per group g (DOFs as in :func:`perturb_groups`) the
    best particle (``np.argmin``'s: the first minimum, or the first NaN) replaces
    ``best_flat``'s block, ``best_cost[g]`` and ``best_shape[g]`` when its cost is lower;
    with ``resample``, :func:`anneal_resample` of the group with the offset
    :func:`mt_first_double` of ``seeds[g]`` (``systematic_offset``'s integer draw).
    Returns the blob distances [G,n] (metres; NaN: no observed blob)."""
    clip_rows(P, lo, hi)
    att, pts = body_points(P, dof_sign, parents, offsets, dof_ptr_j, dof_idx, dof_axis,
                           chain, joints, pt_frames, pt_locs, bone_a, bone_b, bone_t)
    per_point = voxel_point_costs(pts, sdf, origin, voxel, box_hi, depth_cap)
    costs, shapes, gaps = group_costs(per_point, starts, counts, att, blob_att, targets,
                                      blob_sigma, blob_weight, blob_cap, pair_a0, pair_a1,
                                      pair_b0, pair_b1, pair_skip, pair_clear, group_pairs)
    for g in range(costs.shape[0]):
        c = costs[g]
        k = argmin(c)
        d0, d1 = dof_ptr[g], dof_ptr[g + 1]
        if c[k] < best_cost[g]:
            best_cost[g], best_shape[g] = c[k], shapes[g, k]
            for q in range(d0, d1):
                best_flat[q] = P[k, dof_flat[q]]
        if resample:
            anneal_resample(P, c, dof_flat[d0:d1], survival, betas,
                            mt_first_double(seeds[g]))
    return gaps


# ----------------------------------------------------------------------- tables
_NO_SEEDS = np.zeros(0, np.int64)


class KinematicTables:
    """The skeleton's forward-kinematics tables in the flat form :func:`body_points` takes."""

    def __init__(self, offsets: np.ndarray, dof_sign: np.ndarray) -> None:
        self.parents = np.asarray(JOINT_PARENTS, dtype=np.int64)
        self.offsets = np.ascontiguousarray(offsets, dtype=float)
        self.dof_sign = np.ascontiguousarray(dof_sign, dtype=float)
        ptr, idx, axis = [0], [], []
        for dofs in JOINT_DOFS:
            for i, ax, _ in dofs:
                idx.append(i)
                axis.append(ax)
            ptr.append(len(idx))
        self.dof_ptr = np.array(ptr, dtype=np.int64)
        self.dof_idx = np.array(idx, dtype=np.int64)
        self.dof_axis = np.array(axis, dtype=np.int64)
        nd = len(self.dof_sign) + 3
        self.chain = np.zeros((len(JOINT_PARENTS), nd), dtype=np.bool_)
        for j, par in enumerate(JOINT_PARENTS):
            self.chain[j] = self.chain[par] if par >= 0 else np.arange(nd) < 3
            self.chain[j, [i for i, _, _ in JOINT_DOFS[j]]] = True


def warm_up() -> None:
    """Compile (or load from the cache) every kernel once on tiny inputs, so that the
    first frame of a run is not charged with it."""
    from framework.skeleton import JOINT_NAMES

    nj = len(JOINT_NAMES)
    tab = KinematicTables(np.zeros((nj, 3)), np.ones(30))
    params = np.zeros((2, 33))
    att, pts = body_points(params, tab.dof_sign, tab.parents, tab.offsets, tab.dof_ptr,
                           tab.dof_idx, tab.dof_axis, tab.chain, np.arange(nj, dtype=np.int64),
                           np.zeros(2, np.int64), np.zeros((2, 3)), np.zeros(1, np.int64),
                           np.ones(1, np.int64), np.full(1, 0.5))
    joint_frames(params[0], tab.dof_sign, tab.parents, tab.offsets, tab.dof_ptr, tab.dof_idx,
                 tab.dof_axis)
    rot, pos = joint_frames_batch(params, tab.dof_sign, tab.parents, tab.offsets,
                                  tab.dof_ptr, tab.dof_idx, tab.dof_axis)
    frame_points(rot, pos, np.zeros(2, np.int64), np.zeros((2, 3)))
    sdf = np.zeros((3, 3, 3), np.float32)
    hi = np.full(3, 2 - 1e-6)
    per = voxel_point_costs(pts, sdf, np.zeros(3), 0.1, hi, np.full(1, np.inf))
    sdf_lookup(pts[0], sdf, np.zeros(3), 0.1, hi)
    occ = np.zeros((3, 3, 3), np.bool_)
    occ[1, 1, 1] = True
    signed_distance(occ, 0.1)
    _signed_distance32(occ, 0.1)
    pix = np.zeros((1, 2), np.int64)
    for clip in (True, False):
        amodal_window(pix, np.ones(1, np.bool_), np.zeros(1, np.int64), 0, 0, 2, 2,
                      np.ones((3, 3), np.uint8), np.ones((2, 2), np.bool_), clip,
                      np.uint8(1))
    voxel_centers(np.zeros((1, 3), np.int32), np.zeros(3), 0.1)
    ind = np.zeros((1, 3), np.int32)
    occupancy_box(ind, 3)
    person_voxels(ind, np.ones(1, np.bool_), np.zeros(3), 0.1)
    e = np.zeros(0, np.int64)
    group_costs(per, np.zeros(1, np.int64), np.ones(1, np.int64), att,
                np.full(1, -1, np.int64), np.zeros((1, 3)), 0.05, 1.0, 3.0, e, e, e, e,
                np.zeros(0), np.zeros(0), np.zeros((1, 0), np.bool_))
    betas = np.logspace(-3, 3, 61)
    annealing_weights(np.zeros(3), 0.4, betas)
    P = np.zeros((3, 33))
    dofs = np.arange(2, dtype=np.int64)
    anneal_resample(P, np.arange(3.0), dofs, 0.4, betas, 0.5)
    perturb(P, np.zeros((2, 2)), dofs, np.ones(2), 1.0, 1, 2.0, np.zeros(2))
    clip_rows(P, np.full(33, -1.0), np.full(33, 1.0))
    mt_first_double(1)
    argmin(np.zeros(3))
    ptr = np.array([0, 2], np.int64)
    perturb_groups(P, np.zeros(4), dofs, ptr, np.ones(2), 1.0, 1, 2.0, np.zeros(2))
    for seeds in (np.ones(1, np.int64), np.zeros(0, np.int64)):
        level_round(P, np.full(33, -1.0), np.full(33, 1.0), tab.dof_sign, tab.parents,
                    tab.offsets, tab.dof_ptr, tab.dof_idx, tab.dof_axis, tab.chain,
                    np.arange(nj, dtype=np.int64), np.zeros(2, np.int64), np.zeros((2, 3)),
                    np.zeros(1, np.int64), np.ones(1, np.int64), np.full(1, 0.5), sdf,
                    np.zeros(3), 0.1, hi, np.full(1, np.inf), np.zeros(1, np.int64),
                    np.ones(1, np.int64), np.full(1, -1, np.int64), np.zeros((1, 3)), 0.05,
                    1.0, 3.0, e, e, e, e, np.zeros(0), np.zeros(0),
                    np.zeros((1, 0), np.bool_), dofs, ptr, np.zeros(2), np.full(1, np.inf),
                    np.full(1, np.inf), len(seeds) > 0, 0.4, betas, seeds)


def skeleton_frames(sk, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sk.forward_frames(params)`` of a :class:`~plugins.pose.kinematics.Skeleton` and
    poses [K,33], compiled (:func:`joint_frames_batch`): the same bits, without the numpy
    path's per-joint calls (a few poses per call in ``body_calibration``'s residuals)."""
    global _STATIC
    if _STATIC is None:  # the skeleton-independent tables; offsets come from ``sk``
        _STATIC = KinematicTables(np.zeros((len(JOINT_PARENTS), 3)), sk._dof_sign)
    t = _STATIC
    return joint_frames_batch(np.ascontiguousarray(params, dtype=float),
                              np.ascontiguousarray(sk._dof_sign, dtype=float), t.parents,
                              np.ascontiguousarray(sk.offsets, dtype=float), t.dof_ptr,
                              t.dof_idx, t.dof_axis)


_STATIC: KinematicTables | None = None


def skeleton_capsules(sk, frames: tuple[np.ndarray, np.ndarray]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Capsule ends a, b [K,B,3] of ``sk.capsules(X, frames)`` from the joint frames of
    poses X (:func:`skeleton_frames`), compiled: the same bits."""
    rot, pos = frames
    return (frame_points(rot, pos, sk.capsule_frames_a, sk.capsule_local_a),
            frame_points(rot, pos, sk.capsule_frames_b, sk.capsule_local_b))


def skeleton_blobs(sk, frames: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Blob points [K,5,3] of ``sk.blob_points(X, frames)``, compiled: the same bits."""
    return frame_points(frames[0], frames[1], sk.blob_frames, sk.blob_local)


def forward_frames(tab: KinematicTables, params: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`joint_frames` of params [33] with a skeleton's tables."""
    return joint_frames(np.ascontiguousarray(params, dtype=float), tab.dof_sign, tab.parents,
                        tab.offsets, tab.dof_ptr, tab.dof_idx, tab.dof_axis)


class LevelTables:
    """Index tables of one level's groups for :func:`body_points` and :func:`group_costs`.

    Built once per (skeleton, level) from a :class:`~plugins.pose.body_model.BodyModel`
    and the level's groups (objects with ``caps``, ``cap_depth``, ``part``, ``limb``):
    the attached points are the capsule ends of the groups' capsules and of their
    collision partners, then the blob points (``PARTS`` order and the head centre).
    """

    def __init__(self, body, groups) -> None:
        from plugins.pose.body_model import _CI, LIMB_COLLISIONS

        nb = body._nb
        limbs = tuple(g.limb for g in groups if g.limb is not None)
        pairs = list(dict.fromkeys(pr for limb in limbs for pr in LIMB_COLLISIONS[limb]))
        caps = sorted({int(c) for g in groups for c in g.caps}
                      | {_CI[x] for x, _, _ in pairs} | {_CI[y] for _, _, y in pairs})
        # blob points: each group's part, and the head centre for the torso level (what
        # _costs may pull to); the frames of the others are not computed
        from plugins.pose.body_model import HEAD

        parts = sorted({int(g.part) for g in groups}
                       | ({HEAD} if any(g.limb is None for g in groups) else set()))
        sel = [c for c in caps] + [nb + c for c in caps] + [2 * nb + k for k in parts]
        self.pt_frames = np.ascontiguousarray(body._frames[sel], dtype=np.int64)
        self.pt_locs = np.ascontiguousarray(body._locs[sel], dtype=float)
        end_a = {c: i for i, c in enumerate(caps)}
        end_b = {c: len(caps) + i for i, c in enumerate(caps)}
        # att index of blob point k (0..5; -1 = not computed)
        self.blob_index = np.full(6, -1, dtype=np.int64)
        self.blob_index[parts] = 2 * len(caps) + np.arange(len(parts))
        ba, bb, bt = [], [], []
        starts, counts = [], []
        for g in groups:
            starts.append(len(ba))
            for c in g.caps.tolist():
                for t in body.t.tolist():
                    ba.append(end_a[c])
                    bb.append(end_b[c])
                    bt.append(t)
            counts.append(len(ba) - starts[-1])
        self.bone_a = np.array(ba, dtype=np.int64)
        self.bone_b = np.array(bb, dtype=np.int64)
        self.bone_t = np.array(bt, dtype=float)
        self.starts = np.array(starts, dtype=np.int64)
        self.counts = np.array(counts, dtype=np.int64)
        self.depth_cap = np.ascontiguousarray(np.concatenate([g.cap_depth for g in groups]),
                                              dtype=float)
        need: set[int] = set()
        for j in self.pt_frames.tolist():
            while j >= 0 and j not in need:
                need.add(j)
                j = JOINT_PARENTS[j]
        self.joints = np.array(sorted(need), dtype=np.int64)  # parents have lower indices
        self.pair_a0 = np.array([end_a[_CI[x]] for x, _, _ in pairs], dtype=np.int64)
        self.pair_a1 = np.array([end_b[_CI[x]] for x, _, _ in pairs], dtype=np.int64)
        self.pair_b0 = np.array([end_a[_CI[y]] for _, _, y in pairs], dtype=np.int64)
        self.pair_b1 = np.array([end_b[_CI[y]] for _, _, y in pairs], dtype=np.int64)
        self.pair_skip = np.array([f for _, f, _ in pairs], dtype=float)
        self.pair_clear = np.array([body.radii[_CI[x]] + body.radii[_CI[y]] - body.tolerance
                                    for x, _, y in pairs], dtype=float)
        self.group_pairs = np.zeros((len(groups), len(pairs)), dtype=np.bool_)
        for gi, g in enumerate(groups):
            if g.limb is not None:
                for pr in LIMB_COLLISIONS[g.limb]:
                    self.group_pairs[gi, pairs.index(pr)] = True
        self.kin = KinematicTables(body.sk.offsets, body._dof_sign)
        # the groups' DOFs and noise stds, flat (:func:`perturb_groups`, :func:`level_round`)
        self.dof_flat = np.concatenate([np.asarray(g.dofs, dtype=np.int64) for g in groups])
        self.dof_ptr = np.cumsum([0] + [len(g.dofs) for g in groups]).astype(np.int64)
        self.std_flat = np.concatenate([np.asarray(g.std, dtype=float) for g in groups])

    def round(self, P: np.ndarray, lo: np.ndarray, hi: np.ndarray, field,
              blob_att: np.ndarray, targets: np.ndarray, blob_sigma: float,
              blob_weight: float, blob_cap: float, best_flat: np.ndarray,
              best_cost: np.ndarray, best_shape: np.ndarray, survival: float,
              betas: np.ndarray, seeds: np.ndarray | None) -> np.ndarray:
        """:func:`level_round` with these tables and the person's ``DistanceField``;
        ``seeds`` None: the last round (no resampling). Returns the blob distances [G,n]."""
        k = self.kin
        return level_round(P, lo, hi, k.dof_sign, k.parents, k.offsets, k.dof_ptr,
                           k.dof_idx, k.dof_axis, k.chain, self.joints, self.pt_frames,
                           self.pt_locs, self.bone_a, self.bone_b, self.bone_t, field.sdf,
                           field.origin, field.voxel_size, field._hi, self.depth_cap,
                           self.starts, self.counts, blob_att, targets, blob_sigma,
                           blob_weight, blob_cap, self.pair_a0, self.pair_a1, self.pair_b0,
                           self.pair_b1, self.pair_skip, self.pair_clear, self.group_pairs,
                           self.dof_flat, self.dof_ptr, best_flat, best_cost, best_shape,
                           seeds is not None, survival, betas,
                           _NO_SEEDS if seeds is None else seeds)

    def points(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`body_points` of params [n,33]: attached points [n,M,3], bone points
        [n,K,3]."""
        k = self.kin
        return body_points(params, k.dof_sign, k.parents, k.offsets, k.dof_ptr, k.dof_idx,
                           k.dof_axis, k.chain, self.joints, self.pt_frames, self.pt_locs,
                           self.bone_a, self.bone_b, self.bone_t)

    def blob_targets(self, groups, blobs: dict[str, np.ndarray]
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The blob each group is pulled to this frame: att indices [G] (-1 = none) and
        the observed positions [G,3] (``ParticleFilterPose._costs``' rule: the torso
        group's target is the refined head centre when there is one, else the face)."""
        from framework.data import PARTS
        from plugins.pose.body_model import HEAD

        idx = np.full(len(groups), -1, dtype=np.int64)
        targets = np.zeros((len(groups), 3))
        for gi, g in enumerate(groups):
            k, part = g.part, PARTS[g.part]
            if g.limb is None and "head" in blobs:  # refined head replaces the face
                k, part = HEAD, "head"
            if part in blobs:
                idx[gi] = self.blob_index[k]
                targets[gi] = blobs[part]
        return idx, targets

    def costs(self, per_point: np.ndarray, att: np.ndarray, blob_att: np.ndarray,
              targets: np.ndarray, blob_sigma: float, blob_weight: float, blob_cap: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`group_costs`; ``blob_att``, ``targets``: :meth:`blob_targets`."""
        return group_costs(per_point, self.starts, self.counts, att, blob_att, targets,
                           blob_sigma, blob_weight, blob_cap, self.pair_a0, self.pair_a1,
                           self.pair_b0, self.pair_b1, self.pair_skip, self.pair_clear,
                           self.group_pairs)
