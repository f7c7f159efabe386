"""Ghost-component removal: a refinement of the silhouette hull for few cameras.

Where the visual cones of two people cross, a hull from few views grows ghost volumes:
voxels inside every silhouette that hold nobody. A ghost that is a connected component
of its own is removed when all three hold:

1. **explained**: in every valid view the other components cover its projection (at
   most ``unique_fraction`` of the coarse z-buffer cells it covers are its own; a ghost
   is made of the other bodies' cones, while a real body, even one that is partly
   occluded in some views, has pixels of its own in the others), or it is **fragile**:
   under silhouettes eroded by ``erode_px`` pixels every one of its voxels is rejected
   by at least one valid view (a small ghost lives on the rims of the silhouettes);
2. **new**: less than ``track_fraction`` of its voxels lie within ``track_voxels``
   voxels of the volume kept in the previous frame, so a body that was there a moment
   ago is never dropped, and a ghost, once removed, never becomes "old";
3. **unsupported**: no 3D colour blob of the previous frame (a head, hand or foot, as
   the blob stage left it in that frame's ``FrameResult``) lies within
   ``blob_radius`` metres of it. The blob stage runs after this one, so the previous
   frame's blobs are the ones there are.

Components are 26-connected (``plugins.reconstruction.components.label_grid``) over the
hull's occupied index box; the erosion test reads each voxel's pixel from the hull's
lookup table, so the whole test is a few gathers and a ``bincount``.

``GhostHull`` is the reconstruction plugin ``ghost_hull``: ``visual_hull``, optionally
``photo_hull``'s photo-consistency carving (``photo: true``), then this removal.
Sub-step timings: ``hull``, ``photo``, ``ghosts``.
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
from plugins.reconstruction.components import label_grid
from plugins.reconstruction.photo_consistency import PhotoHull, PhotoTables
from plugins.reconstruction.visual_hull import required_views


def _redundant(alive: np.ndarray, lab: np.ndarray, n: int, tables: PhotoTables,
               views: np.ndarray, unique_fraction: float) -> np.ndarray:
    """bool [n+1] per component label: in every view of ``views``, at most
    ``unique_fraction`` of its voxels' z-buffer cells (3 x 3 cells each) are covered by
    no other component, i.e. the other components explain its silhouette. A cell is
    one component's alone when the smallest and the largest label splatted into it agree."""
    red = np.ones(n + 1, dtype=bool)
    red[0] = False
    k = tables.offsets.shape[1]
    for v in views:
        cell = tables.cell[v].take(alive)
        ok = cell >= 0
        cells = (cell[ok, None] + tables.offsets[v][None, :]).ravel()
        labs = np.repeat(lab[ok].astype(np.int32), k)
        lo = np.full(int(tables.ncells[v]), n + 1, dtype=np.int32)
        hi = np.zeros(int(tables.ncells[v]), dtype=np.int32)
        np.minimum.at(lo, cells, labs)
        np.maximum.at(hi, cells, labs)
        alone = lo.take(cells) == hi.take(cells)
        total = np.bincount(labs, minlength=n + 1)
        own = np.bincount(labs[alone], minlength=n + 1)
        red &= own <= unique_fraction * np.maximum(total, 1)
        if not red.any():
            break
    return red


def _near_fraction(ids: np.ndarray | None, reach: int, shape: tuple[int, int, int],
                   idx: np.ndarray, lab: np.ndarray, n: int) -> np.ndarray:
    """float [n+1]: share of the voxels ``idx`` [S,3] of each component (labels ``lab``
    [S]) within ``reach`` voxels (Chebyshev) of the voxels ``ids`` (flat ids in
    ``shape``); zeros when there are none. A gather of the (2 reach + 1)^3 neighbours of
    each voxel in a dense grid of ``ids``."""
    out = np.zeros(n + 1)
    if ids is None or len(ids) == 0 or len(idx) == 0:
        return out
    r = int(reach)
    dense = np.zeros(tuple(np.asarray(shape) + 2 * r), dtype=bool)
    pidx = np.stack(np.unravel_index(np.asarray(ids, dtype=np.int64), shape), axis=1)
    dense[tuple((pidx + r).T)] = True
    d = np.indices((2 * r + 1,) * 3).reshape(3, -1).T  # offsets into the padded grid
    q = idx.astype(np.int64)[:, None, :] + d[None]  # [S,K,3] (already shifted by +r - r)
    hit = dense[q[..., 0], q[..., 1], q[..., 2]].any(axis=1)
    return np.bincount(lab, weights=hit, minlength=n + 1) / np.maximum(
        np.bincount(lab, minlength=n + 1), 1)


def ghost_mask(
    alive: np.ndarray,
    shape: tuple[int, int, int],
    pixel: np.ndarray,
    eroded: np.ndarray | None,
    valid: np.ndarray,
    tables: PhotoTables | None = None,
    min_views: int | None = None,
    previous: np.ndarray | None = None,
    track_voxels: int = 2,
    track_fraction: float = 0.5,
    blob_ids: np.ndarray | None = None,
    blob_voxels: int = 1,
    unique_fraction: float = 0.05,
) -> np.ndarray:
    """bool [M]: which of the hull voxels ``alive`` belong to a ghost component.

    Args:
        alive: flat ids (int64, ascending) of the hull voxels in the grid ``shape``.
        shape: (X, Y, Z).
        pixel: [N,V] int32 pixel index of each grid voxel per view, -1 outside.
        eroded: [N,H*W+1] bool eroded silhouettes, flat, the last entry read by pixel -1
            (True when voxels outside an image are kept); None: no erosion test.
        valid: [N] bool views that vote.
        tables: the grid's ``PhotoTables`` (z-buffer cells); None: no redundancy test.
        min_views: as ``visual_hull.min_views`` (None = all valid views).
        previous: flat ids of the volume kept in the previous frame (None = none).
        track_voxels, track_fraction: a component with at least ``track_fraction`` of its
            voxels within ``track_voxels`` voxels of ``previous`` is old.
        blob_ids: flat voxel ids of the previous frame's 3D blobs (None = none).
        blob_voxels: a component within this many voxels of a blob is supported.
        unique_fraction: see ``_redundant``.
    """
    ghost = np.zeros(alive.size, dtype=bool)
    if alive.size == 0:
        return ghost
    idx = np.stack(np.unravel_index(alive, shape), axis=1)
    lo = idx.min(0)
    hi = idx.max(0) + 1
    occ = np.zeros(tuple(hi - lo), dtype=bool)
    occ[tuple((idx - lo).T)] = True
    grid, n = label_grid(occ, 26)
    if n < 2:
        return ghost  # a single component explains every silhouette by itself
    lab = grid[tuple((idx - lo).T)]
    views = np.flatnonzero(valid)
    suspect = np.zeros(n + 1, dtype=bool)
    # 1a. fragile: the eroded hull keeps none of the component's voxels
    if eroded is not None:
        need = required_views(min_views, len(views))
        votes = np.zeros(alive.size, dtype=np.int32)
        for v in views:
            votes += eroded[v].take(pixel[v].take(alive))
        suspect |= np.bincount(lab, weights=votes >= need, minlength=n + 1) == 0
    # 1b. redundant: in every view the other components cover its projection
    if tables is not None:
        suspect |= _redundant(alive, lab, n, tables, views, unique_fraction)
    suspect[0] = False
    if not suspect.any():
        return ghost
    # 2. old, 3. supported by a blob: only the suspects' voxels are looked at
    sel = suspect[lab]
    sidx, slab = idx[sel], lab[sel]
    suspect &= _near_fraction(previous, track_voxels, shape, sidx, slab, n) < track_fraction
    if suspect.any():
        suspect &= _near_fraction(blob_ids, blob_voxels, shape, sidx, slab, n) == 0
    return suspect[lab]


class GhostHull(PhotoHull):
    """``visual_hull`` (+ optional photo-consistency) + ghost-component removal.

    Args:
        ghosts: run the ghost removal (False: the hull, or ``photo_hull`` with photo on).
        erode_px: silhouette erosion (pixels) of the fragility test (0 = no such test).
        track_voxels, track_fraction: reach (voxels) of the previous frame's kept volume
            and the share of a component's voxels within it that makes it old.
        unique_fraction: the explained test's tolerance (0 = no such test).
        blob_radius: reach (metres) of the previous frame's 3D blobs.
        photo: run ``photo_hull``'s carving first (default off).
        **rest: ``photo_hull``'s ``photo_*`` and ``visual_hull``'s parameters.
    """

    def __init__(self, ghosts: bool = True, erode_px: int = 2, track_voxels: int = 2,
                 track_fraction: float = 0.5, blob_radius: float = 0.05,
                 unique_fraction: float = 0.05, photo: bool = False, **rest: Any) -> None:
        super().__init__(photo=photo, **rest)
        if int(erode_px) < 0:
            raise ConfigError(f"reconstruction.erode_px must be >= 0 (pixels), got {erode_px}")
        if not 0 <= float(unique_fraction) < 1 or not 0 < float(track_fraction) <= 1:
            raise ConfigError("reconstruction.unique_fraction must be in [0, 1) and "
                              f"track_fraction in (0, 1], got {unique_fraction} and "
                              f"{track_fraction}")
        self.track_fraction = float(track_fraction)
        self.unique_fraction = float(unique_fraction)
        if int(track_voxels) < 0 or float(blob_radius) < 0:
            raise ConfigError("reconstruction.track_voxels and blob_radius must be >= 0, "
                              f"got {track_voxels} and {blob_radius}")
        self.ghosts = bool(ghosts)
        self.erode_px = int(erode_px)
        self.track_voxels = int(track_voxels)
        self.blob_radius = float(blob_radius)

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        if self.tables is None and self.unique_fraction > 0:
            self.tables = self.photo_tables(rig, info)
        self._erode_kernel = cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * self.erode_px + 1, 2 * self.erode_px + 1))
        self._eroded = np.zeros_like(self._flat)
        self._eroded[:, -1] = self.outside == "keep"

    def reset(self) -> None:
        super().reset()
        self._previous: np.ndarray | None = None
        self._last: FrameResult | None = None

    def _blob_ids(self) -> np.ndarray | None:
        """Flat voxel ids of the previous frame's observed 3D blobs inside the grid."""
        last = getattr(self, "_last", None)
        blobs = None if last is None else last.blobs
        if blobs is None or not blobs.blobs3d:
            return None
        pos = np.array([np.asarray(b.position, float).reshape(3) for b in blobs.blobs3d
                        if b.observed]).reshape(-1, 3)
        ijk = np.floor((pos - self.origin) / self.voxel_size).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < np.asarray(self.shape)), axis=1)
        return np.ravel_multi_index(tuple(ijk[ok].T), self.shape) if ok.any() else None

    def refine_ghosts(self, sil: np.ndarray, valid: np.ndarray,
                      alive: np.ndarray) -> np.ndarray:
        """``alive`` (flat ids) without its ghost components; a no-op when off."""
        if not self.ghosts or alive.size == 0:
            return alive
        eroded = None
        if self.erode_px > 0:
            eroded = self._eroded
            hw = eroded.shape[1] - 1
            for v in np.flatnonzero(valid):
                m = cv2.erode(sil[v].view(np.uint8), self._erode_kernel).view(bool)
                eroded[v, :hw] = m.reshape(-1)
        reach = int(np.ceil(self.blob_radius / self.voxel_size))
        ghost = ghost_mask(alive, self.shape, self.lut, eroded, valid,
                           self.tables if self.unique_fraction > 0 else None, self.min_views,
                           getattr(self, "_previous", None), self.track_voxels,
                           self.track_fraction, self._blob_ids(), reach,
                           self.unique_fraction)
        self.ghost_voxels = int(np.count_nonzero(ghost))
        return alive[~ghost]

    def __call__(self, result: FrameResult) -> VoxelVolume:
        t0 = time.perf_counter()
        sil, valid, alive = self.hull_ids(result)
        t1 = time.perf_counter()
        alive = self.refine_photo(result, sil, valid, alive)
        t2 = time.perf_counter()
        alive = self.refine_ghosts(sil, valid, alive)
        t3 = time.perf_counter()
        self.timings = {"hull": (t1 - t0) * 1e3, "photo": (t2 - t1) * 1e3,
                        "ghosts": (t3 - t2) * 1e3}
        # the kept volume and this frame's result (whose blobs the blob stage fills
        # after this call) are what the next frame's tests 2 and 3 read
        self._previous = alive if alive.size else getattr(self, "_previous", None)
        self._last = result
        return VoxelVolume(self.origin, self.voxel_size, self.shape, self.ijk[alive])


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add(
        "reconstruction",
        "ghost_hull",
        GhostHull,
        "visual hull without ghost components (fragile under eroded silhouettes, new, "
        "no blob); optional photo-consistency carving",
    )
