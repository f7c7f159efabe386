"""A still person whose head is in every plate (it never moved) and whose head colour is
common in the room, so no rare colour marks it: the head caps of the static-object
removal (``cap_grid``, ``remove_static(caps=...)``). Six ring cameras over an analytic
scene: a tiled floor, grey walls with a brown poster beyond the capture volume, a blue
column (the body, rare in the room) with a brown ball on top (the head)."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.dataset.studio_render import ring_rig
from plugins.silhouette.plates import cap_grid, estimate_plates

WALL, BROWN, BLUE = (150.0, 150.0, 155.0), (110.0, 70.0, 45.0), (40.0, 60.0, 170.0)
AXIS, RADIUS, BODY_TOP, HEAD_Z, HEAD_R = np.array([0.2, -0.1]), 0.18, 1.45, 1.58, 0.13
BOUNDS = np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 2.0]])
CAPS = (1.0, 1.9, 0.3, 0.05)


def _render(cam, person: bool, rng: np.random.Generator | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """[H,W,3] uint8 image and [H,W] bool head mask of one view."""
    h, w = cam.height, cam.width
    rr, cc = np.mgrid[0:h, 0:w]
    o, d = cam.ray(np.stack([cc.ravel(), rr.ravel()], axis=1).astype(float))
    rgb = np.tile(np.array(WALL), (len(d), 1))
    rgb[rr.ravel() < h // 8] = BROWN  # a poster beyond the volume: brown is no rare colour
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[:, 2]
    floor = np.isfinite(t) & (t > 0) & (t < 12.0)
    fp = o + np.where(floor, t, 0)[:, None] * d
    odd = (np.floor(fp[:, 0] / 0.4) + np.floor(fp[:, 1] / 0.4)) % 2 == 1
    rgb[floor] = np.where(odd[floor, None], [200, 195, 185], [95, 90, 85])
    head = np.zeros(len(d), bool)
    if person:
        p = o[:2] - AXIS
        a = (d[:, :2] ** 2).sum(1)
        b = 2 * d[:, :2] @ p
        disc = b * b - 4 * a * (p @ p - RADIUS ** 2)
        with np.errstate(invalid="ignore"):
            tc = (-b - np.sqrt(disc)) / (2 * a)
        z = o[2] + tc * d[:, 2]
        body = (disc > 0) & (tc > 0) & (z >= 0) & (z <= BODY_TOP)
        q = o - np.array([AXIS[0], AXIS[1], HEAD_Z])
        bh = d @ q
        dd = (d * d).sum(1)
        dh = bh ** 2 - dd * (q @ q - HEAD_R ** 2)
        with np.errstate(invalid="ignore"):
            th = (-bh - np.sqrt(dh)) / dd
        head = (dh > 0) & (th > 0) & (~body | (th < tc))
        rgb[body] = BLUE
        rgb[head] = BROWN
    if rng is not None:
        rgb = rgb + rng.normal(0, 2.0, rgb.shape)
    img = np.clip(rgb, 0, 255).reshape(h, w, 3).astype(np.uint8)
    return img, head.reshape(h, w)


@pytest.fixture(scope="module")
def scene():
    rig = ring_rig(6, radius=4.0, camera_height=2.2, width=200, height=150, focal=150.0)
    cams = list(rig)
    rng = np.random.default_rng(0)
    k = 6  # he never moves: every sample shows him
    frames = [np.stack([_render(c, True, rng)[0] for c in cams]) for _ in range(k)]
    heads = [_render(c, True)[1] for c in cams]
    clean = [_render(c, False)[0] for c in cams]
    return cams, frames, heads, clean


def _head_kept(ests, heads, clean) -> np.ndarray:
    """Per view: the share of the head's pixels where the plate is far from the clean
    background (> 30 grey levels in some channel)."""
    out = []
    for est, head, bg in zip(ests, heads, clean, strict=True):
        err = np.abs(est.plate.astype(int) - bg.astype(int)).max(axis=-1)
        out.append(float(np.mean(err[head] > 30)))
    return np.array(out)


def test_head_caps_take_a_still_head_out_of_the_plates(scene):
    cams, frames, heads, clean = scene
    assert all(h.sum() > 40 for h in heads)
    kw = dict(cams=cams, bounds=BOUNDS, hull_passes=1, floor=False, work_size=200)
    without, _ = estimate_plates(lambda i: frames[i], len(frames), len(cams), len(frames),
                                 **kw)
    kept = _head_kept(without, heads, clean)
    assert kept.min() > 0.8, kept  # the body's rare blue goes, the brown head stays
    ests, _ = estimate_plates(lambda i: frames[i], len(frames), len(cams), len(frames),
                              caps=CAPS, **kw)
    kept = _head_kept(ests, heads, clean)
    assert np.median(kept) < 0.2 and kept.max() < 0.4, kept
    import cv2

    for est, w, head, bg in zip(ests, without, heads, clean, strict=True):
        # beyond the head (grown) the plates are as good as those without the caps
        far = cv2.dilate(head.astype(np.uint8), np.ones((15, 15), np.uint8)) == 0
        bad = [np.mean(np.abs(e.plate.astype(int) - bg.astype(int)).max(-1)[far] > 30)
               for e in (est, w)]
        assert bad[0] <= bad[1] + 0.002, bad


def test_cap_grid_sits_on_crowns_only():
    voxel = 0.05
    shape = [40, 40, 44]  # 2.0 x 2.0 x 2.2 m
    zs = (np.arange(shape[2]) + 0.5) * voxel
    grid = np.zeros(shape, bool)
    grid[8:14, 8:14, :29] = True  # a person without his head: top 1.425 m
    grid[10:12, 10:12, 29:33] = True  # ... his neck to 1.625 m
    grid[28:32, 28:32, :38] = True  # a tall column: top 1.875 m (a person, head on)
    grid[28:30, 5:8, 10:44] = True  # a pole to the ceiling, off the floor: no person
    grid[20:22, 20:22, :10] = True  # a box on the floor, 0.5 m: under the lowest top
    cap = cap_grid(grid, zs, voxel, CAPS)
    assert not (cap & grid).any()
    # over the neck, from 1.675 m up to 0.3 m higher, and a voxel beside it
    neck = cap[10:12, 10:12]
    assert neck[:, :, (zs > 1.65) & (zs <= 1.93)].all()
    assert not neck[:, :, zs > 1.94].any() and not neck[:, :, zs < 1.65].any()
    assert cap[9, 10, zs > 1.63].sum() == 6 and cap[12, 11, zs > 1.63].sum() == 6
    # the shoulders are no crown: below the neck's top by more than 0.15 m
    assert not cap[8, 8].any() and not cap[13, 13].any()
    assert cap[28:32, 28:32, 38:44].all()  # the tall column's cap (to the grid's top)
    assert not cap[28:30, 5:8].any() and not cap[20:22, 20:22].any()
    assert not cap[:, :, zs < 1.0].any()
    assert not cap_grid(np.zeros(shape, bool), zs, voxel, CAPS).any()
