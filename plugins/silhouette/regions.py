"""Silhouette regions that can be a person (helper module, no plugin).

A foreground region is kept when enough of its pixels look into the capture volume:
their rays (through the lens model) pass through the axis-aligned box ``bounds``. A
person inside the volume projects entirely into the box's image; a distractor standing
beside the volume (a second person outside the platform, a moving chair) mostly does
not. A distractor *behind* the volume as seen from one camera does project into the box
there; the visual hull removes it, since its rays miss each other in the other views.
"""

from __future__ import annotations

import cv2
import numpy as np

from framework.geometry import Camera

__all__ = ["box_view_mask", "keep_volume_regions", "ray_box_hits"]


def ray_box_hits(origin: np.ndarray, dirs: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """bool [M]: rays origin [3] + t dirs [M,3] (t >= 0) meet the box bounds [2,3] (slab
    test; metres)."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t1 = (lo - origin) * inv
        t2 = (hi - origin) * inv
    # a direction component of 0 inside the slab gives -inf/+inf; outside it nan -> miss
    tmin = np.nanmax(np.where(np.isnan(t1), np.inf, np.minimum(t1, t2)), axis=1)
    tmax = np.nanmin(np.where(np.isnan(t2), -np.inf, np.maximum(t1, t2)), axis=1)
    return tmax >= np.maximum(tmin, 0.0)


def box_view_mask(cam: Camera, bounds: np.ndarray, step: int = 4) -> np.ndarray:
    """[H,W] bool: the pixels of camera ``cam`` whose rays pass through the box bounds
    [2,3] (computed on a grid every ``step`` pixels, then resized: the box's image is a
    convex-ish region, so the grid loses at most ``step`` pixels at its edge)."""
    u = np.arange(0, cam.width, step, dtype=np.float64)
    v = np.arange(0, cam.height, step, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    origin, dirs = cam.ray(np.stack([uu.ravel(), vv.ravel()], axis=1))
    hit = ray_box_hits(origin, dirs, bounds).reshape(len(v), len(u)).astype(np.uint8)
    return cv2.resize(hit, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST) > 0


def keep_volume_regions(mask: np.ndarray, inside: np.ndarray, min_fraction: float,
                        min_area: int = 0) -> np.ndarray:
    """Keep the 8-connected regions of mask [H,W] bool with at least ``min_area`` pixels
    of which at least ``min_fraction`` lie in ``inside`` [H,W] bool (the box's image)."""
    m = mask.astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return mask.astype(bool)
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    hits = np.bincount(lab[inside], minlength=n).astype(np.float64)
    keep = (hits >= min_fraction * area) & (area >= min_area)
    keep[0] = False
    return keep[lab]
