"""2D labelling of per-kind colour masks into blobs: centroids, areas, mean colours, boxes.

``label_sparse`` runs the closing and the connected components of a per-kind mask (one
kind, e.g. skin, of all the views on one canvas) on the mask's non-empty rows and columns
only, with area limits, and gives what a closing and labelling of the whole mask would;
``column_parts`` cuts a silhouette box at wide bands of empty columns (two people apart)
so that such a canvas holds less background.
"""

from __future__ import annotations

import cv2
import numpy as np


def _near_rows(ind: np.ndarray, r: int) -> np.ndarray:
    """Indices of the entries of a 1D indicator ``ind`` within ``r`` >= 1 of a non-zero
    one."""
    return np.flatnonzero(np.convolve(ind > 0, np.ones(2 * r + 1), mode="same") > 0.5)


def label_sparse(
    mask: np.ndarray,
    images: np.ndarray,
    kernel: np.ndarray | None,
    radius: int,
    min_area: float,
    max_area: float,
    offset: np.ndarray | None = None,
    regions: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closing and 8-connected components of a sparse mask, on its non-empty part only.

    The rows and columns further than ``2 * radius + 1`` (1 without closing) from every
    mask pixel are dropped before the closing and the labelling: a closed pixel lies
    within ``radius`` of a mask pixel and its closing sees only pixels within
    ``2 * radius``, and every dropped run keeps an empty line on each side, so the result
    is the closing and labelling of the whole mask, and a component never spans a
    dropped row or column (its offset is one shift).

    Args:
        mask: [H,W] uint8 (non-zero = colour class).
        images: the RGB pixels under the mask, for the mean colours: [H,W,3] uint8
            aligned with the mask, or, with ``offset``, [N,H',W',3] uint8 of which mask
            pixel (r, c) shows ``images[view, r + dy, c + dx]`` (``offset`` of column c).
        kernel: structuring element of the closing (None = no closing).
        radius: the kernel's radius, pixels.
        min_area, max_area: area limits, pixels.
        offset: [W,3] int (dx, dy, view) per mask column (a canvas of several views side
            by side); the centroids and boxes are returned in the coordinates of those
            images.
        regions: [B,4] int (x, y, w, h), disjoint boxes of the mask that are images of
            their own: outside them the closing works as OpenCV's does beyond an image's
            border (the dilation ignores those pixels, the erosion takes them as set) and
            the result there is empty. None = the mask is one image.

    Returns:
        centroids [K,2] (x, y), areas [K], mean colours [K,3], boxes [K,4] int
        (x, y, w, h), and the view of each blob [K] (0 without ``offset``). Centroids
        and colours are exact sums of integers divided once, and the order is by view,
        box top, box left, centroid y, x: neither depends on how the mask was cut.
    """
    empty = (np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4), np.int64),
             np.zeros(0, np.int64))
    # the closing of a pixel sees 2r around it; one more empty line keeps apart the
    # components on the two sides of a dropped run
    reach = 2 * radius + 1 if kernel is not None else 1
    pix = cv2.findNonZero(mask)
    if pix is None:
        return empty
    # [P,1,2] or [P,2] depending on the OpenCV version; contiguous x and y rows: index
    # arrays with a stride are slow
    xs, ys = pix.reshape(-1, 2).T.copy()
    # the kept rows and columns, and the mask on them, from the (few) mask pixels
    ri = _near_rows(np.bincount(ys, minlength=mask.shape[0]), reach)
    ci = _near_rows(np.bincount(xs, minlength=mask.shape[1]), reach)
    rpos = np.zeros(mask.shape[0], dtype=np.intp)
    cpos = np.zeros(mask.shape[1], dtype=np.intp)
    rpos[ri] = np.arange(len(ri))
    cpos[ci] = np.arange(len(ci))
    width = len(ci)
    sub = np.zeros(len(ri) * width, dtype=np.uint8)
    sub[rpos[ys] * width + cpos[xs]] = 255
    sub = sub.reshape(len(ri), width)
    if kernel is not None and regions is None:
        sub = cv2.morphologyEx(sub, cv2.MORPH_CLOSE, kernel)
    elif kernel is not None:
        outside = np.full(sub.shape, 255, dtype=np.uint8)  # 255 outside every region
        r0, r1 = np.searchsorted(ri, [regions[:, 1], regions[:, 1] + regions[:, 3]])
        c0, c1 = np.searchsorted(ci, [regions[:, 0], regions[:, 0] + regions[:, 2]])
        for a, b, c, d in zip(r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist(), strict=True):
            outside[a:b, c:d] = 0
        sub = cv2.subtract(cv2.erode(cv2.bitwise_or(cv2.dilate(sub, kernel), outside),
                                     kernel), outside)
    if kernel is not None:  # closing only adds pixels
        xs, ys = cv2.findNonZero(sub).reshape(-1, 2).T.copy()
    else:
        xs, ys = cpos[xs], rpos[ys]
    # labels only: the statistics come from the (few) pixels, faster than OpenCV's;
    # 32-bit labels: OpenCV writes them ~20 % faster than 16-bit ones
    n, labels = cv2.connectedComponents(sub, connectivity=8, ltype=cv2.CV_32S)
    lab = np.take(labels.ravel(), ys * width + xs)
    area = np.bincount(lab, minlength=n)  # [n]; 0 for the background (never in pix)
    keep = np.nonzero((area >= max(min_area, 1)) & (area <= max_area))[0]
    if keep.size == 0:
        return empty
    # boxes: pixels grouped by label (a stable radix sort keeps the raster order within
    # a label, so a group starts on its top row and ends on its bottom row)
    order = np.argsort(lab, kind="stable")
    start = np.concatenate([[0], np.cumsum(area[1:-1])])  # groups of labels 1..n-1
    gx, gy = xs[order], ys[order]
    box = np.stack([np.minimum.reduceat(gx, start), gy[start],
                    np.maximum.reduceat(gx, start), gy[start + area[1:] - 1]], 1)
    box = box[keep - 1].astype(np.int64)
    box[:, 2:] += 1 - box[:, :2]  # (x, y, w, h)
    lab = lab.astype(np.intp)
    # centroid and mean colour of every component from its pixels only
    row, col = ri[ys], ci[xs]  # mask coordinates
    if images.ndim == 3:
        flat = row * images.shape[1] + col
    else:
        off = offset[col]
        h, w = images.shape[1:3]
        flat = (off[:, 2] * h + row + off[:, 1]) * w + col + off[:, 0]
    px = np.take(images.reshape(-1, 3), flat, axis=0)
    count = area[keep]
    box[:, 0] = ci[box[:, 0]]  # back to mask coordinates: one shift per component
    box[:, 1] = ri[box[:, 1]]
    sums = np.stack([np.bincount(lab, col, minlength=n),
                     np.bincount(lab, row, minlength=n)], 1)[keep]
    view = np.zeros(len(keep), dtype=np.int64)
    if offset is not None:
        shift = offset[box[:, 0]]
        view = shift[:, 2]
        box[:, :2] += shift[:, :2]
        sums += count[:, None] * shift[:, :2]  # exact: integers
    cent = sums / count[:, None]
    colors = np.stack([np.bincount(lab, px[:, c], minlength=n) for c in range(3)], 1)
    colors = colors[keep] / count[:, None]
    order = np.lexsort((cent[:, 0], cent[:, 1], box[:, 0], box[:, 1], view))
    return (cent[order], count[order].astype(np.float64), colors[order], box[order],
            view[order])


def column_parts(occupied: np.ndarray, margin: int) -> list[tuple[int, int]]:
    """Column ranges [a, b) that cover every occupied column of a box, cut inside the runs
    of at least ``2 * margin + 1`` empty columns so that each part keeps ``margin`` empty
    columns on a cut side: a closing of radius r and ``margin >= 2r + 1`` then sees,
    near the pixels of a part, what it saw in the whole box."""
    return column_parts_many([occupied], margin)[0]


def column_parts_many(occupied: list[np.ndarray], margin: int) -> list[list[tuple[int, int]]]:
    """``column_parts`` of several boxes (bool [w_i] each) in one pass over all of them."""
    lens = np.array([len(o) for o in occupied], dtype=np.int64)
    # the boxes one after the other, each after one occupied separator column: an empty
    # run never spans two boxes
    first = np.cumsum(lens + 1) - lens  # where each box starts
    cat = np.ones(int(first[-1] + lens[-1]) + 1 if len(lens) else 1, dtype=np.int8)
    for o, a in zip(occupied, first.tolist(), strict=True):
        cat[a:a + len(o)] = o
    edge = np.diff(np.concatenate([[1], cat, [1]]) == 0).nonzero()[0]  # run starts, ends
    s, e = edge[0::2], edge[1::2]
    box = np.searchsorted(first, s, side="right") - 1
    # runs at a box's edge are never cut (nothing lies beyond them)
    cut = (e - s >= 2 * margin + 1) & (s > first[box]) & (e < first[box] + lens[box])
    parts: list[list[tuple[int, int]]] = [[] for _ in occupied]
    start = [0] * len(occupied)
    for b, a, z in zip(box[cut].tolist(), (s[cut] - first[box[cut]]).tolist(),
                       (e[cut] - first[box[cut]]).tolist(), strict=True):
        parts[b].append((start[b], a + margin))
        start[b] = z - margin
    for b, n in enumerate(lens.tolist()):
        parts[b].append((start[b], n))
    return parts
