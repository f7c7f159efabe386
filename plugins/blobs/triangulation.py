"""Multi-view triangulation of the 2D observations of one kind into 3D blobs, with
outlier rejection and a visual-hull check.

``MultiViewFuser`` takes the frame's 2D points of one kind as arrays
(``Observations2D``: centres in pixels, view, area, colour), so any blob plugin can
compose it, whether its points come from colour blobs or from a keypoint detector:

1. every pair of points in two different views gives a candidate: the midpoint of the
   shortest segment between their back-projected rays (``Camera.ray`` geometry on
   undistorted points), kept when the rays pass within ``max_ray_dist`` metres and the
   midpoint lies in or next to the visual hull (``hull_margin`` voxels around an
   occupied voxel; ``HullMask``);
2. each candidate is projected into every view; a view is consistent when a point lies
   within ``max_reproj_px`` pixels;
3. greedily, the candidate with the most consistent *unused* points is triangulated by
   linear DLT (normalised, undistorted coordinates) from those views; the worst view is
   dropped while its reprojection error exceeds ``max_reproj_px`` (outlier rejection),
   views that agree with the final point are added, and its points are marked used. A 3D
   blob needs ``min_views`` views. A strict pass at half ``max_reproj_px`` runs first.

``MultiViewFuser.fuse_many`` fuses several independent observation sets in one compiled
call (``kernels.fuse_problems``): the per-call array set-up, not the arithmetic, is most
of a small fusion's cost.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from framework.data import Blob2D, Blob3D, VoxelVolume
from framework.errors import ConfigError
from framework.geometry import CameraRig
from plugins.blobs.arrays import norm

FAR = 1.0e6  # normalised image coordinate of a missing blob (no real blob is near it)


@dataclass(frozen=True)
class FusionConfig:
    """Parameters of ``MultiViewFuser`` (the ``blobs.fusion`` config).

    Attributes:
        max_ray_dist: max distance between two back-projected rays of a match, metres.
        max_reproj_px: max reprojection error of a view that supports a 3D blob, pixels.
        min_views: views a 3D blob needs (>= 2), or "auto": ``auto_min_views`` by the
            rig's camera count.
        min_view_share: a 3D blob also needs this share of the rig's cameras (rounded;
            0 = off): on big rigs three views agree by chance more often (the studio's
            shoulder touch at 12 cameras, seed 0: 35.8 mm with 3 views, 27.6 with 4).
        hull_margin: a 3D blob must lie within this many voxels of an occupied voxel.
    """

    max_ray_dist: float = 0.05
    max_reproj_px: float = 6.0
    min_views: int | Literal["auto"] = 3
    hull_margin: int = 1
    min_view_share: float = 0.0

    def __post_init__(self) -> None:
        if self.max_ray_dist <= 0 or self.max_reproj_px <= 0:
            raise ConfigError("blobs.fusion: max_ray_dist and max_reproj_px must be positive")
        if self.min_views != "auto" and (isinstance(self.min_views, bool) or not isinstance(
                self.min_views, int) or self.min_views < 2):
            raise ConfigError(f"blobs.fusion.min_views must be an integer >= 2 (two views "
                              f"to triangulate) or auto, got {self.min_views!r}")
        if not 0.0 <= self.min_view_share <= 1.0:
            raise ConfigError(f"blobs.fusion.min_view_share must be in [0, 1], got "
                              f"{self.min_view_share!r}")
        if self.hull_margin < 0:
            raise ConfigError(f"blobs.fusion.hull_margin must be >= 0 voxels, got "
                              f"{self.hull_margin}")


DEFAULT_FUSION = FusionConfig()


def auto_min_views(num_cameras: int) -> int:
    """``min_views: auto``: 2 on rigs of at most 4 cameras, else 3. A face looks at about
    half a ring: with 4 cameras two see it, and 3 views never fuse it (the studio's
    4-camera ring without keypoints or reach costs: MPJPE 124 mm with 3, 45 mm with 2;
    experiments/results/few_cameras_views.md). Not the default: on the real 4-camera
    recording, whose silhouettes hold clutter, two-view blobs pull the skeleton off the
    body (points inside the silhouettes 0.70-0.80 per view against 0.87-0.93)."""
    return 2 if num_cameras <= 4 else 3


def required_views(config: FusionConfig, num_cameras: int) -> int:
    """Views a 3D blob needs on a rig of ``num_cameras``: ``min_views`` (or its auto
    value), and at least ``min_view_share`` of the cameras (half up)."""
    base = auto_min_views(num_cameras) if config.min_views == "auto" else int(config.min_views)
    return max(base, int(math.floor(config.min_view_share * num_cameras + 0.5)))


@dataclass(frozen=True)
class Observations2D:
    """The 2D observations of one kind in one frame: K points over the views.

    Attributes:
        kind: what was observed ("skin", "shoe", ...); the kind of the 3D blobs.
        center: [K,2] float64 image coordinates (x, y) as seen (distorted), pixels.
        view: [K] int64 view of each point (an index into the rig), non-decreasing.
        area: [K] float64 weight of each point in a 3D blob's mean colour (pixels for
            colour blobs; any positive weight, e.g. 1, for keypoints).
        color: [K,3] float64 mean RGB 0..255 of each point (zeros if unknown).
        xn: [K,2] the points undistorted into normalised camera coordinates, if the
            caller has them (``MultiViewFuser.normalise``); None: the fuser computes them.
    """

    kind: str
    center: np.ndarray
    view: np.ndarray
    area: np.ndarray
    color: np.ndarray
    xn: np.ndarray | None = None

    def __post_init__(self) -> None:
        center = np.asarray(self.center, dtype=np.float64).reshape(-1, 2)
        view = np.asarray(self.view, dtype=np.int64).reshape(-1)
        area = np.asarray(self.area, dtype=np.float64).reshape(-1)
        color = np.asarray(self.color, dtype=np.float64).reshape(-1, 3)
        if not len(center) == len(view) == len(area) == len(color):
            raise ValueError(f"Observations2D({self.kind!r}): center, view, area and color "
                             f"need one row per point, got {len(center)}, {len(view)}, "
                             f"{len(area)}, {len(color)}")
        if len(view) > 1 and np.any(view[1:] < view[:-1]):
            raise ValueError(f"Observations2D({self.kind!r}): points must be in view order")
        if self.xn is not None:
            xn = np.asarray(self.xn, dtype=np.float64).reshape(-1, 2)
            if len(xn) != len(view):
                raise ValueError(f"Observations2D({self.kind!r}): xn needs one row per "
                                 f"point, got {len(xn)} for {len(view)}")
            object.__setattr__(self, "xn", xn)
        for name, value in (("center", center), ("view", view), ("area", area),
                            ("color", color)):
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.view)

    @classmethod
    def trusted(cls, kind: str, center: np.ndarray, view: np.ndarray, area: np.ndarray,
                color: np.ndarray) -> Observations2D:
        """The observations of arrays already in the checked form (center [K,2], area
        [K], color [K,3] float64, view [K] int64 non-decreasing: a compiled detector's),
        without ``__post_init__``'s conversions and checks."""
        obs = object.__new__(cls)
        for name, value in (("kind", kind), ("center", center), ("view", view),
                            ("area", area), ("color", color), ("xn", None)):
            object.__setattr__(obs, name, value)
        return obs

    @classmethod
    def empty(cls, kind: str) -> Observations2D:
        """No observation of ``kind``."""
        return cls(kind, np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)))

    @classmethod
    def from_blobs(cls, per_view: Iterable[Iterable[Blob2D]], kind: str) -> Observations2D:
        """The blobs of ``kind`` among 2D blobs given per view (list over views)."""
        blobs = [b for bl in per_view for b in bl if b.kind == kind]
        blobs.sort(key=lambda b: b.view)  # stable: each view's blobs keep their order
        return cls(kind, np.array([b.center for b in blobs], dtype=np.float64),
                   np.array([b.view for b in blobs], dtype=np.int64),
                   np.array([b.area for b in blobs], dtype=np.float64),
                   np.array([b.color for b in blobs], dtype=np.float64))


def _is_pinhole(cam) -> bool:
    """Whether ``cv2.undistortPoints`` of the camera is (u - cx) / fx, (v - cy) / fy as
    (u - cx) * (1 / fx), ...: no distortion, no skew, and OpenCV's answer on a grid of
    points has exactly those bits (checked, so the shortcut gives cv2's bits)."""
    K = np.asarray(cam.K, dtype=np.float64)
    if np.any(np.asarray(cam.dist) != 0) or K[0, 1] != 0 or K[2].tolist() != [0, 0, 1]:
        return False
    u = np.linspace(-0.5 * cam.width, 1.5 * cam.width, 37)
    v = np.linspace(-0.5 * cam.height, 1.5 * cam.height, 29)
    pts = np.stack(np.meshgrid(u, v), -1).reshape(-1, 1, 2) + 0.123
    want = cv2.undistortPoints(pts, K, cam.dist).reshape(-1, 2)
    got = np.stack([(pts[:, 0, 0] - K[0, 2]) * (1.0 / K[0, 0]),
                    (pts[:, 0, 1] - K[1, 2]) * (1.0 / K[1, 1])], 1)
    return want.tobytes() == got.tobytes()


def dlt_rows(xn: np.ndarray, Rt: np.ndarray) -> np.ndarray:
    """[...,2,4] the two DLT equations (rows of A in A X = 0) of each observation: xn
    [...,2] normalised undistorted coordinates (x/z, y/z) seen by cameras with
    world-to-camera matrices Rt [...,3,4] = [R | t]."""
    return xn[..., :, None] * Rt[..., 2:3, :] - Rt[..., :2, :]


def triangulate_rows(A: np.ndarray) -> np.ndarray:
    """[3] least-squares point (metres) of the homogeneous system A [2k,4] X = 0
    (``dlt_rows``), by SVD."""
    _, _, vt = np.linalg.svd(A)
    X = vt[-1]
    return X[:3] / X[3]


@functools.lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(n, k=1)``: the index pairs i < j of n items."""
    return np.triu_indices(n, k=1)


class HullMask:
    """Which points lie within ``margin`` voxels of an occupied voxel, as one table
    look-up per point: the occupied voxels dilated by a (2m+1)^3 cube, stored over the
    occupied bounding box grown by ``margin`` voxels (every point that passes lies in
    it). Built once per frame, shared by the candidate test and the test of each
    triangulated blob (``plugins.blobs.reference.near_hull`` is the plain test it
    equals).

    Args:
        volume: the frame's voxels (may be empty: then no point passes).
        margin: m, voxels.
        dense: ``volume.dense()`` if at hand (its box is copied instead of scattering
            the voxels).
    """

    #: built on first use (``_build``): what the compiled fusion does not read
    _LAZY = frozenset({"grid", "_shape", "_origin", "_flat", "_top", "_strides"})

    def __init__(self, volume: VoxelVolume, margin: int, dense: np.ndarray | None = None
                 ) -> None:
        self.origin = volume.origin
        self.voxel_size = float(volume.voxel_size)
        self.margin = int(margin)
        self._volume, self._dense = volume, dense
        self.lo = (np.zeros(3, dtype=np.int64) if len(volume) == 0
                   else volume.box()[0] - margin)

    def __getattr__(self, name: str):
        if name in HullMask._LAZY:
            self._build()
            return self.__dict__[name]
        raise AttributeError(name)

    def dense_tables(self) -> tuple | None:
        """(dense [X,Y,Z] bool, occupied box lo [3], hi [3] int64, margin) for the
        compiled fusion's test on the occupancy itself (``kernels._near_dense``, the
        same answer as the table), or None (no dense grid: the table)."""
        if self._dense is None or len(self._volume) == 0:
            return None
        lo, hi = self._volume.box()
        return (self._dense, np.asarray(lo, np.int64), np.asarray(hi, np.int64),
                self.margin)

    def _build(self) -> None:
        """The dilated table (see the class doc)."""
        volume, dense, margin = self._volume, self._dense, self.margin
        if len(volume) == 0:
            self.lo = np.zeros(3, dtype=np.int64)
            self.grid = np.zeros((0, 0, 0), dtype=bool)
            self._shape = self.grid.shape
            self._origin = [float(v) for v in self.origin]
            self._table()
            return
        lo, hi = volume.box()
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

    def kernel_tables(self) -> tuple:
        """The tables ``kernels.fuse_problems`` reads (flat padded grid, its last index
        per axis, strides, lo - 1, origin, voxel edge, grid, lo), typed once."""
        if not hasattr(self, "_kernel"):
            i64 = np.int64
            self._kernel = (self._flat, np.asarray(self._top, i64),
                            np.asarray(self._strides, i64), np.asarray(self.lo - 1, i64),
                            np.asarray(self.origin, np.float64), float(self.voxel_size),
                            self.grid, np.asarray(self.lo, i64))
        return self._kernel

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
    """``HullMask`` of ``volume`` with ``margin`` voxels; None (no hull test: every point
    passes) when volume or dense (``volume.dense()``) is None."""
    if volume is None or dense is None:
        return None
    return HullMask(volume, margin, dense)


def _near(points: np.ndarray, hull: HullMask | None) -> np.ndarray:
    """bool [Q]: ``hull(points)``, all True without a hull."""
    if hull is None:
        return np.ones(len(points), dtype=bool)
    return hull(points)


def _row_keys_overflow(near: np.ndarray, bmax: int) -> bool:
    """Whether ``_row_keys`` of ``near`` [C,N] would overflow int64 (then it compares
    the rows themselves)."""
    return _keys_overflow(near.shape[1], bmax)


def _keys_overflow(n_views: int, bmax: int) -> bool:
    """``_row_keys_overflow`` of rows of ``n_views`` values -1..bmax-1."""
    return n_views * math.log2(bmax + 1) >= 62


def _row_keys(near: np.ndarray, bmax: int) -> np.ndarray:
    """One integer per row of ``near`` [C,N] (values -1..bmax-1), equal iff the rows are:
    ``np.unique`` on these is much faster than ``np.unique(near, axis=0)`` and gives the
    same first occurrences. Falls back to the rows themselves when the key would
    overflow int64."""
    base = bmax + 1
    if _row_keys_overflow(near, bmax):  # pragma: no cover - e.g. 8 views, > 200 blobs
        return np.unique(near, axis=0, return_inverse=True)[1].ravel()
    weights = base ** np.arange(near.shape[1], dtype=np.int64)
    return (near.astype(np.int64) + 1) @ weights



_NO_DENSE = (False, np.zeros((1, 1, 1), dtype=bool), np.zeros(3, np.int64),
             np.zeros(3, np.int64), 0)
"""The compiled fusion's ``lazy, dense, box_lo, box_hi, margin``: the hull's table."""


@functools.cache
def _fuse_problems():
    """``kernels.fuse_problems``, imported (and compiled) on first use and then kept: an
    import statement costs microseconds per call."""
    from plugins.blobs.kernels import fuse_problems

    return fuse_problems


@dataclass
class _Views:
    """The observations of one kind, padded to [N,B] arrays (B = most points in a view)."""

    xn: np.ndarray  # [N,B,2] normalised undistorted centroids (NaN padding)
    count: np.ndarray  # [N] blobs per view
    area: np.ndarray  # [N,B] pixels (0 padding)
    color: np.ndarray  # [N,B,3] mean RGB
    rows: np.ndarray  # [N,B,2,4] DLT equations of each blob (``dlt_rows``)
    far: np.ndarray  # [2,N,B] x and y of xn, padding far away (FAR) instead of NaN


class MultiViewFuser:
    """Match the 2D observations of one kind across views and triangulate them into 3D
    blobs (see the module doc).

    Use: ``prepare(rig)`` once per sequence; per frame, ``hull = fuser.hull(volume,
    dense)`` once, then ``fuser.fuse(obs, hull)`` for the ``Observations2D`` of each kind.

    Args:
        config: ``FusionConfig`` (ray distance, reprojection error, views, hull margin).
        kernels: "numba" (the greedy triangulation of each pass by the compiled
            ``plugins.blobs.kernels.greedy_fuse``, same arithmetic and the same bits) or
            "numpy" (the reference below).
    """

    def __init__(self, config: FusionConfig = DEFAULT_FUSION, kernels: str = "numba") -> None:
        self.config = config
        self.kernels = kernels
        self.max_ray_dist = float(config.max_ray_dist)
        self.max_reproj_px = float(config.max_reproj_px)
        self.min_views = 3 if config.min_views == "auto" else int(config.min_views)
        self.hull_margin = int(config.hull_margin)
        self._pinhole = False  # normalise by cv2 (prepare may find the rig distortion-free)

    def prepare(self, rig: CameraRig) -> None:
        """Per-camera tables of the rig whose views ``Observations2D.view`` indexes; the
        views a blob needs on it (``required_views``)."""
        self.rig = rig
        self.min_views = required_views(self.config, len(rig))
        self.R = np.stack([c.R for c in rig])  # [N,3,3]
        self.t = np.stack([c.t for c in rig])  # [N,3]
        self.Rt = np.concatenate([self.R, self.t[:, :, None]], axis=2)  # [N,3,4]
        self.RT = np.ascontiguousarray(self.R.transpose(0, 2, 1))  # [N,3,3] R^T per view
        self.centers = np.stack([c.center for c in rig])
        # squared distances between camera centres [N,N], m^2
        self.center_gap2 = ((self.centers[:, None] - self.centers[None]) ** 2).sum(2)
        self.focal = np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in rig])  # px per unit
        self._pinhole = self.kernels == "numba" and all(_is_pinhole(c) for c in rig)
        if self._pinhole:  # cv2.undistortPoints' arithmetic without distortion
            self._cx = np.array([c.K[0, 2] for c in rig])
            self._cy = np.array([c.K[1, 2] for c in rig])
            self._ifx = np.array([1.0 / c.K[0, 0] for c in rig])
            self._ify = np.array([1.0 / c.K[1, 1] for c in rig])

    def hull(self, volume: VoxelVolume | None, dense: np.ndarray | None = None
             ) -> HullMask | None:
        """The frame's hull test with ``hull_margin`` (``hull_mask``): None (no hull test)
        without a volume or for an empty one. ``dense`` is ``volume.dense()`` if at
        hand."""
        if volume is None or len(volume) == 0:
            return None
        return hull_mask(volume, volume.dense() if dense is None else dense, self.hull_margin)

    # -- per frame

    def normalise(self, center: np.ndarray, view: np.ndarray) -> np.ndarray:
        """Pixel points [K,2] (as seen, distorted) in views [K] (non-decreasing) ->
        undistorted normalised camera coordinates [K,2]."""
        out = np.empty((len(view), 2))
        if not len(view):
            return out
        if self._pinhole:  # no distortion anywhere (kernels "numba"): _is_pinhole
            pts = np.asarray(center, dtype=np.float64).reshape(-1, 2)
            out[:, 0] = (pts[:, 0] - self._cx[view]) * self._ifx[view]
            out[:, 1] = (pts[:, 1] - self._cy[view]) * self._ify[view]
            return out
        count = np.bincount(view, minlength=len(self.rig))
        first = np.cumsum(count) - count
        pts = np.asarray(center, dtype=np.float64).reshape(-1, 1, 2)
        for v in np.flatnonzero(count).tolist():
            cam = self.rig[v]
            a, b = int(first[v]), int(first[v] + count[v])
            out[a:b] = cv2.undistortPoints(pts[a:b], cam.K, cam.dist).reshape(-1, 2)
        return out

    def _padded(self, obs: Observations2D) -> _Views:
        """``_Views`` of the K observations (in view order) of one kind."""
        center, area, color, view = obs.center, obs.area, obs.color, obs.view
        n = len(self.rig)
        if len(view) and (view[0] < 0 or view[-1] >= n):
            raise ValueError(f"Observations2D({obs.kind!r}): views must be in 0..{n - 1}")
        count = np.bincount(view, minlength=n).astype(np.int64)
        bmax = max(int(count.max(initial=0)), 1)
        first = np.cumsum(count) - count
        rank = np.arange(len(view)) - first[view]  # index of each blob within its view
        xn = np.full((n, bmax, 2), np.nan)
        xn[view, rank] = self.normalise(center, view) if obs.xn is None else obs.xn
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
        d /= norm(d, axis=1, keepdims=True)
        o = self.centers[views]
        # the dot products of every pair from two small tables (rays . rays, rays . camera
        # centres) instead of [pairs, 3] arithmetic; w0 = o_i - o_j
        dots, reach = d @ d.T, d @ o.T
        if self.kernels == "numba":
            from plugins.blobs.kernels import ray_candidates

            if hull is None:
                pad, top, strides, shift = (np.zeros(1, dtype=bool),) + (np.zeros(3, np.int64),) * 3
                origin, size = np.zeros(3), 1.0
            else:
                pad, top, strides = hull._flat, hull._top, hull._strides
                shift, origin, size = hull.lo - 1, hull.origin, hull.voxel_size
            return ray_candidates(views, d, o, dots, reach, self.center_gap2,
                                  self.max_ray_dist ** 2, hull is not None, pad,
                                  np.asarray(top, np.int64), np.asarray(strides, np.int64),
                                  np.asarray(shift, np.int64),
                                  np.asarray(origin, np.float64), float(size), *_NO_DENSE)
        i, j = _pairs(len(views))
        keep = views[i] != views[j]
        i, j = i[keep], j[keep]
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

    def fuse(self, obs: Observations2D, hull: HullMask | None = None) -> list[Blob3D]:
        """3D blobs of one kind from its 2D observations in the frame (``fuse_sources``
        without the sources)."""
        return self.fuse_sources(obs, hull)[0]

    def fuse_sources(self, obs: Observations2D, hull: HullMask | None = None
                     ) -> tuple[list[Blob3D], list[np.ndarray]]:
        """3D blobs of one kind from its 2D observations in the frame, and per blob the
        indices (into ``obs``) of the observations it was triangulated from.

        Args:
            obs: the kind's 2D points, in view order (views of the ``prepare`` rig).
            hull: the frame's hull test (``self.hull(volume)``, one for all kinds);
                None = no hull test.

        Returns:
            ``Blob3D`` per triangulated point, in the order found: ``position`` [3]
            metres, ``kind`` = ``obs.kind``, ``part="unknown"`` and no persons yet,
            ``views`` the supporting views, ``error_px`` their mean reprojection error
            (pixels), ``color`` [3] the area-weighted mean colour of its points; and
            per blob an int array [V] of the observation indices of its views.
        """
        vw = self._padded(obs)
        kind = obs.kind
        cand = self._candidates(vw, hull)
        if len(cand) == 0:
            return [], []
        n = len(self.rig)
        used = np.zeros((n, vw.xn.shape[1] + 1), dtype=bool)  # last column: "no blob"
        vrange = np.arange(n)
        vidx = vrange[None, :]
        out: list[tuple] = []  # (X, views, blob, err) per fit
        # strict pass first: a 2D blob that merges two blobs of one view agrees with
        # both only roughly, so the well-separated evidence claims its blobs first
        closest = None  # the candidates' nearest blobs: the same in both passes
        for thr in (0.5 * self.max_reproj_px, self.max_reproj_px):
            if int(vw.count.sum()) - int(used[:, :-1].sum()) < self.min_views:
                break
            if closest is None and self.kernels == "numba":
                from plugins.blobs.kernels import closest_blobs

                closest = closest_blobs(cand @ self.RT + self.t[:, None, :], vw.far,
                                        self.focal)
            elif closest is None:
                xy, z = self._project(cand)
                closest = self._closest(self._sq_dists(xy, vw), z)
            near, err_c = self._threshold(*closest, thr)  # [C,N]
            if self.kernels == "numba" and not _row_keys_overflow(near, vw.xn.shape[1]):
                from plugins.blobs.kernels import distinct_candidates

                keep = distinct_candidates(np.ascontiguousarray(near), err_c,
                                           vw.xn.shape[1])
                out += self._greedy_compiled(near[keep], err_c[keep], used, vw, thr, hull)
                continue
            # many ray pairs describe the same blob: keep one candidate per set of
            # agreeing 2D blobs, the one with the smallest error
            mean_all = np.where(near >= 0, err_c, 0).sum(1) / np.maximum((near >= 0).sum(1), 1)
            order = np.argsort(mean_all, kind="stable")
            _, first = np.unique(_row_keys(near[order], vw.xn.shape[1]), return_index=True)
            keep = np.sort(order[first])
            near, err_c = near[keep], err_c[keep]
            if self.kernels == "numba":  # the overflow case (huge blob counts)
                out += self._greedy_compiled(near, err_c, used, vw, thr, hull)
                continue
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
                out.append((X, views, blob, err))
        first = np.cumsum(vw.count) - vw.count  # observation index of each view's first
        return ([self._blob3d(X, views, blob, err, vw, kind) for X, views, blob, err in out],
                [first[views] + blob for _, views, blob, _ in out])

    def fuse_many(self, problems: list[Observations2D], hull: HullMask | None = None
                  ) -> list[tuple[list[Blob3D], list[np.ndarray]]]:
        """``[self.fuse_sources(p, hull) for p in problems]``: with kernels "numba" in one
        compiled call for all the problems (``kernels.fuse_problems``, the same bits),
        which saves the per-call array set-up of each; "numpy": that loop (the
        reference). A problem whose blob counts would overflow ``_row_keys`` (hundreds
        of blobs in a view) takes ``fuse_sources``."""
        if self.kernels != "numba" or not problems:
            return [self.fuse_sources(p, hull) for p in problems]
        fuse_problems = _fuse_problems()
        n = len(self.rig)
        out: list[tuple[list[Blob3D], list[np.ndarray]]] = [([], []) for _ in problems]
        batch = []
        for i, p in enumerate(problems):
            view = p.view
            if len(view) and (view[0] < 0 or view[-1] >= n):
                raise ValueError(f"Observations2D({p.kind!r}): views must be in 0..{n - 1}")
            # _padded's B (most points in a view) is at most len(p): count only if needed
            if _keys_overflow(n, len(p)) and _keys_overflow(
                    n, max(int(np.bincount(view).max(initial=0)), 1)):
                out[i] = self.fuse_sources(p, hull)
            else:
                batch.append(i)
        if not batch:  # pragma: no cover - only overflowing problems
            return out
        probs = [problems[i] for i in batch]
        starts = np.array([0, *itertools.accumulate(len(p) for p in probs)], dtype=np.int64)
        if len(probs) == 1:
            p = probs[0]
            xn = self.normalise(p.center, p.view) if p.xn is None else p.xn
            view, area, color = p.view, p.area, p.color
        else:
            view = np.concatenate([p.view for p in probs])
            area = np.concatenate([p.area for p in probs])
            color = np.concatenate([p.color for p in probs])
            if all(p.xn is None for p in probs):
                # one undistortion call per view for all the problems (pointwise: the
                # same bits as per problem)
                center = np.concatenate([p.center for p in probs])
                order = np.argsort(view, kind="stable")
                xn = np.empty_like(center)
                xn[order] = self.normalise(center[order], view[order])
            else:
                xn = np.concatenate([self.normalise(p.center, p.view) if p.xn is None
                                     else p.xn for p in probs])
        dense = hull.dense_tables() if hull is not None else None
        if hull is None or dense is not None:
            pad, top, strides, shift = (np.zeros(1, dtype=bool),) + (np.zeros(3, np.int64),) * 3
            origin, size = np.zeros(3), 1.0
            grid, lo = np.zeros((1, 1, 1), dtype=bool), np.zeros(3, dtype=np.int64)
            if hull is not None:
                origin, size = np.asarray(hull.origin, np.float64), float(hull.voxel_size)
        else:
            pad, top, strides, shift, origin, size, grid, lo = hull.kernel_tables()
        # with a dense grid the hull test reads it around each point (no dilated table)
        lazy = (True, *dense) if dense is not None else _NO_DENSE
        X, error_px, rgb, prob, sup_view, sup_src, sup_end = fuse_problems(
            xn, view, area, color, starts, self.Rt, self.RT, self.t, self.centers,
            self.focal, self.center_gap2, self.max_ray_dist ** 2, self.max_reproj_px,
            self.min_views, hull is not None, pad, top, strides, shift, origin, size, grid, lo,
            *lazy)
        views_l, epx, ends = sup_view.tolist(), error_px.tolist(), sup_end.tolist()
        kinds = [p.kind for p in probs]
        a = 0
        # list(X): the rows as views in one C loop; Blob3D(position, part, persons, kind,
        # views, error_px, observed, color) by position
        for q, x, c, e, b in zip(prob.tolist(), list(X), list(rgb), epx, ends, strict=True):
            blobs, sources = out[batch[q]]
            blobs.append(Blob3D(x, "unknown", set(), kinds[q], tuple(views_l[a:b]), e, True,
                                c))
            sources.append(sup_src[a:b].copy())
            a = b
        return out

    def _greedy_compiled(self, near: np.ndarray, err_c: np.ndarray, used: np.ndarray,
                         vw: _Views, thr: float, hull: HullMask | None) -> list[tuple]:
        """The greedy loop of one pass of ``fuse`` by ``kernels.greedy_fuse`` (``used``
        updated in place): (X, views, blob, err) per fit."""
        from plugins.blobs.kernels import greedy_fuse  # compiled on first use

        grid = hull.grid if hull is not None else np.zeros((1, 1, 1), dtype=bool)
        lo = hull.lo if hull is not None else np.zeros(3, dtype=np.int64)
        origin = np.asarray(hull.origin if hull is not None else np.zeros(3), dtype=np.float64)
        X, blob, err = greedy_fuse(
            np.ascontiguousarray(near, dtype=np.int64), np.ascontiguousarray(err_c), used,
            vw.rows, vw.far, self.RT, self.t, self.focal, float(thr), self.min_views,
            hull is not None, grid, np.asarray(lo, dtype=np.int64), origin,
            float(hull.voxel_size) if hull is not None else 1.0, *_NO_DENSE)
        out = []
        for f in range(len(X)):
            views = np.flatnonzero(blob[f] >= 0)
            out.append((X[f], views, blob[f, views], err[f, views]))
        return out

    @staticmethod
    def _blob3d(X: np.ndarray, views: np.ndarray, blob: np.ndarray, err: np.ndarray,
                vw: _Views, kind: str) -> Blob3D:
        w = vw.area[views, blob]
        color = w @ vw.color[views, blob] / max(float(w.sum()), 1e-9)
        return Blob3D(position=X, part="unknown", persons=set(), kind=kind,
                      views=tuple(views.tolist()), error_px=float(err.sum() / len(err)),
                      observed=True, color=color)
