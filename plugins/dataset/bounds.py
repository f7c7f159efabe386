"""The capture volume a camera rig sees as a whole: where a standing person is in every view.

The ``folder`` dataset uses it when no bounds are given (``dataset.bounds=auto``), and
``mvmocap show-rig`` draws it.
"""

from __future__ import annotations

import numpy as np

from framework.errors import DataError
from framework.geometry import CameraRig, image_border

__all__ = ["auto_bounds"]


def _plane_extent(rig: CameraRig, z: float) -> np.ndarray | None:
    """[2,2] xy bounding box (min, max) of where the image borders' rays meet plane z."""
    pts = []
    for cam in rig:
        w, h = cam.width, cam.height
        border = np.concatenate([image_border(w, h, 9), [[(w - 1) / 2, (h - 1) / 2]]])
        o, d = cam.ray(border)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (z - o[2]) / d[:, 2]
        ok = np.isfinite(lam) & (lam > 0)
        pts.append(o[:2] + lam[ok, None] * d[ok, :2])
    allp = np.concatenate(pts) if pts else np.zeros((0, 2))
    if not len(allp):
        return None
    # rays nearly parallel to the plane land very far: clip to a generous radius
    c = rig.centers[:, :2].mean(0)
    reach = 10 * max(1.0, float(np.linalg.norm(rig.centers[:, :2] - c, axis=1).max()),
                     float(np.abs(rig.centers[:, 2] - z).max()))
    allp = np.clip(allp, c - reach, c + reach)
    return np.stack([allp.min(0), allp.max(0)])


def auto_bounds(rig: CameraRig, floor_z: float = 0.0, height: float = 2.2,
                margin: float = 0.1, min_views: int | None = None,
                samples: int = 100) -> np.ndarray:
    """Capture volume [2,3] (min corner, max corner), metres, from the cameras' common view.

    Samples the floor (``floor_z``) and a plane at ``floor_z + height`` on a ``samples`` x
    ``samples`` grid (refined once around what was found) and counts, per grid column
    (x, y), the cameras that see the point. The xy extent is the bounding box of the columns
    whose floor *and* top points are both seen by at least ``min_views`` cameras (default:
    all of them; ``len(rig) - 1`` gives a more generous volume) - where a standing person
    is fully visible. When no column qualifies (cameras too low or too narrow to see a whole
    person), the floor points alone decide, then either plane. The box is grown by
    ``margin`` (metres) in x and y; z runs from ``floor_z`` to ``floor_z + height``.
    A starting point: users override ``dataset.bounds`` in config.

    Returns:
        [2,3] float64 ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``, metres.
    """
    n = len(rig)
    if n == 0:
        raise DataError("auto_bounds: the rig has no cameras")
    need = int(min_views) if min_views is not None else n
    need = max(1, min(need, n))
    zs = (float(floor_z), float(floor_z + height))

    boxes = [b for b in (_plane_extent(rig, z) for z in zs) if b is not None]
    if not boxes:
        raise DataError("auto_bounds: no camera sees the floor; give dataset.bounds")
    box = np.stack([np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0)])

    kept = None
    for _ in range(2):  # coarse pass over every camera's footprint, then a fine one
        gx = np.linspace(box[0, 0], box[1, 0], samples)
        gy = np.linspace(box[0, 1], box[1, 1], samples)
        xy = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
        seen = []
        for z in zs:
            pts = np.concatenate([xy, np.full((len(xy), 1), z)], 1)
            count = np.zeros(len(xy), dtype=np.int32)
            for cam in rig:
                count += cam.visible(pts)
            seen.append(count >= need)
        floor, top = seen
        for ok in (floor & top, floor, floor | top):  # whole person, feet, anything
            if ok.any():
                break
        if not ok.any():
            break
        kept = xy[ok]
        cell = (box[1] - box[0]) / (samples - 1)
        box = np.stack([kept.min(0) - cell, kept.max(0) + cell])
    if kept is None:
        raise DataError(f"auto_bounds: no point of the floor or of z={zs[1]:g} m is seen by "
                        f"{need} of {n} cameras; give dataset.bounds explicitly")
    lo = np.append(kept.min(0) - margin, floor_z)
    hi = np.append(kept.max(0) + margin, floor_z + height)
    return np.stack([lo, hi])
