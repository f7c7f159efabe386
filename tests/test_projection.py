"""Projection plugins: occlusion-aware (visible) and amodal per-person masks."""

from __future__ import annotations

import numpy as np
import pytest

from framework.data import Segmentation, VoxelVolume
from framework.stages import SequenceInfo
from plugins.evaluation.segmentation import mask_iou, mask_iou_min_view
from plugins.projection.amodal import project_person_masks
from plugins.projection.visible import Visible, surface_mesh
from tests.conftest import ring_cameras

SPHERES = ((np.array([0.0, 0.0, 1.0]), 0.35), (np.array([0.9, 0.2, 1.0]), 0.3))
COLOURS = ((200, 40, 40), (40, 200, 60))


def _ray_cast_labels(rig) -> np.ndarray:
    """[N,H,W] uint8: the sphere each pixel's ray meets first (0 = none), exactly."""
    out = []
    for cam in rig:
        u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
        o, d = cam.ray(np.stack([u.ravel(), v.ravel()], 1).astype(float))
        best = np.full(len(d), np.inf)
        lab = np.zeros(len(d), np.uint8)
        for k, (c, r) in enumerate(SPHERES, start=1):
            oc = o - c
            b = d @ oc
            disc = b * b - (oc @ oc - r * r)
            t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
            closer = t < best
            best[closer], lab[closer] = t[closer], k
        out.append(lab.reshape(cam.height, cam.width))
    return np.stack(out)


@pytest.fixture(scope="module")
def scene():
    """Six cameras on a ring; camera 0 (on +x) and camera 3 (on -x) see one sphere hide
    part of the other."""
    rig = ring_cameras(n=6, size=(320, 240), focal=300.0)
    size = 0.02
    origin = np.array([-0.5, -0.5, 0.5])
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in (80, 50, 50)], indexing="ij"),
                   -1).reshape(-1, 3)
    centers = origin + (idx + 0.5) * size
    labels = np.zeros(len(idx), np.int16)
    for k, (c, r) in enumerate(SPHERES, start=1):
        labels[np.linalg.norm(centers - c, axis=1) <= r] = k
    keep = labels > 0
    volume = VoxelVolume(origin, size, (80, 50, 50), idx[keep])
    seg = Segmentation(labels=labels[keep], persons=(1, 2))
    truth = _ray_cast_labels(rig)
    images = np.zeros(truth.shape + (3,), np.uint8)
    for k, col in enumerate(COLOURS, start=1):
        images[truth == k] = col
    return rig, volume, seg, truth, images


def test_surface_mesh_is_the_exposed_faces():
    vol = VoxelVolume(np.zeros(3), 1.0, (3, 3, 3), np.array([[0, 0, 0], [1, 0, 0]]))
    vertices, triangles, owner = surface_mesh(vol)
    assert len(triangles) == 2 * 10  # two touching cubes: 12 faces minus the 2 shared
    assert set(owner.tolist()) == {0, 1}
    used = vertices[np.unique(triangles)]
    assert np.allclose(used.min(0), 0) and np.allclose(used.max(0), [2, 1, 1])


@pytest.mark.parametrize("refine", [False, True])
def test_visible_masks_are_disjoint_and_match_a_ray_cast(scene, refine):
    rig, volume, seg, truth, images = scene
    stage = Visible(refine=refine)
    stage.prepare(rig, SequenceInfo("spheres", 2, 10.0, np.zeros((2, 3))))
    masks = stage.masks(volume, seg, truth > 0, images)
    assert not np.any(masks[1] & masks[2])
    for v in range(len(rig)):
        for p in (1, 2):
            t = truth[v] == p
            inter = np.count_nonzero(masks[p][v] & t)
            union = np.count_nonzero(masks[p][v] | t)
            # a sphere's sliver of a few hundred pixels loses a few to the voxel staircase
            assert inter / union > (0.9 if union > 1000 else 0.8), (v, p, inter / union)
    assert mask_iou(masks, truth) > 0.97
    # the same scene without occlusion handling: the hidden sphere claims the front one
    amodal = project_person_masks(rig, volume, seg, truth > 0)
    overlap = [np.count_nonzero(amodal[1][v] & amodal[2][v]) for v in (0, 3)]
    assert min(overlap) > 100
    assert mask_iou_min_view(masks, truth) > mask_iou_min_view(amodal, truth) + 0.1


def test_visible_keeps_dual_labels_for_both_people(scene):
    rig, volume, seg, truth, images = scene
    both = Segmentation(labels=seg.labels, persons=(1, 2),
                        secondary=np.where(seg.labels == 1, 2, 0).astype(np.int16))
    stage = Visible(refine=False)
    stage.prepare(rig, SequenceInfo("spheres", 2, 10.0, np.zeros((2, 3))))
    masks = stage.masks(volume, both, truth > 0)
    # sphere 1's visible pixels belong to both people; sphere 2's to person 2 only
    assert np.array_equal(masks[1] & masks[2], masks[1])
    assert np.count_nonzero(masks[2] & ~masks[1]) > 0


def test_mask_iou_min_view_is_the_worst_view():
    truth = np.zeros((2, 4, 4), np.uint8)
    truth[:, :2] = 1
    good = truth == 1
    pred = {1: good.copy()}
    pred[1][1, 0] = False  # view 1 loses half of its pixels
    assert mask_iou_min_view(pred, truth) == pytest.approx(0.5)
    assert mask_iou(pred, truth) == pytest.approx(0.75)


def test_visible_without_silhouettes_keeps_the_ray_hits_only(scene):
    import cv2

    rig, volume, seg, truth, _ = scene
    stage = Visible(refine=False)
    stage.prepare(rig, SequenceInfo("spheres", 2, 10.0, np.zeros((2, 3))))
    masks = stage.masks(volume, seg)
    near = np.stack([cv2.dilate((t > 0).astype(np.uint8), np.ones((7, 7), np.uint8))
                     for t in truth]).astype(bool)
    for p in (1, 2):
        assert masks[p].any() and not np.any(masks[p] & ~near)  # no box-shaped masks
    assert mask_iou(masks, truth) > 0.9


def _box_truth(rig, boxes) -> np.ndarray:
    """[N,H,W] uint8: the person (1-based box owner) each pixel's ray meets first, from
    an exact Open3D ray cast of axis-aligned boxes [(lo, hi, person)]."""
    import open3d as o3d

    verts, tris, owner = [], [], []
    for lo, hi, person in boxes:
        m = o3d.geometry.TriangleMesh.create_box(*(np.subtract(hi, lo)))
        m.translate(lo)
        tris.append(np.asarray(m.triangles) + sum(len(v) for v in verts))
        verts.append(np.asarray(m.vertices))
        owner.append(np.full(len(m.triangles), person, np.uint8))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.concatenate(verts).astype(np.float32)),
                        o3d.core.Tensor(np.concatenate(tris).astype(np.uint32)))
    owner = np.concatenate(owner)
    out = []
    for cam in rig:
        u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
        o, d = cam.ray(np.stack([u.ravel(), v.ravel()], 1).astype(float))
        rays = np.concatenate([np.broadcast_to(o, d.shape), d], 1).astype(np.float32)
        prim = scene.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy()
        hit = prim != np.iinfo(np.uint32).max
        lab = np.where(hit, owner[np.where(hit, prim, 0)], 0)
        out.append(lab.reshape(cam.height, cam.width).astype(np.uint8))
    return np.stack(out)


def test_visible_finds_a_hidden_person_through_a_gap_the_voxels_fill():
    """Person 1 is two slabs with a 3 cm slit between them (an arm beside a torso);
    6 cm voxels fill the slit, so its rays hit person 1's voxels first although the
    camera sees person 2 through it. The colour refinement must reach those pixels: their
    rays cross both people's voxels, however far they lie from person 2's own pixels."""
    rig = ring_cameras(n=6, size=(320, 240), focal=400.0)
    front = [((0.3, -0.3, 0.6), (0.5, -0.015, 1.4), 1), ((0.3, 0.015, 0.6), (0.5, 0.3, 1.4), 1)]
    back = [((-0.5, -0.2, 0.75), (-0.2, 0.2, 1.25), 2)]
    truth = _box_truth(rig, front + back)
    size = 0.06
    origin = np.array([-0.6, -0.4, 0.5])
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in (20, 14, 17)], indexing="ij"),
                   -1).reshape(-1, 3)
    c = origin + (idx + 0.5) * size
    labels = np.zeros(len(idx), np.int16)
    labels[np.all((c >= (0.3, -0.3, 0.6)) & (c <= (0.5, 0.3, 1.4)), axis=1)] = 1  # slit filled
    labels[np.all((c >= back[0][0]) & (c <= back[0][1]), axis=1)] = 2
    keep = labels > 0
    volume = VoxelVolume(origin, size, (20, 14, 17), idx[keep])
    seg = Segmentation(labels=labels[keep], persons=(1, 2))
    images = np.zeros(truth.shape + (3,), np.uint8)
    for k, col in enumerate(COLOURS, start=1):
        images[truth == k] = col
    stage = Visible()
    stage.prepare(rig, SequenceInfo("slit", 2, 10.0, np.zeros((2, 3))))
    masks = stage.masks(volume, seg, truth > 0, images)
    # camera 0 looks along -x through the slit: person 2's pixels there are the slit
    slit = truth[0] == 2
    assert np.count_nonzero(slit) > 100
    got = np.count_nonzero(masks[2][0] & slit) / np.count_nonzero(slit)
    assert got > 0.9, got
    assert not np.any(masks[1][0] & masks[2][0])
    # without the refinement the slit is person 1's; person 1 keeps his own pixels
    plain = Visible(refine=False)
    plain.prepare(rig, SequenceInfo("slit", 2, 10.0, np.zeros((2, 3))))
    before = plain.masks(volume, seg, truth > 0, images)
    assert np.count_nonzero(before[2][0] & slit) == 0
    own = truth[0] == 1
    assert np.count_nonzero(masks[1][0] & own) >= np.count_nonzero(before[1][0] & own)
    assert np.count_nonzero(masks[2][0] & own) == 0
