"""The cues step's compiled kernels (plugins/pose/kernels.py) against their references, on
random inputs and on a small studio frame: the amodal head windows (``amodal_window``
against ``cv2.dilate`` and ``plugins.projection.kernels.disc_window``), the volume's voxel
centres, and the int16 distance field (``signed_distance`` against the int32 kernel and
the numpy/OpenCV field). Exact equality throughout (integer and boolean arithmetic, or the
same IEEE operations in the same order)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from framework.cli import compose
from framework.pipeline import run_pipeline
from plugins.pose import kernels as K
from plugins.pose.cues import exact_edt, surface_voxels
from plugins.projection.amodal import _disc
from plugins.projection.kernels import disc_window


@pytest.fixture(scope="module")
def studio():
    """Three frames of a small studio handshake (4 cameras 160x120) up to the pose stage."""
    over = ["dataset=synthetic_handshake", "dataset.num_cameras=4", "dataset.width=160",
            "dataset.height=120", "dataset.focal=162.5", "pose=none", "frames.start=6",
            "frames.stop=9", "output.progress=false", "output.artefacts=false"]
    cfg = dict(compose(over))
    summary = run_pipeline(cfg, None, progress=False, keep_results=True)
    from framework.registry import default_registry

    ds = default_registry().build("dataset", cfg["dataset"], seed=0)
    return summary.results, ds.rig


def _dilated(px, ok, mine, y0, x0, h, w, disc, sil):
    """The reference: the person's in-image voxel pixels drawn on an image padded by the
    element, ``cv2.dilate``d, the window cut out and clipped to ``sil``."""
    r = disc.shape[0] // 2
    q = px[mine][ok[mine]]
    pad = 2 * r + 2
    img = np.zeros((h + 2 * pad, w + 2 * pad), np.uint8)
    inside = ((q[:, 0] >= x0 - pad) & (q[:, 0] < x0 + w + pad) & (q[:, 1] >= y0 - pad)
              & (q[:, 1] < y0 + h + pad))
    q = q[inside]
    img[q[:, 1] - y0 + pad, q[:, 0] - x0 + pad] = 1
    m = cv2.dilate(img, disc)[pad:pad + h, pad:pad + w].astype(bool)
    return m if sil is None else m & sil


def test_amodal_window_equals_dilation_random():
    """Random voxel pixels (repeats, some off the image), windows at the image edges and
    inside, ellipses of radius 0-6 and random (holed, asymmetric) elements, with and
    without a silhouette: the dilation's pixels, and ``disc_window``'s (elements with at
    least one cell: ``cv2.dilate`` treats an empty one as the identity; the kernels as
    no pixel)."""
    rng = np.random.default_rng(11)
    none = np.zeros((0, 0), bool)
    for trial in range(300):
        n = int(rng.integers(0, 400))
        px = np.stack([rng.integers(-5, 90, n), rng.integers(-5, 70, n)], 1).astype(np.int64)
        px[rng.random(n) < 0.3] = px[0] if n else 0  # repeated pixels
        ok = rng.random(n) < 0.85
        mine = np.flatnonzero(rng.random(n) < 0.6).astype(np.int64)
        r = int(rng.integers(0, 7))
        if trial % 3 == 0:
            disc = (rng.random((2 * r + 1, 2 * r + 1)) < 0.6).astype(np.uint8)
            # not empty (cv2.dilate reads an all-zero element as the identity)
            disc[tuple(rng.integers(0, 2 * r + 1, 2))] = 1
        else:
            disc = _disc(r)
        h, w = int(rng.integers(1, 50)), int(rng.integers(1, 50))
        y0, x0 = int(rng.integers(-10, 60)), int(rng.integers(-10, 80))
        sil = rng.random((h, w)) < 0.7 if trial % 2 else None
        got = K.amodal_window(px, ok, mine, y0, x0, h, w, disc,
                              none if sil is None else sil, sil is not None)
        np.testing.assert_array_equal(got, _dilated(px, ok, mine, y0, x0, h, w, disc, sil))
        np.testing.assert_array_equal(got, disc_window(px, ok, mine, y0, x0, h, w, disc,
                                                       none if sil is None else sil,
                                                       sil is not None))


def test_amodal_window_and_centres_on_studio_frames(studio):
    """The studio frames: ``voxel_centers`` is ``VoxelVolume.centers``, and every view's
    head-sized windows around each person's voxels equal ``disc_window``'s."""
    from plugins.projection.amodal import AmodalWindows

    results, rig = studio
    rng = np.random.default_rng(2)
    for r in results:
        vol = r.volume
        np.testing.assert_array_equal(
            K.voxel_centers(vol.indices, vol.origin, float(vol.voxel_size)), vol.centers)
        win = AmodalWindows(rig, vol, r.segmentation, r.silhouettes)
        for v in range(len(rig)):
            view = win._view(v)
            if view is None:
                continue
            px, ok, rad = view
            for p in r.segmentation.persons:
                mine = np.flatnonzero(r.segmentation.members(p))
                q = px[mine][ok[mine]]
                if not len(q):
                    continue
                for _ in range(6):
                    cx, cy = q[rng.integers(len(q))]
                    h, w = (int(x) for x in rng.integers(5, 40, 2))
                    y0, x0 = int(cy) - h // 2, int(cx) - w // 2
                    y0, x0 = max(y0, 0), max(x0, 0)
                    h, w = min(h, rig[v].height - y0), min(w, rig[v].width - x0)
                    sil = r.silhouettes[v, y0:y0 + h, x0:x0 + w]
                    np.testing.assert_array_equal(
                        K.amodal_window(px, ok, mine, y0, x0, h, w, _disc(rad), sil, True),
                        disc_window(px, ok, mine, y0, x0, h, w, _disc(rad), sil, True))


def _reference_field(occ: np.ndarray, voxel: float) -> np.ndarray:
    d = exact_edt(surface_voxels(occ))
    return (np.where(occ, -d - 0.5, d - 0.5) * voxel).astype(np.float32)


def test_signed_distance16_equals_int32_and_reference():
    """Random boxes on both sides of the int16 limit (and of ``_DIRECT_MAX``), sparse to
    full, flat and single-cell: the int16 path equals the int32 kernel and, on the small
    ones, the numpy/OpenCV field."""
    rng = np.random.default_rng(5)
    shapes = [tuple(int(s) for s in rng.integers(1, 40, 3)) for _ in range(60)]
    shapes += [(30, 22, 64), (64, 40, 64), (64, 64, 64), (65, 3, 3), (3, 65, 3),
               (3, 3, 200), (1, 1, 1), (2, 1, 3), (1, 7, 1), (100, 4, 4)]
    for shape in shapes:
        for density in (0.01, 0.3, 0.95):
            occ = rng.random(shape) < density
            if not occ.any():
                continue
            got = K.signed_distance(occ, 0.03)
            np.testing.assert_array_equal(got, K._signed_distance32(occ, 0.03))
            if occ.size < 20000:
                np.testing.assert_array_equal(got, _reference_field(occ, 0.03))


def test_signed_distance_on_studio_persons(studio):
    """Both persons' boxes of the studio frames (the int16 path): the reference field."""
    results, _ = studio
    for r in results:
        vol = r.volume
        for p in r.segmentation.persons:
            idx = vol.indices[r.segmentation.members(p)]
            if not len(idx):
                continue
            _, occ = K.occupancy_box(idx, 3)
            np.testing.assert_array_equal(K.signed_distance(occ, float(vol.voxel_size)),
                                          _reference_field(occ, float(vol.voxel_size)))
