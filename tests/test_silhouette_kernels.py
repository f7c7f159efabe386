"""The compiled silhouette kernels against their numpy reference: the plate test
(``PlateTest(..., kernels="numba")``), the medians, the fused clean-up, and the
background plugin with ``kernels=numba`` vs ``numpy`` on a studio take (the same masks,
bit for bit)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from framework.data import MultiViewFrame
from framework.registry import default_registry
from framework.stages import FrameResult
from plugins.dataset import motions
from plugins.dataset.synthetic import SyntheticStudio
from plugins.pose.kinematics import Skeleton
from plugins.silhouette import kernels
from plugins.silhouette.background import clean_mask
from plugins.silhouette.plates import PlateTest
from plugins.silhouette.regions import keep_volume_regions

H, W = 96, 128


def scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(plate, image) [H,W,3] uint8: a textured plate; the image has a cast shadow (the
    plate darkened, texture kept), a flat dark-grey patch (dim, no texture), a red
    object, a global gain and noise, so that every branch of the test is taken."""
    low = rng.uniform(40, 220, size=(H // 8, W // 8, 3)).astype(np.float32)
    plate = cv2.resize(low, (W, H), interpolation=cv2.INTER_CUBIC)
    plate += 20 * np.sin(np.arange(W) / 2.5)[None, :, None]
    wall = 180 * (1 + 0.08 * np.sin(np.arange(40) / 1.5))  # a grey wall, textured
    plate[10:40, 80:120] = wall[None, :, None]
    plate = np.clip(plate, 0, 255)
    img = plate.copy()
    img[60:90, 10:70] *= 0.6  # shadow
    img[10:40, 80:120] = 0.7 * 180  # a dark grey shirt before it: dim, flat
    img[20:55, 20:50] = (200, 50, 40)  # object
    img = img * rng.uniform(0.97, 1.03, size=3) + rng.normal(0, 3, size=img.shape)
    noisy_plate = plate + rng.normal(0, 2, size=plate.shape)
    return (np.clip(noisy_plate, 0, 255).astype(np.uint8),
            np.clip(img, 0, 255).astype(np.uint8))


THRESHOLDS = {
    "python floats": lambda rng: (8.0, 12.0),
    "numpy float64 scalars": lambda rng: (np.float64(7.3), np.float64(11.9)),
    "[H,W] float64 maps": lambda rng: (rng.uniform(5, 12, (H, W)), rng.uniform(8, 16, (H, W))),
    "[H,W] float32 maps": lambda rng: (rng.uniform(5, 12, (H, W)).astype(np.float32),
                                       rng.uniform(8, 16, (H, W)).astype(np.float32)),
}


@pytest.mark.parametrize("thresholds", list(THRESHOLDS))
@pytest.mark.parametrize("normalise", [False, True])
@pytest.mark.parametrize("dim_max", [None, 0.8])
@pytest.mark.parametrize("noise_sigmas", [0.0, 3.0])
def test_plate_test_kernel_equals_reference(thresholds, normalise, dim_max, noise_sigmas):
    rng = np.random.default_rng(len(thresholds) + 7 * normalise)
    for _ in range(3):
        plate, img = scene(rng)
        test = PlateTest(plate)
        chroma, bright = THRESHOLDS[thresholds](rng)
        kw = dict(chroma_threshold=chroma, brightness_threshold=bright, shadow_min=0.4,
                  bright_max=1.25, normalise=normalise, dim_max=dim_max, shadow_ncc=0.6,
                  noise_sigmas=noise_sigmas)
        ref = test(img, **kw)
        got = test(img, **kw, kernels="numba")
        assert got.dtype == bool and got.shape == (H, W)
        assert 0.05 < ref.mean() < 0.8  # the scene has foreground and background
        np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("factor", [1 - 4e-16, 1 - 1e-16, 1.0, 1 + 1e-16, 1 + 4e-16])
def test_chroma_thresholds_at_each_pixels_own_value(factor):
    """A float64 threshold map set to each pixel's own chroma distortion (times 1 +- a
    few float64 ulps, finer than float32): the kernel's float32 comparison (with the
    largest float32 below the threshold) decides every pixel as the reference does."""
    plate, img = scene(np.random.default_rng(11))
    test = PlateTest(plate)
    i = img.astype(np.float32)
    ones = np.ones((1, 3), dtype=np.float32)
    ib = cv2.transform(cv2.multiply(i, test.b), ones)
    ii = cv2.transform(cv2.multiply(i, i), ones)
    c = np.maximum(ii - ib * ib / test.bb, 1e-3).astype(np.float64)
    kw = dict(chroma_threshold=np.sqrt(c) * factor, brightness_threshold=1e6,
              shadow_min=0.4, bright_max=1.25)
    ref = test(img, **kw)
    assert 0 < ref.mean() < 1 or factor != 1.0
    np.testing.assert_array_equal(test(img, **kw, kernels="numba"), ref)


def test_the_dim_branch_is_exercised():
    """The dark flat patch is foreground only through the dim test (texture absent),
    the shadow stays background; the kernel agrees pixel for pixel."""
    plate, img = scene(np.random.default_rng(3))
    test = PlateTest(plate)
    kw = dict(chroma_threshold=8.0, brightness_threshold=12.0, shadow_min=0.4,
              bright_max=1.25, normalise=True, shadow_ncc=0.6)
    with_dim = test(img, **kw, dim_max=0.8, kernels="numba")
    without = test(img, **kw, dim_max=None, kernels="numba")
    assert with_dim[15:35, 85:115].mean() > 0.9 > without[15:35, 85:115].mean()
    assert with_dim[65:85, 15:65].mean() < 0.1
    np.testing.assert_array_equal(with_dim, test(img, **kw, dim_max=0.8))


@pytest.mark.parametrize("seed", range(4))
def test_texture_window_at_the_image_edges(seed):
    """The shadow's texture test runs only in a window around the dim pixels (box sums
    clipped to the image there): dim patches, flat or textured, at the corners, along
    the edges and inside (one pixel to a few tens) give the reference's mask."""
    rng = np.random.default_rng(seed)
    for _ in range(12):
        plate = rng.uniform(60, 230, (H, W, 3)).astype(np.float32)
        plate = cv2.GaussianBlur(plate, (0, 0), float(rng.uniform(0.5, 3)))
        img = plate.copy()
        for _ in range(rng.integers(1, 4)):
            ph, pw = (int(v) for v in rng.integers(1, 30, 2))
            y = int(rng.choice([0, H - ph, rng.integers(0, H - ph + 1)]))
            x = int(rng.choice([0, W - pw, rng.integers(0, W - pw + 1)]))
            patch = img[y:y + ph, x:x + pw]
            if rng.random() < 0.5:  # flat: a dark shirt
                patch[:] = 0.65 * patch.mean(axis=(0, 1))
            else:  # the plate darkened: a shadow
                patch *= 0.65
        img = img + rng.normal(0, 2, img.shape)
        plate, img = (np.clip(a, 0, 255).astype(np.uint8) for a in (plate, img))
        test = PlateTest(plate)
        kw = dict(chroma_threshold=8.0, brightness_threshold=12.0, shadow_min=0.4,
                  bright_max=1.25, normalise=bool(rng.random() < 0.5), dim_max=0.8,
                  shadow_ncc=0.6, noise_sigmas=float(rng.choice([0.0, 3.0])))
        np.testing.assert_array_equal(test(img, **kw, kernels="numba"), test(img, **kw))


@pytest.mark.parametrize("n", [1, 2, 3, 8, 101, 1000, 19200])
def test_median_equals_numpy(n):
    rng = np.random.default_rng(n)
    for t in range(12):
        x = rng.normal(size=n).astype(np.float32)
        if t >= 6:  # positive, as the gain's ratios and the noise's distances
            x = rng.uniform(0.0, 2.0, size=n).astype(np.float32) ** 3
        if t % 2:
            x = np.round(3 * x).astype(np.float32)  # ties
        if t in (4, 10):
            x.sort()
        y = x.copy()
        got = kernels._median32(y)
        np.testing.assert_array_equal(y, x)  # left as it was
        assert np.float32(got).tobytes() == np.median(x).tobytes() or (
            got == 0 and np.median(x) == 0)  # bit for bit (a zero may be -0 or +0)


def test_fused_cleanup_equals_clean_then_keep_volume_regions():
    rng = np.random.default_rng(5)
    for _ in range(20):
        mask = np.zeros((H, W), np.uint8)
        for _ in range(rng.integers(0, 12)):
            c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
            ax = (int(rng.integers(1, 25)), int(rng.integers(1, 25)))
            cv2.ellipse(mask, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        mask = mask.astype(bool) ^ (rng.random((H, W)) < 0.03)  # holes and specks
        inside = np.zeros((H, W), bool)
        inside[:, int(rng.integers(0, W)):] = True
        params = dict(open_px=1, close_px=2, fill_holes_area=40,
                      min_area=int(rng.choice([0, 30])))
        ref = clean_mask(mask, **params)
        if ref.any():
            ref = keep_volume_regions(ref, inside, 0.5)
        got = clean_mask(mask, **params, inside=inside, min_fraction=0.5)
        np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_cleanup_equals_the_opencv_statistics(seed):
    """``clean_mask(kernels="numba")`` (opening and closing only near the foreground,
    holes and small regions from ``fill_holes`` / ``keep_regions`` on OpenCV's labels)
    equals the reference (whole-image morphology, OpenCV's component statistics), on
    random blobs with holes and specks, one touching the image border."""
    rng = np.random.default_rng(seed)
    for _ in range(20):
        mask = np.zeros((H, W), np.uint8)
        for _ in range(rng.integers(0, 12)):
            c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
            ax = (int(rng.integers(1, 30)), int(rng.integers(1, 30)))
            cv2.ellipse(mask, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        cv2.circle(mask, (0, H // 2), 15, 1, 3)  # a ring cut by the border
        mask = mask.astype(bool) ^ (rng.random((H, W)) < rng.choice([0.0, 0.03, 0.2]))
        params = dict(open_px=int(rng.integers(0, 3)), close_px=int(rng.integers(0, 4)),
                      fill_holes_area=int(rng.choice([0, 5, 40, 400])),
                      min_area=int(rng.choice([0, 1, 30])))
        ref = clean_mask(mask, **params)
        got = clean_mask(mask, **params, kernels="numba")
        np.testing.assert_array_equal(got, ref, err_msg=str(params))
    assert not clean_mask(np.zeros((H, W), bool), 1, 2, 400, 150, kernels="numba").any()


@pytest.fixture(scope="module")
def studio():
    """A small studio take (4 cameras 200x150, two people walking) and its plates."""
    sks = [Skeleton(height=1.75), Skeleton(height=1.65)]
    n = 6
    poses = np.stack([motions.walk_by(sks[0], n, y=-0.5, x0=-1.0, x1=1.0),
                      motions.walk_by(sks[1], n, y=0.6, x0=0.8, x1=-0.8)], axis=1)
    ds = SyntheticStudio("kernels", sks, poses, 10.0, seed=0, num_cameras=4, width=200,
                         height=150, focal=200.0)
    return ds, [ds[i] for i in range(len(ds))]


@pytest.mark.parametrize("method", ["plate", "estimate"])
def test_background_plugin_same_masks_with_both_kernels(studio, method):
    ds, frames = studio
    info = ds.info()
    info.frame = frames.__getitem__
    stages = {}
    for k in ("numpy", "numba"):
        stage = default_registry().build("silhouette", {"name": "background",
                                                        "method": method, "kernels": k})
        stage.prepare(ds.rig, info)
        stage.reset()
        stages[k] = stage
    for f in frames:
        frame = FrameResult(frame=MultiViewFrame(f.index, f.time, f.images))
        ref, got = (stages[k](frame) for k in ("numpy", "numba"))
        assert ref.any()
        np.testing.assert_array_equal(got, ref)
