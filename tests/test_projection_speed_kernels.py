"""The projection's speed kernels equal what they replace: the exact-integer chamfer
distance (``kern.chamfer_windows``) compares with every integer band up to
``CHAMFER_EXACT_BAND`` as cv2's 3x3 ``DIST_L2`` distance does, on random masks; the
compiled fill equals ``Visible._fill``; ``kern.view_crop`` equals the person boxes and
row labels it strings together. (The whole stage against the numpy reference, on random
scenes and a studio frame: ``test_projection_kernels.py``.)"""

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
        kern._chamfer_window(single, r0, r1, c0, c1, np.zeros(r1 - r0, np.int64),
                             np.full(r1 - r0, c1 - c0, np.int64),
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


@pytest.mark.parametrize("band", [3, 8, 20, 64])
def test_chamfer_windows_answer_the_band_as_cv2_at_the_others_pixels(band):
    """``chamfer_windows`` (windows of ``Visible._distances``' cv2 path, transforms over
    the pixels near two persons): at every pixel of another person, where its distances
    are read, "within the band" as cv2's transform of the whole crop says (outside the
    window: never within); the windows are the cv2 path's."""
    from plugins.projection.visible import Visible

    rng = np.random.default_rng(band)
    h, w, P = 140, 170, 3
    yy, xx = np.mgrid[:h, :w]
    for trial in range(6):
        crops = np.zeros((P, h, w), np.uint8)
        for k in range(P):  # a few discs and bars each, near, touching or overlapping
            for _ in range(3):
                cy, cx = rng.integers(10, h - 10), rng.integers(10, w - 10)
                if rng.random() < 0.7:
                    crops[k][(yy - cy) ** 2 + (xx - cx) ** 2 <= rng.integers(4, 35) ** 2] = 1
                else:
                    crops[k][cy:cy + rng.integers(2, 60), cx:cx + rng.integers(2, 9)] = 1
        if trial == 0:
            crops[2] = 0  # two persons
        single, own, spans = kern.owners_rows(crops)
        has = own[:, 1] > 0
        st = Visible(band_px=band)
        reach = int(band / 0.955) + 2
        dist, windows = kern.chamfer_windows(single, own, spans, has, reach)
        old = kern.CHAMFER_EXACT_BAND
        try:  # the cv2 path of ``_distances``
            kern.CHAMFER_EXACT_BAND = 0
            _, ref_windows = st._distances(single, own, has, spans)
        finally:
            kern.CHAMFER_EXACT_BAND = old
        assert np.array_equal(windows, ref_windows)
        read = 0
        for k in np.flatnonzero(has):
            full = cv2.distanceTransform(np.logical_not(single[k]).view(np.uint8),
                                         cv2.DIST_L2, 3)
            others = single[[j for j in range(P) if j != k]].any(axis=0)
            r0, r1, c0, c1 = windows[k]
            inwin = np.zeros((h, w), bool)
            inwin[r0:r1, c0:c1] = True
            got = inwin & (np.where(inwin, dist[k], np.inf) <= band)
            assert np.array_equal(got[others], (full <= band)[others]), (trial, k)
            read += int((full[others] <= band).sum())
        assert trial == 0 or read > 0


@pytest.mark.parametrize("seed", range(4))
def test_compiled_fill_equals_fill(seed):
    """``Visible._fill_compiled`` (``kern.fill_sources`` + cv2 + ``kern.fill_apply``)
    gives the crops of ``Visible._fill``: ties to all nearest persons, nothing beyond
    ``fill_px``."""
    from plugins.projection.visible import Visible

    rng = np.random.default_rng(30 + seed)
    h, w, P = 90, 120, 3
    for trial in range(10):
        crops = (rng.random((P, h, w)) < rng.choice([0.002, 0.01, 0.05])).astype(np.uint8)
        if trial == 0:
            crops[1] = crops[0]  # ties everywhere
        free = np.argwhere(crops.sum(axis=0) == 0)[:, ::-1]  # (x, y)
        miss = free[rng.random(len(free)) < rng.choice([0.001, 0.02, 0.3])]
        if trial == 1:
            miss = miss[:1]
        if not len(miss):
            continue
        st = Visible(fill_px=float(rng.choice([1.0, 2.5, 8.0])))
        want = {p: crops[k].copy() for k, p in enumerate((1, 2, 5))}
        st._fill(want, miss.copy(), (1, 2, 5))
        got = crops.copy()
        st._fill_compiled(got, np.ascontiguousarray(miss))
        for k, p in enumerate((1, 2, 5)):
            assert np.array_equal(got[k], want[p]), (trial, p)


@pytest.mark.parametrize(("dual", "distortion"), [(False, False), (True, True)])
def test_view_crop_equals_the_boxes_and_row_labels(dual, distortion):
    """``kern.view_crop``: ``_person_boxes`` of every person, the crop spanning them and
    ``crop_labels_rows`` on its silhouettes (and without silhouettes), on random scenes."""
    from plugins.projection.visible import _person_boxes
    from tests.test_projection_kernels import _random_scene

    rig, volume, seg, silhouettes, _ = _random_scene(3, dual=dual, distortion=distortion)
    member = {p: seg.members(p) for p in seg.persons}
    pers = np.array(seg.persons, np.int64)
    secondary = (np.zeros_like(seg.labels) if seg.secondary is None
                 else seg.secondary.astype(np.int16))
    seen = 0
    for v, cam in enumerate(rig):
        want = _person_boxes(cam, volume.centers, member, 2)
        for use in (True, False):
            box, crops, px, miss, amb = kern.view_crop(
                volume.centers, seg.labels, secondary, pers, cam.R, cam.t, cam.K,
                cam.dist, cam.width, cam.height, 2, silhouettes, v, use)
            if not want:
                assert box[2] < 0
                continue
            b = np.array(list(want.values()))
            x0, y0 = b[:, :2].min(axis=0)
            x1, y1 = b[:, 2:].max(axis=0)
            assert box.tolist() == [x0, y0, x1, y1]
            local = np.full((len(pers), 4), -1, np.int64)
            for k, p in enumerate(seg.persons):
                if p in want:
                    local[k] = np.array(want[p]) - (x0, y0, x0, y0)
            inside = (np.ascontiguousarray(silhouettes[v, y0:y1, x0:x1]) if use
                      else np.zeros((y1 - y0, x1 - x0), bool))
            ref = kern.crop_labels_rows(inside, use, local, pers)
            assert all(np.array_equal(a, c) for a, c in zip(ref, (crops, px, miss),
                                                             strict=True))
            assert amb.shape == inside.shape and not amb.any()
            seen += 1
    assert seen >= 4


def test_owners_rows_of_two_persons_equal_numpy():
    """``owners_rows``' two-person pass: ``Visible._single``, the boxes and the row spans
    of the numpy reference (``_np_owners``), as its general pass (three planes, one
    empty)."""
    from tests.test_projection_kernels import _np_owners

    rng = np.random.default_rng(5)
    for trial in range(6):
        h, w = int(rng.integers(1, 60)), int(rng.integers(1, 80))
        crops = (rng.random((2, h, w)) < rng.choice([0.0, 0.05, 0.4, 0.9])).astype(np.uint8)
        if trial == 1:
            crops[:, : h // 2] = 0  # empty rows
        got = kern.owners_rows(crops)
        assert all(np.array_equal(a, b) for a, b in zip(_np_owners(crops), got, strict=True))
        general = kern.owners_rows(np.concatenate([crops, np.zeros((1, h, w), np.uint8)]))
        assert all(np.array_equal(a[:2], b) for a, b in zip(general, got, strict=True))
