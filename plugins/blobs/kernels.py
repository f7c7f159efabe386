"""Compiled (numba) kernels of the colour-blob stage: per-view detection and the fusion's
candidate scoring.

``detect_view`` is the whole 2D detection of one view in one pass over its silhouette
box: colour classes from a look-up table over every RGB value (``colour_table``, built
once from the plugin's own ``classify``, so the classes are bit for bit OpenCV's), the
closing of each class mask with OpenCV's border rule at the box's edges, 8-connected
components by flood fill, and the integer statistics of each component. It is what
``plugins.blobs.reference.detect_plain`` does per view, and ``ColourBlobStage.detect``'s
numpy path does on one canvas; the tests compare them (``tests/test_blob_kernels.py``).
The kernels release the GIL (``nogil``), so views can be detected on several threads.
"""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np

from plugins.blobs.triangulation import FAR  # the padding coordinate of a missing blob
from plugins.pose.kernels import pairwise_sum as pairwise_range

# columns of the per-component rows ``detect_view`` returns (all integers)
KIND, COUNT, SUM_X, SUM_Y, X0, Y0, X1, Y1, SUM_R, SUM_G, SUM_B = range(11)
ROW = 11


def colour_table(classify: Callable[[np.ndarray], dict[str, np.ndarray]]
                 ) -> tuple[tuple[str, ...], np.ndarray]:
    """The class bits of every RGB colour under a per-pixel ``classify``.

    Returns the kinds in ``classify``'s order and a [2^24] uint8 table indexed by
    ``(r << 16) | (g << 8) | b`` whose bit i is set when kind i holds the colour.
    ``classify`` must decide each pixel by its own colour only (thresholds, per-colour
    tables): it is called once on an image holding every colour.
    """
    v = np.arange(1 << 24, dtype=np.uint32)
    rgb = np.empty((4096, 4096, 3), dtype=np.uint8)
    rgb[..., 0] = (v >> 16).reshape(4096, 4096)
    rgb[..., 1] = ((v >> 8) & 255).reshape(4096, 4096)
    rgb[..., 2] = (v & 255).reshape(4096, 4096)
    masks = classify(rgb)
    table = np.zeros(1 << 24, dtype=np.uint8)
    for bit, m in enumerate(masks.values()):
        table |= (m.reshape(-1) > 0).astype(np.uint8) << bit
    return tuple(masks), table


MIXED = 255
"""``coarse_table`` entry of a cell whose colours are not all of one class set."""


def coarse_table(table: np.ndarray) -> np.ndarray:
    """[2^15] uint8 the class bits of each 8x8x8 cell of RGB colours (index
    ``(r >> 3) << 10 | (g >> 3) << 5 | b >> 3``) where all its colours share them, else
    ``MIXED``: 32 KB that stay in cache, so the 16 MB fine table is read only near class
    boundaries (the same classes, fewer cache misses)."""
    cells = table.reshape(32, 8, 32, 8, 32, 8)
    lo = cells.min(axis=(1, 3, 5))
    hi = cells.max(axis=(1, 3, 5))
    return np.where(lo == hi, lo, MIXED).astype(np.uint8).reshape(-1)


def kernel_offsets(kernel: np.ndarray | None) -> np.ndarray:
    """[K,2] int64 (dy, dx) of the set cells of a structuring element relative to its
    centre (OpenCV's default anchor); [(0, 0)] without a closing."""
    if kernel is None:
        return np.zeros((1, 2), dtype=np.int64)
    dy, dx = np.nonzero(kernel)
    return np.stack([dy - kernel.shape[0] // 2, dx - kernel.shape[1] // 2], 1).astype(np.int64)


class Scratch:
    """Per-thread work buffers of ``detect_view`` for images of H x W pixels and a
    closing of radius r (kept clear between calls: the kernel resets what it touched)."""

    def __init__(self, h: int, w: int, kinds: int, radius: int = 1) -> None:
        self.shape = (h, w)
        size = (h + 2 * max(radius, 1)) * (w + 2 * max(radius, 1))
        self.mark = np.zeros(size, dtype=np.uint8)  # dilated mask (+ the margin)
        self.label = np.zeros(size, dtype=np.int32)  # 0 / -1 closed / component id
        self.lists = np.empty((kinds + 4, size), dtype=np.int32)  # pixel lists, stack


@numba.njit(cache=True, nogil=True)
def _low_byte(word: np.uint64) -> int:
    """Index of the lowest non-zero byte of a non-zero word (little endian)."""
    for i in range(8):
        if (word >> np.uint64(8 * i)) & np.uint64(255):
            return i
    return 8


@numba.njit(cache=True, nogil=True)
def _high_byte(word: np.uint64) -> int:
    """Index of the highest non-zero byte of a non-zero word (little endian)."""
    for i in range(7, -1, -1):
        if (word >> np.uint64(8 * i)) & np.uint64(255):
            return i
    return -1


@numba.njit(cache=True, nogil=True)
def _fill_margin(mark: np.ndarray, bh: int, m: int, stride: int, value: int) -> None:
    """Set the ``m``-cell margin of a box of ``bh`` rows (flat, row stride ``stride``)
    in ``mark`` to ``value``."""
    for y in range(bh + 2 * m):
        row = y * stride
        if y < m or y >= bh + m:
            for x in range(stride):
                mark[row + x] = value
        else:
            for x in range(m):
                mark[row + x] = value
                mark[row + stride - 1 - x] = value


@numba.njit(cache=True, nogil=True)
def silhouette_box(sil: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) bounding box of the set pixels of sil [H,W] uint8, C-contiguous
    (``cv2.boundingRect``); (0, 0, 0, 0) when none is set. Reads 8 pixels per word."""
    h, w = sil.shape
    nw = w // 8  # whole words per row; the last w % 8 pixels byte by byte
    words = sil.reshape(h * w)[: h * w - (h * w) % 8].view(np.uint64) if w % 8 == 0 \
        else np.zeros(0, dtype=np.uint64)
    acc = np.zeros(max(nw, 1), dtype=np.uint64)
    tail = np.zeros(8, dtype=np.uint8)
    y0, y1 = -1, -1
    for y in range(h):
        hit = False
        if w % 8 == 0:
            base = y * nw
            for i in range(nw):
                v = words[base + i]
                if v:
                    acc[i] |= v
                    hit = True
        else:
            for x in range(w):
                if sil[y, x]:
                    tail[0] = 1
                    hit = True
                    acc[0] |= np.uint64(1)
                    break
        if hit:
            if y0 < 0:
                y0 = y
            y1 = y
    if y0 < 0:
        return 0, 0, 0, 0
    if w % 8 == 0:
        x0, x1 = w, -1
        for i in range(nw):
            if acc[i]:
                x0 = 8 * i + _low_byte(acc[i])
                break
        for i in range(nw - 1, -1, -1):
            if acc[i]:
                x1 = 8 * i + _high_byte(acc[i])
                break
        return x0, y0, x1 - x0 + 1, y1 - y0 + 1
    x0, x1 = w, -1
    for y in range(y0, y1 + 1):
        for x in range(x0):  # leftmost set pixel left of the best so far
            if sil[y, x]:
                x0 = x
                break
        for x in range(w - 1, x1, -1):
            if sil[y, x]:
                x1 = x
                break
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1


@numba.njit(cache=True, nogil=True)
def _classify_pixels(image: np.ndarray, sil: np.ndarray, use_sil: bool, bx: int, by: int,
                     bw: int, bh: int, m: int, stride: int, table: np.ndarray,
                     coarse: np.ndarray, kinds: int, lists: np.ndarray, counts: np.ndarray
                     ) -> None:
    """``detect_view``'s class pixels per kind (local flat indices, raster order) into
    ``lists[k, :counts[k]]``, pixel by pixel (any width; without a silhouette the whole
    box)."""
    for y in range(by, by + bh):
        base = (y - by + m) * stride + m - bx
        for x in range(bx, bx + bw):
            if use_sil and not sil[y, x]:
                continue
            r = np.int64(image[y, x, 0])
            g = np.int64(image[y, x, 1])
            b = np.int64(image[y, x, 2])
            code = coarse[((r >> 3) << 10) | ((g >> 3) << 5) | (b >> 3)]
            if code == MIXED:
                code = table[(r << 16) | (g << 8) | b]
            if code != 0:
                for k in range(kinds):
                    if code & (1 << k):
                        lists[k, counts[k]] = base + x
                        counts[k] += 1


@numba.njit(cache=True, nogil=True)
def _classify_words(img: np.ndarray, words: np.ndarray, w: int, bx: int, by: int, bw: int,
                    bh: int, m: int, stride: int, table: np.ndarray, coarse: np.ndarray,
                    kinds: int, lists: np.ndarray, counts: np.ndarray) -> None:
    """``_classify_pixels`` of a silhouette whose rows are whole 64-bit words (w % 8 ==
    0; ``img`` the flat RGB image, ``words`` the flat silhouette as words): the box's
    words are read 8 pixels at a time and only the set bytes' pixels classified (every
    set pixel lies in the box, the silhouette's bounding box: no test of x against it),
    in the same raster order."""
    nw = w // 8
    w0, w1 = bx // 8, (bx + bw + 7) // 8
    for y in range(by, by + bh):
        base = (y - by + m) * stride + m - bx
        row = y * nw
        for i in range(w0, w1):
            word = words[row + i]
            if word == 0:
                continue
            for j in range(8):
                if ((word >> np.uint64(8 * j)) & np.uint64(255)) == 0:
                    continue
                x = 8 * i + j
                p = 3 * (y * w + x)
                r = np.int64(img[p])
                g = np.int64(img[p + 1])
                b = np.int64(img[p + 2])
                code = coarse[((r >> 3) << 10) | ((g >> 3) << 5) | (b >> 3)]
                if code == MIXED:
                    code = table[(r << 16) | (g << 8) | b]
                if code != 0:
                    for k in range(kinds):
                        if code & (1 << k):
                            lists[k, counts[k]] = base + x
                            counts[k] += 1


@numba.njit(cache=True, nogil=True)
def detect_view(image: np.ndarray, sil: np.ndarray, use_sil: bool, table: np.ndarray,
                coarse: np.ndarray, kinds: int, offs: np.ndarray, closing: bool,
                min_area: float, max_area: float, mark: np.ndarray, label: np.ndarray,
                lists: np.ndarray) -> tuple[np.ndarray, bool]:
    """The 2D blobs of one view: [K, ROW] int64 rows (kind index, pixel count, sums of x
    and y, box x0, y0, x1, y1 inclusive, sums of R, G, B), image coordinates, in the
    order found (the caller sorts).

    Args:
        image: [H,W,3] uint8 RGB, C-contiguous.
        sil: [H,W] uint8 silhouette, C-contiguous (read only when ``use_sil``; else the
            whole image is the box).
        table: [2^24] uint8 class bits per colour (``colour_table``); coarse: its
            ``coarse_table``.
        kinds: number of class bits.
        offs: [K,2] int64 (dy, dx) of the closing's structuring element (its centre
            included); ``closing`` False: no closing.
        min_area, max_area: area limits, pixels.
        mark, label, lists: ``Scratch`` buffers (left clear on return).

    Returns the rows and whether the silhouette box is non-empty.

    The work is on the box with a margin of ``m`` cells (the element's reach) in flat
    indices of stride ``bw + 2m``: the margin's ``mark`` is set, so the dilation never
    adds it and the erosion reads it as set (OpenCV's border rule for erosion; the
    dilation ignores what lies beyond the border), and its ``label`` is 0, so the flood
    fill never enters it: no bounds tests in the inner loops.
    """
    h, w = image.shape[0], image.shape[1]
    if use_sil:
        bx, by, bw, bh = silhouette_box(sil)
    else:
        bx, by, bw, bh = 0, 0, w, h
    out = np.empty((64, ROW), dtype=np.int64)
    n_out = 0
    if bw == 0 or bh == 0:
        return out[:0], False
    m = 1
    for o in range(offs.shape[0]):
        m = max(m, abs(offs[o, 0]), abs(offs[o, 1]))
    stride = bw + 2 * m
    size = (bh + 2 * m) * stride
    if size > mark.shape[0]:
        mark = np.zeros(size, dtype=np.uint8)
        label = np.zeros(size, dtype=np.int32)
        lists = np.empty((kinds + 4, size), dtype=np.int32)
    nk = offs.shape[0]
    flat = np.empty(nk, dtype=np.int64)
    for o in range(nk):
        flat[o] = offs[o, 0] * stride + offs[o, 1]
    _fill_margin(mark, bh, m, stride, 1)  # the margin is "set" for the closing
    # class pixels per kind, in raster order (local flat indices)
    counts = np.zeros(kinds, dtype=np.int64)
    if use_sil and w % 8 == 0:
        _classify_words(image.reshape(h * w * 3), sil.reshape(h * w).view(np.uint64), w,
                        bx, by, bw, bh, m, stride, table, coarse, kinds, lists, counts)
    else:
        _classify_pixels(image, sil, use_sil, bx, by, bw, bh, m, stride, table, coarse,
                         kinds, lists, counts)
    dil = lists[kinds]  # dilated pixels
    sy_ = lists[kinds + 1]  # flood-fill stack: flat index, y, x
    sty = lists[kinds + 2]
    stx = lists[kinds + 3]
    for k in range(kinds):
        n = counts[k]
        if n == 0:
            continue
        src = lists[k]
        # dilation: every cell of the box within the element of a class pixel
        nd = 0
        for i in range(n):
            p = src[i]
            for o in range(nk):
                q = p - flat[o]
                if mark[q] == 0:
                    mark[q] = 1
                    dil[nd] = q
                    nd += 1
        # erosion: a dilated cell stays when its whole element is set
        for i in range(nd):
            q = dil[i]
            keep = True
            if closing:
                for o in range(nk):
                    if mark[q + flat[o]] == 0:
                        keep = False
                        break
            if keep:
                label[q] = -1
        # 8-connected components of the closed cells (flood fill) and their sums
        nc = 0
        for i in range(nd):
            q = dil[i]
            if label[q] != -1:
                continue
            nc += 1
            label[q] = nc
            sy_[0] = q
            sty[0] = q // stride - m + by
            stx[0] = q % stride - m + bx
            top = 1
            cnt = 0
            sx = sy = sr = sg = sb = 0
            x0, y0, x1, y1 = w, h, -1, -1
            while top > 0:
                top -= 1
                p = sy_[top]
                py = sty[top]
                px = stx[top]
                cnt += 1
                sx += px
                sy += py
                sr += image[py, px, 0]
                sg += image[py, px, 1]
                sb += image[py, px, 2]
                x0 = min(x0, px)
                x1 = max(x1, px)
                y0 = min(y0, py)
                y1 = max(y1, py)
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        r2 = p + dy * stride + dx
                        if label[r2] == -1:
                            label[r2] = nc
                            sy_[top] = r2
                            sty[top] = py + dy
                            stx[top] = px + dx
                            top += 1
            if cnt >= max(min_area, 1.0) and cnt <= max_area:
                if n_out == out.shape[0]:
                    grown = np.empty((2 * n_out, ROW), dtype=np.int64)
                    grown[:n_out] = out
                    out = grown
                row = out[n_out]
                row[KIND], row[COUNT], row[SUM_X], row[SUM_Y] = k, cnt, sx, sy
                row[X0], row[Y0], row[X1], row[Y1] = x0, y0, x1, y1
                row[SUM_R], row[SUM_G], row[SUM_B] = sr, sg, sb
                n_out += 1
        for i in range(nd):  # clear for the next kind
            mark[dil[i]] = 0
            label[dil[i]] = 0
    _fill_margin(mark, bh, m, stride, 0)  # clear the margin
    return out[:n_out], True


@numba.njit(cache=True, nogil=True)
def _row_before(cent: np.ndarray, rows: np.ndarray, view: np.ndarray, a: int, b: int
                ) -> bool:
    """Row a sorts strictly before row b: by kind, view, box top, box left, centroid y,
    centroid x."""
    if rows[a, KIND] != rows[b, KIND]:
        return rows[a, KIND] < rows[b, KIND]
    if view[a] != view[b]:
        return view[a] < view[b]
    if rows[a, Y0] != rows[b, Y0]:
        return rows[a, Y0] < rows[b, Y0]
    if rows[a, X0] != rows[b, X0]:
        return rows[a, X0] < rows[b, X0]
    if cent[a, 1] != cent[b, 1]:
        return cent[a, 1] < cent[b, 1]
    return cent[a, 0] < cent[b, 0]


@numba.njit(cache=True, nogil=True)
def sort_rows(rows: np.ndarray, view: np.ndarray, kinds: int):
    """The blobs of ``detect_view``'s rows [R, ROW] of views ``view`` [R] as
    ``ColourBlobStage``'s ``KindBlobs`` arrays, all kinds one after the other: (first
    row of each kind [kinds + 1], centroids [R,2], views [R], areas [R] float64, mean
    colours [R,3], boxes [R,4] int64 (x, y, w, h)). Per kind the order of
    ``np.lexsort((cx, cy, box x, box y, view))`` (a stable insertion sort on the same
    keys: the rows come nearly sorted), the centroids and colours the integer sums
    divided once, as ``reference.kind_blobs_plain`` computes them."""
    n = rows.shape[0]
    cent = np.empty((n, 2))
    for i in range(n):
        c = np.float64(rows[i, COUNT])
        cent[i, 0] = np.float64(rows[i, SUM_X]) / c
        cent[i, 1] = np.float64(rows[i, SUM_Y]) / c
    order = np.arange(n)
    for i in range(1, n):
        j = i
        cur = order[i]
        while j > 0 and _row_before(cent, rows, view, cur, order[j - 1]):
            order[j] = order[j - 1]
            j -= 1
        order[j] = cur
    first = np.zeros(kinds + 1, dtype=np.int64)
    oc = np.empty((n, 2))
    ov = np.empty(n, dtype=np.int64)
    oa = np.empty(n)
    ocol = np.empty((n, 3))
    obox = np.empty((n, 4), dtype=np.int64)
    for i in range(n):
        r = order[i]
        first[rows[r, KIND] + 1] += 1
        c = np.float64(rows[r, COUNT])
        oc[i, 0], oc[i, 1] = cent[r, 0], cent[r, 1]
        ov[i] = view[r]
        oa[i] = c
        ocol[i, 0] = np.float64(rows[r, SUM_R]) / c
        ocol[i, 1] = np.float64(rows[r, SUM_G]) / c
        ocol[i, 2] = np.float64(rows[r, SUM_B]) / c
        obox[i, 0], obox[i, 1] = rows[r, X0], rows[r, Y0]
        obox[i, 2] = rows[r, X1] + 1 - rows[r, X0]
        obox[i, 3] = rows[r, Y1] + 1 - rows[r, Y0]
    for k in range(kinds):
        first[k + 1] += first[k]
    return first, oc, ov, oa, ocol, obox


@numba.njit(cache=True, nogil=True)
def detect_frame(images: np.ndarray, sils: np.ndarray, use_sil: bool, views: np.ndarray,
                 table: np.ndarray, coarse: np.ndarray, kinds: int, offs: np.ndarray,
                 closing: bool, min_area: float, max_area: float, mark: np.ndarray,
                 label: np.ndarray, lists: np.ndarray):
    """``detect_view`` of each view in ``views`` of images [N,H,W,3] and silhouettes
    sils [N,H,W] uint8 (read only when ``use_sil``) in one call, the rows through
    ``sort_rows``: (whether any view's silhouette box is non-empty, and ``sort_rows``'
    arrays)."""
    parts = []
    total = 0
    any_box = False
    for i in range(views.shape[0]):
        v = views[i]
        r, box = detect_view(images[v], sils[v if use_sil else 0], use_sil, table, coarse,
                             kinds, offs, closing, min_area, max_area, mark, label, lists)
        any_box = any_box or box
        parts.append(r)
        total += r.shape[0]
    rows = np.empty((total, ROW), dtype=np.int64)
    view = np.empty(total, dtype=np.int64)
    a = 0
    for i in range(views.shape[0]):
        r = parts[i]
        rows[a:a + r.shape[0]] = r
        view[a:a + r.shape[0]] = views[i]
        a += r.shape[0]
    first, cent, vw, area, color, box = sort_rows(rows, view, kinds)
    return any_box, first, cent, vw, area, color, box


# --------------------------------------------------------------------------- fusion


@numba.njit(cache=True, nogil=True)
def pairwise_sum(a: np.ndarray) -> float:
    """Sum of a 1D float64 array in numpy's order (``np.add.reduce`` over a contiguous
    row), so that a kernel's sums have numpy's bits: the pose kernels' range sum over
    the whole array."""
    return pairwise_range(a, 0, a.shape[0])


@numba.njit(cache=True, nogil=True)
def _refine(views: np.ndarray, blob: np.ndarray, rows: np.ndarray, far: np.ndarray,
            RT: np.ndarray, t: np.ndarray, focal: np.ndarray, thr: float, min_views: int):
    """``MultiViewFuser._refine`` (same arithmetic): DLT from the (views, blob) pairs,
    dropping the worst view while its error exceeds ``thr`` px. Returns (found, X [3],
    views, blob, errors px, nearest blob per view within ``thr`` or -1 [N])."""
    n_views = RT.shape[0]
    nb = far.shape[2]
    while views.shape[0] >= min_views:
        k = views.shape[0]
        A = np.empty((2 * k, 4))
        for i in range(k):
            A[2 * i:2 * i + 2] = rows[views[i], blob[i]]
        _, _, vt = np.linalg.svd(A)
        Xh = vt[-1]
        X = Xh[:3] / Xh[3]
        d2 = np.empty((n_views, nb))
        z = np.empty(n_views)
        for n in range(n_views):
            pc = np.empty(3)
            for j in range(3):  # numpy's X[None] @ RT + t, in its order
                pc[j] = X[0] * RT[n, 0, j] + X[1] * RT[n, 1, j] + X[2] * RT[n, 2, j] + t[n, j]
            z[n] = pc[2]
            x, y = pc[0] / pc[2], pc[1] / pc[2]
            for b in range(nb):
                dx = x - far[0, n, b]
                dy = y - far[1, n, b]
                d2[n, b] = dx * dx + dy * dy
        err = np.empty(k)
        worst = 0
        for i in range(k):
            e = np.sqrt(d2[views[i], blob[i]]) * focal[views[i]]
            err[i] = e if z[views[i]] > 0 else np.inf
            if err[i] > err[worst] or (np.isnan(err[i]) and not np.isnan(err[worst])):
                worst = i
        if err[worst] <= thr:
            near = np.full(n_views, -1, dtype=np.int64)
            for n in range(n_views):
                j = np.argmin(d2[n])
                if np.sqrt(d2[n].min()) * focal[n] <= thr and z[n] > 1e-6:
                    near[n] = j
            return True, X, views, blob, err, near
        keep = np.arange(k) != worst
        views, blob = views[keep], blob[keep]
    return (False, np.zeros(3), views, blob, np.zeros(0), np.full(n_views, -1, np.int64))


@numba.njit(cache=True, nogil=True)
def _near_dense(x: float, y: float, z: float, dense: np.ndarray, box_lo: np.ndarray,
                box_hi: np.ndarray, margin: int, origin: np.ndarray, voxel_size: float
                ) -> bool:
    """``HullMask``'s test of the point (x, y, z) m without its table: the point's voxel
    lies in the occupied index box box_lo..box_hi (exclusive) grown by ``margin`` and an
    occupied voxel of dense [X,Y,Z] bool lies within ``margin`` of it (the table is that
    box, the occupancy dilated by the (2m+1)^3 cube; the same voxel by the same
    floor)."""
    i = np.int64(np.floor((x - origin[0]) / voxel_size))
    j = np.int64(np.floor((y - origin[1]) / voxel_size))
    k = np.int64(np.floor((z - origin[2]) / voxel_size))
    if not (box_lo[0] - margin <= i < box_hi[0] + margin
            and box_lo[1] - margin <= j < box_hi[1] + margin
            and box_lo[2] - margin <= k < box_hi[2] + margin):
        return False
    for a in range(max(i - margin, box_lo[0]), min(i + margin + 1, box_hi[0])):
        for b in range(max(j - margin, box_lo[1]), min(j + margin + 1, box_hi[1])):
            for c in range(max(k - margin, box_lo[2]), min(k + margin + 1, box_hi[2])):
                if dense[a, b, c]:
                    return True
    return False


@numba.njit(cache=True, nogil=True)
def greedy_fuse(near: np.ndarray, err_c: np.ndarray, used: np.ndarray, rows: np.ndarray,
                far: np.ndarray, RT: np.ndarray, t: np.ndarray, focal: np.ndarray,
                thr: float, min_views: int, has_hull: bool, grid: np.ndarray,
                lo: np.ndarray, origin: np.ndarray, voxel_size: float, lazy: bool,
                dense: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray, margin: int):
    """One pass of ``MultiViewFuser.fuse``'s greedy triangulation (same arithmetic).

    Args:
        near: [C,N] int64 nearest blob of each candidate in each view within ``thr``
            (-1: none); err_c [C,N] its error, px.
        used: [N,B+1] bool blobs already taken (last column: "no blob"); updated.
        rows, far: the fuser's ``_Views`` DLT rows [N,B,2,4] and padded points [2,N,B].
        RT, t, focal: [N,3,3] R^T, [N,3] t, [N] focal length per view.
        thr: max reprojection error, px; min_views: views a blob needs.
        has_hull, grid, lo, origin, voxel_size: ``HullMask.contains``'s grid, its min
            corner (voxel index) and the volume's origin (m) and voxel edge (m).
        lazy, dense, box_lo, box_hi, margin: with ``lazy`` the hull test reads the
            occupancy dense [X,Y,Z] around the point instead of ``grid``
            (``_near_dense``, the same answer).

    Returns:
        X [F,3] metres, blob [F,N] int64 (-1: not a supporting view), err [F,N] px.
    """
    n_cand, n_views = near.shape
    cons = np.zeros((n_cand, n_views), dtype=np.bool_)
    err_z = np.zeros((n_cand, n_views))
    for c in range(n_cand):
        for v in range(n_views):
            if near[c, v] >= 0:
                cons[c, v] = not used[v, near[c, v]]
                err_z[c, v] = err_c[c, v]
    out_x = np.zeros((0, 3))
    out_b = np.zeros((0, n_views), dtype=np.int64)
    out_e = np.zeros((0, n_views))
    xs, bs, es = [], [], []
    prod = np.empty(n_views)
    while True:
        best, c = -np.inf, -1
        best_support = 0
        for i in range(n_cand):
            support = 0
            for v in range(n_views):
                support += cons[i, v]
                prod[v] = err_z[i, v] if cons[i, v] else 0.0
            mean_err = (pairwise_sum(prod) / max(support, 1)) / thr
            score = support - 0.5 * mean_err
            if c < 0 or score > best:
                best, c, best_support = score, i, support
        if c < 0 or best_support < min_views:
            break
        views = np.nonzero(cons[c])[0]
        cons[c, :] = False
        found, X, fv, fb, fe, j2 = _refine(views, near[c, views], rows, far, RT, t, focal,
                                           thr, min_views)
        if not found:
            continue
        # views that agree with the refined point, then one refit
        n_extra = 0
        for v in range(n_views):
            if j2[v] >= 0 and not used[v, j2[v]]:
                n_extra += 1
        if n_extra > fv.shape[0]:
            extra = np.empty(n_extra, dtype=np.int64)
            i = 0
            for v in range(n_views):
                if j2[v] >= 0 and not used[v, j2[v]]:
                    extra[i] = v
                    i += 1
            found2, X2, fv2, fb2, fe2, _ = _refine(extra, j2[extra], rows, far, RT, t, focal,
                                                   thr, min_views)
            if found2 and fv2.shape[0] >= fv.shape[0]:
                X, fv, fb, fe = X2, fv2, fb2, fe2
        if has_hull and lazy:
            if not _near_dense(X[0], X[1], X[2], dense, box_lo, box_hi, margin, origin,
                               voxel_size):
                continue
        elif has_hull:  # HullMask.contains
            inside = True
            idx = np.empty(3, dtype=np.int64)
            for a in range(3):
                idx[a] = np.int64(np.floor((X[a] - origin[a]) / voxel_size)) - lo[a]
                if idx[a] < 0 or idx[a] >= grid.shape[a]:
                    inside = False
            if not inside or not grid[idx[0], idx[1], idx[2]]:
                continue
        brow = np.full(n_views, -1, dtype=np.int64)
        erow = np.full(n_views, np.nan)
        for i in range(fv.shape[0]):
            used[fv[i], fb[i]] = True
            brow[fv[i]] = fb[i]
            erow[fv[i]] = fe[i]
            for q in range(n_cand):
                if near[q, fv[i]] == fb[i]:
                    cons[q, fv[i]] = False
        xs.append(X)
        bs.append(brow)
        es.append(erow)
    if len(xs):
        out_x = np.empty((len(xs), 3))
        out_b = np.empty((len(xs), n_views), dtype=np.int64)
        out_e = np.empty((len(xs), n_views))
        for f in range(len(xs)):
            out_x[f] = xs[f]
            out_b[f] = bs[f]
            out_e[f] = es[f]
    return out_x, out_b, out_e


@numba.njit(cache=True, nogil=True)
def ray_candidates(views: np.ndarray, d: np.ndarray, o: np.ndarray, dots: np.ndarray,
                   reach: np.ndarray, center_gap2: np.ndarray, max_ray_dist2: float,
                   has_hull: bool, padded: np.ndarray, top: np.ndarray, strides: np.ndarray,
                   shift: np.ndarray, origin: np.ndarray, voxel_size: float,
                   lazy: bool, dense: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray,
                   margin: int) -> np.ndarray:
    """``MultiViewFuser._candidates`` after its matrix products (same arithmetic):
    midpoints [Q,3] (m) of the ray pairs i < j of different views that pass within
    ``max_ray_dist`` and, with a hull, lie in it (``HullMask.__call__``: ``padded`` flat
    grid, ``top`` its last index per axis, ``strides``, ``shift`` = lo - 1; with ``lazy``
    the occupancy ``dense`` around the point instead, ``_near_dense``).

    Args:
        views: [K] view of each ray; d, o: [K,3] unit directions and origins.
        dots: [K,K] d @ d.T; reach: [K,K] d @ o.T; center_gap2: [N,N] squared
            distances between camera centres, m^2.
    """
    k = views.shape[0]
    out = np.empty((max(k * (k - 1) // 2, 1), 3))
    q = 0
    for i in range(k):
        for j in range(i + 1, k):
            if views[i] == views[j]:
                continue
            b = dots[i, j]
            dd = reach[i, i] - reach[i, j]
            e = reach[j, i] - reach[j, j]
            den = 1.0 - b * b
            ok = den > 1e-9
            if not ok:
                den = 1.0
            s = (b * e - dd) / den
            t = (e - b * dd) / den
            gap2 = center_gap2[views[i], views[j]] + s * s + t * t + 2.0 * (
                s * dd - t * e - s * t * b)
            if not (ok and s > 0 and t > 0 and gap2 <= max_ray_dist2):
                continue
            for a in range(3):
                out[q, a] = 0.5 * ((o[i, a] + s * d[i, a]) + (o[j, a] + t * d[j, a]))
            if has_hull and lazy:
                if not _near_dense(out[q, 0], out[q, 1], out[q, 2], dense, box_lo, box_hi,
                                   margin, origin, voxel_size):
                    continue
            elif has_hull:
                flat = 0
                for a in range(3):
                    ix = np.int64(np.floor((out[q, a] - origin[a]) / voxel_size)) - shift[a]
                    ix = min(max(ix, 0), top[a])
                    flat += ix * strides[a]
                if not padded[flat]:
                    continue
            q += 1
    return out[:q]


@numba.njit(cache=True, nogil=True)
def closest_blobs(pc: np.ndarray, far: np.ndarray, focal: np.ndarray):
    """``MultiViewFuser._closest(_sq_dists(...))`` from the projected points pc [N,C,3]
    (camera coordinates): nearest blob [N,C], its error [N,C] px, in front [N,C]."""
    n_views, n_pts = pc.shape[0], pc.shape[1]
    nb = far.shape[2]
    j = np.zeros((n_views, n_pts), dtype=np.int64)
    err = np.empty((n_views, n_pts))
    front = np.empty((n_views, n_pts), dtype=np.bool_)
    for n in range(n_views):
        for c in range(n_pts):
            z = pc[n, c, 2]
            x, y = pc[n, c, 0] / z, pc[n, c, 1] / z
            best, arg = np.inf, -1
            for b in range(nb):
                dx = x - far[0, n, b]
                dy = y - far[1, n, b]
                v = dx * dx + dy * dy
                if np.isnan(v):  # numpy's min and argmin: the first NaN wins
                    best, arg = v, b
                    break
                if arg < 0 or v < best:
                    best, arg = v, b
            j[n, c] = arg
            err[n, c] = np.sqrt(best) * focal[n]
            front[n, c] = z > 1e-6
    return j, err, front


@numba.njit(cache=True, nogil=True)
def _stable_argsort(a: np.ndarray) -> np.ndarray:
    """``np.argsort(a, kind="stable")`` of a 1D float64 array (NaN last), by a bottom-up
    merge sort: numba's own stable argsort allocates at every level."""
    n = a.shape[0]
    idx = np.arange(n)
    tmp = np.empty(n, dtype=np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            i, j, k = lo, mid, lo
            while i < mid and j < hi:
                x, y = a[idx[j]], a[idx[i]]
                # the right one first only when strictly smaller (NaN is the largest)
                if x < y or (np.isnan(y) and not np.isnan(x)):
                    tmp[k] = idx[j]
                    j += 1
                else:
                    tmp[k] = idx[i]
                    i += 1
                k += 1
            while i < mid:
                tmp[k] = idx[i]
                i += 1
                k += 1
            while j < hi:
                tmp[k] = idx[j]
                j += 1
                k += 1
        idx, tmp = tmp, idx
        width *= 2
    return idx


@numba.njit(cache=True, nogil=True)
def distinct_candidates(near: np.ndarray, err_c: np.ndarray, bmax: int) -> np.ndarray:
    """``fuse``'s de-duplication: of the candidates with equal ``near`` rows [C,N], the
    one with the smallest mean error (ties: the first), ascending indices. The mean is
    summed in view order (numpy's order over the transposed table)."""
    n_cand, n_views = near.shape
    mean = np.empty(n_cand)
    for c in range(n_cand):
        s = 0.0
        cnt = 0
        for v in range(n_views):
            if near[c, v] >= 0:
                s += err_c[c, v]
                cnt += 1
            else:
                s += 0.0
        mean[c] = s / max(cnt, 1)
    order = _stable_argsort(mean)
    base = np.int64(bmax + 1)
    # the first of each ``_row_keys`` key in ``order`` (``np.unique(..., return_index=
    # True)``), by an open-addressing set of the keys seen
    size = 1
    while size < 2 * n_cand:
        size *= 2
    table = np.empty(size, dtype=np.int64)
    filled = np.zeros(size, dtype=np.bool_)
    keep = np.zeros(n_cand, dtype=np.bool_)
    for i in range(n_cand):
        c = order[i]
        key = np.int64(0)
        w = np.int64(1)
        for v in range(n_views):
            key += (near[c, v] + 1) * w
            w *= base
        h = (key * np.int64(-7046029254386353131)) & np.int64(size - 1)  # Fibonacci hash
        while filled[h] and table[h] != key:
            h = (h + 1) & (size - 1)
        if not filled[h]:
            filled[h] = True
            table[h] = key
            keep[c] = True
    return np.flatnonzero(keep)



@numba.njit(cache=True, nogil=True)
def fuse_problems(xn: np.ndarray, views: np.ndarray, area: np.ndarray, color: np.ndarray,
                  starts: np.ndarray, Rt: np.ndarray, RT: np.ndarray, t: np.ndarray,
                  centers: np.ndarray, focal: np.ndarray, center_gap2: np.ndarray,
                  max_ray_dist2: float, max_reproj_px: float, min_views: int,
                  has_hull: bool, padded: np.ndarray, top: np.ndarray, strides: np.ndarray,
                  shift: np.ndarray, origin: np.ndarray, voxel_size: float,
                  grid: np.ndarray, lo: np.ndarray, lazy: bool, dense: np.ndarray,
                  box_lo: np.ndarray, box_hi: np.ndarray, margin: int):
    """``MultiViewFuser.fuse_sources`` (kernels "numba", same arithmetic and bits) of P
    independent observation sets ("problems") in one call: per problem the padding, the
    ray candidates, their nearest blobs once, then the strict and the full pass
    (``distinct_candidates``, ``greedy_fuse``). The matrix products go through BLAS
    (``np.dot``), as numpy's do: BLAS sums with fused multiply-adds, so a plain loop
    would not have numpy's bits. Products that numpy makes apart (d @ d.T, d @ o.T; the
    views' cand @ R^T) are made as one wider product: each entry is the same 3-term
    sum (the tests compare the bits).

    Args:
        xn: [K,2] normalised undistorted points of all problems, concatenated; views [K]
            int64 their views (non-decreasing within a problem); area [K] colour weight,
            color [K,3] RGB; starts [P+1] int64 first point of each problem (last: K).
        Rt, RT, t, centers, focal, center_gap2: the fuser's rig tables ([N,3,4] [R|t],
            [N,3,3] R^T, [N,3] t, [N,3] camera centres m, [N] focal px, [N,N] m^2).
        max_ray_dist2: squared ray gap, m^2; max_reproj_px: px; min_views.
        has_hull, padded, top, strides, shift, origin, voxel_size: ``ray_candidates``'s
            hull table; grid, lo: ``greedy_fuse``'s (origin and voxel_size shared);
            lazy, dense, box_lo, box_hi, margin: the hull test on the occupancy itself
            (``_near_dense``) instead of those tables.

    Returns:
        X [F,3] m, error_px [F] the mean error of the supporting views (their sum in
        numpy's order), rgb [F,3] the area-weighted mean colour, problem [F], and the
        supporting views of all fits concatenated: sup_view [S] (ascending per fit),
        sup_src [S] the index of its point within the problem's, sup_end [F] the end of
        each fit's run.
    """
    n_views = RT.shape[0]
    rt_wide = np.empty((3, 3 * n_views))  # [R_0^T | R_1^T | ...]
    for v in range(n_views):
        for i in range(3):
            for c in range(3):
                rt_wide[i, 3 * v + c] = RT[v, i, c]
    xs = []  # per fit: X, blob row, error row, problem, the problem's first index per view
    bs = []
    es = []
    ps = []
    fs = []
    for p in range(starts.shape[0] - 1):
        a, k = starts[p], starts[p + 1] - starts[p]
        if k < 2:  # no ray pair: no candidate
            continue
        count = np.zeros(n_views, np.int64)
        for i in range(k):
            count[views[a + i]] += 1
        bmax = max(count.max(), 1)
        first = np.cumsum(count) - count
        # ``_padded``: far [2,N,B] (FAR where NaN), DLT rows [N,B,2,4] (NaN padding)
        far = np.full((2, n_views, bmax), FAR)
        rows = np.full((n_views, bmax, 2, 4), np.nan)
        d = np.empty((k, 3))
        o = np.empty((k, 3))
        for i in range(k):
            v = views[a + i]
            r = i - first[v]
            x, y = xn[a + i, 0], xn[a + i, 1]
            far[0, v, r] = FAR if np.isnan(x) else x
            far[1, v, r] = FAR if np.isnan(y) else y
            for c in range(4):
                rows[v, r, 0, c] = x * Rt[v, 2, c] - Rt[v, 0, c]
                rows[v, r, 1, c] = y * Rt[v, 2, c] - Rt[v, 1, c]
            # ``_candidates``: the unit ray R^T [x, y, 1] (einsum's order) from the centre
            for c in range(3):
                d[i, c] = RT[v, c, 0] * x + RT[v, c, 1] * y + RT[v, c, 2] * 1.0
            nrm = np.sqrt(d[i, 0] * d[i, 0] + d[i, 1] * d[i, 1] + d[i, 2] * d[i, 2])
            for c in range(3):
                d[i, c] /= nrm
                o[i, c] = centers[v, c]
        pv = views[a:a + k]
        # d @ d.T and d @ o.T as one product (each entry the same 3-term BLAS sum)
        rhs = np.empty((3, 2 * k))
        for i in range(k):
            for c in range(3):
                rhs[c, i] = d[i, c]
                rhs[c, k + i] = o[i, c]
        prod = np.dot(d, rhs)
        dots = np.ascontiguousarray(prod[:, :k])
        reach = np.ascontiguousarray(prod[:, k:])
        cand = ray_candidates(pv, d, o, dots, reach, center_gap2, max_ray_dist2, has_hull,
                              padded, top, strides, shift, origin, voxel_size, lazy, dense,
                              box_lo, box_hi, margin)
        n_cand = cand.shape[0]
        if n_cand == 0:
            continue
        # numpy's cand @ RT + t [N,C,3], the views' R^T side by side in one product
        cam = np.dot(cand, rt_wide)
        pc = np.empty((n_views, n_cand, 3))
        for v in range(n_views):
            for q in range(n_cand):
                for c in range(3):
                    pc[v, q, c] = cam[q, 3 * v + c] + t[v, c]
        j, err, front = closest_blobs(pc, far, focal)
        used = np.zeros((n_views, bmax + 1), dtype=np.bool_)  # last column: "no blob"
        for pas in range(2):
            thr = 0.5 * max_reproj_px if pas == 0 else max_reproj_px
            if k - used[:, :bmax].sum() < min_views:  # too few unused points left
                break
            near = np.empty((n_cand, n_views), dtype=np.int64)
            err_c = np.empty((n_cand, n_views))
            for q in range(n_cand):
                for v in range(n_views):
                    near[q, v] = j[v, q] if (err[v, q] <= thr and front[v, q]) else -1
                    err_c[q, v] = err[v, q]
            keep = distinct_candidates(near, err_c, bmax)
            X, blob, e = greedy_fuse(near[keep], err_c[keep], used, rows, far, RT, t, focal,
                                     thr, min_views, has_hull, grid, lo, origin, voxel_size,
                                     lazy, dense, box_lo, box_hi, margin)
            for f in range(X.shape[0]):
                xs.append(X[f].copy())
                bs.append(blob[f].copy())
                es.append(e[f].copy())
                ps.append(p)
                fs.append(first)
    n_fit = len(xs)
    X = np.empty((n_fit, 3))
    error_px = np.empty(n_fit)
    rgb = np.empty((n_fit, 3))
    prob = np.empty(n_fit, dtype=np.int64)
    sup_end = np.empty(n_fit, dtype=np.int64)
    n_sup = 0
    for f in range(n_fit):
        for v in range(n_views):
            n_sup += bs[f][v] >= 0
    sup_view = np.empty(n_sup, dtype=np.int64)
    sup_src = np.empty(n_sup, dtype=np.int64)
    s = 0
    for f in range(n_fit):
        X[f] = xs[f]
        prob[f] = ps[f]
        a = starts[ps[f]]
        blob, err, first = bs[f], es[f], fs[f]
        m = 0
        for v in range(n_views):
            m += blob[v] >= 0
        e = np.empty(m)
        w = np.empty(m)
        col = np.empty((m, 3))
        i = 0
        for v in range(n_views):
            if blob[v] >= 0:
                sup_view[s] = v
                sup_src[s] = first[v] + blob[v]
                e[i] = err[v]
                w[i] = area[a + sup_src[s]]
                col[i] = color[a + sup_src[s]]
                i += 1
                s += 1
        sup_end[f] = s
        error_px[f] = pairwise_sum(e) / m
        # ``_blob3d``: w @ colour / max(sum w, 1e-9), numpy's matmul (BLAS) and sum
        wc = np.dot(w, col)
        ws = max(pairwise_sum(w), 1e-9)
        for c in range(3):
            rgb[f, c] = wc[c] / ws
    return X, error_px, rgb, prob, sup_view, sup_src, sup_end


# --------------------------------------------------------------------------- identity


@numba.njit(cache=True, nogil=True)
def point_components(q: np.ndarray, origin: np.ndarray, voxel_size: float, lab3: np.ndarray,
                     lo: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``IdentityTracker._point_components`` (the numpy reference): [Q] int64 the most
    common non-zero label of ``lab3`` [X,Y,Z] (min corner voxel ``lo`` [3]) among the
    voxels at ``offsets`` [K,3] around the voxel of each point of q [Q,3] (the first
    such label in ``offsets`` order on ties; 0 = none)."""
    nq, nk = q.shape[0], offsets.shape[0]
    sx, sy, sz = lab3.shape
    out = np.zeros(nq, dtype=np.int64)
    lab = np.empty(nk, dtype=np.int64)
    idx = np.empty(3, dtype=np.int64)
    for i in range(nq):
        for a in range(3):
            idx[a] = np.int64(np.floor((q[i, a] - origin[a]) / voxel_size)) - lo[a]
        for k in range(nk):
            x = idx[0] + offsets[k, 0]
            y = idx[1] + offsets[k, 1]
            z = idx[2] + offsets[k, 2]
            if 0 <= x < sx and 0 <= y < sy and 0 <= z < sz:
                lab[k] = lab3[x, y, z]
            else:
                lab[k] = 0
        best, best_cnt = 0, 0
        for k in range(nk):
            if lab[k] <= 0:
                continue
            cnt = 0
            for j in range(nk):
                if lab[j] == lab[k]:
                    cnt += 1
            if cnt > best_cnt:
                best, best_cnt = lab[k], cnt
        out[i] = best
    return out


@numba.njit(cache=True, nogil=True)
def label_sums(labels: np.ndarray, points: np.ndarray, n: int) -> np.ndarray:
    """[n,3] per label 0..n-1 the sum of the points [M,3] with that label (labels [M]),
    added in point order: ``np.bincount(labels, points[:, a], minlength=n)`` per column,
    the same bits."""
    out = np.zeros((n, 3))
    for i in range(labels.shape[0]):
        c = labels[i]
        for a in range(3):
            out[c, a] += points[i, a]
    return out


@numba.njit(cache=True, nogil=True)
def head_band_mean(centers: np.ndarray, face: np.ndarray, band: float, radius: float
                   ) -> tuple[int, float, float]:
    """``persons.refined_facing``'s head slice (the numpy reference): the count and the
    mean (x, y) of the voxel centres [M,3] within ``band`` of the face's height and
    within ``radius`` horizontally of the face [3], summed in point order (numpy's
    column sums of the [k,2] slice)."""
    n, sx, sy = 0, 0.0, 0.0
    for i in range(centers.shape[0]):
        if not abs(centers[i, 2] - face[2]) < band:
            continue
        dx = centers[i, 0] - face[0]
        dy = centers[i, 1] - face[1]
        if not np.sqrt(dx * dx + dy * dy) < radius:
            continue
        n += 1
        sx += centers[i, 0]
        sy += centers[i, 1]
    if n == 0:
        return 0, 0.0, 0.0
    return n, sx / n, sy / n


@numba.njit(cache=True, nogil=True)
def match_tables(T: np.ndarray, Tc: np.ndarray, B: np.ndarray, Bc: np.ndarray,
                 A: np.ndarray, has_anchor: np.ndarray, gate: np.ndarray, tp: np.ndarray,
                 bwho: np.ndarray, anchor_weight: float, color_weight: float):
    """The [T,B] tables of ``IdentityTracker._match`` for one kind (its numpy code, the
    same bits): distance of each track's prediction T [T,3] to each blob B [B,3], the
    horizontal distance of each blob to the track's part anchor A [T,2] (0 where
    ``has_anchor`` is False), the matching cost with the colour distance (Tc, Bc [.,3]
    RGB), whether the blob may be the track's (its component's person bwho [B] is
    nobody or the track's person tp [T]), whether it lies in the track's person's
    component, and ``allowed & (dist <= gate)``. Returns (dist, anc, cost, allowed,
    own, ok)."""
    nt, nb = T.shape[0], B.shape[0]
    dist = np.empty((nt, nb))
    anc = np.zeros((nt, nb))
    cost = np.empty((nt, nb))
    allowed = np.empty((nt, nb), dtype=np.bool_)
    own = np.empty((nt, nb), dtype=np.bool_)
    ok = np.empty((nt, nb), dtype=np.bool_)
    for t in range(nt):
        for b in range(nb):
            dx = T[t, 0] - B[b, 0]
            dy = T[t, 1] - B[b, 1]
            dz = T[t, 2] - B[b, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if has_anchor[t]:
                ax = B[b, 0] - A[t, 0]
                ay = B[b, 1] - A[t, 1]
                anc[t, b] = np.sqrt(ax * ax + ay * ay)
            cr = Tc[t, 0] - Bc[b, 0]
            cg = Tc[t, 1] - Bc[b, 1]
            cb = Tc[t, 2] - Bc[b, 2]
            col = np.sqrt(cr * cr + cg * cg + cb * cb) / 255.0
            dist[t, b] = d
            cost[t, b] = d + anchor_weight * anc[t, b] + color_weight * col
            mine = bwho[b] == tp[t]
            allowed[t, b] = bwho[b] == 0 or mine
            own[t, b] = mine
            ok[t, b] = allowed[t, b] and d <= gate[t]
    return dist, anc, cost, allowed, own, ok


@numba.njit(cache=True, nogil=True)
def dense_grid(indices: np.ndarray, shape: tuple) -> np.ndarray:
    """``VoxelVolume.dense()``: [X,Y,Z] bool occupancy of the voxels ``indices`` [M,3] in
    a grid of ``shape``, by one loop."""
    grid = np.zeros(shape, dtype=np.bool_)
    for v in range(indices.shape[0]):
        grid[indices[v, 0], indices[v, 1], indices[v, 2]] = True
    return grid
