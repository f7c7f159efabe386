"""Shared machinery of the colour-blob plugins (no hooks here).

Three pieces, used by ``skin_color`` and ``example_based`` alike:

``label_sparse``
    closing and connected components of a per-kind colour mask, on its non-empty rows
    and columns only -> centroids, areas, mean colours, boxes, with area limits
    (``ColorBlobStage`` runs it once per kind on a canvas of all the views).

``MultiViewFuser`` (2D -> 3D, per kind)
    1. every pair of blobs of the same kind in two different views gives a candidate:
       the midpoint of the shortest segment between their back-projected rays
       (``Camera.ray`` geometry on undistorted points), kept when the rays pass within
       ``max_ray_dist`` metres and the midpoint lies in or next to the visual hull
       (``hull_margin`` voxels around an occupied voxel);
    2. each candidate is projected into every view; a view is consistent when a blob of
       the kind lies within ``max_reproj_px`` pixels;
    3. greedily, the candidate with the most consistent *unused* 2D blobs is
       triangulated by linear DLT (normalised, undistorted coordinates) from those
       views; the worst view is dropped while its reprojection error exceeds
       ``max_reproj_px`` (outlier rejection), views that agree with the final point are
       added, and its 2D blobs are marked used. A 3D blob needs ``min_views`` views.

``IdentityTracker`` (3D blobs -> part + person ids)
    *First frame*: the people are apart, so the occupied voxels are split into
    connected components (``VoxelVolume.components``, 26-connectivity); the
    ``num_persons`` largest are ordered by centroid x, then y, and become persons 1..P
    (if fewer components than people exist, the voxels are split by a deterministic
    k-means in x/y). Each blob takes the person of its nearest occupied voxel. Per
    person the shoe blobs are feet, the highest skin blob is the face and the other skin
    blobs are hands.

    *Right vs left* (documented rule): the person's facing direction ``f`` is the
    horizontal offset of the face blob from the centroid of the person's voxels at face
    height (the face is skin on the front of the head); if that offset is shorter than
    ``face_offset_min`` metres (a head that is skin all round, or a coarse hull), the
    person is taken to face the centroid of the other people (interacting people face
    each other); a lone person with no face offset faces +y. The person's right is
    ``f x z_up``; of two hands (feet) the one further along the right axis is the right
    one, a single hand (foot) goes by the sign.

    *Later frames*: tracks (person, part) keep their position, a constant-velocity
    estimate (per-frame displacement, smoothed; damped and coasted while unseen) and
    colour. Each frame:

    1. *Voxel components as identity* (the people apart): the occupied voxels are split
       into 26-connected components; when the ``num_persons`` largest are all
       body-sized (each >= 20% of the largest), every track votes for the component its
       prediction lies in (the face counts double), the best assignment of components
       to people must beat every other one and each component centroid must lie within
       ``component_gate`` of its person's anchor. Then a blob inside person X's
       component can only be X's. This is what restores identities as soon as two
       people separate after a handshake or a touch, whatever the tracks did while
       they were one blob of voxels.
    2. Blobs of a kind are matched to tracks of that kind by the Hungarian method on
       ``distance to the prediction + anchor_weight * horizontal distance to the part's
       body anchor + color_weight * colour difference``. The body anchor is the mean of
       the person's face and feet tracks, shifted along the person's right axis for the
       hands (+-0.2 m, the shoulders) and feet (+-0.1 m): when two clasped hands part,
       each goes to the body side it hangs from. The gate is adaptive:
       ``min(max_jump, min_jump + speed_gate * speed)`` around the prediction (a part at
       rest cannot take a ghost 0.15 m away, a moving one is followed).
    3. A track left unmatched whose prediction is within ``min(merge_gate, its gate)``
       of a blob taken by another person joins that blob (only where the people touch,
       i.e. not inside a person's own component; a merged blob carries both identities,
       and both people's part labels apply: ``part`` is the common part, or the part of
       the lowest person id when they differ).
    4. A free blob closer than ``resolve_dist`` (hands; x2 for shoes) to a matched
       blob of its kind is a duplicate (a triangulation of merged 2D blobs) and starts
       nothing. Remaining tracks may re-acquire a free blob within twice their gate, or
       within ``reacquire_gate`` inside their own person's component; a free blob next
       to a person that lacks a part of its kind starts that track (same part rule as
       the first frame; never for a person whose component it is not in).
    5. Two output blobs of one kind of different people closer than ``resolve_dist``
       (x2 for shoes) cannot be two parts: they become one merged blob (the one seen
       in more views), so no identity rides on an arbitrary pick between them.
    6. Facing directions are re-estimated from each observed face blob (offset from the
       voxels at face height within 0.2 m, smoothed). A track seen nowhere is output at
       its coasted position with ``observed=False``. Per person there is at most one
       output blob per part.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from framework.data import PARTS, Blob2D, Blob3D, BlobDetections, FrameResult, VoxelVolume
from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.stages import BlobStage, SequenceInfo
from plugins.reconstruction.components import volume_components

KINDS: tuple[str, ...] = ("skin", "shoe")
FAR = 1.0e6  # normalised image coordinate of a missing blob (no real blob is near it)
PART_KIND: dict[str, str] = {
    "face": "skin",
    "right_hand": "skin",
    "left_hand": "skin",
    "right_foot": "shoe",
    "left_foot": "shoe",
}
UP = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- 2D blobs


def _near_rows(ind: np.ndarray, r: int) -> np.ndarray:
    """Indices of the entries of a 1D indicator ``ind`` within ``r`` >= 1 of a non-zero
    one."""
    return np.flatnonzero(np.convolve(ind > 0, np.ones(2 * r + 1), mode="same") > 0.5)


def label_sparse(
    mask: np.ndarray,
    images: np.ndarray,
    kernel: np.ndarray | None,
    radius: int,
    min_area: float,
    max_area: float,
    offset: np.ndarray | None = None,
    regions: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closing and 8-connected components of a sparse mask, on its non-empty part only.

    The rows and columns further than ``2 * radius + 1`` (1 without closing) from every
    mask pixel are dropped before the closing and the labelling: a closed pixel lies
    within ``radius`` of a mask pixel and its closing sees only pixels within
    ``2 * radius``, and every dropped run keeps an empty line on each side, so the result
    is the closing and labelling of the whole mask, and a component never spans a
    dropped row or column (its offset is one shift).

    Args:
        mask: [H,W] uint8 (non-zero = colour class).
        images: the RGB pixels under the mask, for the mean colours: [H,W,3] uint8
            aligned with the mask, or, with ``offset``, [N,H',W',3] uint8 of which mask
            pixel (r, c) shows ``images[view, r + dy, c + dx]`` (``offset`` of column c).
        kernel: structuring element of the closing (None = no closing).
        radius: the kernel's radius, pixels.
        min_area, max_area: area limits, pixels.
        offset: [W,3] int (dx, dy, view) per mask column (a canvas of several views side
            by side); the centroids and boxes are returned in the coordinates of those
            images.
        regions: [B,4] int (x, y, w, h), disjoint boxes of the mask that are images of
            their own: outside them the closing works as OpenCV's does beyond an image's
            border (the dilation ignores those pixels, the erosion takes them as set) and
            the result there is empty. None = the mask is one image.

    Returns:
        centroids [K,2] (x, y), areas [K], mean colours [K,3], boxes [K,4] int
        (x, y, w, h), and the view of each blob [K] (0 without ``offset``). Centroids
        and colours are exact sums of integers divided once, and the order is by view,
        box top, box left, centroid y, x: neither depends on how the mask was cut.
    """
    empty = (np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4), np.int64),
             np.zeros(0, np.int64))
    # the closing of a pixel sees 2r around it; one more empty line keeps apart the
    # components on the two sides of a dropped run
    reach = 2 * radius + 1 if kernel is not None else 1
    pix = cv2.findNonZero(mask)
    if pix is None:
        return empty
    # [P,1,2] or [P,2] depending on the OpenCV version; contiguous x and y rows: index
    # arrays with a stride are slow
    xs, ys = pix.reshape(-1, 2).T.copy()
    # the kept rows and columns, and the mask on them, from the (few) mask pixels
    ri = _near_rows(np.bincount(ys, minlength=mask.shape[0]), reach)
    ci = _near_rows(np.bincount(xs, minlength=mask.shape[1]), reach)
    rpos = np.zeros(mask.shape[0], dtype=np.intp)
    cpos = np.zeros(mask.shape[1], dtype=np.intp)
    rpos[ri] = np.arange(len(ri))
    cpos[ci] = np.arange(len(ci))
    width = len(ci)
    sub = np.zeros(len(ri) * width, dtype=np.uint8)
    sub[rpos[ys] * width + cpos[xs]] = 255
    sub = sub.reshape(len(ri), width)
    if kernel is not None and regions is None:
        sub = cv2.morphologyEx(sub, cv2.MORPH_CLOSE, kernel)
    elif kernel is not None:
        outside = np.full(sub.shape, 255, dtype=np.uint8)  # 255 outside every region
        r0, r1 = np.searchsorted(ri, [regions[:, 1], regions[:, 1] + regions[:, 3]])
        c0, c1 = np.searchsorted(ci, [regions[:, 0], regions[:, 0] + regions[:, 2]])
        for a, b, c, d in zip(r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist(), strict=True):
            outside[a:b, c:d] = 0
        sub = cv2.subtract(cv2.erode(cv2.bitwise_or(cv2.dilate(sub, kernel), outside),
                                     kernel), outside)
    if kernel is not None:  # closing only adds pixels
        xs, ys = cv2.findNonZero(sub).reshape(-1, 2).T.copy()
    else:
        xs, ys = cpos[xs], rpos[ys]
    # labels only: the statistics come from the (few) pixels, faster than OpenCV's;
    # 32-bit labels: OpenCV writes them faster than 16-bit ones (measured here, ~20 %)
    n, labels = cv2.connectedComponents(sub, connectivity=8, ltype=cv2.CV_32S)
    lab = np.take(labels.ravel(), ys * width + xs)
    area = np.bincount(lab, minlength=n)  # [n]; 0 for the background (never in pix)
    keep = np.nonzero((area >= max(min_area, 1)) & (area <= max_area))[0]
    if keep.size == 0:
        return empty
    # boxes: pixels grouped by label (a stable radix sort keeps the raster order within
    # a label, so a group starts on its top row and ends on its bottom row)
    order = np.argsort(lab, kind="stable")
    start = np.concatenate([[0], np.cumsum(area[1:-1])])  # groups of labels 1..n-1
    gx, gy = xs[order], ys[order]
    box = np.stack([np.minimum.reduceat(gx, start), gy[start],
                    np.maximum.reduceat(gx, start), gy[start + area[1:] - 1]], 1)
    box = box[keep - 1].astype(np.int64)
    box[:, 2:] += 1 - box[:, :2]  # (x, y, w, h)
    lab = lab.astype(np.intp)
    # centroid and mean colour of every component from its pixels only
    row, col = ri[ys], ci[xs]  # mask coordinates
    if images.ndim == 3:
        flat = row * images.shape[1] + col
    else:
        off = offset[col]
        h, w = images.shape[1:3]
        flat = (off[:, 2] * h + row + off[:, 1]) * w + col + off[:, 0]
    px = np.take(images.reshape(-1, 3), flat, axis=0)
    count = area[keep]
    box[:, 0] = ci[box[:, 0]]  # back to mask coordinates: one shift per component
    box[:, 1] = ri[box[:, 1]]
    sums = np.stack([np.bincount(lab, col, minlength=n),
                     np.bincount(lab, row, minlength=n)], 1)[keep]
    view = np.zeros(len(keep), dtype=np.int64)
    if offset is not None:
        shift = offset[box[:, 0]]
        view = shift[:, 2]
        box[:, :2] += shift[:, :2]
        sums += count[:, None] * shift[:, :2]  # exact: integers
    cent = sums / count[:, None]
    colors = np.stack([np.bincount(lab, px[:, c], minlength=n) for c in range(3)], 1)
    colors = colors[keep] / count[:, None]
    order = np.lexsort((cent[:, 0], cent[:, 1], box[:, 0], box[:, 1], view))
    return (cent[order], count[order].astype(np.float64), colors[order], box[order],
            view[order])


def column_parts(occupied: np.ndarray, margin: int) -> list[tuple[int, int]]:
    """Column ranges [a, b) that cover every occupied column of a box, cut inside the runs
    of at least ``2 * margin + 1`` empty columns so that each part keeps ``margin`` empty
    columns on a cut side: a closing of radius r and ``margin >= 2r + 1`` then sees,
    near the pixels of a part, what it saw in the whole box."""
    return column_parts_many([occupied], margin)[0]


def column_parts_many(occupied: list[np.ndarray], margin: int) -> list[list[tuple[int, int]]]:
    """``column_parts`` of several boxes (bool [w_i] each) in one pass over all of them."""
    lens = np.array([len(o) for o in occupied], dtype=np.int64)
    # the boxes one after the other, each after one occupied separator column: an empty
    # run never spans two boxes
    first = np.cumsum(lens + 1) - lens  # where each box starts
    cat = np.ones(int(first[-1] + lens[-1]) + 1 if len(lens) else 1, dtype=np.int8)
    for o, a in zip(occupied, first.tolist(), strict=True):
        cat[a:a + len(o)] = o
    edge = np.diff(np.concatenate([[1], cat, [1]]) == 0).nonzero()[0]  # run starts, ends
    s, e = edge[0::2], edge[1::2]
    box = np.searchsorted(first, s, side="right") - 1
    # runs at a box's edge are never cut (nothing lies beyond them)
    cut = (e - s >= 2 * margin + 1) & (s > first[box]) & (e < first[box] + lens[box])
    parts: list[list[tuple[int, int]]] = [[] for _ in occupied]
    start = [0] * len(occupied)
    for b, a, z in zip(box[cut].tolist(), (s[cut] - first[box[cut]]).tolist(),
                       (e[cut] - first[box[cut]]).tolist(), strict=True):
        parts[b].append((start[b], a + margin))
        start[b] = z - margin
    for b, n in enumerate(lens.tolist()):
        parts[b].append((start[b], n))
    return parts


# ----------------------------------------------------------------------------- geometry


def _norm(x: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """Euclidean norm along ``axis``: the arithmetic of ``np.linalg.norm(x, axis=axis)``
    (same bits) without its argument handling, which dominates on the small arrays of
    the per-blob loops."""
    return np.sqrt(np.add.reduce(x * x, axis=axis, keepdims=keepdims))



def triangulate_dlt(xn: np.ndarray, Rt: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation from normalised image coordinates.

    Args:
        xn: [k,2] undistorted normalised coordinates (x/z, y/z) in k >= 2 views.
        Rt: [k,3,4] world-to-camera matrices [R | t] of those views.

    Returns:
        [3] world point, metres.
    """
    return triangulate_rows(dlt_rows(xn, Rt).reshape(-1, 4))


def dlt_rows(xn: np.ndarray, Rt: np.ndarray) -> np.ndarray:
    """[...,2,4] the two DLT equations (rows of A in A X = 0) of each observation: xn
    [...,2] normalised coordinates seen by cameras Rt [...,3,4]."""
    return xn[..., :, None] * Rt[..., 2:3, :] - Rt[..., :2, :]


def triangulate_rows(A: np.ndarray) -> np.ndarray:
    """[3] least-squares point of the homogeneous system A [2k,4] X = 0 (``dlt_rows``)."""
    _, _, vt = np.linalg.svd(A)
    X = vt[-1]
    return X[:3] / X[3]


@functools.lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, k=1)``: the index pairs i < j of n items."""
    return np.triu_indices(n, k=1)


@functools.lru_cache(maxsize=8)
def _offsets(margin: int) -> np.ndarray:
    """[(2m+1)^3, 3] integer offsets of a voxel neighbourhood."""
    r = np.arange(-margin, margin + 1)
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)


def near_hull(points: np.ndarray, volume: VoxelVolume | None, dense: np.ndarray | None,
              margin: int) -> np.ndarray:
    """bool [Q]: points [Q,3] (m) lie in an occupied voxel or within ``margin`` voxels of
    one. Without a volume every point passes."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if volume is None or dense is None:
        return np.ones(len(points), dtype=bool)
    idx = np.floor((points - volume.origin) / volume.voxel_size).astype(np.int64)
    nb = idx[:, None, :] + _offsets(margin)[None]
    shape = np.asarray(volume.shape)
    inside = np.all((nb >= 0) & (nb < shape), axis=2)
    nb = np.clip(nb, 0, shape - 1)
    occ = dense[nb[..., 0], nb[..., 1], nb[..., 2]] & inside
    return occ.any(axis=1)


class HullMask:
    """``near_hull`` as one table look-up per point: the occupied voxels dilated by a
    (2m+1)^3 cube, stored over the occupied bounding box grown by ``margin`` voxels
    (every point that passes lies in it). Built once per frame, shared by the candidate
    test and the test of each triangulated blob.

    Args:
        volume: the frame's voxels (may be empty: then no point passes).
        margin: m, voxels.
        dense: ``volume.dense()`` if at hand (its box is copied instead of scattering
            the voxels).
    """

    def __init__(self, volume: VoxelVolume, margin: int, dense: np.ndarray | None = None
                 ) -> None:
        self.origin = volume.origin
        self.voxel_size = float(volume.voxel_size)
        if len(volume) == 0:
            self.lo = np.zeros(3, dtype=np.int64)
            self.grid = np.zeros((0, 0, 0), dtype=bool)
            self._shape = self.grid.shape
            self._origin = [float(v) for v in self.origin]
            self._table()
            return
        lo, hi = volume.box()
        self.lo = lo - margin
        grid = np.zeros(hi + margin - self.lo, dtype=bool)
        if dense is not None:
            grid[margin:-margin or None, margin:-margin or None, margin:-margin or None] = \
                dense[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        else:
            grid[tuple((volume.indices - self.lo).T)] = True
        # dilation by the cube = one 1D dilation per axis (OR of shifted copies)
        for axis in range(3):
            src = grid.copy()
            for s in range(1, margin + 1):
                a = [slice(None)] * 3
                b = [slice(None)] * 3
                a[axis], b[axis] = slice(s, None), slice(None, -s)
                grid[tuple(a)] |= src[tuple(b)]
                grid[tuple(b)] |= src[tuple(a)]
        self.grid = grid
        self._shape = grid.shape
        self._origin = [float(v) for v in self.origin]
        self._table()

    def _table(self) -> None:
        # the grid with a layer of empty cells around it, flat: a point outside the grid
        # is clipped onto that layer, so a look-up needs no inside test
        padded = np.pad(self.grid, 1)
        self._flat = padded.ravel()
        self._top = np.array(padded.shape) - 1
        self._strides = np.array([padded.shape[1] * padded.shape[2], padded.shape[2], 1])

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """bool [Q]: points [Q,3] (m) within ``margin`` voxels of an occupied voxel."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        idx = np.floor((points - self.origin) / self.voxel_size).astype(np.int64) - (
            self.lo - 1)
        np.clip(idx, 0, self._top, out=idx)
        return self._flat[idx @ self._strides]

    def contains(self, point: np.ndarray) -> bool:
        """``self(point[None])[0]`` for one point [3] in plain Python (no array set-up):
        the same float operations, so the same answer."""
        i = [math.floor((float(p) - o) / self.voxel_size) - int(lo)
             for p, o, lo in zip(point, self._origin, self.lo, strict=True)]
        if any(v < 0 or v >= n for v, n in zip(i, self._shape, strict=True)):
            return False
        return bool(self.grid[i[0], i[1], i[2]])


def hull_mask(volume: VoxelVolume | None, dense: np.ndarray | None, margin: int
              ) -> HullMask | None:
    """``HullMask`` of ``volume`` (None, i.e. every point passes, when volume or dense is
    None, as in ``near_hull``)."""
    if volume is None or dense is None:
        return None
    return HullMask(volume, margin, dense)


def _near(points: np.ndarray, hull: HullMask | None) -> np.ndarray:
    """bool [Q]: ``hull(points)``, all True without a hull."""
    if hull is None:
        return np.ones(len(points), dtype=bool)
    return hull(points)


def _row_keys(near: np.ndarray, bmax: int) -> np.ndarray:
    """One integer per row of ``near`` [C,N] (values -1..bmax-1), equal iff the rows are:
    ``np.unique`` on these is much faster than ``np.unique(near, axis=0)`` and gives the
    same first occurrences. Falls back to the rows themselves when the key would
    overflow int64."""
    base = bmax + 1
    if near.shape[1] * math.log2(base) >= 62:  # pragma: no cover - e.g. 8 views, > 200 blobs
        return np.unique(near, axis=0, return_inverse=True)[1].ravel()
    weights = base ** np.arange(near.shape[1], dtype=np.int64)
    return (near.astype(np.int64) + 1) @ weights


@dataclass
class _Views:
    """Per-kind 2D blobs of one frame, padded to [N,B] arrays."""

    xn: np.ndarray  # [N,B,2] normalised undistorted centroids (NaN padding)
    count: np.ndarray  # [N] blobs per view
    area: np.ndarray  # [N,B] pixels (0 padding)
    color: np.ndarray  # [N,B,3] mean RGB
    rows: np.ndarray  # [N,B,2,4] DLT equations of each blob (``dlt_rows``)
    far: np.ndarray  # [2,N,B] x and y of xn, padding far away (FAR) instead of NaN


class MultiViewFuser:
    """Match 2D blobs of one kind across views and triangulate them (see module doc).

    Args:
        max_ray_dist: max distance between two back-projected rays of a match, metres.
        max_reproj_px: max reprojection error of a view that supports a 3D blob, pixels.
        min_views: views a 3D blob needs.
        hull_margin: a 3D blob must lie within this many voxels of an occupied voxel.
    """

    def __init__(self, max_ray_dist: float = 0.05, max_reproj_px: float = 6.0,
                 min_views: int = 2, hull_margin: int = 1) -> None:
        if max_ray_dist <= 0 or max_reproj_px <= 0:
            raise ConfigError("blobs: max_ray_dist and max_reproj_px must be positive")
        if min_views < 2:
            raise ConfigError(f"blobs.min_views must be >= 2 to triangulate, got {min_views}")
        if hull_margin < 0:
            raise ConfigError(f"blobs.hull_margin must be >= 0 voxels, got {hull_margin}")
        self.max_ray_dist = float(max_ray_dist)
        self.max_reproj_px = float(max_reproj_px)
        self.min_views = int(min_views)
        self.hull_margin = int(hull_margin)

    def prepare(self, rig: CameraRig) -> None:
        self.rig = rig
        self.R = np.stack([c.R for c in rig])  # [N,3,3]
        self.t = np.stack([c.t for c in rig])  # [N,3]
        self.Rt = np.concatenate([self.R, self.t[:, :, None]], axis=2)  # [N,3,4]
        self.RT = np.ascontiguousarray(self.R.transpose(0, 2, 1))  # [N,3,3] R^T per view
        self.centers = np.stack([c.center for c in rig])
        # squared distances between camera centres [N,N], m^2
        self.center_gap2 = ((self.centers[:, None] - self.centers[None]) ** 2).sum(2)
        self.focal = np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in rig])  # px per unit

    # -- per frame

    def _views(self, per_view: list[list[Blob2D]]) -> _Views:
        blobs = [b for bl in per_view for b in bl]
        return self._views_flat(np.array([b.center for b in blobs], dtype=np.float64),
                                np.array([b.area for b in blobs], dtype=np.float64),
                                np.array([b.color for b in blobs], dtype=np.float64),
                                np.array([b.view for b in blobs], dtype=np.int64))

    def _views_flat(self, center: np.ndarray, area: np.ndarray, color: np.ndarray,
                    view: np.ndarray) -> _Views:
        """``_Views`` of K blobs given as arrays in view order: centres [K,2] px, areas
        [K], colours [K,3], views [K] (non-decreasing)."""
        n = len(self.rig)
        count = np.bincount(view, minlength=n).astype(np.int64)
        bmax = max(int(count.max(initial=0)), 1)
        first = np.cumsum(count) - count
        rank = np.arange(len(view)) - first[view]  # index of each blob within its view
        xn = np.full((n, bmax, 2), np.nan)
        pts = center.reshape(-1, 1, 2)
        for v in np.flatnonzero(count).tolist():
            cam = self.rig[v]
            a = int(first[v])
            xn[v, : count[v]] = cv2.undistortPoints(pts[a:a + count[v]], cam.K,
                                                    cam.dist).reshape(-1, 2)
        area_p = np.zeros((n, bmax))
        area_p[view, rank] = area
        color_p = np.zeros((n, bmax, 3))
        color_p[view, rank] = color.reshape(-1, 3)
        far = np.where(np.isnan(xn), FAR, xn).transpose(2, 0, 1).copy()
        return _Views(xn, count, area_p, color_p, dlt_rows(xn, self.Rt[:, None]), far)

    def _project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points [C,3] -> normalised coords [N,C,2] and depth [N,C]."""
        pc = X @ self.RT + self.t[:, None, :]
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = pc[..., :2] / z[..., None]
        return xy, z

    @staticmethod
    def _sq_dists(xy: np.ndarray, vw: _Views) -> np.ndarray:
        """[N,C,B] squared normalised distance of projected points xy [N,C,2] to every blob
        of every view (padding: ~FAR^2, never within a threshold)."""
        # x and y apart: [N,C,B] arrays broadcast much faster than [N,C,B,2] ones
        dx = xy[:, :, 0, None] - vw.far[0][:, None, :]
        dy = xy[:, :, 1, None] - vw.far[1][:, None, :]
        return dx * dx + dy * dy

    def _closest(self, d2: np.ndarray, z: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest blob per view from ``_sq_dists`` d2 [N,C,B] and depths z [N,C], before
        any threshold: index [N,C], error [N,C] in pixels, in front of the camera [N,C]."""
        j = np.argmin(d2, axis=2)  # [N,C]
        err = np.sqrt(d2.min(axis=2)) * self.focal[:, None]
        return j, err, z > 1e-6

    @staticmethod
    def _threshold(j: np.ndarray, err: np.ndarray, front: np.ndarray, thr: float
                   ) -> tuple[np.ndarray, np.ndarray]:
        """``_closest`` -> (index [C,N], -1 beyond ``thr`` px or behind; error [C,N])."""
        return np.where((err <= thr) & front, j, -1).T, err.T

    def _candidates(self, vw: _Views, hull: HullMask | None) -> np.ndarray:
        """Ray-pair midpoints [C,3] that pass the ray-distance and hull tests."""
        views = np.repeat(np.arange(len(vw.count)), vw.count)
        if views.size < 2:
            return np.zeros((0, 3))
        xn = np.concatenate([vw.xn[v, : c] for v, c in enumerate(vw.count)], axis=0)
        d_cam = np.concatenate([xn, np.ones((len(xn), 1))], axis=1)
        d = np.einsum("bji,bj->bi", self.R[views], d_cam)  # R^T d_cam
        d /= _norm(d, axis=1, keepdims=True)
        o = self.centers[views]
        i, j = _pairs(len(views))
        keep = views[i] != views[j]
        i, j = i[keep], j[keep]
        # the dot products of every pair from two small tables (rays . rays, rays . camera
        # centres) instead of [pairs, 3] arithmetic; w0 = o_i - o_j
        dots, reach = d @ d.T, d @ o.T
        b = dots[i, j]  # d_i . d_j
        dd = reach[i, i] - reach[i, j]  # d_i . w0
        e = reach[j, i] - reach[j, j]  # d_j . w0
        den = 1.0 - b * b
        ok = den > 1e-9
        den = np.where(ok, den, 1.0)
        s = (b * e - dd) / den
        t = (e - b * dd) / den
        # |w0 + s d_i - t d_j|^2 of unit rays, for every pair; the points only for the kept
        gap2 = self.center_gap2[views[i], views[j]] + s * s + t * t + 2.0 * (
            s * dd - t * e - s * t * b)
        ok &= (s > 0) & (t > 0) & (gap2 <= self.max_ray_dist ** 2)
        i, j, s, t = i[ok], j[ok], s[ok, None], t[ok, None]
        mid = 0.5 * ((o[i] + s * d[i]) + (o[j] + t * d[j]))
        return mid[_near(mid, hull)]

    def _refine(self, views: np.ndarray, blob: np.ndarray, vw: _Views, thr: float):
        """DLT from (views, blob) pairs, dropping the worst view while its error exceeds
        ``thr`` px. Returns (X, views, blob, errors_px, near) or None when too few views
        remain; near [N] is the nearest blob to X's projection in every view within
        ``thr`` px (-1: none, or behind the camera), from the same projection and
        distance table (``_closest`` / ``_threshold``)."""
        while len(views) >= self.min_views:
            X = triangulate_rows(vw.rows[views, blob].reshape(-1, 4))
            xy, z = self._project(X[None])
            d2 = self._sq_dists(xy, vw)  # [N,1,B] to every blob of every view
            err = np.sqrt(d2[views, 0, blob]) * self.focal[views]
            err = np.where(z[views, 0] > 0, err, np.inf)
            worst = int(np.argmax(err))
            if err[worst] <= thr:
                return X, views, blob, err, self._threshold(*self._closest(d2, z), thr)[0][0]
            views, blob = np.delete(views, worst), np.delete(blob, worst)
        return None

    def fuse(self, per_view: list[list[Blob2D]] | None, kind: str,
             volume: VoxelVolume | None, dense: np.ndarray | None,
             hull: HullMask | None = None, views: _Views | None = None) -> list[Blob3D]:
        """3D blobs of one kind (``part="unknown"``, no persons yet) from the 2D blobs of
        that kind per view (or ``views``, the same as ``_views_flat`` arrays).

        ``dense`` is ``volume.dense()`` (None: no hull test); ``hull`` is
        ``hull_mask(volume, dense, hull_margin)`` if already at hand (one per frame)."""
        if hull is None:
            hull = hull_mask(volume, dense, self.hull_margin)
        vw = views if views is not None else self._views(per_view)
        cand = self._candidates(vw, hull)
        if len(cand) == 0:
            return []
        n = len(self.rig)
        used = np.zeros((n, vw.xn.shape[1] + 1), dtype=bool)  # last column: "no blob"
        vrange = np.arange(n)
        vidx = vrange[None, :]
        out: list[Blob3D] = []
        # strict pass first: a 2D blob that merges two blobs of one view agrees with
        # both only roughly, so the well-separated evidence claims its blobs first
        closest = None  # the candidates' nearest blobs: the same in both passes
        for thr in (0.5 * self.max_reproj_px, self.max_reproj_px):
            if int(vw.count.sum()) - int(used[:, :-1].sum()) < self.min_views:
                break
            if closest is None:
                xy, z = self._project(cand)
                closest = self._closest(self._sq_dists(xy, vw), z)
            near, err_c = self._threshold(*closest, thr)  # [C,N]
            # many ray pairs describe the same blob: keep one candidate per set of
            # agreeing 2D blobs, the one with the smallest error
            mean_all = np.where(near >= 0, err_c, 0).sum(1) / np.maximum((near >= 0).sum(1), 1)
            order = np.argsort(mean_all, kind="stable")
            _, first = np.unique(_row_keys(near[order], vw.xn.shape[1]), return_index=True)
            keep = np.sort(order[first])
            near, err_c = near[keep], err_c[keep]
            # consistent = agreeing and unused; a picked candidate's row is cleared
            cons = (near >= 0) & ~used[vidx, near]
            err_z = np.where(near >= 0, err_c, 0.0)
            while True:
                support = cons.sum(1)
                # most views first; among equals the one that agrees best
                mean_err = ((cons * err_z).sum(1) / np.maximum(support, 1)) / thr
                c = int(np.argmax(support - 0.5 * mean_err))
                if support[c] < self.min_views:
                    break
                views = np.nonzero(cons[c])[0]
                cons[c] = False
                fit = self._refine(views, near[c, views], vw, thr)
                if fit is None:
                    continue
                # add views that agree with the refined point (they may not have agreed
                # with the rough ray midpoint), then refit once
                j2 = fit[4]
                extra = np.nonzero((j2 >= 0) & ~used[vrange, j2])[0]
                if len(extra) > len(fit[1]):
                    fit2 = self._refine(extra, j2[extra], vw, thr)
                    if fit2 is not None and len(fit2[1]) >= len(fit[1]):
                        fit = fit2
                X, views, blob, err, _ = fit
                if hull is not None and not hull.contains(X):
                    continue
                used[views, blob] = True
                cons[:, views] &= near[:, views] != blob
                out.append(self._blob3d(X, views, blob, err, vw, kind))
        return out

    @staticmethod
    def _blob3d(X: np.ndarray, views: np.ndarray, blob: np.ndarray, err: np.ndarray,
                vw: _Views, kind: str) -> Blob3D:
        w = vw.area[views, blob]
        color = w @ vw.color[views, blob] / max(float(w.sum()), 1e-9)
        return Blob3D(position=X, part="unknown", persons=set(), kind=kind,
                      views=tuple(views.tolist()), error_px=float(err.sum() / len(err)),
                      observed=True, color=color)


# ----------------------------------------------------------------------------- identity

# where a part's track is expected to sit relative to its person, along the person's right
# axis (metres): hands hang from the shoulders, feet below the hips
SIDE_OFFSET: dict[str, float] = {"face": 0.0, "right_hand": 0.2, "left_hand": -0.2,
                                 "right_foot": 0.1, "left_foot": -0.1}
VEL_SMOOTH = 0.6  # weight of the newest per-frame displacement in a track's velocity
VEL_DECAY = 0.5  # velocity damping per frame a track is not seen
REACQUIRE_SCALE = 2.0  # gate of a left-over track for free blobs, in units of its gate
FACING_SMOOTH = 0.3  # weight of a new face-offset measurement in a person's facing
# closest centres of two distinct blobs, in units of resolve_dist: clasped hands touch
# palm to palm (~4 cm), two shoes side by side are a shoe width apart (~9 cm)
KIND_SCALE = {"skin": 1.0, "shoe": 2.0}
MIN_PERSON_SHARE = 0.2  # a person's component has >= this share of the largest one's voxels


@dataclass
class _Track:
    position: np.ndarray  # [3] last estimate (coasted with the velocity while unseen), m
    color: np.ndarray  # [3] RGB
    kind: str
    observed: bool = True
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [3] m per frame
    missed: int = 0  # frames since last seen

    def predict(self) -> np.ndarray:
        """[3] constant-velocity prediction for this frame."""
        return self.position + self.velocity


def _kmeans_split(xy: np.ndarray, k: int, iters: int = 20) -> np.ndarray:
    """Deterministic k-means labels 0..k-1 of points [M,2] (initialised on x quantiles)."""
    order = np.argsort(xy[:, 0], kind="stable")
    groups = np.array_split(order, k)
    cent = np.stack([xy[g].mean(0) if len(g) else xy.mean(0) for g in groups])
    lab = np.zeros(len(xy), dtype=np.int64)
    for _ in range(iters):
        lab = np.argmin(((xy[:, None] - cent[None]) ** 2).sum(2), axis=1)
        new = np.stack([xy[lab == i].mean(0) if np.any(lab == i) else cent[i] for i in range(k)])
        if np.allclose(new, cent):
            break
        cent = new
    return lab


class IdentityTracker:
    """Part and person labels for fused 3D blobs, tracked over a sequence (module doc).

    Args:
        num_persons: P, person ids 1..P.
        max_jump: upper bound of the frame-to-frame gate around a track's prediction, m.
        merge_gate: an unmatched track this close to another person's blob joins it, m.
        reacquire_gate: upper bound of the gate for a lost track to pick up a free blob, m.
        birth_radius: a free blob within this horizontal distance of a person's anchor
            may start a missing part of that person, metres.
        anchor_weight: weight of the horizontal distance to the part's body anchor.
        color_weight: metres of cost per unit of RGB distance / 255.
        face_offset_min: shortest face offset that defines the facing direction, m.
        min_jump: gate of a track at rest, metres; the gate grows with the track's speed.
        speed_gate: metres of gate per metre-per-frame of track speed.
        component_gate: a voxel component is given to the person whose anchor is within
            this horizontal distance of its centroid, metres.
        resolve_dist: two blobs of one kind of different people closer than this are
            output as one merged blob, metres (0 = off).
        min_component_voxels: voxel components smaller than this are ignored.
    """

    def __init__(self, num_persons: int, max_jump: float = 0.35, merge_gate: float = 0.2,
                 reacquire_gate: float = 0.6, birth_radius: float = 0.8,
                 anchor_weight: float = 0.5, color_weight: float = 0.1,
                 face_offset_min: float = 0.03, min_jump: float = 0.12,
                 speed_gate: float = 1.0, component_gate: float = 0.6,
                 resolve_dist: float = 0.045, min_component_voxels: int = 20) -> None:
        if num_persons < 1:
            raise DataError(f"blobs: the sequence must have >= 1 person, got {num_persons}")
        if not 0 < min_jump <= max_jump:
            raise ConfigError(f"blobs: need 0 < min_jump <= max_jump, got {min_jump}, "
                              f"{max_jump}")
        if speed_gate < 0 or component_gate < 0:
            raise ConfigError("blobs: speed_gate and component_gate must be >= 0")
        self.P = int(num_persons)
        self.max_jump = float(max_jump)
        self.merge_gate = float(merge_gate)
        self.reacquire_gate = float(reacquire_gate)
        self.birth_radius = float(birth_radius)
        self.anchor_weight = float(anchor_weight)
        self.color_weight = float(color_weight)
        self.face_offset_min = float(face_offset_min)
        self.min_jump = float(min_jump)
        self.speed_gate = float(speed_gate)
        self.component_gate = float(component_gate)
        self.resolve_dist = float(resolve_dist)
        self.min_component_voxels = int(min_component_voxels)
        self.reset()

    def reset(self) -> None:
        self.tracks: dict[tuple[int, str], _Track] = {}
        self._centers_of: VoxelVolume | None = None  # volume of the cached voxel centres
        self._frame_centers = np.zeros((0, 3))
        self.facing: dict[int, np.ndarray] = {}
        self.centroid: dict[int, np.ndarray] = {}

    # -- helpers

    def _centers(self, volume: VoxelVolume) -> np.ndarray:
        """[M,3] ``volume.centers``, computed once per volume (i.e. per frame)."""
        if self._centers_of is not volume:
            self._centers_of, self._frame_centers = volume, volume.centers
        return self._frame_centers

    def _anchor(self, p: int) -> np.ndarray | None:
        """[2] horizontal anchor of person p: mean of its face/feet tracks (else all)."""
        keys = [k for k in self.tracks if k[0] == p]
        body = [k for k in keys if k[1] in ("face", "right_foot", "left_foot")]
        keys = body or keys
        if not keys:
            return self.centroid[p][:2] if p in self.centroid else None
        return np.mean([self.tracks[k].predict()[:2] for k in keys], axis=0)

    def _right(self, p: int) -> np.ndarray:
        """[2] horizontal unit right axis of person p (facing x up)."""
        f = self.facing.get(p, np.array([0.0, 1.0]))
        return np.array([f[1], -f[0]])  # (f x z_up) in the floor plane

    def _part_anchor(self, p: int, part: str, anchor: np.ndarray | None) -> np.ndarray | None:
        """[2] where part of person p is expected horizontally: its side of the body."""
        if anchor is None:
            return None
        return anchor + SIDE_OFFSET.get(part, 0.0) * self._right(p)

    def _gate(self, t: _Track) -> float:
        """Matching gate of a track: tight at rest, wider when it moves (m)."""
        v = t.velocity  # |v| as np.linalg.norm computes it, without its overhead
        return min(self.max_jump, self.min_jump + self.speed_gate * math.sqrt(float(v @ v)))

    def _components(self, volume: VoxelVolume | None, dense: np.ndarray | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Connected components (26-connected) of the occupied voxels.

        Returns (label grid int32 (0 = empty) of the occupied bounding box, the box's
        min corner [3] (voxel index), big component ids [K] (largest first, >=
        ``min_component_voxels``), their centroids [K,3], their sizes [K]) or None."""
        if volume is None or dense is None or len(volume) == 0:
            return None
        comp = volume_components(volume, 26, dense)  # shared with later stages of the frame
        lab3, lo, lab, n = comp.grid, comp.lo, comp.labels, comp.count
        if n == 0:
            return None
        sizes = np.bincount(lab, minlength=n + 1)
        sizes[0] = 0
        big = np.argsort(-sizes, kind="stable")
        big = big[sizes[big] >= self.min_component_voxels]
        if len(big) == 0:
            return None
        c = self._centers(volume)
        cent = np.stack([np.bincount(lab, c[:, i], minlength=n + 1) for i in range(3)], 1)
        cent = cent[big] / sizes[big, None]
        return lab3, lo, big, cent, sizes[big]

    @staticmethod
    def _point_components(q: np.ndarray, volume: VoxelVolume, lab3: np.ndarray,
                          lo: np.ndarray, margin: int = 1) -> np.ndarray:
        """[Q] voxel component id of each point of q [Q,3] (most common non-empty label
        in the voxel neighbourhood of the point; 0 = none). ``lab3`` is the label box
        whose min corner is voxel ``lo``."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        if len(q) == 0:
            return np.zeros(0, dtype=np.int64)
        idx = np.floor((q - volume.origin) / volume.voxel_size).astype(np.int64) - lo
        nb = idx[:, None, :] + _offsets(margin)[None]
        shape = np.asarray(lab3.shape)
        inside = np.all((nb >= 0) & (nb < shape), axis=2)
        nb = np.clip(nb, 0, shape - 1)
        lab = np.where(inside, lab3[nb[..., 0], nb[..., 1], nb[..., 2]], 0)  # [B,K]
        # most common non-zero label per row: count equal labels pairwise ([Q,K,K], K=27)
        same = (lab[:, :, None] == lab[:, None, :]) & (lab[:, :, None] > 0)
        cnt = same.sum(2)
        best = np.argmax(cnt, axis=1)
        return np.where(cnt.max(1) > 0, lab[np.arange(len(q)), best], 0).astype(np.int64)

    def _blob_persons(self, blobs: list[Blob3D], volume: VoxelVolume | None,
                      dense: np.ndarray | None) -> np.ndarray:
        """[B] person that owns each blob by the voxel components (0 = unknown).

        Only when the people are apart (P body-sized components), the tracks vote
        unambiguously for which person is in which component and each component is
        within ``component_gate`` of its person's anchor: a blob inside a person's
        component belongs to that person, whatever the tracks say."""
        none = np.zeros(len(blobs), dtype=np.int64)
        if self.P < 2 or not blobs:
            return none
        comps = self._components(volume, dense)
        if comps is None:
            return none
        lab3, lo, big, cent, sizes = comps
        # the P largest must each be body-sized: a small fragment next to one merged
        # body is clutter, not a second person
        if len(big) < self.P:
            return none
        if sizes[self.P - 1] < MIN_PERSON_SHARE * sizes[0]:
            return none
        big, cent = big[: self.P], cent[: self.P]
        # votes: each track whose prediction lies in a component votes for its person
        # there (the face, never merged with another person's, counts double); the
        # people take the components by the best total, which must beat every other
        # assignment and agree with the anchors within component_gate
        keys = sorted(self.tracks)
        pred = np.array([self.tracks[k].predict() for k in keys]).reshape(-1, 3)
        where = self._point_components(pred, volume, lab3, lo)
        votes = np.zeros((self.P, self.P))
        for k, c in zip(keys, where, strict=True):
            hit = np.nonzero(big == c)[0]
            if len(hit) and 1 <= k[0] <= self.P:
                votes[hit[0], k[0] - 1] += 2.0 if k[1] == "face" else 1.0
        rows, cols = linear_sum_assignment(votes, maximize=True)
        best = votes[rows, cols].sum()
        if best <= 0:
            return none
        # the runner-up assignment: any other permutation (P is small)
        for perm in itertools.permutations(range(self.P)):
            if list(perm) != list(cols) and votes[rows, list(perm)].sum() >= best:
                return none
        anchors = [self._anchor(p) for p in range(1, self.P + 1)]
        for r, c in zip(rows, cols, strict=True):
            a = anchors[c]
            if a is not None and np.linalg.norm(cent[r, :2] - a) > self.component_gate:
                return none
        comp_person = np.zeros(int(lab3.max()) + 1, dtype=np.int64)
        comp_person[big[rows]] = cols + 1
        for r, c in zip(rows, cols, strict=True):
            self.centroid[int(c) + 1] = cent[r]
        return comp_person[self._point_components(
            np.array([b.position for b in blobs]), volume, lab3, lo)]

    def _update_facing(self, blobs: list[Blob3D], owners: dict[int, list],
                       volume: VoxelVolume | None) -> None:
        """Re-estimate each person's facing from the offset of its observed face blob
        from the voxels of its head (smoothed; kept when the offset is too short)."""
        if volume is None or len(volume) == 0:
            return
        centers = self._centers(volume)
        for i, keys in owners.items():
            if len(keys) != 1 or keys[0][1] != "face":
                continue
            p, face = keys[0][0], blobs[i].position
            band = centers[np.abs(centers[:, 2] - face[2]) < 0.12, :2]  # face height
            band = band[_norm(band - face[:2], axis=1) < 0.2]
            if not len(band):
                continue
            off = face[:2] - band.mean(0)
            n = float(np.linalg.norm(off))
            if n < self.face_offset_min:
                continue
            old = self.facing.get(p)
            new = off / n if old is None else (1 - FACING_SMOOTH) * old + FACING_SMOOTH * off / n
            if np.linalg.norm(new) > 1e-6:
                self.facing[p] = new / np.linalg.norm(new)

    def _person_voxels(self, volume: VoxelVolume | None, blobs: list[Blob3D]
                       ) -> tuple[np.ndarray, np.ndarray]:
        """First frame: (voxel person labels [M] 1..P or 0, centres [M,3])."""
        if volume is None or len(volume) == 0:
            pts = np.array([b.position for b in blobs]).reshape(-1, 3)
            if len(pts) == 0:
                return np.zeros(0, np.int64), pts
            lab = _kmeans_split(pts[:, :2], min(self.P, len(pts)))
            return self._order(lab, pts), pts
        centers = volume.centers
        comp = volume_components(volume, 26)
        lab, n = comp.labels, comp.count
        sizes = np.bincount(lab, minlength=n + 1)[1:]
        big = np.argsort(-sizes, kind="stable")[: self.P]
        big = big[sizes[big] >= self.min_component_voxels]
        if len(big) >= self.P:
            sel = np.full(n + 1, -1, dtype=np.int64)
            sel[big + 1] = np.arange(len(big))
            lab = sel[lab]
        else:  # people touch already: split the voxels deterministically
            lab = _kmeans_split(centers[:, :2], self.P)
        return self._order(lab, centers), centers

    def _order(self, lab: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """Relabel groups 0..k-1 (-1 = none) as persons 1..k ordered by centroid x, then y."""
        ids = [i for i in np.unique(lab) if i >= 0]
        cents = {i: pts[lab == i].mean(0) for i in ids}
        order = sorted(ids, key=lambda i: (round(float(cents[i][0]), 3), float(cents[i][1])))
        out = np.zeros(len(lab), dtype=np.int64)
        for rank, i in enumerate(order):
            out[lab == i] = rank + 1
        return out

    def _facing(self, p: int, face: np.ndarray | None, lab: np.ndarray,
                pts: np.ndarray) -> np.ndarray:
        """Horizontal unit facing direction of person p (see module doc for the rule)."""
        mine = pts[lab == p]
        if face is not None and len(mine):
            head = mine[np.abs(mine[:, 2] - face[2]) < 0.12]
            if len(head):
                off = face[:2] - head[:, :2].mean(0)
                if np.linalg.norm(off) >= self.face_offset_min:
                    return off / np.linalg.norm(off)
        others = [self.centroid[q][:2] for q in self.centroid if q != p]
        if others and p in self.centroid:
            d = np.mean(others, axis=0) - self.centroid[p][:2]
            if np.linalg.norm(d) > 1e-6:
                return d / np.linalg.norm(d)
        return np.array([0.0, 1.0])

    def _side_parts(self, p: int, blobs: list[Blob3D], kind: str,
                    free: list[str]) -> dict[int, str]:
        """Right/left part for hand or foot blobs of person p -> {blob index: part}."""
        right_axis = self._right(p)
        anchor = self._anchor(p)  # the voxel centroid until the person has tracks
        base = anchor if anchor is not None else np.zeros(2)
        names = ("right_hand", "left_hand") if kind == "skin" else ("right_foot", "left_foot")
        proj = [float((b.position[:2] - base) @ right_axis) for b in blobs]
        order = np.argsort(proj)[::-1]
        out: dict[int, str] = {}
        avail = [n for n in names if n in free]
        if len(order) >= 2 and len(avail) == 2:
            out[int(order[0])] = names[0]
            out[int(order[1])] = names[1]
        else:
            for i in order:
                want = names[0] if proj[i] >= 0 else names[1]
                if want in avail:
                    out[int(i)] = want
                    avail.remove(want)
                elif avail:
                    out[int(i)] = avail.pop(0)
        return out

    def _set(self, key: tuple[int, str], blob: Blob3D) -> None:
        """Track ``key`` observed at ``blob``: new position, velocity from the per-frame
        displacement since it was last seen."""
        t = self.tracks.get(key)
        pos = np.asarray(blob.position, dtype=np.float64).copy()
        color = np.asarray(blob.color, float).copy()
        if t is None:
            self.tracks[key] = _Track(pos, color, blob.kind, True)
            return
        if t.missed:  # re-acquired: the jump from the coasted guess is no velocity
            vel = np.zeros(3)
        else:
            vel = VEL_SMOOTH * (pos - t.position) + (1.0 - VEL_SMOOTH) * t.velocity
        self.tracks[key] = _Track(pos, color, blob.kind, True, vel, 0)

    def _coast(self, key: tuple[int, str]) -> None:
        """Track ``key`` unseen this frame: move it along its damped velocity."""
        t = self.tracks[key]
        t.position = t.predict()
        t.velocity = t.velocity * VEL_DECAY
        t.missed += 1
        t.observed = False

    # -- first frame

    def _init(self, blobs: list[Blob3D], volume: VoxelVolume | None) -> dict[int, list]:
        owners: dict[int, list[tuple[int, str]]] = {}
        if not blobs:
            return owners
        lab, pts = self._person_voxels(volume, blobs)
        if len(pts) == 0 or not np.any(lab > 0):
            return owners
        self.centroid = {int(p): pts[lab == p].mean(0) for p in np.unique(lab) if p > 0}
        good = lab > 0
        gpts, glab = pts[good], lab[good]
        q = np.array([b.position for b in blobs])
        nearest = np.argmin(((q[:, None] - gpts[None]) ** 2).sum(2), axis=1)
        who = glab[nearest]
        for p in sorted(self.centroid):
            mine = [i for i in range(len(blobs)) if who[i] == p]
            skin = sorted((i for i in mine if blobs[i].kind == "skin"),
                          key=lambda i: -blobs[i].position[2])
            shoe = [i for i in mine if blobs[i].kind == "shoe"]
            face = skin[0] if skin else None
            self.facing[p] = self._facing(
                p, blobs[face].position if face is not None else None, lab, pts)
            if face is not None:
                owners.setdefault(face, []).append((p, "face"))
            # more than two hands/feet: a blob at the midpoint of two others is the
            # triangulation of their merged 2D blobs (two feet side by side seen as one
            # blob in some views), not a part; of the rest keep the best supported ones
            for kind, group in (("skin", skin[1:]), ("shoe", shoe)):
                if len(group) > 2:
                    sep = self.resolve_dist * KIND_SCALE[kind]
                    group = [c for c in group if not any(
                        np.linalg.norm(blobs[c].position - 0.5 * (blobs[a].position
                                                                  + blobs[b].position)) < sep
                        for a, b in itertools.combinations([g for g in group if g != c], 2))]
                group = sorted(group, key=lambda i: (-len(blobs[i].views), blobs[i].error_px))
                group = group[:2]
                free = ["right_hand", "left_hand"] if kind == "skin" else [
                    "right_foot", "left_foot"]
                for gi, part in self._side_parts(p, [blobs[i] for i in group], kind,
                                                 free).items():
                    owners.setdefault(group[gi], []).append((p, part))
        return owners

    # -- later frames

    def _match(self, blobs: list[Blob3D], who: np.ndarray) -> dict[int, list[tuple[int, str]]]:
        """Owners {blob index: [(person, part)]} of this frame's blobs; ``who`` [B] is the
        person each blob's voxel component belongs to (0 = unknown)."""
        owners: dict[int, list[tuple[int, str]]] = {}
        anchors = {p: self._anchor(p) for p in range(1, self.P + 1)}
        for kind in KINDS:
            bi = [i for i, b in enumerate(blobs) if b.kind == kind]
            keys = [k for k, t in self.tracks.items() if t.kind == kind]
            if not bi and not keys:
                continue
            B = np.array([blobs[i].position for i in bi]).reshape(-1, 3)
            Bc = np.array([blobs[i].color for i in bi]).reshape(-1, 3)
            T = np.array([self.tracks[k].predict() for k in keys]).reshape(-1, 3)
            Tc = np.array([self.tracks[k].color for k in keys]).reshape(-1, 3)
            gate = np.array([self._gate(self.tracks[k]) for k in keys]).reshape(-1, 1)
            bwho = who[bi] if len(bi) else np.zeros(0, dtype=np.int64)
            tp = np.array([k[0] for k in keys], dtype=np.int64).reshape(-1, 1)
            # a blob inside another person's voxel component is never this track's
            allowed = (bwho[None, :] == 0) | (bwho[None, :] == tp)  # [T,B]
            own = bwho[None, :] == tp  # the blob lies in this track's person
            dist = _norm(T[:, None] - B[None], axis=2)  # [T,B]
            anc = np.zeros_like(dist)  # horizontal distance to each track's part anchor
            pa = [self._part_anchor(k[0], k[1], anchors[k[0]]) for k in keys]
            rows_a = [r for r, a in enumerate(pa) if a is not None]
            if rows_a:
                A = np.array([pa[r] for r in rows_a])  # [T',2]
                anc[rows_a] = _norm(B[None, :, :2] - A[:, None, :], axis=2)
            col = _norm(Tc[:, None] - Bc[None], axis=2) / 255.0
            cost = dist + self.anchor_weight * anc + self.color_weight * col
            ok = allowed & (dist <= gate)
            taken: dict[int, list[tuple[int, str]]] = {}
            free_t = set(range(len(keys)))
            free_b = set(range(len(bi)))
            if len(keys) and len(bi):
                rows, cols = linear_sum_assignment(np.where(ok, cost, 1e6))
                for r, c in zip(rows, cols, strict=True):
                    if ok[r, c]:
                        taken.setdefault(c, []).append(keys[r])
                        free_t.discard(r)
                        free_b.discard(c)
            # merges: an unmatched track right next to a blob another person holds (only
            # where the people touch: the blob's component is nobody's alone)
            for r in sorted(free_t):
                if not len(bi):
                    break
                c = int(np.argmin(dist[r]))
                holders = {k[0] for k in taken.get(c, [])}
                if (dist[r, c] <= min(self.merge_gate, gate[r, 0]) and holders
                        and keys[r][0] not in holders and bwho[c] == 0):
                    taken[c].append(keys[r])
                    free_t.discard(r)
            # a free blob closer to a matched blob of its kind than two such parts can be
            # is a duplicate of it (a ghost of merged 2D blobs): it starts nothing
            sep = self.resolve_dist * KIND_SCALE[kind]
            held = sorted(taken)
            if held and free_b:
                fb = sorted(free_b)
                dd = _norm(B[fb][:, None] - B[held][None], axis=2)
                free_b -= {fb[i] for i in np.nonzero((dd < sep).any(1))[0]}
            # re-acquisition by free blobs of tracks left over: twice the track's gate (a
            # part at rest stays near where it was hidden, a fast one may outrun its
            # prediction); inside the person's own voxel component, reacquire_gate
            rt, rb = sorted(free_t), sorted(free_b)
            if rt and rb:
                g = np.minimum(self.reacquire_gate, REACQUIRE_SCALE * gate)
                g = np.where(own, self.reacquire_gate, g)
                # inside the person's own component the blob is certainly this person's,
                # and a part that was hidden (or moved fast) may be anywhere on the body:
                # near the part's body anchor is enough, wherever the track coasted to
                okr = ((allowed & (dist <= g)) | (own & (anc <= self.birth_radius)))[
                    np.ix_(rt, rb)]
                sub = cost[np.ix_(rt, rb)] - np.where(own, 1.0, 0.0)[np.ix_(rt, rb)]
                rows, cols = linear_sum_assignment(np.where(okr, sub, 1e6))
                for r, c in zip(rows, cols, strict=True):
                    if okr[r, c]:
                        taken.setdefault(rb[c], []).append(keys[rt[r]])
                        free_b.discard(rb[c])
            # births: free blobs next to a person missing a part of this kind
            for c in sorted(free_b, key=lambda c: -len(blobs[bi[c]].views)):
                b = blobs[bi[c]]
                best = None
                for p in range(1, self.P + 1):
                    a = anchors[p]
                    if a is None or (bwho[c] != 0 and bwho[c] != p):
                        continue
                    d = float(np.linalg.norm(b.position[:2] - a))
                    missing = [n for n, kd in PART_KIND.items()
                               if kd == kind and (p, n) not in self.tracks]
                    if missing and d <= self.birth_radius and (best is None or d < best[0]):
                        best = (d, p, missing)
                if best is None:
                    continue
                _, p, missing = best
                part = self._birth_part(p, b, kind, missing)
                if part is not None:
                    taken.setdefault(c, []).append((p, part))
                    self.tracks[(p, part)] = _Track(b.position.copy(), b.color, kind)
            for c, ks in taken.items():
                owners[bi[c]] = ks
        return owners

    def _birth_part(self, p: int, b: Blob3D, kind: str, missing: list[str]) -> str | None:
        if kind == "skin" and "face" in missing:
            others = [t.position[2] for k, t in self.tracks.items()
                      if k[0] == p and t.kind == "skin"]
            if not others or b.position[2] > max(others):
                return "face"
        sides = [m for m in missing if m != "face"]
        if not sides:
            return None
        return self._side_parts(p, [b], kind, sides).get(0)

    def _fuse_unresolved(self, blobs: list[Blob3D], owners: dict[int, list]
                         ) -> dict[int, list]:
        """Two blobs of one kind held by different people closer than
        ``resolve_dist`` are one blob seen twice (two clasped hands, or a ghost of the
        pair): the one with more views carries both people (a merged blob), so neither
        identity rides on an arbitrary choice between them (the other blob is dropped).
        Returns the new owners."""
        if self.resolve_dist <= 0 or len(owners) < 2:
            return owners
        idx = sorted(owners)
        P = np.array([blobs[i].position for i in idx])
        d = _norm(P[:, None] - P[None], axis=2)
        out = {i: list(owners[i]) for i in idx}
        for a, b in zip(*np.nonzero(np.triu(d < self.resolve_dist * KIND_SCALE["shoe"], k=1)),
                        strict=True):
            i, j = idx[a], idx[b]
            if i not in out or j not in out or blobs[i].kind != blobs[j].kind:
                continue
            if d[a, b] >= self.resolve_dist * KIND_SCALE[blobs[i].kind]:
                continue
            pi, pj = {k[0] for k in out[i]}, {k[0] for k in out[j]}
            if pi & pj:
                continue
            keep, drop = (i, j) if (len(blobs[i].views), -blobs[i].error_px) >= (
                len(blobs[j].views), -blobs[j].error_px) else (j, i)
            out[keep] += out.pop(drop)
        return out

    # -- public

    def update(self, blobs: list[Blob3D], volume: VoxelVolume | None,
               dense: np.ndarray | None = None) -> list[Blob3D]:
        """Label this frame's fused blobs; returns one ``Blob3D`` per output blob
        (merged blobs once, with all their persons; unseen tracks with observed=False,
        at their coasted position). ``dense`` is ``volume.dense()`` if already at hand."""
        if volume is not None and len(volume) == 0:
            volume = None
        if self.tracks:
            if volume is not None and dense is None:
                dense = volume.dense()
            owners = self._match(blobs, self._blob_persons(blobs, volume, dense))
        else:
            owners = self._init(blobs, volume)
        owners = self._fuse_unresolved(blobs, owners)
        out: list[Blob3D] = []
        seen: set[tuple[int, str]] = set()
        for i in sorted(owners):
            keys = sorted(set(owners[i]))
            b = blobs[i]
            for k in keys:
                self._set(k, b)
                seen.add(k)
            parts = {k[1] for k in keys}
            part = keys[0][1] if len(parts) > 1 else next(iter(parts))
            out.append(Blob3D(b.position, part, {k[0] for k in keys}, b.kind, b.views,
                              b.error_px, True, b.color))
        self._update_facing(blobs, owners, volume)
        for k in sorted(self.tracks):
            if k not in seen:
                self._coast(k)
                t = self.tracks[k]
                out.append(Blob3D(t.position.copy(), k[1], {k[0]}, t.kind, (), float("nan"),
                                  False, t.color.copy()))
        return out


# ----------------------------------------------------------------------------- stage base


class ColorBlobStage(BlobStage):
    """Base of the colour-blob plugins: per-view colour classification inside the
    silhouette's bounding box, connected components, multi-view fusion and identity.

    Subclasses implement ``classify(rgb) -> {kind: uint8 mask}`` on an RGB crop.
    Area limits are fractions of the image area (so one config fits any resolution);
    components below 2 pixels are always dropped.
    """

    def __init__(self, *, threads: int = 1, min_area: float = 3.0e-5, max_area: float = 0.05,
                 morph_close: int = 1, max_ray_dist: float = 0.05, max_reproj_px: float = 6.0,
                 min_views: int = 3, hull_margin: int = 1, max_jump: float = 0.35,
                 merge_gate: float = 0.2, reacquire_gate: float = 0.6,
                 birth_radius: float = 0.8, anchor_weight: float = 0.5,
                 color_weight: float = 0.1, face_offset_min: float = 0.03,
                 min_jump: float = 0.12, speed_gate: float = 1.0,
                 component_gate: float = 0.6, resolve_dist: float = 0.045) -> None:
        super().__init__()
        if not 0 <= min_area < max_area:
            raise ConfigError(f"blobs: need 0 <= min_area < max_area, got {min_area}, {max_area}")
        if morph_close < 0:
            raise ConfigError(f"blobs.morph_close must be >= 0 pixels, got {morph_close}")
        if threads < 1:
            raise ConfigError(f"blobs.threads must be >= 1, got {threads}")
        self.threads = int(threads)
        self._pool: ThreadPoolExecutor | None = None
        self.min_area, self.max_area = float(min_area), float(max_area)
        self.morph_close = int(morph_close)
        self.fuser = MultiViewFuser(max_ray_dist, max_reproj_px, min_views, hull_margin)
        self._tracker_args = dict(max_jump=max_jump, merge_gate=merge_gate,
                                  reacquire_gate=reacquire_gate, birth_radius=birth_radius,
                                  anchor_weight=anchor_weight, color_weight=color_weight,
                                  face_offset_min=face_offset_min, min_jump=min_jump,
                                  speed_gate=speed_gate, component_gate=component_gate,
                                  resolve_dist=resolve_dist)
        self._kernel = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                  (2 * morph_close + 1, 2 * morph_close + 1))
                        if morph_close > 0 else None)

    def classify(self, rgb: np.ndarray) -> dict[str, np.ndarray]:  # pragma: no cover
        """{kind: [h,w] uint8 mask (255 = class)} for an RGB crop [h,w,3] uint8."""
        raise NotImplementedError

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        self.fuser.prepare(rig)
        self.tracker = IdentityTracker(info.num_persons, **self._tracker_args)

    def reset(self) -> None:
        if hasattr(self, "tracker"):
            self.tracker.reset()

    def detect(self, images: np.ndarray, silhouettes: np.ndarray | None,
               valid: np.ndarray | None = None) -> list[list[Blob2D]]:
        """2D blobs per view. images [N,H,W,3] uint8 RGB, silhouettes [N,H,W] bool.

        Per view the blobs are the skin ones, then the shoe ones, each in the order of
        ``label_sparse``. With ``threads`` > 1 the views are split over a thread pool (the
        OpenCV calls release the GIL); the result is the same as with one thread. On the
        2-core test machine 2 threads gave no gain, so the default is 1."""
        n = images.shape[0]
        views = [v for v in range(n) if valid is None or valid[v]]
        if self.threads > 1 and len(views) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="blobs")
            found: dict[int, list[Blob2D]] = {}
            for part in self._pool.map(lambda vs: self._detect_views(images, silhouettes, vs),
                                       [views[i::self.threads] for i in range(self.threads)]):
                found.update(part)
        else:
            found = self._detect_views(images, silhouettes, views)
        return [found.get(v, []) for v in range(n)]

    def detect_plain(self, images: np.ndarray, silhouettes: np.ndarray | None
                     ) -> list[list[Blob2D]]:
        """``detect`` written plainly: per view, classify, mask, close and label the whole
        silhouette box (OpenCV's border rule at its edges) with OpenCV's statistics.
        The same blobs, in the same order (centroids and colours to rounding); the
        reference of the tests and the same-process speed peer of
        ``experiments/bench_blobs.py``."""
        n, h, w = images.shape[:3]
        lo, hi = max(2.0, self.min_area * h * w), self.max_area * h * w
        out: list[list[Blob2D]] = []
        for v in range(n):
            if silhouettes is None:
                x, y, bw, bh = 0, 0, w, h
            else:
                x, y, bw, bh = cv2.boundingRect(silhouettes[v].view(np.uint8))
            blobs: list[Blob2D] = []
            if bw == 0 or bh == 0:
                out.append(blobs)
                continue
            rgb = np.ascontiguousarray(images[v, y:y + bh, x:x + bw])
            inside = (np.ones((bh, bw), np.uint8) if silhouettes is None
                      else silhouettes[v, y:y + bh, x:x + bw].view(np.uint8))
            for kind, mask in self.classify(rgb).items():
                mask = cv2.bitwise_and(mask, mask, mask=inside)
                if self._kernel is not None:
                    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel)
                k, lab, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
                area = stats[:, cv2.CC_STAT_AREA]
                keep = [c for c in range(1, k) if lo <= area[c] <= hi]
                flat = lab.ravel()
                sums = np.stack([np.bincount(flat, rgb[..., c].ravel(), minlength=k)
                                 for c in range(3)], 1)
                found = [Blob2D(view=v, kind=kind, center=cents[c] + (x, y),
                                area=float(area[c]), color=sums[c] / area[c],
                                bbox=(int(stats[c, 0]) + x, int(stats[c, 1]) + y,
                                      int(stats[c, 2]), int(stats[c, 3])))
                         for c in keep]
                blobs += sorted(found, key=lambda b: (b.bbox[1], b.bbox[0], b.center[1],
                                                      b.center[0]))
            out.append(blobs)
        return out

    def _detect_views(self, images: np.ndarray, silhouettes: np.ndarray | None,
                      views: list[int]) -> dict[int, list[Blob2D]]:
        """{view: 2D blobs} of some views (``detect``).

        The silhouette boxes of all the views are put on one canvas, apart by
        ``2 * morph_close + 1`` empty pixels, so that classification, closing and
        labelling are one call each per frame instead of one per view (the per-call cost
        of 16 small masks dominated). A box is cut where the silhouette leaves a wide
        band of empty columns (two people apart; ``column_parts``), so that the canvas
        holds less empty background; the parts lie side by side. Each part is closed as
        an image of its own (``label_sparse`` ``regions``; the margins ``column_parts``
        keeps make that the closing of the whole box): the blobs are those of one view
        after the other, each on its whole silhouette box."""
        h, w = images.shape[1:3]
        lo = max(2.0, self.min_area * h * w)
        hi = self.max_area * h * w
        out: dict[int, list[Blob2D]] = {v: [] for v in views}
        gap = 2 * self.morph_close + 1
        boxes = []  # (view, x, y, w, h): the parts of each non-empty silhouette box
        if silhouettes is None:
            boxes = [(v, 0, 0, w, h) for v in views]
        else:
            whole, cols = [], []
            for v in views:
                x, y, bw, bh = cv2.boundingRect(silhouettes[v].view(np.uint8))
                if bw > 0 and bh > 0:
                    whole.append((v, x, y, bw, bh))
                    cols.append(silhouettes[v, y:y + bh, x:x + bw].any(axis=0))
            for (v, x, y, _, bh), parts in zip(whole, column_parts_many(cols, gap), strict=True):
                boxes += [(v, x + a, y, b - a, bh) for a, b in parts]
        if not boxes:
            return out
        # side by side (the parts are about as high as a person; their widths vary)
        lefts = np.cumsum([gap] + [b[3] + gap for b in boxes[:-1]]).tolist()
        # uninitialised: only the parts are read (the masks are cleared beyond the
        # silhouettes, and the closing keeps nothing outside the parts)
        rgb = np.empty((max(b[4] for b in boxes) + 2 * gap, lefts[-1] + boxes[-1][3] + gap, 3),
                       dtype=np.uint8)
        inside = np.zeros(rgb.shape[:2], dtype=np.uint8)
        # per canvas column: canvas -> image (dx, dy, view); the boxes on the canvas
        offset = np.zeros((rgb.shape[1], 3), dtype=np.int64)
        regions = np.array([(t, gap, b[3], b[4]) for b, t in zip(boxes, lefts, strict=True)])
        for (v, x, y, bw, bh), t in zip(boxes, lefts, strict=True):
            rgb[gap:gap + bh, t:t + bw] = images[v, y:y + bh, x:x + bw]
            inside[gap:gap + bh, t:t + bw] = (1 if silhouettes is None
                                              else silhouettes[v, y:y + bh, x:x + bw])
            offset[t - gap:t + bw + gap] = (x - t, y - gap, v)
        for kind, mask in self.classify(rgb).items():
            mask = cv2.bitwise_and(mask, mask, mask=inside)
            cent, area, color, box, view = label_sparse(mask, rgb, self._kernel,
                                                        self.morph_close, lo, hi, offset,
                                                        regions)
            for v, c, a, col, bb in zip(view.tolist(), cent, area.tolist(), color,
                                        box.tolist(), strict=True):
                out[v].append(Blob2D(view=v, kind=kind, center=c, area=a, color=col,
                                     bbox=tuple(bb)))
        return out

    def __call__(self, result: FrameResult) -> BlobDetections:
        frame = result.frame
        if frame.images.ndim != 4 or frame.images.shape[3] != 3:
            raise DataError(f"blobs: images must be [N,H,W,3] RGB, got {frame.images.shape}")
        if frame.num_views != len(self.rig):
            raise DataError(f"blobs: {frame.num_views} images for {len(self.rig)} cameras")
        sil = result.silhouettes if result.silhouettes is not None else frame.silhouettes
        if sil is not None and sil.dtype != bool:
            sil = sil.astype(bool)
        t0 = time.perf_counter()
        blobs2d = self.detect(frame.images, sil, frame.valid_views)
        t1 = time.perf_counter()
        volume = result.volume
        dense = volume.dense() if volume is not None and len(volume) else None
        if dense is None:
            volume = None
        hull = hull_mask(volume, dense, self.fuser.hull_margin)  # shared by both kinds
        fused: list[Blob3D] = []
        flat = [b for bl in blobs2d for b in bl]  # in view order
        center = np.array([b.center for b in flat], dtype=np.float64).reshape(-1, 2)
        area = np.array([b.area for b in flat], dtype=np.float64)
        color = np.array([b.color for b in flat], dtype=np.float64).reshape(-1, 3)
        view = np.array([b.view for b in flat], dtype=np.int64)
        for kind in KINDS:
            k = np.array([b.kind == kind for b in flat], dtype=bool)
            vw = self.fuser._views_flat(center[k], area[k], color[k], view[k])
            fused += self.fuser.fuse(None, kind, volume, dense, hull, vw)
        t2 = time.perf_counter()
        blobs3d = self.tracker.update(fused, volume, dense)
        t3 = time.perf_counter()
        self.timings = {"detect": (t1 - t0) * 1e3, "fuse": (t2 - t1) * 1e3,
                        "identity": (t3 - t2) * 1e3}
        return BlobDetections(blobs2d=blobs2d, blobs3d=blobs3d)


def check_parts() -> None:
    """Sanity check that PART_KIND covers ``framework.data.PARTS`` (import-time)."""
    if set(PART_KIND) != set(PARTS):  # pragma: no cover
        raise RuntimeError("plugins.blobs.fusion.PART_KIND is out of sync with PARTS")


check_parts()
