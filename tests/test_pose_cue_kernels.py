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

from plugins.pose import kernels as K
from plugins.pose.cues import exact_edt, surface_voxels
from plugins.projection.amodal import _disc
from plugins.projection.kernels import disc_window
from tests.conftest import small_studio_until_pose


@pytest.fixture(scope="module")
def studio():
    """Three frames of a small studio handshake (4 cameras 160x120) up to the pose stage."""
    results, rig, _ = small_studio_until_pose(6, 9)
    return results, rig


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
        if trial % 2:  # clipped: the window inside the silhouette plane
            y0, x0 = int(rng.integers(0, 60)), int(rng.integers(0, 80))
            plane = rng.random((y0 + h + int(rng.integers(0, 5)),
                                x0 + w + int(rng.integers(0, 5)))) < 0.7
            sil = plane[y0:y0 + h, x0:x0 + w]
        else:  # the window anywhere, partly off the image too
            y0, x0 = int(rng.integers(-10, 60)), int(rng.integers(-10, 80))
            plane, sil = none, None
        args = (px, ok, mine, y0, x0, h, w, disc, plane, sil is not None)
        got, hit = K.amodal_window(*args, np.uint8(1))
        img, hit255 = K.amodal_window(*args, np.uint8(255))
        got = got.view(bool)
        np.testing.assert_array_equal(got, _dilated(px, ok, mine, y0, x0, h, w, disc, sil))
        np.testing.assert_array_equal(img, got.astype(np.uint8) * np.uint8(255))
        assert hit == hit255 == bool(got.any())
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
                    got = K.amodal_window(px, ok, mine, y0, x0, h, w, _disc(rad),
                                          r.silhouettes[v], True, np.uint8(1))[0].view(bool)
                    np.testing.assert_array_equal(
                        got, disc_window(px, ok, mine, y0, x0, h, w, _disc(rad), sil, True))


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


def _refine_head_reference(rig, masks, guess, radius, min_views=2):
    """The head refinement as it was written before its speed-ups (main at 784465a): numpy
    projections, ``Camera.ray`` per view, the full masks."""
    import math

    guess = np.asarray(guess, dtype=float)
    origins, dirs = [], []
    uvs, depths = rig.project_with_depth(guess[None])
    for v, cam in enumerate(rig):
        (u, vv), depth = uvs[v, 0], depths[v, 0]
        if not (depth > 0 and np.isfinite(u) and np.isfinite(vv)):
            continue
        r = 0.5 * (cam.K[0, 0] + cam.K[1, 1]) * radius / depth
        w = int(np.ceil(2.5 * r))
        x0, y0 = int(round(u)) - w, int(round(vv)) - w
        xc, yc = max(x0, 0), max(y0, 0)
        crop = masks[v][yc:y0 + 2 * w + 1, xc:x0 + 2 * w + 1]
        if crop.size == 0 or not crop.any():
            continue
        img = cv2.GaussianBlur(crop.astype(np.uint8) * 255, (5, 5), 1.5)
        circles = cv2.HoughCircles(img, cv2.HOUGH_GRADIENT, dp=1, minDist=max(r, 1.0),
                                   param1=100, param2=max(4, int(0.5 * r)),
                                   minRadius=int(0.7 * r), maxRadius=math.ceil(1.4 * r))
        if circles is None:
            continue
        c = circles[0, :, :2] + np.array([xc, yc])
        gaps = np.hypot(c[:, 0] - u, c[:, 1] - vv)
        k = int(np.argmin(gaps))
        if gaps[k] > r:
            continue
        o, d = cam.ray(c[k][None])
        origins.append(o)
        dirs.append(d[0])
    if len(dirs) < min_views:
        return None
    proj = np.eye(3)[None] - np.einsum("ni,nj->nij", np.array(dirs), np.array(dirs))
    return np.linalg.solve(proj.sum(axis=0), np.einsum("nij,nj->i", proj, np.array(origins)))


@pytest.mark.parametrize("distorted", [False, True])
def test_refine_head_equals_reference(studio, distorted):
    """The head refinement (rig tables, Python-float projection and circle choice, one
    norm call; from the full masks and from the windows' 0/255 images) gives the
    straightforward version's head bit for bit, at the face blobs and at guesses moved
    around them; with a lens distortion on one camera too (every view then takes the
    distortion polynomial, as ``camera_pixels``)."""
    from dataclasses import replace

    from framework.geometry import CameraRig
    from plugins.pose.cues import HeadImages, add_refined_head, person_cues, refine_head
    from plugins.pose.kinematics import Skeleton
    from plugins.projection.amodal import AmodalWindows, project_person_masks

    results, rig = studio
    if distorted:
        cams = list(rig.cameras)
        cams[1] = replace(cams[1], dist=np.array([-0.05, 0.01, 0.001, -0.001, 0.0]))
        rig = CameraRig(cams)
    rng = np.random.default_rng(4)
    radius = float(Skeleton(height=1.75).radii[4])
    found = 0
    for r in results:
        full = project_person_masks(rig, r.volume, r.segmentation, r.silhouettes)
        win = AmodalWindows(rig, r.volume, r.segmentation, r.silhouettes)
        for p, m in full.items():
            face = person_cues(r, p, False, False).blobs.get("face")
            if face is None:
                continue
            for guess in [face] + [face + rng.normal(0, 0.04, 3) for _ in range(4)]:
                ref = _refine_head_reference(rig, m, guess, radius)
                a = refine_head(rig, m, guess, radius)
                b = refine_head(rig, HeadImages(win, p), guess, radius)
                assert (ref is None) == (a is None) == (b is None)
                if ref is not None:
                    found += 1
                    np.testing.assert_array_equal(a, ref)
                    np.testing.assert_array_equal(b, ref)
            sk = Skeleton(height=1.75)
            c1, c2 = person_cues(r, p, False, False), person_cues(r, p, False, False)
            add_refined_head(c1, rig, full, sk)
            add_refined_head(c2, rig, win, sk)
            assert c1.blobs.keys() == c2.blobs.keys()
            if "head" in c1.blobs:
                np.testing.assert_array_equal(c1.blobs["head"], c2.blobs["head"])
    assert found > 0


def test_refine_head_empty_rig_and_mask_count():
    """No cameras: no head; a mask count that is not the rig's: the error, as before."""
    from framework.geometry import CameraRig
    from plugins.pose.cues import refine_head

    assert refine_head(CameraRig([]), np.zeros((0, 4, 4), bool), np.zeros(3), 0.1) is None
    with pytest.raises(ValueError, match="masks"):
        refine_head(CameraRig([]), np.zeros((1, 4, 4), bool), np.zeros(3), 0.1)
