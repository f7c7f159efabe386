"""Lazy video frames for real footage (one open ``cv2.VideoCapture`` per file).

``VideoReader(path, start, stop, stride)`` is a sequence of RGB uint8 frames decoded on
demand: reading forwards is a plain sequential decode (frames skipped by ``stride`` are
grabbed, not converted), jumping backwards or far ahead seeks with ``CAP_PROP_POS_FRAMES``.
Only the last decoded frame is kept, so memory does not grow with the sequence length.

Camera videos of a dataset live in ``DATASET/videos/<camera name>.<ext>``
(:func:`find_camera_video`, :func:`open_camera_videos`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from framework.errors import DataError

__all__ = [
    "VIDEO_EXTENSIONS",
    "VideoReader",
    "find_camera_video",
    "open_camera_videos",
    "write_video",
]

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v")
"""Extensions :func:`find_camera_video` accepts, in order of preference."""

SEEK_AHEAD = 48
"""Jumps forward by at most this many frames decode through instead of seeking."""


class VideoReader(Sequence):
    """Frames ``start, start + stride, ... < stop`` of a video file, decoded lazily.

    Args:
        path: video file readable by OpenCV's FFmpeg backend (mp4, avi, ...).
        start: first frame number of the file to use.
        stop: one past the last frame number (None: the end of the file).
        stride: use every ``stride``-th frame.

    ``reader[i]`` is file frame ``start + i * stride`` as [H,W,3] uint8 RGB.
    ``frame_number(i)`` gives that file frame number (for ``MultiViewFrame.index``).
    """

    def __init__(self, path: str | Path, start: int = 0, stop: int | None = None,
                 stride: int = 1) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(f"{self.path}: video file not found")
        if int(stride) < 1 or int(start) < 0 or (stop is not None and int(stop) < 0):
            raise DataError(f"{self.path}: need start >= 0, stop >= 0, stride >= 1 "
                            f"(got start={start}, stop={stop}, stride={stride})")
        self.start, self.stride = int(start), int(stride)
        self._cap: cv2.VideoCapture | None = None
        self._next = 0  # file frame number the open capture returns next
        self._last: tuple[int, np.ndarray] | None = None  # (file frame, RGB) cache of one
        cap = self._open()
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if total <= 0:  # some containers do not store a count: decode once to count
            total = self._count_frames()
        self.num_file_frames = total
        end = total if stop is None else min(int(stop), total)
        self._len = max(0, -(-(end - self.start) // self.stride))
        if self._len == 0:
            raise DataError(f"{self.path}: no frames in range start={start} stop={stop} "
                            f"(the file has {total} frames)")
        if self.width <= 0 or self.height <= 0:
            raise DataError(f"{self.path}: video reports no frame size (unreadable codec?)")

    # ------------------------------------------------------------------ capture handling

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not cap.isOpened():
            cap.release()
            cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise DataError(f"{self.path}: unreadable video (not a video file, or a codec "
                            f"OpenCV's FFmpeg cannot decode)")
        self._cap, self._next = cap, 0
        return cap

    def _count_frames(self) -> int:
        cap = self._cap
        n = 0
        while cap.grab():
            n += 1
        cap.release()
        self._open()  # rewinding by seek is unreliable in files without an index
        return n

    def close(self) -> None:
        """Release the capture (reopened automatically on the next access)."""
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self._last = None

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    def __getstate__(self) -> dict:
        # picklable (e.g. for process-parallel sweeps): the capture is reopened lazily
        state = self.__dict__.copy()
        state["_cap"], state["_last"], state["_next"] = None, None, 0
        return state

    # ------------------------------------------------------------------ sequence protocol

    def __len__(self) -> int:
        return self._len

    def frame_number(self, i: int) -> int:
        """File frame number of item ``i``."""
        return self.start + int(i) * self.stride

    def __getitem__(self, i: int) -> np.ndarray:  # type: ignore[override]
        """Item ``i`` (negative counts from the end) as [H,W,3] uint8 RGB."""
        if isinstance(i, slice):
            raise TypeError("VideoReader does not slice; pass start/stop/stride instead")
        i = int(i)
        if i < 0:
            i += self._len
        if not 0 <= i < self._len:
            raise IndexError(f"frame {i} out of range (0..{self._len - 1})")
        f = self.frame_number(i)
        if self._last is not None and self._last[0] == f:
            return self._last[1].copy()
        cap = self._cap if self._cap is not None else self._open()
        if not (self._next <= f <= self._next + max(SEEK_AHEAD, self.stride)):
            cap.set(cv2.CAP_PROP_POS_FRAMES, f)
            self._next = f
        while self._next < f:  # cheap forward skip: grab without decoding to RGB
            if not cap.grab():
                raise DataError(f"{self.path}: cannot decode frame {self._next} (file "
                                f"truncated?)")
            self._next += 1
        ok, bgr = cap.read()
        if not ok or bgr is None:
            self._next = -1  # force a seek next time
            raise DataError(f"{self.path}: cannot decode frame {f} (file truncated?)")
        self._next = f + 1
        if bgr.shape[:2] != (self.height, self.width):
            raise DataError(f"{self.path}: frame {f} is {bgr.shape[1]}x{bgr.shape[0]}, "
                            f"the stream says {self.width}x{self.height}")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        self._last = (f, rgb)
        return rgb.copy()

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(self._len):
            yield self[i]

    def __repr__(self) -> str:
        return (f"VideoReader({str(self.path)!r}, start={self.start}, stride={self.stride}, "
                f"len={self._len}, {self.width}x{self.height} @ {self.fps:g} fps)")


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float = 30.0,
                fourcc: str = "mp4v") -> int:
    """Write RGB uint8 frames [H,W,3] (all the same size) to a video file.

    Args:
        frames: any iterable (consumed lazily, one frame in memory at a time).
        path: output file (``.mp4``, ``.avi``, ...; the folder is created).
        fps: frames per second.
        fourcc: codec four-character code (``mp4v`` works with OpenCV's bundled FFmpeg).

    Returns:
        The number of frames written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = None
    size = None
    n = 0
    try:
        for frame in frames:
            img = np.asarray(frame)
            if img.ndim == 2:
                img = np.repeat(img[..., None], 3, axis=2)
            if img.ndim != 3 or img.shape[2] != 3:
                raise DataError(f"{path}: frames must be [H,W,3] RGB, got shape {img.shape}")
            if img.dtype != np.uint8:
                img = np.clip(img, 0, 255).astype(np.uint8)
            if writer is None:
                size = (img.shape[1], img.shape[0])
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc),
                                         float(fps), size)
                if not writer.isOpened():
                    raise DataError(f"{path}: cannot open a {fourcc} video writer")
            elif (img.shape[1], img.shape[0]) != size:
                raise DataError(f"{path}: frame {n} is {img.shape[1]}x{img.shape[0]}, "
                                f"the first was {size[0]}x{size[1]}")
            writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            n += 1
    finally:
        if writer is not None:
            writer.release()
    if n == 0:
        raise DataError(f"{path}: no frames to write")
    return n


# --------------------------------------------------------------------------- datasets


def find_camera_video(folder: str | Path, camera: str) -> Path:
    """``folder/<camera>.<ext>`` for the first ext of ``VIDEO_EXTENSIONS`` that exists."""
    folder = Path(folder)
    for ext in VIDEO_EXTENSIONS:
        for e in (ext, ext.upper()):
            p = folder / f"{camera}{e}"
            if p.is_file():
                return p
    raise DataError(f"{folder}: no video for camera {camera!r} (expected {camera}.mp4 or "
                    f"{camera}.avi; file names must match the calibration's camera names)")


def open_camera_videos(folder: str | Path, cameras: Sequence[str], start: int = 0,
                       stop: int | None = None, stride: int = 1,
                       sizes: Sequence[tuple[int, int]] | None = None) -> list[VideoReader]:
    """One :class:`VideoReader` per camera from ``folder/<camera>.<ext>``.

    Args:
        folder: the dataset's ``videos/`` folder.
        cameras: camera names in rig order.
        start, stop, stride: frame range, the same for every camera (synchronised videos).
        sizes: optional (width, height) per camera from the calibration; a mismatch is a
            DataError.

    Videos of different lengths are cut to the shortest, with a warning naming the
    shorter cameras and their frame counts.
    """
    readers = [VideoReader(find_camera_video(folder, c), start, stop, stride) for c in cameras]
    if sizes is not None:
        for r, c, (w, h) in zip(readers, cameras, sizes, strict=True):
            if (r.width, r.height) != (int(w), int(h)):
                raise DataError(f"{r.path}: video is {r.width}x{r.height}, calibration of "
                                f"camera {c!r} says {int(w)}x{int(h)}")
    n = min(len(r) for r in readers)
    longest = max(len(r) for r in readers)
    if n != longest:
        short = ", ".join(f"{c} has {len(r)}" for c, r in zip(cameras, readers, strict=True)
                          if len(r) < longest)
        warnings.warn(f"{folder}: videos differ in length: {short} frames, the others up to "
                      f"{longest}; using the first {n} frames of every camera", UserWarning,
                      stacklevel=2)
        for r in readers:
            r._len = n
    return readers
