"""Compiled kernels of the plate test and the clean-up (helper module, no plugin).

``PlateTest.__call__`` (plugins/silhouette/plates.py) is the numpy reference; these
kernels compute the same masks in fewer passes over the image (``silhouette.kernels``:
``numba``, the default, or ``numpy``):

- ``gain_medians``: the per-channel median ratio of the image to the background on the
  pixel subsample (``PlateTest.gain``).
- ``noise_median``: the median RGB distance of the normalised image to the background on
  the subsample (``PlateTest.noise``).
- ``plate_test``: one pass per pixel: gain division, brightness I.B, |I|^2, the chroma
  and brightness distortion tests, and the dim-pixel candidates (branch-free).
- ``grey_terms``: the grey images the shadow's texture test needs, only in a window
  around the dim pixels (only when some pixel is dim).
- ``shadow_fill``: at the dim pixels only, the texture correlation (``texture_ncc``) of
  the 3x3 neighbourhood from OpenCV's box sums, its maximum (``cv2.dilate``) and the
  foreground where it is below ``shadow_ncc``.
- ``fill_holes``, ``keep_regions``: the clean-up's hole, small-region and volume steps
  (``keep_volume_regions``) on OpenCV's labels (``connectedComponents``, without its
  statistics, which cost several times the labelling), the last two in one pass.

Every float operation is done in the type and order the numpy / OpenCV reference does it
(float32 products summed channel 0, 1, 2; thresholds compared in the type numpy promotes
them to, or, for the float64 chroma threshold, in float32 against the largest float32
below it, which decides every float32 alike), so the masks are bit for bit the
reference's. The kernels hold no GIL (``nogil``), so views can run on threads; the
per-pixel loops are branch-free (numpy's error model: no division-by-zero test) so that
LLVM vectorises them.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["fill_holes", "gain_medians", "grey_terms", "keep_regions",
           "noise_median", "plate_test", "shadow_fill"]

_F32 = np.float32


@numba.njit(cache=True, nogil=True)
def _radix_select(keys: np.ndarray, k: int) -> np.int64:
    """The k-th smallest of ``keys`` [n] int64 in [0, 2^32), by three histogram passes
    over 11, 11 and 10 bits (branch-free, no reordering)."""
    n = keys.size
    prefix = np.int64(0)
    mask = np.int64(0)
    for shift, bits in ((21, 11), (10, 11), (0, 10)):
        width = np.int64(1) << bits
        hist = np.zeros(width + 1, np.int64)  # the last bin: keys off the prefix
        for i in range(n):  # branch-free: whether a key is on the prefix is a coin toss
            v = keys[i]
            on = (v & mask) == prefix
            hist[on * ((v >> shift) & (width - 1)) + (not on) * width] += 1
        acc = 0
        b = 0
        while acc + hist[b] <= k:
            acc += hist[b]
            b += 1
        k -= acc
        prefix |= np.int64(b) << shift
        mask |= (width - 1) << shift
    return prefix


@numba.njit(cache=True, nogil=True)
def _from_key(key: np.int64) -> np.float32:
    """The float32 of a ``_median32`` key (its bits, the sign's way flipped back)."""
    bits = np.empty(1, np.uint32)
    bits[0] = np.uint32(key ^ (0x80000000 if key >> 31 else 0xFFFFFFFF))
    return bits.view(np.float32)[0]


@numba.njit(cache=True, nogil=True)
def _median32(x: np.ndarray) -> np.float32:
    """Median of a 1-D float32 array (no NaN) as ``np.median`` gives it (the mean of the
    two middle values, in float32, for an even count). The values are selected by their
    bits' order (a float's bits, the sign's way flipped, sort as its value:
    ``_radix_select``); ``x`` is left as it is."""
    n = x.size
    u = x.view(np.uint32)
    keys = np.empty(n, np.int64)
    for i in range(n):
        v = np.int64(u[i])
        keys[i] = v ^ (((v >> 31) * 0x7FFFFFFF) | 0x80000000)
    hk = _radix_select(keys, n // 2)
    below = 0
    lk = np.int64(0)
    for i in range(n):  # how many keys lie below the upper middle one, and the largest
        v = keys[i]
        less = v < hk
        below += less
        lk = max(lk, less * v)
    hi = _from_key(hk)
    if n % 2:
        return hi
    # the lower middle value is the largest below the upper one, or equals it
    lo = _from_key(lk) if below >= n // 2 else hi
    return (lo + hi) / _F32(2.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def gain_medians(image: np.ndarray, b: np.ndarray, step: int) -> np.ndarray:
    """[3] float32 median over the subsample ``[::step, ::step]`` of (image + 1) / b per
    channel (``PlateTest.gain`` before its clipping); image [H,W,3] uint8, b [H,W,3]
    float32 (the background + 1)."""
    h, w = image.shape[0], image.shape[1]
    nh = (h + step - 1) // step
    nw = (w + step - 1) // step
    r = np.empty((3, nh * nw), np.float32)
    k = 0
    for y in range(0, h, step):
        for x in range(0, w, step):
            for c in range(3):
                r[c, k] = (_F32(image[y, x, c]) + _F32(1.0)) / b[y, x, c]
            k += 1
    out = np.empty(3, np.float32)
    for c in range(3):
        out[c] = _median32(r[c])
    return out


@numba.njit(cache=True, nogil=True)
def noise_median(image: np.ndarray, inv_gain: np.ndarray, normalise: bool,
                 b: np.ndarray, step: int) -> np.float32:
    """float32 median over the subsample of |I + 1 - b| (RGB distance, float32), with I the
    image [H,W,3] uint8 times ``inv_gain`` [3] float32 when ``normalise``
    (``PlateTest.noise`` before its 1.4826 factor)."""
    h, w = image.shape[0], image.shape[1]
    nh = (h + step - 1) // step
    nw = (w + step - 1) // step
    d = np.empty(nh * nw, np.float32)
    k = 0
    for y in range(0, h, step):
        for x in range(0, w, step):
            s = _F32(0.0)
            for c in range(3):
                v = _F32(image[y, x, c])
                if normalise:
                    v = v * inv_gain[c]
                e = (v + _F32(1.0)) - b[y, x, c]
                s = s + e * e
            d[k] = np.sqrt(s)
            k += 1
    return _median32(d)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _pixel(im: np.ndarray, p: int, g0: np.float32,
           g1: np.float32, g2: np.float32, b0: np.ndarray, b1: np.ndarray, b2: np.ndarray,
           bb: np.ndarray, norm_b: np.ndarray, c2: np.float32, t: float, bright32: bool,
           smin: np.float32, bmax: np.float32, dmax: np.float32, use_dim: bool
           ) -> tuple[bool, bool]:
    """(foreground without the dim pixels, dim) of pixel p: the reference's float
    arithmetic (see ``plate_test``), without branches so that the loop vectorises.
    The gains are 1 when not normalising (times 1 is exact). ``c2`` is the largest
    float32 <= the float64 squared chroma threshold: for a float32 x, x > c2 is then
    float64(x) > the threshold, the reference's comparison."""
    i0 = _F32(im[3 * p]) * g0
    i1 = _F32(im[3 * p + 1]) * g1
    i2 = _F32(im[3 * p + 2]) * g2
    ib = (i0 * b0[p] + i1 * b1[p]) + i2 * b2[p]
    ii = (i0 * i0 + i1 * i1) + i2 * i2
    q = bb[p]
    nb = norm_b[p]
    chroma = (ii - ib * ib / q) > c2
    oor = (ib < smin * q) | (ib > bmax * q)
    dif = np.float64(abs(ib - q))
    differs = ((bright32 & (dif > np.float64(_F32(t) * nb)))
               | ((not bright32) & (dif > t * np.float64(nb))))
    f = chroma | (oor & differs)
    d = use_dim & (not f) & differs & (ib < dmax * q)
    return f, d


@numba.njit(cache=True, nogil=True, error_model="numpy")
def plate_test(im: np.ndarray, inv_gain: np.ndarray,
               b0: np.ndarray, b1: np.ndarray, b2: np.ndarray, bb: np.ndarray,
               norm_b: np.ndarray, chroma2: np.ndarray, bright: np.ndarray,
               bright32: bool, shadow_min: float, bright_max: float, dim_max: float,
               fg: np.ndarray, dim: np.ndarray) -> int:
    """The per-pixel plate test, one pass over the flat image (see
    ``PlateTest.__call__``).

    Args:
        im: [3P] uint8, the image's RGB pixels (an [H,W,3] image flattened).
        inv_gain: [3] float32, 1 / gain (ones when not normalising).
        b0, b1, b2: [P] float32, the background + 1 per channel; bb, norm_b: [P] its
            |B|^2 and |B|, float32.
        chroma2: [P] float32, the largest float32 <= the squared chroma threshold
            (itself rounded to the type the reference compares in), or [1]: the same
            everywhere.
        bright: [P] (or [1]) float64 brightness threshold (grey levels); ``bright32``:
            the reference multiplies it by |B| in float32 (else in float64).
        shadow_min, bright_max, dim_max: shares of the background's brightness (dim_max
            0 = no dim test).
        fg, dim: [P] uint8 outputs: the foreground without the dim pixels, and the dim
            pixels that are foreground unless the background's texture shows through.

    Returns:
        the number of dim pixels.
    """
    n = bb.size
    smin = _F32(shadow_min)
    bmax = _F32(bright_max)
    dmax = _F32(dim_max)
    use_dim = dim_max > 0
    g0, g1, g2 = inv_gain[0], inv_gain[1], inv_gain[2]
    ndim = 0
    if chroma2.size == 1 and bright.size == 1:  # scalar thresholds (the usual case)
        c2 = chroma2[0]
        t = bright[0]
        for p in range(n):
            f, d = _pixel(im, p, g0, g1, g2, b0, b1, b2, bb, norm_b, c2, t,
                          bright32, smin, bmax, dmax, use_dim)
            fg[p] = f
            dim[p] = d
            ndim += d
    else:
        for p in range(n):
            f, d = _pixel(im, p, g0, g1, g2, b0, b1, b2, bb, norm_b, chroma2[p],
                          bright[p], bright32, smin, bmax, dmax, use_dim)
            fg[p] = f
            dim[p] = d
            ndim += d
    return ndim


@numba.njit(cache=True, nogil=True)
def grey_terms(image: np.ndarray, inv_gain: np.ndarray, gb: np.ndarray, y0: int,
               x0: int, gi: np.ndarray, gi2: np.ndarray, gx: np.ndarray) -> None:
    """On the window of ``image`` [H,W,3] uint8 at (y0, x0) the size of the outputs
    [h,w] float32: the grey image of the normalised image (channel mean, float32, as
    ``image.mean(axis=-1)``), its square and its product with the grey background
    ``gb`` [H,W] float32, for the box sums of ``texture_ncc``."""
    h, w = gi.shape
    for y in range(h):
        for x in range(w):
            i0 = _F32(image[y0 + y, x0 + x, 0]) * inv_gain[0]
            i1 = _F32(image[y0 + y, x0 + x, 1]) * inv_gain[1]
            i2 = _F32(image[y0 + y, x0 + x, 2]) * inv_gain[2]
            g = ((i0 + i1) + i2) / _F32(3.0)
            gi[y, x] = g
            gi2[y, x] = g * g
            gx[y, x] = g * gb[y0 + y, x0 + x]


@numba.njit(cache=True, nogil=True)
def _ncc(y: int, x: int, mi: np.ndarray, s2: np.ndarray, sx: np.ndarray,
         gb_mean: np.ndarray, gb_var: np.ndarray, var_floor: np.float32) -> np.float32:
    m = mi[y, x]
    vi = s2[y, x] - m * m
    cov = sx[y, x] - m * gb_mean[y, x]
    if vi > var_floor and gb_var[y, x] > var_floor:
        return cov / np.sqrt(max(vi * gb_var[y, x], _F32(1e-6)))
    return _F32(0.0)


@numba.njit(cache=True, nogil=True)
def shadow_fill(dim: np.ndarray, mi: np.ndarray, s2: np.ndarray, sx: np.ndarray,
                gb_mean: np.ndarray, gb_var: np.ndarray, var_floor: float,
                shadow_ncc: float, fg: np.ndarray) -> None:
    """fg[dim & (3x3 max of the texture correlation < shadow_ncc)] = 1, in place.

    ``mi``, ``s2``, ``sx`` [H,W] float32 are OpenCV's box means of the grey image, its
    square and its product with the grey background; ``gb_mean``, ``gb_var`` the
    background's box mean and variance (as ``PlateTest.texture_ncc``, whose float32
    arithmetic this repeats at the dim pixels' neighbourhoods only)."""
    h, w = dim.shape
    vf = _F32(var_floor)
    thr = _F32(shadow_ncc)
    for y in range(h):
        for x in range(w):
            if not dim[y, x]:
                continue
            best = _F32(-np.inf)
            for yy in range(max(0, y - 1), min(h, y + 2)):
                for xx in range(max(0, x - 1), min(w, x + 2)):
                    v = _ncc(yy, xx, mi, s2, sx, gb_mean, gb_var, vf)
                    if v > best:
                        best = v
            if best < thr:
                fg[y, x] = 1


@numba.njit(cache=True, nogil=True)
def fill_holes(lab: np.ndarray, n: int, max_area: int, out: np.ndarray) -> None:
    """out[lab == c] = 1 for the labels c >= 1 of fewer than ``max_area`` pixels that
    touch no edge of ``lab`` [H,W] int32 (n labels; the holes of the foreground that is
    label 0: ``clean_mask``'s hole step from OpenCV's stats), in place; out [H,W] uint8."""
    h, w = lab.shape
    area = np.zeros(n, np.int64)
    for y in range(h):
        for x in range(w):
            area[lab[y, x]] += 1
    hole = np.zeros(n, np.uint8)
    for c in range(1, n):
        hole[c] = area[c] < max_area
    for x in range(w):  # components on the edge are not holes
        hole[lab[0, x]] = 0
        hole[lab[h - 1, x]] = 0
    for y in range(h):
        hole[lab[y, 0]] = 0
        hole[lab[y, w - 1]] = 0
    hole[0] = 0
    for y in range(h):
        for x in range(w):
            out[y, x] |= hole[lab[y, x]]


@numba.njit(cache=True, nogil=True)
def keep_regions(lab: np.ndarray, n: int, min_area: int, inside: np.ndarray,
                 use_inside: bool, min_fraction: float, out: np.ndarray) -> None:
    """out = keep[lab]: the labels c >= 1 of ``lab`` [H,W] int32 (n labels) with at least
    ``min_area`` pixels and, with ``use_inside``, of which at least ``min_fraction``
    (float64, ``hits >= min_fraction * area``) lie in ``inside`` [H,W] bool (the small
    region and volume steps of the clean-up); out [H,W] uint8 (same box as lab)."""
    h, w = lab.shape
    area = np.zeros(n, np.int64)
    hits = np.zeros(n, np.int64)
    for y in range(h):
        for x in range(w):
            c = lab[y, x]
            area[c] += 1
            if use_inside:
                hits[c] += inside[y, x]
    keep = np.zeros(n, np.uint8)
    for c in range(1, n):
        keep[c] = area[c] >= min_area and (
            not use_inside or np.float64(hits[c]) >= min_fraction * np.float64(area[c]))
    for y in range(h):
        for x in range(w):
            out[y, x] = keep[lab[y, x]]
