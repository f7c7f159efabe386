"""Calibrate a camera rig from a checkerboard or ChArUco board: ``mvmocap calibrate``.

A tool, not a pipeline stage. Three steps, each usable alone:

1. **Intrinsics** per camera (:func:`calibrate_intrinsics`) from photos or a video of the
   board: the board is detected in every image (:func:`detect_board`; checkerboards on a
   downscaled copy, corners then refined at full resolution), a diverse subset of the
   views is kept (:func:`select_views`: board position, size and tilt spread over the
   image), OpenCV's ``calibrateCamera`` fits K and the distortion, and views whose RMS
   reprojection error is an outlier are dropped and the fit repeated.
2. **Extrinsics** (:func:`calibrate_extrinsics`) from synchronised frames in which the
   board is seen by two or more cameras: each detection gives the board's pose in that
   camera (``solvePnP``), pairs of cameras that share frames chain the cameras onto the
   first one (a maximum spanning tree over the shared-frame counts), and a bundle
   adjustment over every camera pose and every board pose
   (``scipy.optimize.least_squares``, Huber loss, sparse Jacobian via ``jac_sparsity``)
   refines them all.
3. **World frame** from one frame in which the board lies on the floor: origin at the
   board's origin (a checkerboard's corner 0, a ChArUco board's outer corner next to
   it; minus ``thickness`` below it), X along the board's rows, Z up
   (towards the cameras), metres; the rig is written world -> camera as everywhere in
   mvmocap (``x_cam = R x_world + t``).

Boards (:class:`Board`, ``--board`` spec strings):

- ``checkerboard:COLSxROWS:SQUARE`` -- COLS x ROWS *inner* corners, SQUARE metres, e.g.
  ``checkerboard:4x7:0.06`` (the Pose2Sim demo's board). For extrinsics the board must
  not look the same turned by a half turn: COLS + ROWS must be odd (then the square next
  to corner 0 tells the two orientations apart; corner 0 is put next to a dark square).
- ``charuco:COLSxROWS:SQUARE:MARKER[:DICT]`` -- COLS x ROWS *squares*, square and marker
  sides in metres, ArUco dictionary (default ``DICT_4X4_50``), e.g.
  ``charuco:5x7:0.04:0.03``; partial views are fine.

Layout of a calibration folder (``mvmocap calibrate rig DIR``)::

    DIR/intrinsics/<camera>/*.jpg|png   or  DIR/intrinsics/<camera>.mp4
    DIR/extrinsics/<camera>/<frame>.png or  DIR/extrinsics/<camera>.mp4  (synchronised)
    DIR/floor/<camera>.png              (optional: the board on the floor, one per camera)

Frames of different cameras are matched by the last number in their file names (or by
frame index in videos). Pose2Sim's folder names (``int_cam01_img``) name camera ``cam01``.
Without ``floor/`` the floor is the extrinsics frame given by ``--floor-frame``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from framework.calibration import calibration_files, read_calibration, write_calibration
from framework.errors import ArgParser, DataError, MvmocapError
from framework.geometry import Camera, CameraRig, camera_pixels

__all__ = [
    "Board",
    "Detection",
    "ExtrinsicsResult",
    "Intrinsics",
    "bundle_adjust",
    "calibrate_extrinsics",
    "calibrate_intrinsics",
    "detect_board",
    "draw_view",
    "main",
    "read_frames",
    "select_views",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")

DETECT_MAX_SIDE = 1000
"""Checkerboards are searched in a copy downscaled to at most this many pixels a side
(the search is the slow part), then refined with ``cornerSubPix`` at full resolution."""


# --------------------------------------------------------------------------- board


@dataclass(frozen=True)
class Board:
    """A planar calibration board.

    Attributes:
        kind: ``"checkerboard"`` or ``"charuco"``.
        cols, rows: checkerboard: inner corners per row / per column; ChArUco: squares.
        square: side of a square, metres.
        marker: ChArUco marker side, metres (0 for a checkerboard).
        dictionary: ChArUco ArUco dictionary name (``DICT_4X4_50`` ...).
    """

    kind: str
    cols: int
    rows: int
    square: float
    marker: float = 0.0
    dictionary: str = "DICT_4X4_50"

    @classmethod
    def parse(cls, spec: str) -> Board:
        """Board from ``checkerboard:4x7:0.06`` or ``charuco:5x7:0.04:0.03[:DICT_4X4_50]``
        (sizes in metres); DataError naming the spec when malformed."""
        parts = str(spec).strip().split(":")
        usage = ("use checkerboard:COLSxROWS:SQUARE (inner corners, metres) or "
                 "charuco:COLSxROWS:SQUARE:MARKER[:DICT]")
        kind = parts[0].lower()
        try:
            cols, rows = (int(v) for v in parts[1].lower().split("x"))
            square = float(parts[2])
            if kind == "checkerboard" and len(parts) == 3:
                board = cls("checkerboard", cols, rows, square)
            elif kind == "charuco" and len(parts) in (4, 5):
                board = cls("charuco", cols, rows, square, float(parts[3]),
                            parts[4] if len(parts) == 5 else "DICT_4X4_50")
            else:
                raise ValueError
        except (ValueError, IndexError):
            raise DataError(f"board {spec!r} is not a board spec: {usage}") from None
        board.check()
        return board

    def check(self) -> None:
        """DataError when the sizes make no board."""
        least = 2 if self.kind == "checkerboard" else 3
        if min(self.cols, self.rows) < least or not self.square > 0:
            raise DataError(f"board {self}: needs at least {least}x{least} "
                            f"{'inner corners' if self.kind == 'checkerboard' else 'squares'}"
                            f" and a positive square size (metres)")
        if self.square > 1.0:
            raise DataError(f"board square {self.square:g} looks like millimetres; give "
                            f"metres (e.g. 0.06 for 60 mm)")
        if self.kind == "charuco":
            if not 0 < self.marker < self.square:
                raise DataError(f"board marker {self.marker:g} must be positive and smaller "
                                f"than the square {self.square:g} (metres)")
            if not hasattr(cv2.aruco, "CharucoDetector"):  # the API of OpenCV >= 4.7
                raise DataError(f"ChArUco boards need OpenCV >= 4.7 (cv2.aruco."
                                f"CharucoDetector); this is OpenCV {cv2.__version__}")
            if not hasattr(cv2.aruco, self.dictionary):
                raise DataError(f"board dictionary {self.dictionary!r} is not an ArUco "
                                f"dictionary of OpenCV (e.g. DICT_4X4_50, DICT_5X5_100)")

    @property
    def inner(self) -> tuple[int, int]:
        """(corners per row, corners per column) of the inner-corner grid."""
        if self.kind == "checkerboard":
            return self.cols, self.rows
        return self.cols - 1, self.rows - 1

    def object_points(self) -> np.ndarray:
        """[M,3] inner corners in the board frame, metres: corner ``i`` at
        (i % cols, i // cols) squares, z = 0 (z points into the board)."""
        if self.kind == "charuco":
            return np.asarray(self.charuco().getChessboardCorners(), np.float64).reshape(-1, 3)
        w, h = self.inner
        g = np.mgrid[0:h, 0:w]
        return np.stack([g[1].ravel() * self.square, g[0].ravel() * self.square,
                         np.zeros(w * h)], axis=1)

    def charuco(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV ChArUco board (``kind == "charuco"``)."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, d)

    @property
    def oriented(self) -> bool:
        """Whether each detection knows which corner is corner 0 (needed for extrinsics)."""
        return self.kind == "charuco" or (self.cols + self.rows) % 2 == 1

    def __str__(self) -> str:
        s = f"{self.kind}:{self.cols}x{self.rows}:{self.square:g}"
        return s + (f":{self.marker:g}:{self.dictionary}" if self.kind == "charuco" else "")


@dataclass
class Detection:
    """The board found in one image.

    Attributes:
        ids: [k] indices into ``Board.object_points()``.
        corners: [k,2] pixels (x, y), full resolution, distorted image coordinates.
        source: the image file, or ``video.mp4#frame``.
        key: the frame key matching synchronised frames of other cameras.
    """

    ids: np.ndarray
    corners: np.ndarray
    source: str
    key: str = ""


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _orient_checkerboard(gray: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """``corners`` [M,2] reversed if needed so the square next to corner 0 is dark (a half
    turn of a board with cols + rows odd swaps the square colours; boards with an even sum
    are returned as found)."""
    if not board.oriented:
        return corners
    w, h = board.inner
    grid = board.object_points()[:, :2] / board.square
    H, _ = cv2.findHomography(grid, corners)
    if H is None:
        return corners
    sq = np.mgrid[0:h - 1, 0:w - 1].reshape(2, -1)[::-1].T + 0.5  # (x, y) square centres
    px = cv2.perspectiveTransform(sq.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
    blur = cv2.blur(gray, (5, 5)).astype(np.float32)
    vals = cv2.remap(blur, px[:, 0:1].astype(np.float32), px[:, 1:2].astype(np.float32),
                     cv2.INTER_LINEAR).ravel()
    even = (np.floor(sq[:, 0]) + np.floor(sq[:, 1])) % 2 == 0
    return corners[::-1].copy() if vals[even].mean() > vals[~even].mean() else corners


def detect_board(image: np.ndarray, board: Board, source: str = "", key: str = "",
                 max_side: int = DETECT_MAX_SIDE) -> Detection | None:
    """Find ``board`` in ``image`` [H,W(,3)] (uint8); None when it is not (fully) seen.

    Checkerboards: OpenCV's classic detector (with its fast rejection of frames without a
    board), then the sector-based one, on a copy
    downscaled to ``max_side``; corners refined by ``cornerSubPix`` at full resolution
    with a window of a third of the corner spacing, and oriented (:meth:`Board.oriented`).
    ChArUco: ``cv2.aruco.CharucoDetector`` at full resolution; at least 6 non-collinear
    corners.
    """
    gray = _gray(image)
    if board.kind == "charuco":
        cb = board.charuco()
        corners, ids, _, _ = cv2.aruco.CharucoDetector(cb).detectBoard(gray)
        if ids is None or len(ids) < 6 or cb.checkCharucoCornersCollinear(ids):
            return None
        return Detection(ids.ravel().astype(int), corners.reshape(-1, 2).astype(np.float64),
                         source, key)
    s = min(1.0, max_side / max(gray.shape))
    small = cv2.resize(gray, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else gray
    pattern = board.inner
    ok, c = cv2.findChessboardCorners(
        small, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        | cv2.CALIB_CB_FAST_CHECK)  # the fast check rejects frames without a board quickly
    if not ok:
        ok, c = cv2.findChessboardCornersSB(small, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    c = ((c.reshape(-1, 2) + 0.5) / s - 0.5).astype(np.float32)
    grid = c.reshape(pattern[1], pattern[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
    win = int(np.clip(spacing / 3, 2, 15))
    c = cv2.cornerSubPix(gray, c.reshape(-1, 1, 2), (win, win), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01))
    c = _orient_checkerboard(gray, c.reshape(-1, 2).astype(np.float64), board)
    return Detection(np.arange(len(c)), c, source, key)


# --------------------------------------------------------------------------- frames


def _frame_number(path: Path) -> str:
    nums = re.findall(r"\d+", path.stem)
    return str(int(nums[-1])) if nums else path.stem


def camera_name(path: Path) -> str:
    """Camera name of a folder / video: its stem, Pose2Sim's ``int_`` / ``ext_`` prefix and
    ``_img`` / ``_vid`` suffix removed (``int_cam01_img`` -> ``cam01``)."""
    name = path.name if path.is_dir() else path.stem
    name = re.sub(r"^(int|ext|intrinsics|extrinsics)_", "", name)
    return re.sub(r"_(img|imgs|images|vid|video)$", "", name)


def read_frames(source: Path, max_frames: int = 120) -> Iterator[tuple[str, str, np.ndarray]]:
    """(key, source label, BGR image) of a folder of images (sorted by frame number) or of
    a video (at most ``max_frames`` frames spread evenly; key = frame index)."""
    source = Path(source)
    if source.is_dir():
        files = sorted((p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                       key=lambda p: (len(_frame_number(p)), _frame_number(p), p.name))
        for p in files:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise DataError(f"{p}: not a readable image")
            yield _frame_number(p), str(p), img
        return
    if source.suffix.lower() in IMAGE_SUFFIXES:
        img = cv2.imread(str(source), cv2.IMREAD_COLOR)
        if img is None:
            raise DataError(f"{source}: not a readable image")
        yield _frame_number(source), str(source), img
        return
    cap = cv2.VideoCapture(str(source))
    if not cap.isOpened():
        raise DataError(f"{source}: not a readable video or image folder")
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        step = max(1, -(-n // max_frames)) if n > 0 else 1
        i = 0
        while True:
            ok = cap.grab()
            if not ok:
                break
            if i % step == 0:
                ok, img = cap.retrieve()
                if ok:
                    yield str(i), f"{source}#{i}", img
            i += 1
    finally:
        cap.release()


def camera_sources(folder: Path) -> dict[str, Path]:
    """``{camera: folder or video}`` of a folder holding one image folder or video per
    camera (sorted by name); DataError when there is none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder (one sub-folder of images or one video per "
                        f"camera expected)")
    found = {camera_name(p): p for p in sorted(folder.iterdir())
             if (p.is_dir() and not p.name.startswith(".")) or
             p.suffix.lower() in VIDEO_SUFFIXES + IMAGE_SUFFIXES}
    if not found:
        raise DataError(f"{folder}: no camera folders or videos in it")
    return found


def detect_all(source: Path, board: Board, max_frames: int = 120
               ) -> tuple[list[Detection], int, tuple[int, int] | None, dict[str, np.ndarray]]:
    """Detect ``board`` in every frame of ``source`` (see :func:`read_frames`).

    Returns:
        detections, number of frames read, image size (w, h) or None, and
        ``{key: image}`` of the frames with a detection (kept for the previews).
    """
    dets, n, size, images = [], 0, None, {}
    for key, label, img in read_frames(source, max_frames):
        n += 1
        s = (img.shape[1], img.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise DataError(f"{label}: image is {s[0]}x{s[1]}, the camera's first one "
                            f"{size[0]}x{size[1]}; one camera's frames must share a size")
        d = detect_board(img, board, label, key)
        if d is not None:
            dets.append(d)
            images[key] = img
    return dets, n, size, images


# --------------------------------------------------------------------------- intrinsics


@dataclass
class Intrinsics:
    """One camera's intrinsic calibration.

    Attributes:
        name: camera name.
        K: [3,3] pixels. dist: [5] OpenCV k1 k2 p1 p2 k3.
        size: (width, height) pixels.
        rms: RMS reprojection error over the views kept, pixels.
        views: sources of the views kept; view_errors: their RMS errors, pixels.
        dropped: sources of the views dropped as outliers; found / total: images with a
            board / images read.
        rvecs, tvecs: board -> camera pose of each kept view (Rodrigues, metres).
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]
    rms: float
    views: list[str]
    view_errors: list[float]
    dropped: list[str] = field(default_factory=list)
    found: int = 0
    total: int = 0
    rvecs: list[np.ndarray] = field(default_factory=list)
    tvecs: list[np.ndarray] = field(default_factory=list)

    def camera(self) -> Camera:
        """The camera at the origin (R = I, t = 0): intrinsics only."""
        return Camera(self.name, self.K, self.dist, np.eye(3), np.zeros(3), *self.size)


def _view_features(d: Detection, size: tuple[int, int], board: Board) -> np.ndarray:
    """[6] where and how the board lies in a view: centre (x, y) and size as fractions of
    the image, and the homography's perspective terms (tilt) scaled to the image."""
    w, h = size
    c = d.corners
    centre = c.mean(axis=0) / (w, h)
    extent = np.sqrt(cv2.contourArea(cv2.convexHull(c.astype(np.float32)))) / np.hypot(w, h)
    obj = board.object_points()[d.ids, :2]
    H, _ = cv2.findHomography(obj, c / max(w, h))
    tilt = H[2, :2] / H[2, 2] * board.square * max(board.inner) if H is not None else (0, 0)
    return np.array([centre[0], centre[1], 2 * extent, *np.clip(tilt, -1, 1), 0.0])


def select_views(dets: list[Detection], size: tuple[int, int], board: Board,
                 max_views: int) -> list[Detection]:
    """At most ``max_views`` detections spread over board position, size and tilt
    (farthest-point sampling from the largest board)."""
    if len(dets) <= max_views:
        return list(dets)
    f = np.stack([_view_features(d, size, board) for d in dets])
    chosen = [int(np.argmax(f[:, 2]))]
    dmin = np.linalg.norm(f - f[chosen[0]], axis=1)
    while len(chosen) < max_views:
        j = int(np.argmax(dmin))
        chosen.append(j)
        dmin = np.minimum(dmin, np.linalg.norm(f - f[j], axis=1))
    return [dets[i] for i in sorted(chosen)]


def calibrate_intrinsics(name: str, dets: list[Detection], size: tuple[int, int],
                         board: Board, *, max_views: int = 30, min_views: int = 4,
                         outlier_px: float = 1.0, k3: bool = False, total: int = 0
                         ) -> Intrinsics:
    """Fit one camera's K and distortion to its board views.

    Args:
        name: camera name (for messages).
        dets: detections of the board (see :func:`detect_board`).
        size: image (width, height), pixels.
        max_views: views kept by :func:`select_views`.
        min_views: fewer usable views is a DataError.
        outlier_px: a view whose RMS error exceeds this and three times the median is
            dropped (worst first) and the fit repeated.
        k3: fit the third radial coefficient too (needs many, wide views; off: k3 = 0).
        total: images read (for the messages and the report).
    """
    if len(dets) < min_views:
        raise DataError(f"camera {name!r}: board found in {len(dets)} of {total} images, "
                        f"need {min_views}; take more photos with the whole board in view "
                        f"(board {board})")
    views = select_views(dets, size, board, max_views)
    obj = board.object_points().astype(np.float32)
    flags = 0 if k3 else cv2.CALIB_FIX_K3
    dropped: list[str] = []
    while True:
        o = [obj[d.ids] for d in views]
        p = [d.corners.astype(np.float32).reshape(-1, 1, 2) for d in views]
        rms, K, dist, rv, tv, _, _, err = cv2.calibrateCameraExtended(
            o, p, size, None, None, flags=flags)
        err = err.ravel()
        worst = int(np.argmax(err))
        if len(views) <= min_views or err[worst] <= max(outlier_px, 3 * np.median(err)):
            break
        dropped.append(views.pop(worst).source)
    return Intrinsics(name, K, dist.ravel()[:5], size, float(rms), [d.source for d in views],
                      [float(e) for e in err], dropped, len(dets), total,
                      [r.ravel() for r in rv], [t.ravel() for t in tv])


# --------------------------------------------------------------------------- extrinsics


def _rodrigues(r: np.ndarray) -> np.ndarray:
    """Rotation matrices [n,3,3] of Rodrigues vectors [n,3] (vectorised; series near 0)."""
    t2 = np.sum(r * r, axis=1)
    t = np.sqrt(t2)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1 - t2 / 6, np.sin(ts) / ts)                 # sin t / t
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(ts)) / ts ** 2)   # (1 - cos t) / t^2
    kx = np.cross(np.eye(3)[None], r[:, None, :])                    # [r]_x
    return np.eye(3)[None] + a[:, None, None] * kx + b[:, None, None] * (kx @ kx)


def _pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).ravel()
    return T


def _mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """A robust mean of 4x4 poses: rotation = SO(3) projection of the mean matrix,
    translation = per-axis median."""
    U, _, Vt = np.linalg.svd(np.mean([T[:3, :3] for T in Ts], axis=0))
    T = np.eye(4)
    T[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    T[:3, 3] = np.median([T_[:3, 3] for T_ in Ts], axis=0)
    return T


@dataclass
class ExtrinsicsResult:
    """Camera poses in the world frame and the fit's figures.

    Attributes:
        rig: the calibrated rig, world -> camera, metres, Z up.
        rms: RMS reprojection error after the bundle adjustment per camera, pixels.
        rms_initial: the same before it (poses chained from pairs), pixels.
        observations: board views per camera used.
        frames: board poses [F,4,4] in the world (board -> world), metres, by ``keys``.
        keys: the frame key of each board pose.
        floor_key: the key of the floor frame.
        detections: ``{(camera, key): Detection}`` used.
    """

    rig: CameraRig
    rms: dict[str, float]
    rms_initial: dict[str, float]
    observations: dict[str, int]
    frames: np.ndarray
    keys: list[str]
    floor_key: str
    detections: dict[tuple[str, str], Detection]


def bundle_adjust(cam_T: np.ndarray, frame_T: np.ndarray, obs_cam: np.ndarray,
                  obs_frame: np.ndarray, obs_pts: np.ndarray, obs_uv: np.ndarray,
                  K: np.ndarray, dist: np.ndarray, f_scale: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine camera and board poses by minimising the reprojection error.

    Camera 0 stays fixed (it sets the gauge); intrinsics stay fixed.

    Args:
        cam_T: [C,4,4] reference -> camera poses (metres).
        frame_T: [F,4,4] board -> reference poses (metres).
        obs_cam, obs_frame: [O] camera / frame index of each observed corner.
        obs_pts: [O,3] the corner in the board frame, metres. obs_uv: [O,2] pixels.
        K: [C,3,3]; dist: [C,5].
        f_scale: Huber loss scale, pixels.

    Returns:
        refined cam_T [C,4,4], frame_T [F,4,4], and residuals [O,2] (pixels).
    """
    from scipy.optimize import least_squares
    from scipy.sparse import coo_matrix

    C, O = len(cam_T), len(obs_cam)

    def pack(Ts: np.ndarray) -> np.ndarray:
        return np.concatenate([np.concatenate([cv2.Rodrigues(T[:3, :3])[0].ravel(), T[:3, 3]])
                               for T in Ts]) if len(Ts) else np.zeros(0)

    x0 = np.concatenate([pack(cam_T[1:]), pack(frame_T)])
    Kc, dc = K[obs_cam], dist[obs_cam]
    fixed = cam_T[0]

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        cp = x[:6 * (C - 1)].reshape(-1, 6)
        fp = x[6 * (C - 1):].reshape(-1, 6)
        Rc = np.concatenate([fixed[None, :3, :3], _rodrigues(cp[:, :3])])
        tc = np.concatenate([fixed[None, :3, 3], cp[:, 3:]])
        return Rc, tc, _rodrigues(fp[:, :3]), fp[:, 3:]

    def residuals(x: np.ndarray) -> np.ndarray:
        Rc, tc, Rf, tf = unpack(x)
        xr = np.einsum("oij,oj->oi", Rf[obs_frame], obs_pts) + tf[obs_frame]
        xc = np.einsum("oij,oj->oi", Rc[obs_cam], xr) + tc[obs_cam]
        uv, _ = camera_pixels(xc[:, None, :], Kc, dc)
        r = uv[:, 0] - obs_uv
        return np.nan_to_num(r, nan=1e3).ravel()

    # each corner's two residuals depend on its camera's 6 and its board pose's 6 values
    rows, cols = [], []
    o = np.arange(O)
    for k in range(6):
        has_cam = obs_cam > 0
        for axis in (0, 1):
            rows.append(2 * o[has_cam] + axis)
            cols.append(6 * (obs_cam[has_cam] - 1) + k)
            rows.append(2 * o + axis)
            cols.append(6 * (C - 1) + 6 * obs_frame + k)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    sparsity = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * O, len(x0))).tocsr()
    sol = least_squares(residuals, x0, jac_sparsity=sparsity, method="trf", loss="huber",
                        f_scale=f_scale, x_scale="jac", max_nfev=200)
    Rc, tc, Rf, tf = unpack(sol.x)

    def mats(R: np.ndarray, t: np.ndarray) -> np.ndarray:
        T = np.tile(np.eye(4), (len(R), 1, 1))
        T[:, :3, :3], T[:, :3, 3] = R, t
        return T

    return mats(Rc, tc), mats(Rf, tf), residuals(sol.x).reshape(-1, 2)


def calibrate_extrinsics(cameras: Sequence[Camera], detections: dict[str, list[Detection]],
                         board: Board, floor_key: str, thickness: float = 0.0,
                         max_pnp_px: float = 3.0) -> ExtrinsicsResult:
    """Camera poses from synchronised board views, in the floor board's world frame.

    Args:
        cameras: intrinsics of every camera (poses ignored); the first sets the BA gauge.
        detections: ``{camera name: detections}``; detections of different cameras with
            the same ``key`` show the board at the same moment.
        board: the board (must be :attr:`Board.oriented`).
        floor_key: key of the frame where the board lies on the floor.
        thickness: board thickness, metres: the floor is this far below the board plane.
        max_pnp_px: views whose single-camera pose fits worse than this (RMS, pixels)
            are left out (bad detections).

    Returns:
        The rig and the figures (:class:`ExtrinsicsResult`). DataError when a camera
        shares no frame with the others, the floor frame is seen by no camera (with at
        least half the board's corners), or the floor puts a camera below it.
    """
    if not board.oriented:
        raise DataError(f"board {board}: a checkerboard with cols + rows even looks the "
                        f"same turned by a half turn, so cameras cannot agree on its corners;"
                        f" use one with cols + rows odd (e.g. 4x7) or a ChArUco board")
    names = [c.name for c in cameras]
    cams = {c.name: c for c in cameras}
    obj = board.object_points()
    pose: dict[tuple[str, str], np.ndarray] = {}
    used: dict[tuple[str, str], Detection] = {}
    for n in names:
        c = cams[n]
        for d in detections.get(n, []):
            if d.key == floor_key and len(d.ids) < len(obj) / 2:
                continue  # the world hangs on the floor view: only well-seen boards
            ok, rv, tv = cv2.solvePnP(obj[d.ids], d.corners, c.K, c.dist,
                                      flags=cv2.SOLVEPNP_IPPE)
            if not ok:
                continue
            rv, tv = cv2.solvePnPRefineLM(obj[d.ids], d.corners, c.K, c.dist, rv, tv)
            proj = cv2.projectPoints(obj[d.ids], rv, tv, c.K, c.dist)[0].reshape(-1, 2)
            if np.sqrt(np.mean(np.sum((proj - d.corners) ** 2, axis=1))) > max_pnp_px:
                continue
            pose[(n, d.key)] = _pose(rv, tv)
            used[(n, d.key)] = d
    seen_by: dict[str, list[str]] = {}
    for n, k in pose:
        seen_by.setdefault(k, []).append(n)
    if floor_key not in seen_by:
        raise DataError(f"floor frame {floor_key!r}: no camera sees the board (at least "
                        f"half its corners); lay the whole board flat on the floor in view "
                        f"of the cameras, closer to them, or use a larger board")
    # chain the cameras onto the first one along the pairs sharing the most frames
    cam_T = {names[0]: np.eye(4)}
    while len(cam_T) < len(names):
        best: tuple[int, str, str] | None = None
        for a in cam_T:
            for b in names:
                if b in cam_T:
                    continue
                shared = sum(1 for k, ns in seen_by.items() if a in ns and b in ns)
                if shared and (best is None or shared > best[0]):
                    best = (shared, a, b)
        if best is None:
            missing = [b for b in names if b not in cam_T]
            raise DataError(f"camera {missing[0]!r} shares no board frame with cameras "
                            f"{', '.join(cam_T)}; film the board where it and one of them "
                            f"both see it")
        _, a, b = best
        rel = [pose[(b, k)] @ np.linalg.inv(pose[(a, k)]) for k, ns in seen_by.items()
               if a in ns and b in ns]  # camera a -> camera b
        cam_T[b] = _mean_pose(rel) @ cam_T[a]
    keys = sorted(seen_by, key=lambda k: (k != floor_key, len(k), k))
    frame_T = []
    for k in keys:
        n = max(seen_by[k], key=lambda n: len(used[(n, k)].ids))
        frame_T.append(np.linalg.inv(cam_T[n]) @ pose[(n, k)])
    obs_cam, obs_frame, obs_pts, obs_uv = [], [], [], []
    for (n, k), d in used.items():
        obs_cam.append(np.full(len(d.ids), names.index(n)))
        obs_frame.append(np.full(len(d.ids), keys.index(k)))
        obs_pts.append(obj[d.ids])
        obs_uv.append(d.corners)
    oc, of = np.concatenate(obs_cam), np.concatenate(obs_frame)
    op, ou = np.concatenate(obs_pts), np.concatenate(obs_uv)
    K = np.stack([cams[n].K for n in names])
    dist = np.stack([cams[n].dist for n in names])
    C0 = np.stack([cam_T[n] for n in names])
    F0 = np.stack(frame_T)

    def per_camera(res: np.ndarray) -> dict[str, float]:
        return {n: float(np.sqrt(np.mean(np.sum(res[oc == i] ** 2, axis=1))))
                for i, n in enumerate(names)}

    xr = np.einsum("oij,oj->oi", F0[of, :3, :3], op) + F0[of, :3, 3]
    xc = np.einsum("oij,oj->oi", C0[oc, :3, :3], xr) + C0[oc, :3, 3]
    rms0 = per_camera(camera_pixels(xc[:, None], K[oc], dist[oc])[0][:, 0] - ou)
    CT, FT, res = bundle_adjust(C0, F0, oc, of, op, ou, K, dist)
    # world: board frame of the floor view with z flipped (up), origin `thickness` below
    D = np.diag([1.0, -1.0, -1.0, 1.0])
    world_to_ref = FT[keys.index(floor_key)] @ D
    world_to_ref[:3, 3] += world_to_ref[:3, :3] @ np.array([0.0, 0.0, thickness])
    rig_cams = []
    for i, n in enumerate(names):
        T = CT[i] @ world_to_ref
        c = cams[n]
        rig_cams.append(Camera(n, c.K, c.dist, T[:3, :3], T[:3, 3], c.width, c.height))
    rig = CameraRig(rig_cams)
    below = [c.name for c in rig if c.center[2] <= 0]
    if below:
        raise DataError(f"floor frame {floor_key!r}: cameras {', '.join(below)} come out "
                        f"below the floor, so the floor board was misread (seen by "
                        f"{', '.join(seen_by[floor_key])}); lay the whole board flat where "
                        f"more cameras see it, closer or larger")
    frames_world = np.linalg.inv(world_to_ref)[None] @ FT
    return ExtrinsicsResult(rig, per_camera(res), rms0,
                            {n: int(sum(1 for (m, _) in used if m == n)) for n in names},
                            frames_world, keys, floor_key, used)


# --------------------------------------------------------------------------- previews


def draw_view(image: np.ndarray, cam: Camera, board: Board, detection: Detection | None,
              board_to_world: np.ndarray | None, grid: float = 0.5, extent: float = 3.0
              ) -> np.ndarray:
    """``image`` with the detected corners (green circles), the board reprojected through
    the calibration (red crosses), the floor grid z = 0 every ``grid`` metres out to
    ``extent`` metres (yellow) and the world axes X red, Y green, Z blue (1 m); grid and
    axes only when ``extent`` > 0."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    th = max(1, round(max(out.shape[:2]) / 640))
    if detection is not None:
        for u, v in detection.corners:
            cv2.circle(out, (round(u), round(v)), 3 * th, (0, 200, 0), th, cv2.LINE_AA)
    if board_to_world is not None:
        pts = board.object_points() @ board_to_world[:3, :3].T + board_to_world[:3, 3]
        for u, v in cam.project(pts):
            if np.isfinite(u):
                cv2.drawMarker(out, (round(u), round(v)), (0, 0, 255), cv2.MARKER_CROSS,
                               6 * th, th, cv2.LINE_AA)
    if extent <= 0:  # no floor (intrinsics previews)
        return out
    from framework.cli_tools import project_polyline  # breaks lines where the lens
    #                                                     model folds back

    ticks = np.arange(-extent, extent + 1e-9, grid)
    lines = [np.stack([np.full(60, a), np.linspace(-extent, extent, 60), np.zeros(60)], 1)
             for a in ticks]
    lines += [ln[:, [1, 0, 2]] for ln in lines]
    yellow = (0, 220, 220)
    for ln, colour in [*((ln, yellow) for ln in lines),
                       (np.linspace([0, 0, 0], [1, 0, 0], 20), (0, 0, 255)),
                       (np.linspace([0, 0, 0], [0, 1, 0], 20), (0, 255, 0)),
                       (np.linspace([0, 0, 0], [0, 0, 1], 20), (255, 0, 0))]:
        px = project_polyline(cam, ln)
        ok = np.isfinite(px).all(axis=1) & cam.in_image(px, margin=-cam.width)
        for a, b, oka, okb in zip(px[:-1], px[1:], ok[:-1], ok[1:], strict=True):
            if oka and okb:
                cv2.line(out, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), colour,
                         th if colour == yellow else 2 * th, cv2.LINE_AA)
    return out


# --------------------------------------------------------------------------- CLI



def _outputs(out: Path, preview: Path | None) -> list[Path]:
    files = list(calibration_files(out))
    if preview is not None:
        files.append(preview)
    return files


def _refuse_overwrite(files: Iterable[Path], force: bool) -> None:
    for p in files:
        if p.exists() and not (p.is_dir() and not any(p.iterdir())) and not force:
            raise DataError(f"{p}: exists; pass --force to overwrite")


def _intrinsics_from(folder_or_sources: Sequence[Path], board: Board, args: argparse.Namespace,
                     log: bool = True) -> tuple[list[Intrinsics], dict[str, tuple]]:
    sources: dict[str, Path] = {}
    for s in folder_or_sources:
        s = Path(s)
        if not s.exists():
            raise DataError(f"{s}: not found")
        subs = [p for p in s.iterdir() if p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES] \
            if s.is_dir() else []
        if s.is_dir() and subs and not any(p.suffix.lower() in IMAGE_SUFFIXES
                                           for p in s.iterdir()):
            sources.update(camera_sources(s))  # a folder of cameras
        else:
            sources[camera_name(s)] = s
    result, kept = [], {}
    for name, src in sources.items():
        dets, n, size, images = detect_all(src, board, args.max_frames)
        if n == 0:
            raise DataError(f"{src}: no images or video frames for camera {name!r}")
        intr = calibrate_intrinsics(name, dets, size, board, max_views=args.max_views,
                                    min_views=args.min_views, k3=args.k3, total=n)
        if log:
            print(f"{name}: board in {intr.found}/{n} images, {len(intr.views)} views used"
                  f"{f', {len(intr.dropped)} dropped as outliers' if intr.dropped else ''}; "
                  f"RMS {intr.rms:.3f} px, fx {intr.K[0, 0]:.1f} fy {intr.K[1, 1]:.1f} "
                  f"cx {intr.K[0, 2]:.1f} cy {intr.K[1, 2]:.1f} px, k1 {intr.dist[0]:.4f}")
        result.append(intr)
        kept[name] = (dets, images)
    return result, kept


def _intrinsics_report(intr: Intrinsics) -> dict:
    return {"rms_px": intr.rms, "fx": float(intr.K[0, 0]), "fy": float(intr.K[1, 1]),
            "cx": float(intr.K[0, 2]), "cy": float(intr.K[1, 2]),
            "dist": [float(v) for v in intr.dist], "images": intr.total,
            "found": intr.found, "views": intr.views,
            "view_errors_px": intr.view_errors, "dropped": intr.dropped}


def _write(rig: CameraRig, out: Path, preview: Path | None, report: dict,
           pictures: dict[str, np.ndarray]) -> None:
    written = write_calibration(rig, out)
    msg = f"wrote {len(rig)} cameras ({', '.join(rig.names)}) to " \
          f"{', '.join(str(w) for w in written)}"
    if preview is not None:
        preview.mkdir(parents=True, exist_ok=True)
        for n, img in pictures.items():
            cv2.imwrite(str(preview / f"{n}.png"), img)
        (preview / "report.json").write_text(json.dumps(report, indent=1))
        msg += f"; previews and report.json in {preview}"
    print(msg)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--board", required=True,
                   help="checkerboard:COLSxROWS:SQUARE (inner corners, metres, e.g. "
                        "checkerboard:4x7:0.06) or charuco:COLSxROWS:SQUARE:MARKER[:DICT]")
    p.add_argument("--out", required=True, type=Path,
                   help="calibration to write: *.toml, *.json, or an EasyMocap folder")
    p.add_argument("--preview", type=Path, default=None,
                   help="folder for one PNG per camera and report.json "
                        "(default: OUT without suffix + _views)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--max-frames", type=int, default=120,
                   help="frames read from a video (spread evenly)")
    p.add_argument("--max-views", type=int, default=30,
                   help="board views kept per camera for the intrinsics")
    p.add_argument("--min-views", type=int, default=4,
                   help="fewer views with a board is an error")
    p.add_argument("--k3", action="store_true", help="also fit radial k3 (many wide views)")


def _preview_dir(args: argparse.Namespace) -> Path:
    if args.preview is not None:
        return args.preview
    out = Path(args.out)
    return out.with_name(out.name.split(".")[0] + "_views")


def _cmd_intrinsics(argv: list[str]) -> int:
    p = ArgParser(prog="mvmocap calibrate intrinsics",
                description="Intrinsics (K, distortion) of each camera from photos or a "
                            "video of a board; writes them with R = I, t = 0.")
    p.add_argument("sources", nargs="+", type=Path,
                   help="per camera a folder of images or a video, or a folder holding "
                        "one of those per camera")
    _add_common(p)
    args = p.parse_args(argv)
    board = Board.parse(args.board)
    preview = _preview_dir(args)
    _refuse_overwrite(_outputs(args.out, preview), args.force)
    intrs, kept = _intrinsics_from(args.sources, board, args)
    pictures = {}
    for it in intrs:
        dets, images = kept[it.name]
        d = next(d for d in dets if d.source == it.views[0])
        # the camera placed in the board frame of its first view: reprojected corners
        seen = Camera(it.name, it.K, it.dist, it.rvecs[0], it.tvecs[0], *it.size)
        pictures[it.name] = draw_view(images[d.key], seen, board, d, np.eye(4), extent=0.0)
    rig = CameraRig([it.camera() for it in intrs])
    _write(rig, args.out, preview, {"board": str(board), "intrinsics":
                                    {it.name: _intrinsics_report(it) for it in intrs}}, pictures)
    return 0


def _extrinsics(rig_intr: Sequence[Camera], extr: Path, floor: Path | None,
                floor_frame: str | None, board: Board, args: argparse.Namespace
                ) -> tuple[ExtrinsicsResult, dict[str, np.ndarray]]:
    sources = camera_sources(extr)
    names = [c.name for c in rig_intr]
    unknown = [n for n in sources if n not in names]
    if unknown:
        raise DataError(f"{extr}: camera {unknown[0]!r} has no intrinsics (cameras: "
                        f"{', '.join(names)}); name its folder/video like its intrinsics")
    dets: dict[str, list[Detection]] = {}
    images: dict[tuple[str, str], np.ndarray] = {}
    for n, src in sources.items():
        ds, count, size, imgs = detect_all(src, board, args.max_frames)
        cam = next(c for c in rig_intr if c.name == n)
        if size is not None and size != cam.size:
            raise DataError(f"{src}: frames are {size[0]}x{size[1]}, the intrinsics of "
                            f"{n!r} are for {cam.width}x{cam.height}")
        dets[n] = ds
        images.update({(n, k): v for k, v in imgs.items()})
        print(f"{n}: board in {len(ds)}/{count} extrinsics frames")
    floor_key = floor_frame
    if floor is not None:
        floor_key = "floor"
        for n, src in camera_sources(floor).items():
            if n not in names:
                continue
            for _, label, img in read_frames(src, 1):
                d = detect_board(img, board, label, floor_key)
                images[(n, floor_key)] = img
                if d is not None:
                    dets.setdefault(n, []).append(d)
                break
    if floor_key is None:
        raise DataError("no floor: give --floor DIR (one image per camera of the board lying "
                        "on the floor) or --floor-frame KEY (an extrinsics frame where it "
                        "does)")
    missing = [n for n in names if n not in dets]
    if missing:
        raise DataError(f"{extr}: no extrinsics frames for camera {missing[0]!r}")
    res = calibrate_extrinsics(rig_intr, dets, board, str(floor_key), args.thickness)
    pictures = {}
    for cam in res.rig:
        key = floor_key if (cam.name, floor_key) in images else \
            next((k for (n, k) in res.detections if n == cam.name), None)
        if key is None or (cam.name, key) not in images:
            continue
        d = res.detections.get((cam.name, key))
        T = res.frames[res.keys.index(key)] if key in res.keys else None
        pictures[cam.name] = draw_view(images[(cam.name, key)], cam, board, d, T)
    return res, pictures


def _print_extrinsics(res: ExtrinsicsResult) -> None:
    for c in res.rig:
        x, y, z = c.center
        print(f"{c.name}: {res.observations[c.name]} board views, RMS {res.rms[c.name]:.3f} "
              f"px (before bundle adjustment {res.rms_initial[c.name]:.2f}), centre "
              f"({x:.3f}, {y:.3f}, {z:.3f}) m")


def _add_extrinsics(p: argparse.ArgumentParser) -> None:
    p.add_argument("--floor", type=Path, default=None,
                   help="folder with one image per camera of the board lying on the floor")
    p.add_argument("--floor-frame", default=None,
                   help="or: the extrinsics frame (number) where the board lies on the floor")
    p.add_argument("--thickness", type=float, default=0.0,
                   help="board thickness, metres (the floor is this far below its face)")


def _extrinsics_report(res: ExtrinsicsResult) -> dict:
    return {"floor_frame": res.floor_key, "frames": len(res.keys),
            "cameras": {c.name: {"rms_px": res.rms[c.name],
                                 "rms_before_ba_px": res.rms_initial[c.name],
                                 "views": res.observations[c.name],
                                 "centre_m": [float(v) for v in c.center]} for c in res.rig}}


def _parse_extrinsics(p: argparse.ArgumentParser, argv: list[str]
                      ) -> tuple[argparse.Namespace, Board, Path]:
    """The options every sub-command that solves extrinsics shares, parsed: (args,
    board, preview folder); refuses to overwrite outputs without --force."""
    _add_common(p)
    _add_extrinsics(p)
    args = p.parse_args(argv)
    board = Board.parse(args.board)
    preview = _preview_dir(args)
    _refuse_overwrite(_outputs(args.out, preview), args.force)
    return args, board, preview


def _cmd_extrinsics(argv: list[str]) -> int:
    p = ArgParser(prog="mvmocap calibrate extrinsics",
                description="Camera poses from synchronised views of a board, refined by a "
                            "bundle adjustment; world frame from the board on the floor.")
    p.add_argument("frames", type=Path,
                   help="folder with one image folder or video per camera (synchronised)")
    p.add_argument("--intrinsics", required=True, type=Path,
                   help="calibration file with each camera's intrinsics")
    args, board, preview = _parse_extrinsics(p, argv)
    rig = read_calibration(args.intrinsics)
    res, pictures = _extrinsics(list(rig), args.frames, args.floor, args.floor_frame,
                                board, args)
    _print_extrinsics(res)
    _write(res.rig, args.out, preview, {"board": str(board),
                                        "extrinsics": _extrinsics_report(res)}, pictures)
    return 0


def _cmd_rig(argv: list[str]) -> int:
    p = ArgParser(prog="mvmocap calibrate rig",
                description="Intrinsics, extrinsics and floor of a rig from one folder: "
                            "DIR/intrinsics/<camera>/ (photos or video), "
                            "DIR/extrinsics/<camera>/ (synchronised), DIR/floor/<camera>.png")
    p.add_argument("folder", type=Path, help="the calibration folder")
    args, board, preview = _parse_extrinsics(p, argv)
    root = Path(args.folder)
    for sub in ("intrinsics", "extrinsics"):
        if not (root / sub).is_dir():
            raise DataError(f"{root}: no {sub}/ folder (one folder of images or one video "
                            f"per camera)")
    floor = args.floor or (root / "floor" if (root / "floor").is_dir() else None)
    intrs, _ = _intrinsics_from([root / "intrinsics"], board, args)
    res, pictures = _extrinsics([it.camera() for it in intrs], root / "extrinsics", floor,
                                args.floor_frame, board, args)
    _print_extrinsics(res)
    _write(res.rig, args.out, preview,
           {"board": str(board), "intrinsics": {it.name: _intrinsics_report(it)
                                                for it in intrs},
            "extrinsics": _extrinsics_report(res)}, pictures)
    return 0


SUBCOMMANDS = {"intrinsics": _cmd_intrinsics, "extrinsics": _cmd_extrinsics, "rig": _cmd_rig}

USAGE = """\
usage: mvmocap calibrate intrinsics SRC... --board SPEC --out FILE [--force]
       mvmocap calibrate extrinsics FRAMES --intrinsics FILE --board SPEC
                                    (--floor DIR | --floor-frame N) --out FILE [--force]
       mvmocap calibrate rig DIR --board SPEC --out FILE [--force]
board SPEC: checkerboard:COLSxROWS:SQUARE (inner corners, metres) or
            charuco:COLSxROWS:SQUARE:MARKER[:DICT]; each sub-command has --help"""


def main(argv: Sequence[str]) -> int:
    """``mvmocap calibrate SUB ...``; returns the exit status (2 with one ``error:`` line
    on bad input)."""
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if argv else 2
    try:
        if argv[0] not in SUBCOMMANDS:
            raise DataError(f"calibrate: unknown sub-command {argv[0]!r}; use "
                            f"{', '.join(SUBCOMMANDS)}")
        return int(SUBCOMMANDS[argv[0]](argv[1:]) or 0)
    except MvmocapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
