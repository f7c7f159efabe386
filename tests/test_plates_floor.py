"""The floor-consistency cue of the plate estimation: a person who never moved, dressed
in the floor's own colours (a white shirt and brown trousers on white and brown tiles),
is in every plate and has no rare colour; the other views show the floor behind him.
Six ring cameras over an analytic scene: a tiled floor, grey walls, a standing cylinder.
(What the cue does for the plates of the varied studio is measured by
``experiments/generalisation.py``; tests/test_plates_static.py runs the whole removal.)
Last, ``floor_transfer`` filling a guessed floor from the one view that sees it."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.dataset.studio_render import ring_rig
from plugins.silhouette.plates import floor_anomaly

WHITE, BROWN, WALL = (215.0, 210.0, 200.0), (150.0, 140.0, 130.0), (120.0, 120.0, 130.0)
AXIS, RADIUS, TOP, TILE = np.array([0.3, 0.2]), 0.25, 1.7, 0.5
BOUNDS = np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 2.0]])


def _floor_rgb(xy: np.ndarray) -> np.ndarray:
    odd = (np.floor(xy[:, 0] / TILE) + np.floor(xy[:, 1] / TILE)) % 2 == 1
    return np.where(odd[:, None], np.array(BROWN), np.array(WHITE))


def _render(cam, person: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[H,W,3] uint8 image, [H,W] bool person mask and [H,W] bool "floor behind that the
    other views can see" mask of one view (the floor, but not within 0.4 m of the
    cylinder's axis: there the other views see him too)."""
    h, w = cam.height, cam.width
    rr, cc = np.mgrid[0:h, 0:w]
    o, d = cam.ray(np.stack([cc.ravel(), rr.ravel()], axis=1).astype(float))
    rgb = np.tile(np.array(WALL), (len(d), 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[:, 2]
    floor = np.isfinite(t) & (t > 0) & (t < 12.0)
    fp = o + np.where(floor, t, 0)[:, None] * d
    rgb[floor] = _floor_rgb(fp[floor, :2])
    hit = np.zeros(len(d), bool)
    if person:  # the first ray-cylinder intersection, 0 <= z <= TOP
        p = o[:2] - AXIS
        a = (d[:, :2] ** 2).sum(1)
        b = 2 * d[:, :2] @ p
        c = p @ p - RADIUS ** 2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore"):
            tc = (-b - np.sqrt(disc)) / (2 * a)
        z = o[2] + tc * d[:, 2]
        hit = (disc > 0) & (tc > 0) & (z >= 0) & (z <= TOP)
        rgb[hit] = np.where((z[hit] > 0.9)[:, None], np.array(WHITE), np.array(BROWN))
    seen = floor & (np.linalg.norm(fp[:, :2] - AXIS, axis=1) > 0.4)
    return rgb.reshape(h, w, 3).astype(np.uint8), hit.reshape(h, w), seen.reshape(h, w)


@pytest.fixture(scope="module")
def scene():
    rig = ring_rig(6, radius=4.0, camera_height=3.0, width=200, height=150, focal=140.0)
    cams = list(rig)
    views = [_render(c, True)[:2] for c in cams]
    clean = [_render(c, False)[::2] for c in cams]
    return cams, views, clean


def test_floor_anomaly_flags_a_floor_coloured_person_and_little_floor(scene):
    cams, views, clean = scene
    flags = floor_anomaly([img for img, _ in views], cams, BOUNDS)
    for (img, person), (bg, floor), flag in zip(views, clean, flags, strict=True):
        differs = person & floor & (np.abs(img.astype(int) - bg.astype(int)).max(axis=2) > 40)
        assert differs.sum() > 50
        # not all: the far, small tiles are a pixel off at their edges
        assert flag[differs].mean() > 0.75, flag[differs].mean()
        assert flag[~person].mean() < 0.01  # the floor, the walls: almost never


def test_floor_anomaly_is_silent_without_a_shared_floor(scene):
    """A painted backdrop behind the people (each view its own texture, as the studio's
    2D backdrop): the views agree on no floor, so nothing is flagged, not even him."""
    cams, views, _ = scene
    rng = np.random.default_rng(1)
    painted = []
    for img, person in views:
        tex = rng.uniform(110, 230, (img.shape[0] // 8 + 1, img.shape[1] // 8 + 1, 3))
        tex = np.kron(tex, np.ones((8, 8, 1)))[:img.shape[0], :img.shape[1]]
        painted.append(np.where(person[..., None], img, tex).astype(np.uint8))
    assert not any(f.any() for f in floor_anomaly(painted, cams, BOUNDS))


def test_hull_masks_min_top_drops_low_components_only(scene):
    """The static-object hull keeps a standing column and drops a flat patch on the
    floor (``min_top``): a floor patch the views disagree on is no person."""
    import cv2

    from plugins.silhouette.plates import hull_masks

    cams = scene[0]
    g = np.linspace(0, 1, 12)
    cube = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    column = cube * [0.3, 0.3, 1.5] + [0.4, -0.15, 0.0]
    patch = cube * [0.4, 0.4, 0.1] + [-0.9, -0.2, 0.0]
    fgs, col_px, patch_px = [], [], []
    for cam in cams:
        masks = []
        for pts in (column, patch):
            m = np.zeros((cam.height, cam.width), np.uint8)
            uv = np.round(cam.project(pts)).astype(int)
            m[uv[:, 1], uv[:, 0]] = 1
            masks.append(cv2.dilate(m, np.ones((5, 5), np.uint8)) > 0)
        col_px.append(masks[0])
        # where the column's image (grown by a voxel's footprint) does not cover it
        patch_px.append(masks[1] & ~(cv2.dilate(masks[0].astype(np.uint8),
                                                np.ones((15, 15), np.uint8)) > 0))
        fgs.append((masks[0] | masks[1])[None])
    both = hull_masks(cams, fgs, BOUNDS, voxel=0.05, misses=0)
    tall = hull_masks(cams, fgs, BOUNDS, voxel=0.05, misses=0, min_top=0.5)
    for b, t, c, p in zip(both, tall, col_px, patch_px, strict=True):
        assert b[0][p].mean() > 0.3 and t[0][p].mean() < 0.05  # the patch goes
        assert t[0][c].mean() > 0.8 and np.array_equal(t[0] & c, b[0] & c)  # the column stays


def _floor_plate(cam) -> np.ndarray:
    """[H,W,3] uint8: what ``cam`` sees of a floor of 0.25 m tiles at z = 0 (grey above
    the horizon)."""
    from plugins.silhouette.plates import _floor_points

    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    pts, hit = _floor_points(cam, np.stack([xx.ravel(), yy.ravel()], 1).astype(float), 0.0)
    tile = (np.floor(pts[:, 0] / 0.25) + np.floor(pts[:, 1] / 0.25)) % 2 > 0
    col = np.where(tile[:, None], [200, 180, 160], [90, 70, 60])
    col = np.where(hit[:, None], col, [120, 140, 160])
    return col.reshape(cam.height, cam.width, 3).astype(np.uint8)


def test_floor_transfer_takes_floor_that_one_other_view_alone_sees():
    """View 0's plate has a smear (guessed) on the floor behind where someone stood;
    view 1 sees that floor, view 2 lends nothing (all guessed). Two agreeing views are
    needed by default, so the smear stays; with ``lone`` it takes view 1's floor."""
    from plugins.silhouette.plates import PlateEstimate, floor_transfer
    from tests.conftest import ring_cameras

    cams = ring_cameras(3, radius=3.0, height=1.6, size=(160, 120), focal=120.0)
    true = [_floor_plate(c) for c in cams]
    u, v = np.rint(cams[0].project(np.zeros((1, 3)))[0]).astype(int)
    hole = np.zeros((120, 160), bool)
    hole[v - 12:v + 12, u - 10:u + 10] = True
    smeared = true[0].copy()
    smeared[hole] = (150, 125, 110)  # an inpainted blend of the tiles

    def est(plate, guessed):
        return PlateEstimate(plate=plate, foreground=np.zeros((1, 120, 160), bool),
                             covered=np.zeros((120, 160)), filled=float(guessed.mean()),
                             noise=1.0, guessed=guessed)

    ests = [est(smeared, hole), est(true[1], np.zeros_like(hole)),
            est(true[2], np.ones_like(hole))]
    for lone, fixed in ((False, 0.0), (True, 0.9)):
        out = floor_transfer(ests, cams, 0.0, lone=lone)
        err = np.abs(out[0].plate.astype(int) - true[0].astype(int)).max(axis=-1)[hole]
        assert np.mean(err <= 20) >= fixed and (lone or np.mean(err <= 20) < 0.7), lone
        if not lone:
            np.testing.assert_array_equal(out[0].plate, smeared)
        else:
            assert out[0].guessed[hole].mean() < 0.05  # no longer a guess
