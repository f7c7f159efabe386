"""Visual hull through Open3D's ``VoxelGrid.carve_silhouette`` (reference and speed peer).

Per frame a dense grid (``VoxelGrid.create_dense``, the same origin, voxel size and shape
as ``visual_hull``) is carved by every valid view, each as one
``PinholeCameraParameters``. Open3D's pinhole model has no lens distortion, so the masks
are undistorted first (``cv2.remap`` with nearest-neighbour maps built once in
``prepare``) onto a canvas large enough to keep the whole field of view. The surviving
voxels' grid indices are read back through ``VoxelGrid.check_if_included`` at the grid's
voxel centres, so the result uses the same index space as ``visual_hull``.

Semantics differ from ``visual_hull`` in one way, which is Open3D's: a voxel survives a
view when ANY of its 8 corners projects into the mask (bilinear lookup, value > 0),
not its centre; the hull is therefore about half a voxel footprint fatter, like
``visual_hull`` with ``dilate_px`` set to the footprint radius. ``outside="keep"`` maps
to Open3D's ``keep_voxels_outside_image=True`` (a voxel with a corner outside the image
is not carved by that view). ``min_views`` tolerance is not available in Open3D.
"""

from __future__ import annotations

import time
from typing import Literal

import cv2
import numpy as np

from framework.data import VoxelVolume
from framework.errors import ConfigError
from framework.geometry import CameraRig, image_border
from framework.registry import hookimpl
from framework.stages import FrameResult, ReconstructionStage, SequenceInfo
from plugins.reconstruction.visual_hull import (
    OUTSIDE_MODES,
    check_silhouettes,
    grid_geometry,
    grid_shape,
    valid_view_mask,
)


def undistorted_canvas(cam, max_growth: float = 2.0) -> tuple[np.ndarray, tuple[int, int]]:
    """Pinhole K [3,3] and (width, height) of an undistorted image that holds the whole
    distorted image at the original focal length, so no part of the field of view is
    cropped (a crop would turn "inside the image" into "outside" for ``outside=keep``)."""
    if not cam.has_distortion:
        return cam.K.copy(), (cam.width, cam.height)
    w, h = cam.width, cam.height
    border = image_border(w, h, 64)
    und = cv2.undistortPoints(border.reshape(-1, 1, 2), cam.K, cam.dist, P=cam.K).reshape(-1, 2)
    lo = np.maximum(np.floor(und.min(0)), -(max_growth - 1) / 2 * np.array([w, h]))
    hi = np.minimum(np.ceil(und.max(0)), (max_growth + 1) / 2 * np.array([w, h]))
    lo, hi = np.minimum(lo, 0), np.maximum(hi, [w - 1, h - 1])
    K = cam.K.copy()
    K[0, 2] -= lo[0]
    K[1, 2] -= lo[1]
    return K, (int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1)


class Open3DCarve(ReconstructionStage):
    """Shape from silhouettes by Open3D voxel carving.

    Args:
        resolution: voxels per axis, int or [X,Y,Z].
        bounds: [[xmin,ymin,zmin],[xmax,ymax,zmax]] metres; None = the dataset's volume.
        outside: "keep" or "reject" voxels projecting outside an image (see module doc).
    """

    def __init__(
        self,
        resolution: int | list[int] = 64,
        bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
        outside: Literal["keep", "reject"] = "reject",
    ) -> None:
        super().__init__()
        if outside not in OUTSIDE_MODES:
            raise ConfigError(f"reconstruction.outside must be one of {OUTSIDE_MODES}, "
                              f"got {outside!r}")
        self.shape = grid_shape(resolution)
        self.bounds = None if bounds is None else np.asarray(bounds, dtype=np.float64)
        self.outside = outside

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        import open3d as o3d

        super().prepare(rig, info)
        bounds = self.bounds if self.bounds is not None else info.bounds
        self.origin, self.voxel_size, self.shape = grid_geometry(bounds, self.shape)
        self.ijk = np.indices(self.shape, dtype=np.int32).reshape(3, -1).T.copy()
        centers = self.origin + (self.ijk + 0.5) * self.voxel_size
        self._centers = o3d.utility.Vector3dVector(centers)
        self._params = []
        self._maps = []
        for cam in rig:
            K, size = undistorted_canvas(cam)
            p = o3d.camera.PinholeCameraParameters()
            p.intrinsic = o3d.camera.PinholeCameraIntrinsic(
                size[0], size[1], K[0, 0], K[1, 1], K[0, 2], K[1, 2]
            )
            ext = np.eye(4)
            ext[:3, :3], ext[:3, 3] = cam.R, cam.t
            p.extrinsic = ext
            self._params.append(p)
            # each pixel of the undistorted canvas looks up the distorted mask
            self._maps.append(
                cv2.initUndistortRectifyMap(cam.K, cam.dist, None, K, size, cv2.CV_16SC2)
                if cam.has_distortion
                else None
            )
        size = self.voxel_size
        self._proto = o3d.geometry.VoxelGrid.create_dense(
            self.origin, np.zeros(3), size, *(n * size for n in self.shape)
        )
        self._copy = o3d.geometry.VoxelGrid

    def __call__(self, result: FrameResult) -> VoxelVolume:
        import open3d as o3d

        sil = check_silhouettes(self.rig, result.silhouettes)
        valid = valid_view_mask(result, len(self.rig))
        empty = VoxelVolume(self.origin, self.voxel_size, self.shape, np.zeros((0, 3), np.int32))
        views = np.flatnonzero(valid)
        if len(views) == 0 or not any(sil[v].any() for v in views):
            return empty
        t0 = time.perf_counter()
        masks = []
        border = 1.0 if self.outside == "keep" else 0.0
        for v in views:
            # float32: Open3D's FloatValueAt treats a uint8 mask as "outside" everywhere
            m = sil[v].astype(np.float32)
            if self._maps[v] is not None:
                # canvas pixels outside the real image: "outside", so keep/reject them
                m = cv2.remap(m, *self._maps[v], cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=border)
            masks.append(o3d.geometry.Image(np.ascontiguousarray(m)))
        t1 = time.perf_counter()
        grid = self._copy(self._proto)
        t2 = time.perf_counter()
        keep = self.outside == "keep"
        for v, m in zip(views, masks, strict=True):
            grid.carve_silhouette(m, self._params[v], keep_voxels_outside_image=keep)
            if not grid.has_voxels():
                break
        t3 = time.perf_counter()
        inside = np.asarray(grid.check_if_included(self._centers), dtype=bool)
        t4 = time.perf_counter()
        self.timings = {
            "undistort": (t1 - t0) * 1e3,
            "dense": (t2 - t1) * 1e3,
            "carve": (t3 - t2) * 1e3,
            "readback": (t4 - t3) * 1e3,
        }
        return VoxelVolume(self.origin, self.voxel_size, self.shape, self.ijk[inside])


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add(
        "reconstruction",
        "open3d_carve",
        Open3DCarve,
        "visual hull by Open3D VoxelGrid.carve_silhouette (reference / speed peer)",
    )
