"""Background subtraction with shadow suppression and morphological clean-up.

Background model per camera, by ``method``:

- ``plate``: the dataset's clean background plates (``info.background``).
- ``mog2`` / ``knn``: OpenCV's adaptive mixture / KNN models, learned with the default
  learning rate over the first ``learn_frames`` frames and then updated with
  ``learning_rate`` (0 = frozen, so people standing still are not absorbed). Their own
  shadow detection marks shadows, which count as background.
- ``median``: the per-pixel temporal median of the first ``median_window`` frames
  (recomputed from the frames seen so far while the window fills), then frozen.
- ``auto``: ``plate`` when the dataset has plates, else ``mog2``.

Learned models need a few frames with the people moving: the first frames of a sequence
are unreliable (frame 0 has no model at all).

Against a plate or a median image the pixel test is chroma-aware (after Horprasert et
al.): with I the pixel and B the background colour (RGB), the brightness distortion is
a = I.B / B.B and the chromaticity distortion c = |I - a B| (0..255 units). A pixel is
foreground when c > ``chroma_threshold`` (another colour), or when its brightness is
outside [``shadow_min``, ``bright_max``] times the background's AND differs by more than
``brightness_threshold`` grey levels. A shadow (same chroma, darker by at most
``shadow_min``) is therefore background.

Clean-up per view: opening (``open_px``), closing (``close_px``), filling holes smaller
than ``fill_holes_area`` pixels, dropping components smaller than ``min_area`` pixels.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, SequenceInfo, SilhouetteStage

METHODS = ("auto", "plate", "mog2", "knn", "median")


def _disc(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _set_components(m: np.ndarray, lab: np.ndarray, stats: np.ndarray, ids: np.ndarray,
                    value: int) -> None:
    """m[lab in ids] = value, in place: per component inside its box when there are few
    (the usual case: a hole or a speck), else one look-up over the whole image."""
    if len(ids) > 64:
        hit = np.zeros(len(stats), dtype=bool)
        hit[ids] = True
        m[np.take(hit, lab)] = value
        return
    for c in ids.tolist():
        x, y, w, h = (int(v) for v in stats[c, :4])
        box = m[y:y + h, x:x + w]
        box[lab[y:y + h, x:x + w] == c] = value


def clean_mask(
    mask: np.ndarray, open_px: int, close_px: int, fill_holes_area: int, min_area: int
) -> np.ndarray:
    """Morphological clean-up of one [H,W] bool mask (radii and areas in pixels)."""
    m = mask.astype(np.uint8)
    if open_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(open_px))
    if close_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disc(close_px))
    # the components only inside the foreground's box: every pixel beyond it is
    # background joined to the image border, so a background component of the box that
    # touches the box's edge touches the image's border, and the others are the holes
    x, y, w, h = cv2.boundingRect(m)
    box = m[y:y + h, x:x + w]  # a view: the clean-up below writes into m
    if fill_holes_area > 0 and box.size:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(1 - box, connectivity=4)
        x0, y0, bw, bh, area = stats.T
        border = (x0 == 0) | (y0 == 0) | (x0 + bw == w) | (y0 + bh == h)
        hole = (area < fill_holes_area) & ~border
        hole[0] = False  # label 0 is the foreground itself here
        _set_components(box, lab, stats, np.flatnonzero(hole), 1)
    if min_area > 0 and box.size:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(box, connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] < min_area
        small[0] = False
        _set_components(box, lab, stats, np.flatnonzero(small), 0)
    return m.astype(bool)


class PlateTest:
    """The chroma-aware test against one background image [H,W,3] (uint8 or float
    0..255), with the background's terms computed once (see the module docstring)."""

    def __init__(self, background: np.ndarray) -> None:
        self.b = np.asarray(background).astype(np.float32) + 1.0  # +1: no division by zero
        self.bb = np.einsum("...c,...c->...", self.b, self.b)  # [H,W] |B|^2
        self.norm_b = np.sqrt(self.bb)

    def __call__(self, image: np.ndarray, chroma_threshold: float,
                 brightness_threshold: float, shadow_min: float, bright_max: float
                 ) -> np.ndarray:
        """[H,W] bool foreground of an RGB image [H,W,3]."""
        i = np.asarray(image).astype(np.float32)
        ones = np.ones((1, 3), dtype=np.float32)
        ib = cv2.transform(cv2.multiply(i, self.b), ones)  # I.B; OpenCV sums the channels
        ii = cv2.transform(cv2.multiply(i, i), ones)  # |I|^2
        bb = self.bb
        # chromaticity distortion c = |I - a B| with a = I.B / B.B: c^2 = |I|^2 - (I.B)^2/B.B
        chroma = (ii - ib * ib / bb) > chroma_threshold ** 2
        # brightness outside [shadow_min, bright_max] B and |a - 1| |B| > threshold
        out_of_range = (ib < shadow_min * bb) | (ib > bright_max * bb)
        return chroma | (out_of_range & (np.abs(ib - bb) > brightness_threshold * self.norm_b))


class BackgroundSubtraction(SilhouetteStage):
    """Foreground masks by background subtraction (see the module docstring).

    Args:
        method: "auto", "plate", "mog2", "knn" or "median".
        learn_frames: frames learned at OpenCV's default rate (mog2/knn).
        learning_rate: rate after ``learn_frames`` (0 freezes the model; -1 = OpenCV auto).
        history: OpenCV model history, frames (mog2/knn).
        var_threshold: MOG2 squared Mahalanobis threshold.
        knn_dist2: KNN squared distance threshold.
        median_window: frames in the temporal median (median).
        chroma_threshold: chromaticity distortion for foreground, grey levels (plate/median).
        brightness_threshold: brightness change for foreground, grey levels.
        shadow_min: darkest a shadow may make the background (fraction of its brightness).
        bright_max: brightest a highlight may make it.
        blur_px: Gaussian blur radius before the test, pixels (0 = off; reduces noise).
        open_px, close_px: radii of the opening / closing discs, pixels.
        fill_holes_area: holes smaller than this are filled, pixels.
        min_area: components smaller than this are dropped, pixels.
    """

    def __init__(
        self,
        method: Literal["auto", "plate", "mog2", "knn", "median"] = "auto",
        learn_frames: int = 30,
        learning_rate: float = 0.0,
        history: int = 100,
        var_threshold: float = 16.0,
        knn_dist2: float = 400.0,
        median_window: int = 15,
        chroma_threshold: float = 14.0,
        brightness_threshold: float = 25.0,
        shadow_min: float = 0.4,
        bright_max: float = 1.25,
        blur_px: int = 0,
        open_px: int = 1,
        close_px: int = 2,
        fill_holes_area: int = 400,
        min_area: int = 150,
    ) -> None:
        super().__init__()
        if method not in METHODS:
            raise ConfigError(f"silhouette.method must be one of {METHODS}, got {method!r}")
        if not 0 < shadow_min <= 1 <= bright_max:
            raise ConfigError("silhouette: need 0 < shadow_min <= 1 <= bright_max, got "
                              f"{shadow_min}, {bright_max}")
        if learn_frames < 1 or median_window < 1:
            raise ConfigError("silhouette.learn_frames and median_window must be >= 1")
        self.method = method
        self.learn_frames = int(learn_frames)
        self.learning_rate = float(learning_rate)
        self.history = int(history)
        self.var_threshold = float(var_threshold)
        self.knn_dist2 = float(knn_dist2)
        self.median_window = int(median_window)
        self.test = dict(
            chroma_threshold=float(chroma_threshold),
            brightness_threshold=float(brightness_threshold),
            shadow_min=float(shadow_min),
            bright_max=float(bright_max),
        )
        self.blur_px = int(blur_px)
        self.clean = dict(open_px=int(open_px), close_px=int(close_px),
                          fill_holes_area=int(fill_holes_area), min_area=int(min_area))

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        method = self.method
        if method == "auto":
            method = "plate" if info.background is not None else "mog2"
        if method == "plate":
            if info.background is None:
                raise DataError(f"dataset {info.name} has no clean background plates; use "
                                "silhouette.method=mog2 (or knn / median)")
            bg = np.asarray(info.background)
            self._check(bg, "background plates")
            self.plate = np.stack([self._blur(p) for p in bg])
            self._tests = [PlateTest(p) for p in self.plate]
        self.active = method
        self.reset()

    def reset(self) -> None:
        self.frames_seen = 0
        self._models = None
        self._buffer: list[np.ndarray] = []
        if self.active == "median":
            self.plate = None

    def _blur(self, img: np.ndarray) -> np.ndarray:
        if self.blur_px <= 0:
            return img
        k = 2 * self.blur_px + 1
        return cv2.GaussianBlur(img, (k, k), 0)

    def _check(self, images: np.ndarray, what: str) -> None:
        rig = self.rig
        if images.ndim != 4 or images.shape[0] != len(rig) or images.shape[-1] != 3:
            raise DataError(f"{what} have shape {images.shape}, expected [{len(rig)},H,W,3] "
                            f"for cameras {', '.join(rig.names)}")
        for cam in rig:
            if (cam.height, cam.width) != images.shape[1:3]:
                raise DataError(f"camera {cam.name!r}: {what} are "
                                f"{images.shape[2]}x{images.shape[1]} but the calibration "
                                f"says {cam.width}x{cam.height}")

    def _new_model(self):
        if self.active == "mog2":
            return cv2.createBackgroundSubtractorMOG2(self.history, self.var_threshold, True)
        return cv2.createBackgroundSubtractorKNN(self.history, self.knn_dist2, True)

    def __call__(self, result: FrameResult) -> np.ndarray:
        images = np.asarray(result.frame.images)
        self._check(images, "images")
        blurred = [self._blur(img) for img in images]
        n = len(blurred)
        if self.active in ("mog2", "knn"):
            if self._models is None:
                self._models = [self._new_model() for _ in range(n)]
            rate = -1.0 if self.frames_seen < self.learn_frames else self.learning_rate
            # OpenCV models expect BGR; only the channel order matters for their colour
            raw = [m.apply(img[..., ::-1].copy(), learningRate=rate) == 255
                   for m, img in zip(self._models, blurred, strict=True)]
        else:
            if self.active == "median" and self.frames_seen < self.median_window:
                self._buffer.append(np.stack(blurred))
                self.plate = np.median(np.stack(self._buffer), axis=0).astype(np.uint8)
                self._tests = [PlateTest(p) for p in self.plate]
                if len(self._buffer) == self.median_window:
                    self._buffer = []  # the model is frozen from now on
            raw = [test(img, **self.test) for test, img in zip(self._tests, blurred, strict=True)]
        self.frames_seen += 1
        return np.stack([clean_mask(m, **self.clean) for m in raw])


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add(
        "silhouette",
        "background",
        BackgroundSubtraction,
        "background subtraction: clean plate (chroma-aware, shadow-free), MOG2/KNN or median",
    )
