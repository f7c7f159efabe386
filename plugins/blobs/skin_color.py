"""Skin- and shoe-colour blobs by fixed colour thresholds, fused to 3D (the paper's cue).

Per view, inside the bounding box of the silhouette: convert to HSV (OpenCV ranges
H 0..180, S 0..255, V 0..255) or YCrCb, threshold each colour class with
``cv2.inRange(lower, upper)`` (in HSV a hue range with ``lower[0] > upper[0]`` wraps
around red), keep the pixels inside the silhouette, close small gaps, and turn the
connected components into ``Blob2D`` (kind "skin" = face and hands, "shoe" = feet).
Labelling, triangulation to 3D, parts and person identities: ``plugins.blobs.colour``.

Default thresholds come from the synthetic studio palette
(``plugins.dataset.studio_render``): SKIN_RGB (220, 170, 130) is H 13, S 104, V 220 and
keeps hue and saturation under Lambertian shading down to V 110; SHOE_RGB (40, 170, 60)
is H 64, S 195. The clothing (blues, purple, greys: H >= 100 or S < 45) and the grey
background (S < 40) fall outside both ranges.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import cv2
import numpy as np

from framework.errors import ConfigError
from framework.registry import hookimpl
from plugins.blobs.colour import ColourBlobStage

SPACES = {"hsv": cv2.COLOR_RGB2HSV, "ycrcb": cv2.COLOR_RGB2YCrCb}


def _bounds(name: str, lower: Sequence[float], upper: Sequence[float]
            ) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(lower, dtype=np.float64).ravel()
    hi = np.asarray(upper, dtype=np.float64).ravel()
    if lo.size != 3 or hi.size != 3:
        raise ConfigError(f"blobs.{name}_lower/{name}_upper need 3 values each, got "
                          f"{list(lo)} / {list(hi)}")
    if np.any(lo[1:] > hi[1:]):
        raise ConfigError(f"blobs.{name}_lower must be <= {name}_upper in channels 2 and 3")
    return lo, hi


class SkinColorBlobs(ColourBlobStage):
    """Colour-threshold blob detector + multi-view fusion + identity tracking.

    Args:
        color_space: "hsv" or "ycrcb" (the space of the thresholds).
        skin_lower, skin_upper: [3] inclusive bounds of skin pixels in ``color_space``.
        shoe_lower, shoe_upper: [3] inclusive bounds of shoe pixels.
        threads, kernels, min_area, max_area, morph_close: detection (``kernels="numba"``:
            the compiled per-view detector over a table of every RGB colour's classes,
            ``plugins.blobs.kernels.detect_view``); fusion: triangulation
            (``plugins.blobs.triangulation.FusionConfig``); identity: tracking
            (``plugins.blobs.identity.IdentityConfig``); see
            ``plugins.blobs.colour.ColourBlobStage``.
    """

    def __init__(
        self,
        color_space: Literal["hsv", "ycrcb"] = "hsv",
        skin_lower: tuple[float, float, float] = (5, 60, 50),
        skin_upper: tuple[float, float, float] = (22, 165, 255),
        shoe_lower: tuple[float, float, float] = (50, 110, 40),
        shoe_upper: tuple[float, float, float] = (80, 255, 255),
        **common: Any,
    ) -> None:
        # detection, fusion and identity parameters: ColourBlobStage (plugins/blobs/colour.py)
        super().__init__(**common)
        if color_space not in SPACES:
            raise ConfigError(f"blobs.color_space must be one of {sorted(SPACES)}, "
                              f"got {color_space!r}")
        self.color_space = color_space
        self.ranges = {"skin": _bounds("skin", skin_lower, skin_upper),
                       "shoe": _bounds("shoe", shoe_lower, shoe_upper)}

    per_pixel_classes = True  # thresholds on each pixel's colour: a colour table holds them

    def colour_key(self) -> tuple:
        return ("skin_color", self.color_space,
                *(tuple(b.tolist()) for lo_hi in self.ranges.values() for b in lo_hi))

    def _in_range(self, img: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        if self.color_space == "hsv" and lo[0] > hi[0]:  # hue interval wraps past 180
            a = cv2.inRange(img, lo, np.array([180.0, hi[1], hi[2]]))
            b = cv2.inRange(img, np.array([0.0, lo[1], lo[2]]), hi)
            return cv2.bitwise_or(a, b)
        return cv2.inRange(img, lo, hi)

    def classify(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """{kind: [h,w] uint8 mask} of an RGB crop [h,w,3] uint8."""
        # OpenCV reads the strided crop directly (rows need not be contiguous): no copy
        img = cv2.cvtColor(rgb, SPACES[self.color_space])
        return {k: self._in_range(img, lo, hi) for k, (lo, hi) in self.ranges.items()}


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("blobs", "skin_color", SkinColorBlobs,
                 "skin/shoe colour thresholds (HSV or YCrCb) + multi-view 3D fusion + ids")
