"""Photo-consistency carving: a refinement of the silhouette hull (voxel colouring).

With few views a silhouette hull is fat and, with two people, grows ghost volumes where
their visual cones cross. A voxel on the true surface looks the same colour from every
camera that sees it (the studio's surfaces are matte); a voxel of excess or of a ghost
projects onto different surface points in different views and so, on textured clothes
or between two differently dressed people, onto different colours. Space carving
removes such voxels from the surface inward.

Per pass, over the hull's surface voxels only (an occupied voxel with an empty 6-neighbour):

1. visibility from the hull itself: per view, every surface voxel's depth is splatted
   into a coarse z-buffer of cells half a voxel footprint wide (the 2 x 2 cells around
   its centre's projection, about its footprint; ``np.minimum.at``); a voxel is visible
   where its depth is within ``depth_tol`` voxel edges of the buffer at its own cell,
   and its centre projects into the silhouette;
2. colour: each visible view's colour at the voxel centre's pixel, from the image
   box-blurred over about a voxel footprint (so that a voxel averages the surface patch
   it covers, not one texel);
3. consistency: the RMS deviation (grey levels, over views and RGB channels) of those
   colours from their mean; a voxel seen by at least ``min_views`` views whose deviation
   exceeds ``threshold`` is carved.

Passes repeat, exposing new surface voxels, until one carves nothing or after
``iterations``. A voxel seen by fewer than ``min_views`` views is never carved (no
evidence). Everything but the loop over views and passes is vectorised; the per-voxel
depth and z-buffer cell of every grid voxel in every view are tabulated once at
``prepare``.

``PhotoHull`` is the reconstruction plugin ``photo_hull``: ``visual_hull`` followed by
this carving. Its sub-step timings (``hull``, ``photo``) let a run compare the
refinement's cost with the hull's in the same process.
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np

from framework.data import VoxelVolume
from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, SequenceInfo
from plugins.reconstruction.visual_hull import VisualHull, check_silhouettes, valid_view_mask

# 3 x 3 neighbourhood of a cell (row, col offsets)
_NB = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)], dtype=np.int64)


def surface_ids(dense: np.ndarray) -> np.ndarray:
    """Flat ids (int64, ascending, C order of ``dense``) of the occupied voxels of the bool
    grid ``dense`` [X,Y,Z] that have at least one empty (or out-of-grid) 6-neighbour."""
    if not dense.any():
        return np.zeros(0, dtype=np.int64)
    pad = np.pad(dense, 1)
    inner = pad[1:-1, 1:-1, 1:-1]
    full = inner.copy()
    full &= pad[:-2, 1:-1, 1:-1]
    full &= pad[2:, 1:-1, 1:-1]
    full &= pad[1:-1, :-2, 1:-1]
    full &= pad[1:-1, 2:, 1:-1]
    full &= pad[1:-1, 1:-1, :-2]
    full &= pad[1:-1, 1:-1, 2:]
    return np.flatnonzero(dense & ~full)


class PhotoTables:
    """Per-view tables of every grid voxel, built once per rig (see the module doc).

    Attributes:
        depth: [N,V] float32 depth (metres, camera z) of each voxel centre.
        cell: [N,V] int32 z-buffer cell of each voxel centre (-1 outside the image).
        ncells: [N] cells per view's buffer (one padding cell all round).
        offsets: [N,9] int64 cell-id offsets of the 3 x 3 neighbourhood.
        splat: [N,V] int32 top-left cell of the 2 x 2 cells around each voxel centre.
        offsets2: [N,4] int64 cell-id offsets of the 2 x 2 block.
        blur: [N] odd box-blur size (pixels), about one voxel footprint.
    """

    def __init__(self, rig: CameraRig, centers: np.ndarray, pixel: np.ndarray,
                 voxel_size: float, occupied_hint: np.ndarray | None = None) -> None:
        n = len(rig)
        self.depth = np.empty((n, len(centers)), dtype=np.float32)
        self.cell = np.empty((n, len(centers)), dtype=np.int32)
        self.ncells = np.zeros(n, dtype=np.int64)
        self.offsets = np.zeros((n, 9), dtype=np.int64)
        self.splat = np.empty((n, len(centers)), dtype=np.int32)
        self.offsets2 = np.zeros((n, 4), dtype=np.int64)
        self.blur = np.ones(n, dtype=np.int64)
        self.width = np.array([c.width for c in rig], dtype=np.int64)
        mid = centers.mean(axis=0) if occupied_hint is None else occupied_hint
        for v, cam in enumerate(rig):
            _, d = cam.project_with_depth(centers)
            self.depth[v] = d
            dm = float(np.linalg.norm(cam.center - mid))
            footprint = cam.K[0, 0] * voxel_size / max(dm, 1e-6)  # pixels per voxel edge
            c = max(1, int(round(0.5 * footprint)))
            cols = (cam.width + c - 1) // c + 2
            rows = (cam.height + c - 1) // c + 2
            px = pixel[v].astype(np.int64)
            inside = px >= 0
            r, q = px // cam.width, px % cam.width
            cell = (r // c + 1) * cols + (q // c + 1)
            self.cell[v] = np.where(inside, cell, -1)
            # the 2 x 2 cells nearest the centre: rows/cols of (pixel - c/2) // c
            r2, q2 = (r - c // 2) // c + 1, (q - c // 2) // c + 1
            self.splat[v] = np.where(inside, r2 * cols + q2, -1)
            self.offsets2[v] = np.array([0, 1, cols, cols + 1])
            self.ncells[v] = rows * cols
            self.offsets[v] = _NB[:, 0] * cols + _NB[:, 1]
            self.blur[v] = max(1, int(round(footprint)) | 1)


def photo_carve(
    alive: np.ndarray,
    shape: tuple[int, int, int],
    tables: PhotoTables,
    pixel: np.ndarray,
    images: np.ndarray,
    silhouettes: np.ndarray,
    valid: np.ndarray,
    voxel_size: float,
    threshold: float = 20.0,
    min_views: int = 2,
    iterations: int = 10,
    depth_tol: float = 1.0,
) -> tuple[np.ndarray, int]:
    """Carve photo-inconsistent surface voxels from the hull (see the module doc).

    Args:
        alive: flat ids (int64, ascending) of the hull's voxels in the grid ``shape``.
        shape: (X, Y, Z) of the grid.
        tables: ``PhotoTables`` of the grid and rig.
        pixel: [N,V] int32 flat pixel index (row * W + col) of each voxel centre, -1
            outside the image.
        images: [N,H,W,3] uint8 RGB.
        silhouettes: [N,H,W] bool.
        valid: [N] bool, views that take part.
        voxel_size: voxel edge, metres.
        threshold: carve where the colours' RMS deviation exceeds this (grey levels).
        min_views: views that must see a voxel before it can be carved (>= 2).
        iterations: maximum number of passes.
        depth_tol: visibility tolerance, voxel edges.

    Returns:
        (kept flat ids, ascending; number of passes run).
    """
    views = np.flatnonzero(valid)
    if alive.size == 0 or len(views) < min_views:
        return alive, 0
    dense = np.zeros(int(np.prod(shape)), dtype=bool)
    dense[alive] = True
    grid = dense.reshape(shape)
    # per-view blurred colour and silhouette, flat views (no copies); pixel -1 is
    # clamped to 0 and masked out by ``vis``
    colours = []
    sils = []
    for v in views:
        k = int(tables.blur[v])
        img = images[v] if k <= 1 else cv2.blur(images[v], (k, k))
        colours.append(img.reshape(-1, 3))
        sils.append(silhouettes[v].reshape(-1))
    tol = np.float32(depth_tol * voxel_size)
    passes = 0
    lo = np.argwhere(grid).min(0)
    hi = np.argwhere(grid).max(0) + 1
    sub = grid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]  # a view: carving writes through
    for _ in range(int(iterations)):
        local = surface_ids(sub)
        if local.size == 0:
            break
        i, j, k = np.unravel_index(local, sub.shape)
        surf = ((i + lo[0]) * shape[1] + (j + lo[1])) * shape[2] + (k + lo[2])
        s = surf.size
        total = np.zeros((s, 3), dtype=np.float32)
        total2 = np.zeros(s, dtype=np.float32)
        nvis = np.zeros(s, dtype=np.int32)
        for n, v in enumerate(views):
            cell = tables.cell[v].take(surf)
            d = tables.depth[v].take(surf)
            inside = cell >= 0
            zb = np.full(int(tables.ncells[v]), np.inf, dtype=np.float32)
            base = tables.splat[v].take(surf)
            nb = (base[inside, None] + tables.offsets2[v][None, :]).ravel()
            np.minimum.at(zb, nb, np.repeat(d[inside], 4))
            px = np.maximum(pixel[v].take(surf), 0)
            vis = inside & (d <= zb[np.where(inside, cell, 0)] + tol) & sils[n][px]
            c = colours[n][px].astype(np.float32)
            c *= vis[:, None]
            total += c
            total2 += np.einsum("ij,ij->i", c, c)
            nvis += vis
        m = np.maximum(nvis, 1).astype(np.float32)
        mean = total / m[:, None]
        # RMS deviation over views and channels: E|c|^2 - |E c|^2, per channel
        var = total2 / m - np.einsum("ij,ij->i", mean, mean)
        rms = np.sqrt(np.maximum(var, 0.0) / 3.0)
        bad = (nvis >= min_views) & (rms > threshold)
        passes += 1
        if not bad.any():
            break
        sub[i[bad], j[bad], k[bad]] = False
    return np.flatnonzero(dense), passes


class PhotoHull(VisualHull):
    """``visual_hull`` refined by photo-consistency carving (see the module doc).

    Args:
        photo: run the carving (False: exactly ``visual_hull``).
        photo_threshold: RMS colour deviation (grey levels) above which a voxel is carved.
        photo_min_views: views that must see a voxel to judge it (>= 2).
        photo_iterations: maximum carving passes per frame.
        photo_depth_tol: visibility tolerance in voxel edges.
        **hull: the ``visual_hull`` parameters (resolution, bounds, outside, min_views,
            dilate_px, test).
    """

    def __init__(self, photo: bool = True, photo_threshold: float = 20.0,
                 photo_min_views: int = 2, photo_iterations: int = 10,
                 photo_depth_tol: float = 1.0, **hull: Any) -> None:
        super().__init__(**hull)
        if int(photo_min_views) < 2:
            raise ConfigError(f"reconstruction.photo_min_views must be >= 2, "
                              f"got {photo_min_views}")
        if float(photo_threshold) <= 0:
            raise ConfigError(f"reconstruction.photo_threshold must be > 0 (grey levels), "
                              f"got {photo_threshold}")
        if int(photo_iterations) < 0:
            raise ConfigError(f"reconstruction.photo_iterations must be >= 0, "
                              f"got {photo_iterations}")
        self.photo = bool(photo)
        self.photo_threshold = float(photo_threshold)
        self.photo_min_views = int(photo_min_views)
        self.photo_iterations = int(photo_iterations)
        self.photo_depth_tol = float(photo_depth_tol)
        self.tables: PhotoTables | None = None

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        self.tables = self.photo_tables(rig, info) if self.photo else None

    def photo_tables(self, rig: CameraRig, info: SequenceInfo) -> PhotoTables:
        """The per-voxel view tables of the grid (``PhotoTables``)."""
        centers = self.origin + (self.ijk + 0.5) * self.voxel_size
        return PhotoTables(rig, centers, self._centre_pixels(), self.voxel_size,
                           np.asarray(info.bounds, float).mean(axis=0))

    def _centre_pixels(self) -> np.ndarray:
        """[N,V] pixel of each voxel centre (nearest for ``center``, the bilinear
        neighbourhood's top-left otherwise; both are within a pixel of the centre)."""
        return self.lut

    def hull_ids(self, result: FrameResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(silhouettes [N,H,W] bool, valid [N] bool, hull flat ids) of the frame."""
        sil = check_silhouettes(self.rig, result.silhouettes).astype(bool, copy=False)
        valid = valid_view_mask(result, len(self.rig))
        return sil, valid, self.carve(sil, valid)

    def refine_photo(self, result: FrameResult, sil: np.ndarray, valid: np.ndarray,
                     alive: np.ndarray) -> np.ndarray:
        """The photo-consistency carving of ``alive`` (flat ids); a no-op when off."""
        if not self.photo or self.tables is None or result.frame.images is None:
            return alive
        kept, passes = photo_carve(alive, self.shape, self.tables, self._centre_pixels(),
                                   np.asarray(result.frame.images), sil, valid,
                                   self.voxel_size, self.photo_threshold,
                                   self.photo_min_views, self.photo_iterations,
                                   self.photo_depth_tol)
        self.photo_passes = passes
        return kept

    def __call__(self, result: FrameResult) -> VoxelVolume:
        t0 = time.perf_counter()
        sil, valid, alive = self.hull_ids(result)
        t1 = time.perf_counter()
        alive = self.refine_photo(result, sil, valid, alive)
        t2 = time.perf_counter()
        self.timings = {"hull": (t1 - t0) * 1e3, "photo": (t2 - t1) * 1e3}
        return VoxelVolume(self.origin, self.voxel_size, self.shape, self.ijk[alive])


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add(
        "reconstruction",
        "photo_hull",
        PhotoHull,
        "visual hull refined by photo-consistency carving (few cameras: less excess, "
        "fewer ghosts)",
    )
