"""Synthetic studio: geometry of the ground truth, contact, determinism (small renders)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from plugins.dataset.studio_render import CLOTHING_RGB, SHOE_RGB, SKIN_RGB
from plugins.dataset.synthetic import (
    synthetic_handshake,
    synthetic_kick,
    synthetic_shoulder_touch,
    synthetic_three,
)

SMALL = dict(num_cameras=4, width=160, height=120, focal=162.5)
PAPER = {"handshake": synthetic_handshake, "shoulder_touch": synthetic_shoulder_touch,
         "kick": synthetic_kick}


@pytest.fixture(scope="module")
def handshake():
    return synthetic_handshake(**SMALL)


def _components(ds, i: int, voxel: float = 0.025) -> int:
    b = ds.bounds()
    axes = [np.arange(b[0, k] + voxel / 2, b[1, k], voxel) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    lab = ds.bodies(i).label_points(grid.reshape(-1, 3)).reshape(grid.shape[:3])
    return ndimage.label(lab > 0, structure=np.ones((3, 3, 3)))[1]


@pytest.mark.parametrize("seq", sorted(PAPER))
def test_contact_phases_and_connectivity(seq):
    ds = PAPER[seq](**SMALL)
    touching = np.array([ds.touching(i) for i in range(len(ds))])
    first, last = np.flatnonzero(touching)[[0, -1]]
    assert first > 0 and last < len(ds) - 1, "needs before / touching / after phases"
    assert touching[first:last + 1].all(), "one contact phase"
    for i in range(len(ds)):
        assert _components(ds, i) == (1 if touching[i] else 2), f"frame {i}"


def test_frame_counts_configurable():
    ds = synthetic_kick(num_frames=30, **SMALL)
    assert len(ds) == 30
    t = [ds.touching(i) for i in range(30)]
    assert any(t) and not t[0] and not t[-1]


def test_joints_inside_silhouettes_and_labels(handshake):
    for i in (0, 7, 15):
        fr = handshake[i]
        assert fr.images.shape == (4, 120, 160, 3) and fr.images.dtype == np.uint8
        np.testing.assert_array_equal(fr.silhouettes, fr.gt.label_maps > 0)
        assert set(np.unique(fr.gt.label_maps)) == {0, 1, 2}
        assert fr.gt.joints.shape == (2, 15, 3) and fr.gt.blobs.shape == (2, 5, 3)
        assert fr.gt.params.shape == (2, 33)
        for v, cam in enumerate(handshake.rig):
            for p in range(2):
                uv = np.rint(cam.project(fr.gt.joints[p])).astype(int)
                assert cam.in_image(uv.astype(float)).all()
                # the joint's pixel shows a body (its own unless occluded by the other)
                assert fr.silhouettes[v, uv[:, 1], uv[:, 0]].all(), (i, v, p)


def test_label_points_matches_label_maps(handshake):
    """Pixels of person p lie on rays that pass through person p's body."""
    fr = handshake[3]
    cam = handshake.rig[0]
    lab = fr.gt.label_maps[0]
    vs, us = np.nonzero(lab)
    sel = np.linspace(0, len(us) - 1, 200).astype(int)
    origin, dirs = cam.ray(np.stack([us[sel], vs[sel]], 1).astype(float))
    depths = np.linspace(2.0, 6.0, 801)
    pts = origin + dirs[:, None] * depths[None, :, None]
    along = fr.gt.label_points(pts.reshape(-1, 3)).reshape(len(sel), -1)
    first = np.array([row[row > 0][0] if (row > 0).any() else 0 for row in along])
    assert np.mean(first == lab[vs[sel], us[sel]]) > 0.97
    assert fr.gt.label_points(np.array([[0.0, 0.0, 3.0], [5.0, 5.0, 1.0]])).tolist() == [0, 0]


def test_bounds_contain_everybody(handshake):
    b = handshake.bounds()
    assert b[0, 2] == 0.0
    for i in range(len(handshake)):
        bb = handshake.bodies(i).bounds()
        assert np.all(bb[0] >= b[0] - 1e-9) and np.all(bb[1] <= b[1] + 1e-9)
    assert 0.02 < (b[1] - b[0]).max() / 64 < 0.045


def test_determinism_and_noise():
    a = synthetic_handshake(num_frames=6, seed=3, **SMALL)[2].images
    b = synthetic_handshake(num_frames=6, seed=3, **SMALL)[2].images
    c = synthetic_handshake(num_frames=6, seed=4, **SMALL)[2].images
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    clean = synthetic_handshake(num_frames=6, noise_std=0.0, **SMALL)
    fr = clean[2]
    bg = ~fr.silhouettes
    np.testing.assert_array_equal(fr.images[bg], clean.background()[bg])


def test_palette_colours_rendered(handshake):
    fr = handshake[0]
    cr = lambda rgb: 128 + 0.713 * (rgb[0] - (0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]))  # noqa: E731
    assert all(cr(SKIN_RGB) - cr(c) > 20 for c in CLOTHING_RGB)
    assert all(np.abs(np.subtract(SHOE_RGB, c)).sum() > 100 for c in CLOTHING_RGB)
    # the face blob projects onto skin-coloured pixels (hue of SKIN_RGB under shading) in
    # the view that looks at the face; from behind, the head shows hair
    for p in range(2):
        face, head = fr.gt.blobs[p, 0], fr.gt.joints[p, 0]
        facing = [(c.center - face) @ (face - head) for c in handshake.rig]
        k = int(np.argmax(facing))
        u, v = np.rint(handshake.rig[k].project(face[None])[0]).astype(int)
        px = fr.images[k][v, u].astype(float)
        np.testing.assert_allclose(px / px.sum(), np.divide(SKIN_RGB, sum(SKIN_RGB)), atol=0.03)
        k = int(np.argmin(facing))
        u, v = np.rint(handshake.rig[k].project(head[None])[0]).astype(int)
        assert fr.images[k][v, u].astype(float).max() < 80  # hair


def test_three_persons():
    ds = synthetic_three(num_frames=12, **SMALL)
    assert ds.num_persons == 3
    fr = ds[6]
    assert fr.gt.joints.shape == (3, 15, 3)
    assert set(np.unique(fr.gt.label_maps)) == {0, 1, 2, 3}
    t = [ds.touching(i) for i in range(len(ds))]
    assert any(t) and not all(t)


def test_distortion_consistent_with_projection():
    ds = synthetic_handshake(num_frames=4, distortion=[-0.25, 0.08, 0.001, -0.001, 0.0],
                             **SMALL)
    fr = ds[1]
    for v, cam in enumerate(ds.rig):
        assert cam.has_distortion
        for p in range(2):
            uv = np.rint(cam.project(fr.gt.joints[p])).astype(int)
            assert fr.silhouettes[v, uv[:, 1], uv[:, 0]].all()
