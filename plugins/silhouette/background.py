"""Background subtraction with shadow suppression and morphological clean-up.

Background model per camera, by ``method``:

- ``plate``: the dataset's clean background plates (``info.background``; for a folder
  dataset ``TAKE/background/<camera>.png``, which ``mvmocap plate TAKE`` writes).
- ``estimate``: plates estimated at ``prepare`` from ``plate_samples`` frames spread over
  the whole take (``plugins.silhouette.plates``: largest stable cluster per pixel, then a
  median over the samples where the pixel is not foreground; robust to a person in view
  from the first frame or standing still for a while). Offline only: it needs
  ``SequenceInfo.frame``.
- ``mog2`` / ``knn``: OpenCV's adaptive mixture / KNN models, learned with the default
  learning rate over the first ``learn_frames`` frames and then updated with
  ``learning_rate`` (0 = frozen, so people standing still are not absorbed). Their own
  shadow detection marks shadows, which count as background.
- ``median``: the per-pixel temporal median of the first ``median_window`` frames
  (recomputed from the frames seen so far while the window fills), then frozen.
- ``online``: plates estimated like ``estimate`` but from the frames seen so far only
  (no look-ahead: the live mode's variant). Every ``online_every`` frames one frame is
  kept as a sample, at most ``plate_samples``; when full, every other sample is dropped
  and the spacing doubles, so the samples spread over the whole past as ``estimate``'s
  spread over the take. From ``online_min_samples`` samples on, the plates are
  re-estimated each time a sample is added (``estimate_plates``, with the hull
  refinement when the rig allows); until the first estimate, MOG2 gives the masks. With
  a live source (``SequenceInfo.frame`` None) the estimate runs in a background thread
  and its plates are used from the first frame after it finishes, so the frame loop
  never waits for it; offline it runs in the frame loop (reproducible).
- ``auto``: ``plate`` when the dataset has plates, else ``estimate`` when the take can
  be read ahead (offline), else ``mog2`` (a live source). ``prepare`` logs which.

Learned models need a few frames with the people moving: the first frames of a sequence
are unreliable (frame 0 has no model at all).

Against a plate or a median image the pixel test is chroma-aware (after Horprasert et
al.): with I the pixel and B the background colour (RGB), the brightness distortion is
a = I.B / B.B and the chromaticity distortion c = |I - a B| (0..255 units). A pixel is
foreground when c > ``chroma_threshold`` (another colour), or when its brightness is
outside [``shadow_min``, ``bright_max``] times the background's AND differs by more than
``brightness_threshold`` grey levels. A pixel darkened to [``shadow_min``, ``dim_max``)
of the background with its chroma is foreground too, unless the background's texture
shows through it (local correlation >= ``shadow_ncc``: a shadow), so that a dark grey
shirt before a light grey wall is not taken for a shadow (``dim_max`` 0: every such
darkening is a shadow, the old rule).

Before the test, each frame's global per-channel gain against the plate is divided out
(``normalise_gain``: flicker, auto exposure, white-balance drift), and both thresholds
are raised to ``noise_sigmas`` times the frame's robust noise against the plate (and,
for estimated plates, the noise the estimate measured), never lowered. Estimated plates
with at least ``hull_min_views`` cameras are refined with the other views
(``hull_passes``: the visual hull of each sample's foreground is painted back into every
view and excluded from its background, then the plates are estimated again; what stood
still in the capture volume for the whole take is removed (``static_objects``), and
floor the take never showed in one view is taken from the others, ``floor_transfer``,
from a single other view where only one sees it, ``floor_one_view``).

Clean-up per view: opening (``open_px``), closing (``close_px``), filling holes smaller
than ``fill_holes_area`` pixels, dropping components smaller than ``min_area`` pixels
(both areas at least ``hole_fraction`` / ``area_fraction`` of the image, so that they
scale with the image), then dropping regions of which less than ``volume_fraction`` of
the pixels look into the capture volume ``info.bounds`` (``plugins.silhouette.regions``;
0 = off; skipped when the bounds are empty).
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import cv2
import numpy as np

from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, SequenceInfo, SilhouetteStage
from plugins.silhouette.plates import PlateTest, estimate_plates
from plugins.silhouette.regions import box_view_mask, keep_volume_regions

METHODS = ("auto", "plate", "estimate", "mog2", "knn", "median", "online")
# still_columns: (legs' highest top, the column's top, its widening), metres
STILL_COLUMNS = (1.2, 1.9, 0.15)
# head_caps: (a still person's lowest and highest top, the cap's height, its widening), m
HEAD_CAPS = (1.0, 1.9, 0.3, 0.05)
log = logging.getLogger(__name__)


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


def _morphology_near(m: np.ndarray, open_px: int, close_px: int
                     ) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The opening and closing of m [H,W] uint8 0/1 (``clean_mask``; a new array) and
    its foreground's bounding box (x, y, w, h), computed only in
    the foreground's box grown by ``open_px + 2 close_px + 1``: the result is 0 beyond
    it, and OpenCV's border rule at the window's edge (as if 1 beyond, for erosion; 0,
    for dilation) changes nothing there, since the pixels that near the edge are 0 at
    every step; where the window meets the image's edge it is the image's rule."""
    x, y, w, h = cv2.boundingRect(m)
    if w == 0:
        return np.zeros_like(m), (0, 0, 0, 0)  # all 0: so are its opening and closing
    g = open_px + 2 * close_px + 1
    y0, x0 = max(0, y - g), max(0, x - g)
    y1, x1 = min(m.shape[0], y + h + g), min(m.shape[1], x + w + g)
    sub = np.ascontiguousarray(m[y0:y1, x0:x1])
    if open_px > 0:
        sub = cv2.morphologyEx(sub, cv2.MORPH_OPEN, _disc(open_px))
    if close_px > 0:
        sub = cv2.morphologyEx(sub, cv2.MORPH_CLOSE, _disc(close_px))
    out = np.zeros_like(m)
    out[y0:y1, x0:x1] = sub
    x, y, w, h = cv2.boundingRect(sub)
    return out, (x + x0 if w else 0, y + y0 if w else 0, w, h)


def clean_mask(
    mask: np.ndarray, open_px: int, close_px: int, fill_holes_area: int, min_area: int,
    inside: np.ndarray | None = None, min_fraction: float = 0.0, kernels: str = "numpy",
) -> np.ndarray:
    """Morphological clean-up of one [H,W] bool mask (radii and areas in pixels).

    With ``inside`` [H,W] bool, the result is also ``keep_volume_regions(result,
    inside, min_fraction)``, from the labels of the small-region step (a compiled
    kernel; the same mask as the two calls, with one labelling fewer). With ``inside``
    or ``kernels="numba"``, the opening and closing run only near the foreground
    (``_morphology_near``), and the holes' and regions' areas come from compiled
    kernels on OpenCV's labels (``fill_holes``, ``keep_regions``) instead of OpenCV's
    statistics (the same mask: a component's pixels do not depend on how it is
    numbered)."""
    compiled = inside is not None or kernels == "numba"
    rect = None
    if compiled and (open_px > 0 or close_px > 0):
        raw = np.ascontiguousarray(mask)
        raw = raw.view(np.uint8) if raw.dtype == bool else raw.astype(np.uint8)
        m, rect = _morphology_near(raw, open_px, close_px)
    else:
        m = mask.astype(np.uint8)
        if open_px > 0:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(open_px))
        if close_px > 0:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disc(close_px))
    # the components only inside the foreground's box: every pixel beyond it is
    # background joined to the image border, so a background component of the box that
    # touches the box's edge touches the image's border, and the others are the holes
    x, y, w, h = cv2.boundingRect(m) if rect is None else rect
    box = m[y:y + h, x:x + w]  # a view: the clean-up below writes into m
    if compiled:
        from plugins.silhouette import kernels as k

        if fill_holes_area > 0 and box.size:
            n, lab = cv2.connectedComponents(1 - box, connectivity=4, ltype=cv2.CV_32S)
            k.fill_holes(lab, int(n), int(fill_holes_area), box)
        if (min_area > 0 or inside is not None) and box.size:
            n, lab = cv2.connectedComponents(box, connectivity=8, ltype=cv2.CV_32S)
            win = (np.ones((1, 1), bool) if inside is None
                   else inside[y:y + h, x:x + w])
            k.keep_regions(lab, int(n), int(min_area), win, inside is not None,
                           float(min_fraction), box)
        return m.view(bool)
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


class BackgroundSubtraction(SilhouetteStage):
    """Foreground masks by background subtraction (see the module docstring).

    Args:
        method: "auto", "plate", "estimate", "mog2", "knn" or "median".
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
        area_fraction: ``min_area`` is at least this share of the image.
        hole_fraction: ``fill_holes_area`` is at least this share of the image.
        volume_fraction: least share of a region's pixels whose rays pass through the
            capture volume (``info.bounds``) for it to be kept (0 = keep all).
        plate_samples: frames sampled over the take to estimate plates (estimate).
        plate_work_size: long side of the image the estimate's statistics use, pixels.
        noise_sigmas: thresholds are at least this many times the noise measured per
            frame against the plate (and, for estimated plates, at prepare).
        normalise_gain: divide out each frame's global per-channel gain against the
            plate before the test (flicker, auto exposure; plate / median / estimate).
        hull_passes: estimated plates: refinements with the other views (plates ->
            visual hull of the samples -> plates; 0 = per view only).
        hull_min_views: the refinement needs this many cameras (fewer make a fat hull
            that hides too much of the background).
        dim_max: pixels darkened to [shadow_min, dim_max) of the plate are foreground
            unless the plate's texture shows through (a shadow; 0 = off: every such
            darkening is a shadow).
        shadow_ncc: least texture correlation with the plate of a shadow (-1..1).
        texture_sigmas: estimated plates with the hull refinement: a guessed background
            may differ from the samples by this many times the surroundings' local
            colour spread more (a tiled floor; ``estimate_plate``).
        static_objects: ... and what stood still in the capture volume all the take is
            removed from the plates (``remove_static``: hull of the plates' rare colours).
        floor_consistency: ... found also where the other views agree on the floor
            behind a plate pixel and it does not (``floor_anomaly``; no rare colour
            needed; silent where the views share no floor, a painted backdrop).
        floor_transfer: ... and guessed floor pixels are taken from the other views
            through the floor plane (``floor_transfer``); ``floor_one_view``: also
            where one other view alone sees that floor (false: two must agree).
        still_columns: with ``static_objects``, a static object that stands on the
            floor but ends below 1.2 m (a still person's legs, his upper body kept in
            the plates by a wall of his colours) is extended to a column 1.9 m high and
            0.15 m wider, whose plate is guessed again from around it.
        head_caps: with ``static_objects``, the space up to 0.3 m above a still
            person whose top is between 1.0 and 1.9 m is tested too: where the plates
            differ there from the background inpainted around it in all views but one,
            a head that never moved is in the plates and is taken out of them.
        kernels: "numba" (compiled plate test and clean-up) or "numpy" (the reference
            code); the masks are the same, bit for bit.
    """

    def __init__(
        self,
        method: Literal["auto", "plate", "estimate", "mog2", "knn", "median",
                        "online"] = "auto",
        learn_frames: int = 30,
        learning_rate: float = 0.0,
        history: int = 100,
        var_threshold: float = 16.0,
        knn_dist2: float = 400.0,
        median_window: int = 15,
        chroma_threshold: float = 8.0,
        brightness_threshold: float = 12.0,
        shadow_min: float = 0.4,
        bright_max: float = 1.25,
        blur_px: int = 0,
        open_px: int = 1,
        close_px: int = 2,
        fill_holes_area: int = 400,
        min_area: int = 150,
        area_fraction: float = 0.0004,
        hole_fraction: float = 0.001,
        volume_fraction: float = 0.5,
        plate_samples: int = 24,
        plate_work_size: int = 320,
        noise_sigmas: float = 3.0,
        normalise_gain: bool = True,
        hull_passes: int = 1,
        hull_min_views: int = 6,
        dim_max: float = 0.8,
        shadow_ncc: float = 0.6,
        online_every: int = 10,
        online_min_samples: int = 4,
        texture_sigmas: float = 2.0,
        static_objects: bool = True,
        floor_consistency: bool = True,
        floor_transfer: bool = True,
        floor_one_view: bool = True,
        still_columns: bool = True,
        head_caps: bool = True,
        kernels: Literal["numba", "numpy"] = "numba",
    ) -> None:
        super().__init__()
        if method not in METHODS:
            raise ConfigError(f"silhouette.method must be one of {METHODS}, got {method!r}")
        if not 0 < shadow_min <= 1 <= bright_max:
            raise ConfigError("silhouette: need 0 < shadow_min <= 1 <= bright_max, got "
                              f"{shadow_min}, {bright_max}")
        if learn_frames < 1 or median_window < 1:
            raise ConfigError("silhouette.learn_frames and median_window must be >= 1")
        if plate_samples < 3 or plate_work_size < 32:
            raise ConfigError("silhouette: need plate_samples >= 3 and plate_work_size >= 32, "
                              f"got {plate_samples}, {plate_work_size}")
        if not 0 <= volume_fraction <= 1:
            raise ConfigError(f"silhouette.volume_fraction must be in [0, 1], got "
                              f"{volume_fraction}")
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
        self.area_fraction = float(area_fraction)
        self.hole_fraction = float(hole_fraction)
        self.volume_fraction = float(volume_fraction)
        self.plate_samples = int(plate_samples)
        self.plate_work_size = int(plate_work_size)
        self.noise_sigmas = float(noise_sigmas)
        self.normalise_gain = bool(normalise_gain)
        self.hull_passes = int(hull_passes)
        self.hull_min_views = int(hull_min_views)
        if dim_max and not shadow_min < dim_max <= 1:
            raise ConfigError(f"silhouette.dim_max must be 0 (off) or in (shadow_min, 1], "
                              f"got {dim_max}")
        self.shadow = dict(dim_max=float(dim_max) if dim_max else None,
                           shadow_ncc=float(shadow_ncc))
        if online_every < 1 or not 3 <= online_min_samples <= plate_samples:
            raise ConfigError("silhouette: need online_every >= 1 and 3 <= "
                              f"online_min_samples <= plate_samples, got {online_every}, "
                              f"{online_min_samples}")
        self.texture_sigmas = float(texture_sigmas)
        self.static_objects = bool(static_objects)
        self.still_columns = bool(still_columns)
        self.head_caps = bool(head_caps)
        self.floor_consistency = bool(floor_consistency)
        self.floor_transfer = bool(floor_transfer)
        self.floor_one_view = bool(floor_one_view)
        self.online_every = int(online_every)
        self.online_min_samples = int(online_min_samples)
        if kernels not in ("numba", "numpy"):
            raise ConfigError(f"silhouette.kernels must be numba or numpy, got {kernels!r}")
        self.kernels = kernels
        self._pool: ThreadPoolExecutor | None = None
        # views on this many threads (kernels=numba; the kernels hold no GIL): 1, since a
        # second thread gained nothing on the shared 2-core machine
        # (experiments/silhouette_kernels.py measures both)
        self._threads = 1
        self.active = "mog2"
        self.estimates = None  # the PlateEstimate per camera when estimated

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        method = self.method
        offline = info.frame is not None and info.num_frames > 0
        if method == "auto":
            method = ("plate" if info.background is not None
                      else "estimate" if offline else "mog2")
        self.estimates = None
        self._thresholds = [self.test] * len(rig)
        if method == "plate":
            if info.background is None:
                raise DataError(f"dataset {info.name} has no clean background plates; use "
                                "silhouette.method=estimate (or mog2 / knn / median), or "
                                "write plates with: mvmocap plate TAKE")
            bg = np.asarray(info.background)
            self._check(bg, "background plates")
            log.info("silhouette: using the dataset's background plates (%d cameras)",
                     len(rig))
        elif method == "estimate":
            if not offline:
                raise DataError(f"dataset {info.name} cannot be read ahead (a live source); "
                                "silhouette.method=estimate needs the whole take; use "
                                "method=auto or mog2")
            passes = self.hull_passes if len(rig) >= self.hull_min_views else 0
            ests, idx = estimate_plates(info.frame, info.num_frames, len(rig),
                                        self.plate_samples,
                                        work_size=self.plate_work_size,
                                        noise_sigmas=self.noise_sigmas, cams=list(rig),
                                        bounds=info.bounds, hull_passes=passes,
                                        **self._multiview(passes), **self.test)
            bg = np.stack([e.plate for e in ests])
            self._check(bg, "estimated plates")
            self._use_estimates(ests, set_plates=False)
            log.info("silhouette: %s; estimated them from %d frames spread over the take "
                     "(%d..%d of %d), noise %s grey levels",
                     "no background plates" if info.background is None
                     else "background plates ignored (method=estimate)",
                     len(idx), int(idx[0]), int(idx[-1]), info.num_frames,
                     "/".join(f"{e.noise:.1f}" for e in ests))
            method = "plate"
        elif method == "online":
            log.info("silhouette: plates estimated online from the frames seen so far "
                     "(a sample every %d frames, MOG2 until %d samples)",
                     self.online_every, self.online_min_samples)
        else:
            log.info("silhouette: no background plates; learning the background online "
                     "(%s)", method)
        if method == "plate":
            self.plate = np.stack([self._blur(p) for p in bg])
            self._tests = [PlateTest(p) for p in self.plate]
        # clean-up areas scale with the image; the capture volume's image per camera
        self._clean = []
        self._inside: list[np.ndarray | None] = []
        bounds = np.asarray(info.bounds, dtype=np.float64)
        use_volume = (self.volume_fraction > 0 and bounds.shape == (2, 3)
                      and bool(np.all(bounds[1] > bounds[0])))
        for cam in rig:
            px = cam.width * cam.height
            self._clean.append(dict(
                self.clean,
                min_area=max(self.clean["min_area"], int(self.area_fraction * px)),
                fill_holes_area=max(self.clean["fill_holes_area"],
                                    int(self.hole_fraction * px))))
            self._inside.append(box_view_mask(cam, bounds) if use_volume else None)
        self.active = method
        self.reset()

    def reset(self) -> None:
        self.frames_seen = 0
        self._models = None
        self._buffer: list[np.ndarray] = []
        if self.active in ("median", "online"):
            self.plate = None
        if self.active == "online":
            self._samples: list[np.ndarray] = []
            self._spacing = self.online_every
            self._job: threading.Thread | None = None
            self._ready: list | None = None
            self._thresholds = [self.test] * len(self.rig)
            self.estimates = None

    def _use_estimates(self, ests: list, set_plates: bool = True) -> None:
        """Plates and noise-raised thresholds from estimates (one per view)."""
        self.estimates = ests
        k = self.noise_sigmas
        self._thresholds = [dict(self.test,
                                 chroma_threshold=max(self.test["chroma_threshold"],
                                                      k * e.noise),
                                 brightness_threshold=max(
                                     self.test["brightness_threshold"], k * e.noise))
                            for e in ests]
        if set_plates:
            self.plate = np.stack([self._blur(e.plate) for e in ests])
            self._tests = [PlateTest(p) for p in self.plate]

    def _estimate_online(self, samples: np.ndarray) -> list:
        """Plate estimates from past samples [K,N,H,W,3] (``method=online``)."""
        n = samples.shape[1]
        passes = self.hull_passes if n >= self.hull_min_views else 0
        ests, _ = estimate_plates(lambda i: samples[i], len(samples), n, len(samples),
                                  work_size=self.plate_work_size,
                                  noise_sigmas=self.noise_sigmas, cams=list(self.rig),
                                  bounds=self.info.bounds, hull_passes=passes,
                                  **self._multiview(passes), **self.test)
        return ests

    def _multiview(self, passes: int) -> dict:
        """The estimate's keywords that rely on the hull refinement: with it (enough
        cameras), a guess over a textured background may lie further from the samples
        (``texture_sigmas``: a wrong choice in one view is corrected by the others),
        static objects are removed and guessed floor is filled from the other views;
        without it, none of these (the plates of fewer cameras stay as they were)."""
        on = passes > 0
        return dict(texture_sigmas=self.texture_sigmas if on else 0.0,
                    static_objects=self.static_objects and on,
                    columns=STILL_COLUMNS if self.still_columns else None,
                    caps=HEAD_CAPS if self.head_caps else None,
                    floor_consistency=self.floor_consistency,
                    floor=self.floor_transfer and on,
                    floor_one_view=self.floor_one_view)

    def _online_step(self, images: np.ndarray) -> None:
        """Sample the frame when due; start / collect the plate estimate."""
        if self._job is not None and not self._job.is_alive():
            self._job = None
        if self._ready is not None:  # a background estimate finished
            self._use_estimates(self._ready)
            self._ready = None
        if self.frames_seen % self._spacing:
            return
        self._samples.append(images.copy())
        if len(self._samples) > self.plate_samples:  # spread over the whole past
            self._samples = self._samples[::2]
            self._spacing *= 2
        if len(self._samples) < self.online_min_samples or self._job is not None:
            return
        samples = np.stack(self._samples)
        if self.info.frame is not None:  # offline: in the loop, reproducible
            self._use_estimates(self._estimate_online(samples))
            return

        def job() -> None:
            self._ready = self._estimate_online(samples)

        self._job = threading.Thread(target=job, name="plate-estimate", daemon=True)
        self._job.start()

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
        if self.active in ("mog2", "online"):
            return cv2.createBackgroundSubtractorMOG2(self.history, self.var_threshold, True)
        return cv2.createBackgroundSubtractorKNN(self.history, self.knn_dist2, True)

    def __call__(self, result: FrameResult) -> np.ndarray:
        images = np.asarray(result.frame.images)
        self._check(images, "images")
        blurred = [self._blur(img) for img in images]
        n = len(blurred)
        if self.active == "online":
            self._online_step(images)
        if self.active in ("mog2", "knn") or (self.active == "online" and self.plate is None):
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
            if self.kernels == "numba":
                self.frames_seen += 1
                return self._plate_views(blurred)
            raw = [test(img, **thr, normalise=self.normalise_gain, **self.shadow,
                        noise_sigmas=self.noise_sigmas)
                   for test, img, thr
                   in zip(self._tests, blurred, self._thresholds, strict=True)]
        self.frames_seen += 1
        return np.stack([self.cleanup(m, v) for v, m in enumerate(raw)])

    def _plate_view(self, view: int, image: np.ndarray) -> np.ndarray:
        """View ``view``'s final mask [H,W] bool against its plate (compiled kernels)."""
        raw = self._tests[view](image, **self._thresholds[view],
                                normalise=self.normalise_gain, **self.shadow,
                                noise_sigmas=self.noise_sigmas, kernels="numba")
        return self.cleanup(raw, view)

    def _plate_views(self, images: list[np.ndarray]) -> np.ndarray:
        """[N,H,W] bool: the plate test and clean-up of every view (on ``_threads``
        threads: the kernels and OpenCV release the GIL, so views can overlap)."""
        if len(images) < 2 or self._threads < 2:
            return np.stack([self._plate_view(v, img) for v, img in enumerate(images)])
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="silhouette")
        return np.stack(list(self._pool.map(self._plate_view, range(len(images)), images)))

    def cleanup(self, mask: np.ndarray, view: int) -> np.ndarray:
        """Clean-up of view ``view``'s raw mask [H,W] bool: morphology, holes, small
        regions, then regions that do not look into the capture volume."""
        inside = self._inside[view]
        if self.kernels == "numba":
            return clean_mask(mask, **self._clean[view], inside=inside,
                              min_fraction=self.volume_fraction, kernels="numba")
        m = clean_mask(mask, **self._clean[view])
        if inside is not None and m.any():
            m = keep_volume_regions(m, inside, self.volume_fraction)
        return m


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add(
        "silhouette",
        "background",
        BackgroundSubtraction,
        "background subtraction: clean or estimated plate (chroma-aware, shadow-free), "
        "MOG2/KNN or median; regions kept where they look into the capture volume",
    )
