"""Slower plain implementations that the tests and ``experiments/bench_blobs.py`` compare
the fast ones against."""

from __future__ import annotations

import cv2
import numpy as np

from framework.data import Blob2D, VoxelVolume
from plugins.blobs import kernels as K
from plugins.blobs.colour import ColourBlobStage, KindBlobs
from plugins.blobs.triangulation import Observations2D, dlt_rows, triangulate_rows


def detect_plain(stage: ColourBlobStage, images: np.ndarray, silhouettes: np.ndarray | None
                 ) -> list[list[Blob2D]]:
    """``stage.detect`` written plainly: per view, ``stage.classify``, mask, close (radius
    ``stage.morph_close``) and label the whole silhouette box (OpenCV's border rule at
    its edges) with OpenCV's statistics and the stage's area limits.

    Args:
        stage: a colour-blob stage (its ``classify(rgb) -> {kind: uint8 mask}``).
        images: [N,H,W,3] uint8 RGB.
        silhouettes: [N,H,W] bool, or None (the whole image).

    Returns:
        2D blobs per view: the blobs of ``stage.detect``, in the same order (centroids
        and colours to rounding).
    """
    r = stage.morph_close
    kernel = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
              if r > 0 else None)
    n, h, w = images.shape[:3]
    lo, hi = max(2.0, stage.min_area * h * w), stage.max_area * h * w
    out: list[list[Blob2D]] = []
    for v in range(n):
        if silhouettes is None:
            x, y, bw, bh = 0, 0, w, h
        else:
            x, y, bw, bh = cv2.boundingRect(silhouettes[v].view(np.uint8))
        blobs: list[Blob2D] = []
        if bw == 0 or bh == 0:
            out.append(blobs)
            continue
        rgb = np.ascontiguousarray(images[v, y:y + bh, x:x + bw])
        inside = (np.ones((bh, bw), np.uint8) if silhouettes is None
                  else silhouettes[v, y:y + bh, x:x + bw].view(np.uint8))
        for kind, mask in stage.classify(rgb).items():
            mask = cv2.bitwise_and(mask, mask, mask=inside)
            if kernel is not None:
                mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
            k, lab, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
            area = stats[:, cv2.CC_STAT_AREA]
            keep = [c for c in range(1, k) if lo <= area[c] <= hi]
            flat = lab.ravel()
            sums = np.stack([np.bincount(flat, rgb[..., c].ravel(), minlength=k)
                             for c in range(3)], 1)
            found = [Blob2D(view=v, kind=kind, center=cents[c] + (x, y),
                            area=float(area[c]), color=sums[c] / area[c],
                            bbox=(int(stats[c, 0]) + x, int(stats[c, 1]) + y,
                                  int(stats[c, 2]), int(stats[c, 3])))
                     for c in keep]
            blobs += sorted(found, key=lambda b: (b.bbox[1], b.bbox[0], b.center[1],
                                                  b.center[0]))
        out.append(blobs)
    return out


def triangulate_dlt(xn: np.ndarray, Rt: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation from normalised image coordinates.

    Args:
        xn: [k,2] undistorted normalised coordinates (x/z, y/z) in k >= 2 views.
        Rt: [k,3,4] world-to-camera matrices [R | t] of those views.

    Returns:
        [3] world point, metres.
    """
    return triangulate_rows(dlt_rows(xn, Rt).reshape(-1, 4))


def near_hull(points: np.ndarray, volume: VoxelVolume | None, dense: np.ndarray | None,
              margin: int) -> np.ndarray:
    """bool [Q]: points [Q,3] (m) lie in an occupied voxel or within ``margin`` voxels of
    one (the 27-neighbour test for margin 1; ``HullMask`` is its fast form). Without a
    volume every point passes."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if volume is None or dense is None:
        return np.ones(len(points), dtype=bool)
    r = np.arange(-margin, margin + 1)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.floor((points - volume.origin) / volume.voxel_size).astype(np.int64)
    nb = idx[:, None, :] + offsets[None]
    shape = np.asarray(volume.shape)
    inside = np.all((nb >= 0) & (nb < shape), axis=2)
    nb = np.clip(nb, 0, shape - 1)
    occ = dense[nb[..., 0], nb[..., 1], nb[..., 2]] & inside
    return occ.any(axis=1)


def kind_blobs_plain(found: list[tuple[int, np.ndarray]], kinds: tuple[str, ...]
                ) -> dict[str, KindBlobs]:
    """``KindBlobs`` per kind from ``kernels.detect_view``'s rows of each view in numpy
    (``kernels.sort_rows`` and ``colour._sorted_kind_blobs`` are the stage's): the
    arithmetic and the order (view, box top, box left, centroid y, x) of
    ``plugins.blobs.labelling.label_sparse``."""
    rows = np.concatenate([r for _, r in found] + [np.zeros((0, K.ROW), np.int64)])
    view = np.concatenate([np.full(len(r), v, dtype=np.int64) for v, r in found]
                          + [np.zeros(0, np.int64)])
    out: dict[str, KindBlobs] = {}
    for k, kind in enumerate(kinds):
        sel = rows[:, K.KIND] == k
        r, vw = rows[sel], view[sel]
        count = r[:, K.COUNT]
        cent = r[:, [K.SUM_X, K.SUM_Y]].astype(np.float64) / count[:, None]
        color = r[:, [K.SUM_R, K.SUM_G, K.SUM_B]].astype(np.float64) / count[:, None]
        box = r[:, [K.X0, K.Y0, K.X1, K.Y1]].copy()
        box[:, 2:] += 1 - box[:, :2]  # (x, y, w, h)
        order = np.lexsort((cent[:, 0], cent[:, 1], box[:, 0], box[:, 1], vw))
        out[kind] = KindBlobs(Observations2D(kind, cent[order], vw[order],
                                             count[order].astype(np.float64), color[order]),
                              box[order])
    return out
