"""The projection's speed kernels equal what they replace: the exact-integer chamfer
distance (``kern.chamfer_windows``) compares with every integer band up to
``CHAMFER_EXACT_BAND`` as cv2's 3x3 ``DIST_L2`` distance does, on random masks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from plugins.projection import kernels as kern


def _random_mask(rng: np.random.Generator, h: int, w: int, mode: int) -> np.ndarray:
    """bool [h,w]: scattered pixels (mode 0), a few discs (1) or their complement (2)."""
    if mode == 0:
        return rng.random((h, w)) < rng.choice([0.0005, 0.003, 0.02, 0.2])
    yy, xx = np.mgrid[:h, :w]
    m = np.zeros((h, w), bool)
    for _ in range(int(rng.integers(1, 4))):
        cy, cx, r = rng.integers(0, h), rng.integers(0, w), rng.integers(1, 40)
        m |= (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    return ~m if mode == 2 else m


@pytest.mark.parametrize("seed", range(3))
def test_chamfer_window_compares_with_bands_as_cv2(seed):
    """``_chamfer_window`` on a window of a larger mask: cv2's distance on that window
    (to within 1e-3 px) and the same answer to ``<= band`` for every band 1..64; the
    rest of the output is left alone."""
    rng = np.random.default_rng(seed)
    for trial in range(40):
        h, w = int(rng.integers(1, 160)), int(rng.integers(1, 120))
        single = _random_mask(rng, h, w, trial % 3)
        r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        r1, c1 = int(rng.integers(r0 + 1, h + 1)), int(rng.integers(c0 + 1, w + 1))
        ref = cv2.distanceTransform(np.logical_not(single[r0:r1, c0:c1]).view(np.uint8),
                                    cv2.DIST_L2, 3)
        out = np.full((h, w), np.nan, np.float32)
        kern._chamfer_window(single, r0, r1, c0, c1,
                             np.empty((r1 - r0 + 2) * (c1 - c0 + 2), np.int32), out)
        got = out[r0:r1, c0:c1]
        rest = np.ones((h, w), bool)
        rest[r0:r1, c0:c1] = False
        assert np.isnan(out[rest]).all()
        far = ref > 1e6  # no set pixel in the window: cv2's FLT_MAX, ours > any band
        assert (got[far] > kern.CHAMFER_EXACT_BAND).all()
        np.testing.assert_allclose(got[~far], ref[~far], atol=1e-3)
        for band in range(1, kern.CHAMFER_EXACT_BAND + 1):
            assert np.array_equal(got <= band, ref <= band), (trial, band)


def test_exact_band_has_no_ties():
    """No sum of the chamfer's two steps equals an integer band up to
    ``CHAMFER_EXACT_BAND``, and the nearest lies farther from it than float32 rounding
    moves cv2's sums of up to band / 0.955 + 2 steps."""
    hv, dg = kern.CHAMFER_HV, kern.CHAMFER_DIAG
    for band in range(1, kern.CHAMFER_EXACT_BAND + 1):
        target = 10000 * band
        n = np.arange(target // dg + 3)[:, None]
        m = np.arange((target + 2 * hv) // hv + 3)[None, :]
        gap = np.abs(hv * m + dg * n - target).min()
        err = (band / 0.955 + 2) * (np.spacing(np.float32(2 * band)) / 2 + 2e-8)
        assert gap * 1e-4 > err, band


def test_chamfer_windows_equal_the_cv2_windows():
    """``chamfer_windows``: the windows of ``Visible._distances``' cv2 path (its code for
    bands above ``CHAMFER_EXACT_BAND``, run here at band 20) and, inside them, the same
    comparisons with the band."""
    from plugins.projection.visible import Visible

    rng = np.random.default_rng(7)
    h, w, P = 140, 170, 3
    yy, xx = np.mgrid[:h, :w]
    for _ in range(4):
        crops = np.zeros((P, h, w), np.uint8)
        for k in range(P):
            for _ in range(3):
                cy, cx = rng.integers(15, h - 15), rng.integers(15, w - 15)
                crops[k][(yy - cy) ** 2 + (xx - cx) ** 2 <= rng.integers(5, 30) ** 2] = 1
        single, own, _ = kern.owners_rows(crops)
        has = own[:, 1] > 0
        st = Visible(band_px=20)
        dist, windows = st._distances(single, own, has)
        old = kern.CHAMFER_EXACT_BAND
        try:  # the cv2 path of ``_distances``
            kern.CHAMFER_EXACT_BAND = 0
            ref, ref_windows = st._distances(single, own, has)
        finally:
            kern.CHAMFER_EXACT_BAND = old
        assert np.array_equal(windows, ref_windows) and windows.any()
        for k in range(P):
            r0, r1, c0, c1 = windows[k]
            a, b = dist[k, r0:r1, c0:c1], ref[k, r0:r1, c0:c1]
            assert np.array_equal(a <= 20, b <= 20)
