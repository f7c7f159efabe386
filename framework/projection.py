"""Per-person masks: each person's voxels projected back into every view.

A voxel is drawn as a disc the size of its projected footprint, so the masks are
solid; the result is clipped to the silhouette. A voxel carrying two labels
(``Segmentation.secondary``) is drawn into both people's masks.
"""

from __future__ import annotations

import cv2
import numpy as np

from framework.data import Segmentation, VoxelVolume
from framework.geometry import CameraRig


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
    for v, cam in enumerate(rig):
        uv = cam.project(centers)
        depth = cam.to_camera(centers)[:, 2]
        ok = cam.in_image(uv) & (depth > 0)
        if not ok.any():
            continue
        # footprint radius of one voxel at the nearest depth, so no holes appear
        f = 0.5 * (cam.K[0, 0] + cam.K[1, 1])
        radius = int(np.ceil(0.5 * f * volume.voxel_size / max(depth[ok].min(), 1e-3)))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        px = np.rint(uv[ok]).astype(np.int64)
        for p in segmentation.persons:
            sel = segmentation.members(p)[ok]
            img = np.zeros((cam.height, cam.width), dtype=np.uint8)
            img[px[sel, 1], px[sel, 0]] = 1
            img = cv2.dilate(img, kernel)
            masks[p][v] = img.astype(bool)
    if silhouettes is not None:
        for p in masks:
            masks[p] &= silhouettes
    return masks
