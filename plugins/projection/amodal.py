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


class Amodal(ProjectionStage):
    """Each person's full projection, clipped to the silhouette (``project_person_masks``)."""

    def __call__(self, result: FrameResult) -> dict[int, np.ndarray]:
        return project_person_masks(self.rig, result.volume, result.segmentation,
                                    result.silhouettes)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("projection", "amodal", Amodal,
                 "each person's full projection clipped to the silhouette (occlusion ignored)")
