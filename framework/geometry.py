"""Calibrated cameras.

World frame: metres, right-handed, Z up, floor at z = 0. Cameras follow OpenCV:
``x_cam = R @ x_world + t``; pixel = K (x/z, y/z) after OpenCV's 5-parameter lens
distortion (k1, k2, p1, p2, k3). Pixel (0, 0) is the centre of the top-left pixel.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass
class Camera:
    """One calibrated pinhole camera with OpenCV lens distortion.

    Attributes:
        name: camera name (folder names on disk use it).
        K: [3,3] intrinsic matrix, pixels.
        dist: [5] distortion (k1, k2, p1, p2, k3); a 4-vector is padded with k3 = 0.
        R: [3,3] world-to-camera rotation.
        t: [3] world-to-camera translation, metres.
        width, height: image size in pixels.
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        d = np.asarray(self.dist, dtype=np.float64).ravel()
        if d.size not in (0, 4, 5):
            raise ValueError(f"camera {self.name!r}: distortion needs 4 or 5 values, got {d.size}")
        self.dist = np.concatenate([d, np.zeros(5 - d.size)])
        R = np.asarray(self.R, dtype=np.float64)
        self.R = cv2.Rodrigues(R.reshape(3))[0] if R.size == 3 else R.reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.width, self.height = int(self.width), int(self.height)
        for key in ("K", "dist", "R", "t"):
            if not np.all(np.isfinite(getattr(self, key))):
                raise ValueError(f"camera {self.name!r}: {key} has non-finite values")

    @property
    def center(self) -> np.ndarray:
        """[3] camera centre in world coordinates, metres."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    @property
    def rvec(self) -> np.ndarray:
        """[3] Rodrigues vector of R."""
        return cv2.Rodrigues(self.R)[0].ravel()

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points [M,3] -> camera-frame points [M,3], metres."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points [M,3] (metres) to pixels [M,2], distortion applied.

        Points behind the camera get NaN pixels, so they never count as visible.
        """
        return self.project_with_depth(points)[0]

    def project_with_depth(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``project`` plus the camera-frame depth z [M] (metres) of each point."""
        return camera_pixels(self.to_camera(points), self.K, self.dist)

    def in_image(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """bool [M]: pixels [M,2] lie inside the image (NaN -> False)."""
        u, v = pixels[:, 0], pixels[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                (u >= -0.5 + margin)
                & (u < self.width - 0.5 - margin)
                & (v >= -0.5 + margin)
                & (v < self.height - 0.5 - margin)
            )

    def visible(self, points: np.ndarray) -> np.ndarray:
        """bool [M]: world points [M,3] are in front of the camera and inside the image."""
        return self.in_image(self.project(points))

    def ray(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels [M,2] (distorted) to world rays.

        Returns:
            origin [3] (camera centre) and unit directions [M,3] in world coordinates.
        """
        pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, self.K, self.dist).reshape(-1, 2)
        d_cam = np.concatenate([und, np.ones((len(und), 1))], axis=1)
        d = d_cam @ self.R  # R^T applied to each row
        return self.center, d / np.linalg.norm(d, axis=1, keepdims=True)

    def projection_matrix(self) -> np.ndarray:
        """[3,4] P = K [R | t] (no distortion)."""
        return self.K @ np.concatenate([self.R, self.t[:, None]], axis=1)


def camera_pixels(pc: np.ndarray, K: np.ndarray, dist: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points -> distorted pixels and depth, over any leading camera axes.

    Args:
        pc: [..., M, 3] camera-frame points, metres.
        K: [..., 3, 3] intrinsics; dist: [..., 5] OpenCV (k1, k2, p1, p2, k3).

    Returns:
        pixels [..., M, 2] (NaN behind the camera) and depth z [..., M], metres.
    """
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = pc[..., 0] / z
        y = pc[..., 1] / z
    if np.any(dist != 0):
        k1, k2, p1, p2, k3 = (dist[..., i, None] for i in range(5))
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = xd, yd
    uv = np.stack([K[..., 0, 0, None] * x + K[..., 0, 1, None] * y + K[..., 0, 2, None],
                   K[..., 1, 1, None] * y + K[..., 1, 2, None]], axis=-1)
    uv[z <= 1e-9] = np.nan
    return uv, z


def image_border(width: int, height: int, n: int) -> np.ndarray:
    """[4n,2] pixels (x, y) along the four borders of a width x height image, n per side
    from corner to corner (top, bottom, left, right)."""
    t = np.linspace(0, 1, n)
    w, h = width - 1, height - 1
    return np.concatenate([
        np.stack([t * w, np.zeros_like(t)], 1),
        np.stack([t * w, np.full_like(t, h)], 1),
        np.stack([np.zeros_like(t), t * h], 1),
        np.stack([np.full_like(t, w), t * h], 1),
    ])


@dataclass
class CameraRig:
    """An ordered list of calibrated cameras; index order is view order everywhere."""

    cameras: list[Camera] = field(default_factory=list)

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __getitem__(self, i: int) -> Camera:
        return self.cameras[i]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def centers(self) -> np.ndarray:
        """[N,3] camera centres, metres."""
        return np.stack([c.center for c in self.cameras]) if self.cameras else np.zeros((0, 3))

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points [M,3] -> pixels [N,M,2] in every view (NaN behind a camera)."""
        return np.stack([c.project(points) for c in self.cameras])

    def project_with_depth(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points [M,3] -> pixels [N,M,2] (NaN behind a camera) and depths [N,M] in
        every view, in one batch over the cameras (few points: no per-camera calls); the
        same arithmetic as ``Camera.project_with_depth``."""
        if not self.cameras:
            return np.zeros((0, len(points), 2)), np.zeros((0, len(points)))
        R = np.stack([c.R for c in self.cameras])
        t = np.stack([c.t for c in self.cameras])
        pc = np.asarray(points, dtype=np.float64)[None] @ R.transpose(0, 2, 1) + t[:, None]
        return camera_pixels(pc, np.stack([c.K for c in self.cameras]),
                             np.stack([c.dist for c in self.cameras]))

    def subset(self, indices: Sequence[int]) -> CameraRig:
        return CameraRig([self.cameras[i] for i in indices])
