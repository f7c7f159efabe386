"""Amodal per-person masks: each person's whole projection, occlusion ignored.

Each person's voxels are drawn into every view as discs the size of a voxel's projected
footprint (so the masks are solid) and clipped to the silhouette. Where one person
stands in front of the other, both masks claim the pixels (``visible`` resolves that).
A voxel carrying two labels (``Segmentation.secondary``) is drawn into both masks.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from framework.data import Segmentation, VoxelVolume
from framework.geometry import CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, ProjectionStage

_NO_SIL = np.zeros((0, 0), bool)  # the window kernels' "no silhouette" argument
_ON = {1: np.uint8(1), 255: np.uint8(255)}  # the window kernel's "set" values


@lru_cache(maxsize=64)
def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def project_person_masks(
    rig: CameraRig,
    volume: VoxelVolume,
    segmentation: Segmentation,
    silhouettes: np.ndarray | None = None,
) -> dict[int, np.ndarray]:
    """Per-person masks in every view.

    Args:
        rig: N cameras.
        volume: M occupied voxels.
        segmentation: labels aligned with ``volume.indices``.
        silhouettes: optional [N,H,W] bool; masks are clipped to it.

    Returns:
        {person id: [N,H,W] bool}.
    """
    n = len(rig)
    shape = (n, rig[0].height, rig[0].width) if n else (0, 0, 0)
    masks = {p: np.zeros(shape, dtype=bool) for p in segmentation.persons}
    if len(volume) == 0 or n == 0:
        return masks
    centers = volume.centers
    member = {p: segmentation.members(p) for p in segmentation.persons}
    for v, cam in enumerate(rig):
        uv, depth = cam.project_with_depth(centers)
        ok = cam.in_image(uv)  # False behind the camera too (NaN pixels)
        if not ok.any():
            continue
        # footprint radius of one voxel at the nearest depth, so no holes appear
        f = 0.5 * (cam.K[0, 0] + cam.K[1, 1])
        radius = int(np.ceil(0.5 * f * volume.voxel_size / max(depth[ok].min(), 1e-3)))
        kernel = _disc(radius)
        px = np.rint(uv[ok]).astype(np.int64)
        # draw, dilate and clip inside the voxels' bounding box only: a person covers a
        # small part of the image
        x0, y0 = np.maximum(px.min(axis=0) - radius, 0)
        x1 = min(int(px[:, 0].max()) + radius + 1, cam.width)
        y1 = min(int(px[:, 1].max()) + radius + 1, cam.height)
        local = px - (x0, y0)
        sil = None if silhouettes is None else silhouettes[v, y0:y1, x0:x1]
        for p in segmentation.persons:
            sel = member[p][ok]
            if not sel.any():
                continue
            img = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
            img[local[sel, 1], local[sel, 0]] = 1
            m = cv2.dilate(img, kernel).astype(bool)
            masks[p][v, y0:y1, x0:x1] = m if sil is None else m & sil
    return masks


class AmodalWindows:
    """Windows of ``project_person_masks``' masks, computed on demand.

    ``crop(person, view, rows, cols)`` equals ``project_person_masks(rig, volume,
    segmentation, silhouettes)[person][view, rows, cols]`` bit for bit (tests/
    test_pose_kernels.py): the same projected pixels and disc radius per view, but only
    the person's voxels whose disc can reach the window are drawn and dilated, and no
    [N,H,W] array is written. The head refinement reads one small window per view; the
    full masks cost several times more (every voxel drawn, every mask zeroed and written).
    A view's projection is computed once and shared by the persons.
    """

    def __init__(self, rig: CameraRig, volume: VoxelVolume, segmentation: Segmentation,
                 silhouettes: np.ndarray | None = None, compiled: bool = True) -> None:
        self.rig, self.volume, self.silhouettes = rig, volume, silhouettes
        self.compiled = compiled  # the window by a kernel, else by cv2.dilate
        n = len(rig)
        self.shape = (n, rig[0].height, rig[0].width) if n else (0, 0, 0)
        self.persons = tuple(segmentation.persons)
        self._segmentation = segmentation
        self._rows: dict[int, np.ndarray] = {}  # person -> rows of their voxels
        self._centers: np.ndarray | None = None
        self._views: dict[int, tuple[np.ndarray, np.ndarray, int] | None] = {}
        self._args: dict[int, tuple] = {}  # view -> the window kernel and its arguments

    def _view(self, v: int) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(pixels [M,2] int64 of the voxels (rounded projections; 0 off the image), which
        voxels are in the image [M] bool, disc radius) of view v, as
        ``project_person_masks`` computes them; None: no voxel in the image."""
        if v in self._views:
            return self._views[v]
        if self._centers is None:
            if self.compiled:  # ``volume.centers`` by a kernel (the same values)
                from plugins.pose.kernels import voxel_centers

                self._centers = voxel_centers(self.volume.indices, self.volume.origin,
                                              float(self.volume.voxel_size))
            else:
                self._centers = self.volume.centers
        cam = self.rig[v]
        if self.compiled:
            from plugins.projection.kernels import rotated_view_pixels

            # the rotation by numpy (``Camera.to_camera``'s matrix product), then + t, the
            # pixels, in_image, rint and the nearest in-image depth in one pass (the same
            # float64 operations in the same order: the same values)
            px, ok, near = rotated_view_pixels(self._centers @ cam.R.T, cam.t, cam.K,
                                               np.ascontiguousarray(cam.dist, np.float64),
                                               cam.width, cam.height)
        else:
            uv, depth = cam.project_with_depth(self._centers)
            ok = cam.in_image(uv)
            px = np.zeros((len(uv), 2), np.int64)
            px[ok] = np.rint(uv[ok]).astype(np.int64)
            near = float(depth[ok].min()) if ok.any() else np.inf
        out = None
        if near < np.inf:
            f = 0.5 * (cam.K[0, 0] + cam.K[1, 1])
            radius = int(np.ceil(0.5 * f * self.volume.voxel_size / max(near, 1e-3)))
            out = (px, ok, radius)
        self._views[v] = out
        return out

    def crop(self, person: int, v: int, rows: slice, cols: slice) -> np.ndarray:
        """bool [h,w]: ``masks[person][v, rows, cols]`` of ``project_person_masks``
        (``rows``/``cols``: slices with step 1, numpy's clipping and negative-index rules)."""
        y0, y1, _ = rows.indices(self.shape[1])
        x0, x1, _ = cols.indices(self.shape[2])
        h, w = max(y1 - y0, 0), max(x1 - x0, 0)
        if h == 0 or w == 0 or len(self.volume) == 0 or person not in self.persons:
            return np.zeros((h, w), dtype=bool)
        view = self._view(v)
        if view is None:
            return np.zeros((h, w), dtype=bool)
        if self.compiled:
            return self._window(person, v, view, y0, x0, h, w, 1)[0].view(np.bool_)
        px, ok, r = view
        sil = None if self.silhouettes is None else self.silhouettes[v, y0:y1, x0:x1]
        out = np.zeros((h, w), dtype=bool)
        q = px[self._segmentation.members(person) & ok]
        # a pixel takes the disc of every voxel pixel within r of it (cv2.dilate is local:
        # drawing only these onto the window grown by r gives the window's pixels exactly)
        near = ((q[:, 0] >= x0 - r) & (q[:, 0] < x1 + r) & (q[:, 1] >= y0 - r)
                & (q[:, 1] < y1 + r))
        if not near.any():
            return out
        q = q[near]
        img = np.zeros((h + 2 * r, w + 2 * r), dtype=np.uint8)
        img[q[:, 1] - (y0 - r), q[:, 0] - (x0 - r)] = 1
        m = cv2.dilate(img, _disc(r))[r:r + h, r:r + w].astype(bool)
        return m if sil is None else m & sil

    def image(self, person: int, v: int, y0: int, y1: int, x0: int, x1: int
              ) -> np.ndarray | None:
        """uint8 [y1-y0, x1-x0]: 255 where ``crop(person, v, slice(y0, y1), slice(x0,
        x1))`` is set, 0 elsewhere (the head refinement's image, written by the window
        kernel directly), or None when no pixel is set or the window is empty. The bounds
        must lie inside the image (0 <= y0, y1 <= height, ...). Compiled windows only."""
        h, w = y1 - y0, x1 - x0
        if h <= 0 or w <= 0 or len(self.volume) == 0 or person not in self.persons:
            return None
        view = self._view(v)
        if view is None:
            return None
        img, hit = self._window(person, v, view, y0, x0, h, w, 255)
        return img if hit else None

    def _window(self, person: int, v: int, view: tuple[np.ndarray, np.ndarray, int],
                y0: int, x0: int, h: int, w: int, on: int) -> tuple[np.ndarray, bool]:
        # the dilation on bit rows (``plugins.pose.kernels.amodal_window``: the same pixels
        # as ``plugins.projection.kernels.disc_window``, ~1.6x faster on head windows),
        # ``on`` where set; a view's kernel arguments once per view, a person's voxel rows
        # once per person
        args = self._args.get(v)
        if args is None:
            from plugins.pose.kernels import amodal_window

            px, ok, r = view
            # the view's whole silhouette (C order: the kernel's clip loops vectorise)
            sil = _NO_SIL if self.silhouettes is None \
                else np.ascontiguousarray(self.silhouettes[v], dtype=bool)
            args = self._args[v] = (amodal_window, px, ok, _disc(r), sil)
        kernel, px, ok, disc, sil = args
        mine = self._rows.get(person)
        if mine is None:
            mine = self._rows[person] = np.flatnonzero(self._segmentation.members(person))
        return kernel(px, ok, mine, y0, x0, h, w, disc, sil, self.silhouettes is not None,
                      _ON[on])


class Amodal(ProjectionStage):
    """Each person's full projection, clipped to the silhouette (``project_person_masks``)."""

    def __call__(self, result: FrameResult) -> dict[int, np.ndarray]:
        return project_person_masks(self.rig, result.volume, result.segmentation,
                                    result.silhouettes)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("projection", "amodal", Amodal,
                 "each person's full projection clipped to the silhouette (occlusion ignored)")
