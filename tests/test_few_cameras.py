"""Few cameras: photo-consistency carving, ghost-component removal, studio rig layouts,
the graph cut's temporal term.

The scenes are rendered here by exact ray casting (spheres, vertical cylinders) into
four small cameras, so the silhouettes and colours are the real inputs of the plugins.
"""

from __future__ import annotations

import numpy as np
import pytest

from framework.data import Blob3D, BlobDetections, MultiViewFrame, VoxelVolume
from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.registry import default_registry
from framework.stages import FrameResult, SequenceInfo
from plugins.dataset.studio_render import LAYOUTS, layout_rig, ring_rig
from plugins.reconstruction.ghost_components import GhostHull
from plugins.reconstruction.photo_consistency import PhotoHull, surface_ids
from plugins.reconstruction.visual_hull import VisualHull
from plugins.segmentation.graph_cut import GraphCut

W, H, F = 200, 150, 190.0


def _rays(cam) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre [3] and unit world ray directions [H*W,3] of every pixel."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    d = (np.linalg.inv(cam.K) @ pix.T).T @ cam.R  # camera -> world: R^T d
    return cam.center, d / np.linalg.norm(d, axis=1, keepdims=True)


def _render(rig: CameraRig, shapes: list[tuple], seed: int = 0
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast ``shapes`` [("sphere", centre, r, rgb) | ("cylinder", (x, y), r, z0, z1,
    rgb)]: (images [N,H,W,3] uint8, silhouettes [N,H,W] bool, labels [N,H,W] int 1..S)."""
    rng = np.random.default_rng(seed)
    imgs, labs = [], []
    for cam in rig:
        o, d = _rays(cam)
        best = np.full(len(d), np.inf)
        lab = np.zeros(len(d), dtype=np.int64)
        for s, shp in enumerate(shapes, start=1):
            if shp[0] == "sphere":
                c, r = np.asarray(shp[1], float), shp[2]
                oc = o - c
                b = d @ oc
                disc = b * b - (oc @ oc - r * r)
                t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
            else:
                (cx, cy), r, z0, z1 = shp[1], shp[2], shp[3], shp[4]
                ox, oy = o[0] - cx, o[1] - cy
                a = d[:, 0] ** 2 + d[:, 1] ** 2
                b = ox * d[:, 0] + oy * d[:, 1]
                disc = b * b - a * (ox * ox + oy * oy - r * r)
                t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / np.maximum(a, 1e-12),
                             np.inf)
                z = o[2] + t * d[:, 2]
                t = np.where((z >= z0) & (z <= z1), t, np.inf)
            hit = (t > 0) & (t < best)
            best[hit], lab[hit] = t[hit], s
        img = np.full((len(d), 3), 128.0) + rng.normal(0, 12, (len(d), 3))  # textured grey
        for s, shp in enumerate(shapes, start=1):
            img[lab == s] = shp[-1]
        img += rng.normal(0, 2.0, img.shape)  # sensor noise
        imgs.append(np.clip(img, 0, 255).astype(np.uint8).reshape(cam.height, cam.width, 3))
        labs.append(lab.reshape(cam.height, cam.width))
    labs = np.stack(labs)
    return np.stack(imgs), labs > 0, labs


def _result(images, sil, index: int = 0) -> FrameResult:
    r = FrameResult(frame=MultiViewFrame(index=index, time=0.0, images=images,
                                         silhouettes=sil))
    r.silhouettes = sil
    return r


def _info(bounds) -> SequenceInfo:
    return SequenceInfo(name="test", num_persons=2, fps=10.0, bounds=np.asarray(bounds, float))


RED, BLUE = (200.0, 40.0, 40.0), (40.0, 60.0, 210.0)
SPHERES = [("sphere", (-0.5, 0.0, 0.9), 0.25, RED), ("sphere", (0.5, 0.0, 0.9), 0.25, BLUE)]
SPHERE_BOUNDS = [[-1.0, -1.0, 0.5], [1.0, 1.0, 1.3]]


def _sphere_depth(centers: np.ndarray) -> np.ndarray:
    """Distance (m) of each point [M,3] outside the nearer sphere's surface (< 0 inside)."""
    return np.min([np.linalg.norm(centers - np.asarray(c), axis=1) - r
                   for _, c, r, _ in SPHERES], axis=0)


@pytest.fixture(scope="module")
def spheres():
    # four cameras on a ring at 45, 135, 225, 315 degrees: the cones of the red sphere
    # in two views cross those of the blue one in the other two at (0, +-0.4, 0.9)
    rig = ring_rig(4, 3.0, 1.4, W, H, F, target=(0.0, 0.0, 0.9))
    images, sil, _ = _render(rig, SPHERES)
    return rig, images, sil


def _volume_split(vol: VoxelVolume, voxel: float) -> tuple[int, int, int]:
    """(voxels inside a sphere, voxels within two voxels of a sphere, voxels of the two
    ghosts: between the spheres, |x| < 0.15 m, off their axis, |y| > 0.2 m)."""
    d = _sphere_depth(vol.centers)
    c = vol.centers
    ghost = (np.abs(c[:, 0]) < 0.15) & (np.abs(c[:, 1]) > 0.2)
    return int(np.count_nonzero(d <= 0)), int(np.count_nonzero(d <= 2 * voxel)), \
        int(np.count_nonzero(ghost))


def test_photo_consistency_removes_planted_ghost(spheres):
    rig, images, sil = spheres
    hull = VisualHull(resolution=48, bounds=SPHERE_BOUNDS)
    photo = PhotoHull(resolution=48, bounds=SPHERE_BOUNDS, photo_threshold=20.0)
    for s in (hull, photo):
        s.prepare(rig, _info(SPHERE_BOUNDS))
        s.reset()
    before = hull(_result(images, sil))
    after = photo(_result(images, sil))
    inside0, _, ghost0 = _volume_split(before, hull.voxel_size)
    inside1, _, ghost1 = _volume_split(after, photo.voxel_size)
    assert ghost0 >= 200, "the scene should make ghosts between the spheres"
    assert ghost1 <= 0.2 * ghost0  # the ghosts are carved
    assert inside1 == inside0  # the spheres themselves are untouched
    assert set(map(tuple, after.indices)) <= set(map(tuple, before.indices))
    assert "hull" in photo.timings and "photo" in photo.timings


def test_photo_consistency_keeps_a_consistent_hull(spheres):
    """A single-coloured scene: every view agrees, nothing but noise may be carved."""
    rig, _, _ = spheres
    grey = [("sphere", (0.0, 0.0, 0.9), 0.3, (90.0, 160.0, 90.0))]
    images, sil, _ = _render(rig, grey, seed=1)
    hull = VisualHull(resolution=48, bounds=SPHERE_BOUNDS)
    photo = PhotoHull(resolution=48, bounds=SPHERE_BOUNDS)
    for s in (hull, photo):
        s.prepare(rig, _info(SPHERE_BOUNDS))
    assert len(photo(_result(images, sil))) == len(hull(_result(images, sil)))


def test_surface_ids_of_a_cube():
    g = np.zeros((5, 5, 5), dtype=bool)
    g[1:4, 1:4, 1:4] = True
    ids = surface_ids(g)
    assert ids.size == 26  # a 3^3 cube: all but the centre
    assert np.ravel_multi_index((2, 2, 2), g.shape) not in ids


def test_ghost_components_removes_the_ghost_of_two_spheres(spheres):
    rig, images, sil = spheres
    hull = VisualHull(resolution=48, bounds=SPHERE_BOUNDS)
    ghosts = GhostHull(resolution=48, bounds=SPHERE_BOUNDS)
    for s in (hull, ghosts):
        s.prepare(rig, _info(SPHERE_BOUNDS))
        s.reset()
    before = hull(_result(images, sil))
    after = ghosts(_result(images, sil))
    inside0, near0, ghost0 = _volume_split(before, hull.voxel_size)
    inside1, near1, ghost1 = _volume_split(after, ghosts.voxel_size)
    assert ghost0 >= 200
    assert ghost1 == 0
    assert (inside1, near1) == (inside0, near0)  # the spheres' components are whole


PEOPLE_BOUNDS = [[-0.8, -0.8, 0.0], [1.4, 0.8, 2.0]]


def test_ghost_components_keep_a_partly_occluded_person():
    """Two people on the line of cameras 0 and 2: camera 0 sees the small one in front of
    the tall one, camera 2 hides the small one completely behind the tall one. Both
    are real (each has pixels of its own in cameras 1 and 3) and must be kept whole,
    on the first frame (no history, no blobs) and on the next."""
    rig = ring_rig(4, 3.5, 1.5, W, H, F, target=(0.3, 0.0, 1.0), azimuth=-np.pi / 4)
    tall = ("cylinder", (0.0, 0.0), 0.25, 0.0, 1.8, (60.0, 60.0, 170.0))
    small = ("cylinder", (0.75, 0.0), 0.15, 0.0, 1.2, (170.0, 70.0, 50.0))
    images, sil, labels = _render(rig, [tall, small])
    seen = [np.unique(labels[v]) for v in range(4)]
    assert 2 in seen[0] and 2 not in seen[2]  # partly / wholly occluded as intended
    hull = VisualHull(resolution=56, bounds=PEOPLE_BOUNDS)
    ghosts = GhostHull(resolution=56, bounds=PEOPLE_BOUNDS)
    for s in (hull, ghosts):
        s.prepare(rig, _info(PEOPLE_BOUNDS))
        s.reset()
    for frame in (0, 1):
        before = hull(_result(images, sil, frame))
        after = ghosts(_result(images, sil, frame))
        c = after.centers
        in_small = (np.hypot(c[:, 0] - 0.75, c[:, 1]) < 0.15) & (c[:, 2] < 1.2)
        in_tall = (np.hypot(c[:, 0], c[:, 1]) < 0.25) & (c[:, 2] < 1.8)
        assert in_small.sum() > 50 and in_tall.sum() > 200
        # nothing of either body's component is dropped
        assert len(after) >= len(before) - ghosts.ghost_voxels
        cb = before.centers
        body = ((np.hypot(cb[:, 0] - 0.75, cb[:, 1]) < 0.15) & (cb[:, 2] < 1.2)) | \
            ((np.hypot(cb[:, 0], cb[:, 1]) < 0.25) & (cb[:, 2] < 1.8))
        assert int(in_small.sum() + in_tall.sum()) == int(body.sum())


def test_ghost_components_blob_and_history_protect_a_component(spheres):
    """A ghost that carries a blob of the previous frame, or that was kept in the
    previous frame, is not removed."""
    rig, images, sil = spheres
    ghosts = GhostHull(resolution=48, bounds=SPHERE_BOUNDS)
    ghosts.prepare(rig, _info(SPHERE_BOUNDS))
    ghosts.reset()
    hull = VisualHull(resolution=48, bounds=SPHERE_BOUNDS)
    hull.prepare(rig, _info(SPHERE_BOUNDS))
    full = hull(_result(images, sil))
    d = _sphere_depth(full.centers)
    ghost_pts = full.centers[d > 2 * hull.voxel_size]
    # a previous frame whose blob stage put a hand blob into the ghost at +y
    prev = _result(images, sil)
    target = ghost_pts[np.argmax(ghost_pts[:, 1])]
    prev.blobs = BlobDetections(blobs2d=[], blobs3d=[Blob3D(position=target, part="hand",
                                                            persons={1})])
    ghosts(prev)
    ghosts._previous = None  # history off: only the blob protects
    out = ghosts(_result(images, sil, 1))
    kept = _sphere_depth(out.centers) > 2 * hull.voxel_size
    assert kept.any() and (out.centers[kept, 1] > 0).all()  # the +y ghost only
    # history: the full hull as the previous frame's volume protects every component
    ghosts.reset()
    ghosts._previous = np.ravel_multi_index(tuple(full.indices.T), full.shape)
    assert len(ghosts(_result(images, sil, 2))) == len(full)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("n", [4, 5, 8, 12])
def test_layouts_give_the_cameras_asked_for_looking_at_the_volume(layout, n):
    rig = layout_rig(layout, n)
    assert len(rig) == n
    centres = np.array([c.center for c in rig])
    assert len(np.unique(centres.round(3), axis=0)) == n  # no two cameras in one place
    box = np.array([[-0.6, -0.6, 0.0], [0.6, 0.6, 1.8]])  # the people's volume
    corners = np.array([[box[i, 0], box[j, 1], box[k, 2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    for cam in rig:
        uv, depth = cam.project_with_depth(corners)
        assert np.all(depth > 0.5)
        assert cam.in_image(uv).all(), f"{layout}: {cam.name} does not see the volume"
    if layout == "corners":
        assert len(np.unique(centres[:, 2].round(3))) >= 2  # two heights
    if layout == "half":
        assert np.all(centres[:, 1] > 0)  # one side only
    if layout == "wall":
        assert np.allclose(centres[:, 1], centres[0, 1])  # one wall


def test_ring_layout_is_todays_rig():
    a, b = layout_rig("ring", 8), ring_rig(8)
    for ca, cb in zip(a, b, strict=True):
        assert np.array_equal(ca.R, cb.R) and np.array_equal(ca.t, cb.t)
        assert np.array_equal(ca.K, cb.K)


def test_studio_dataset_takes_a_layout():
    from framework.registry import default_registry

    ds = default_registry().build("dataset", {"name": "synthetic_handshake", "num_frames": 4,
                                              "num_cameras": 4, "layout": "corners"})
    assert len(ds.rig) == 4
    frame = ds[0]
    assert frame.silhouettes.shape[0] == 4 and frame.silhouettes.any(axis=(1, 2)).all()


def test_graph_cut_temporal_term_favours_last_frames_bodies():
    """Two touching slabs, one blob each far from the contact: with the temporal term the
    voxels the previous frame gave person 2 stay with person 2."""
    grid = np.zeros((20, 4, 4), dtype=bool)
    grid[:, :, :] = True
    vol = VoxelVolume(np.zeros(3), 0.05, grid.shape, np.argwhere(grid))
    blobs = BlobDetections(blobs2d=[], blobs3d=[
        Blob3D(position=np.array([0.02, 0.1, 0.1]), part="head", persons={1}),
        Blob3D(position=np.array([0.98, 0.1, 0.1]), part="head", persons={2})])
    base = GraphCut()
    temporal = GraphCut(temporal_weight=1.0)
    for g in (base, temporal):
        g.info = _info([[0, 0, 0], [1, 0.2, 0.2]])
    r = _result(np.zeros((1, 2, 2, 3), np.uint8), None)
    r.volume, r.blobs = vol, blobs
    split0 = int(np.count_nonzero(base(r).labels == 1))
    # previous frame: person 2 held the voxels x >= 0.25 m (index 5 on)
    prev = np.where(vol.indices[:, 0] >= 5, 2, 1).astype(np.int16)
    temporal._prev = (vol.centers, prev)
    split1 = int(np.count_nonzero(temporal(r).labels == 1))
    assert split1 < split0 and abs(split1 - 5 * 16) <= 16
    assert GraphCut()._temporal_term(vol.centers, (1, 2)) is None  # no history: off


def test_graph_cut_temporal_weight_auto_follows_the_camera_count():
    from plugins.segmentation.graph_cut import AUTO_TEMPORAL_CAMERAS, AUTO_TEMPORAL_WEIGHT

    reg = default_registry()
    for cams, want in ((4, AUTO_TEMPORAL_WEIGHT), (AUTO_TEMPORAL_CAMERAS, AUTO_TEMPORAL_WEIGHT),
                       (8, 0.0)):
        ds = reg.build("dataset", {"name": "synthetic_handshake", "num_frames": 4,
                                   "num_cameras": cams, "width": 160, "height": 120})
        seg = reg.build("segmentation", {"name": "graph_cut"})
        seg.prepare(ds.rig, _info(ds.bounds()))
        assert seg.temporal_weight == want
        fixed = reg.build("segmentation", {"name": "graph_cut", "temporal_weight": 0.3})
        fixed.prepare(ds.rig, _info(ds.bounds()))
        assert fixed.temporal_weight == 0.3
    with pytest.raises(ConfigError, match="temporal_weight must be auto or a number"):
        GraphCut(temporal_weight="often")


def test_graph_cut_sole_owner_auto_follows_the_camera_count():
    """``sole_owner: auto`` is on from ``AUTO_SOLE_OWNER_CAMERAS`` cameras (fewer views
    leave ghost components), off without a rig; true / false are kept as given."""
    from plugins.segmentation.graph_cut import AUTO_SOLE_OWNER_CAMERAS

    reg = default_registry()
    for cams, want in ((4, False), (AUTO_SOLE_OWNER_CAMERAS - 1, False),
                       (AUTO_SOLE_OWNER_CAMERAS, True), (8, True)):
        ds = reg.build("dataset", {"name": "synthetic_handshake", "num_frames": 4,
                                   "num_cameras": cams, "width": 160, "height": 120})
        seg = reg.build("segmentation", {"name": "graph_cut"})
        seg.prepare(ds.rig, _info(ds.bounds()))
        assert seg.sole_owner is want, cams
        for fixed in (True, False):
            st = reg.build("segmentation", {"name": "graph_cut", "sole_owner": fixed})
            st.prepare(ds.rig, _info(ds.bounds()))
            assert st.sole_owner is fixed
    bare = GraphCut()
    bare.prepare(None, _info(ds.bounds()))
    assert bare.sole_owner is False
    with pytest.raises(ConfigError, match="sole_owner must be true, false or auto"):
        GraphCut(sole_owner="sometimes")


def test_graph_cut_temporal_term_never_keeps_out_a_person_the_last_frame_lacked():
    """Last frame gave every voxel to person 1 (person 2's blobs unseen): the term is off
    this frame, so person 2 is not pushed out of his own voxels for good."""
    grid = np.ones((20, 4, 4), dtype=bool)
    vol = VoxelVolume(np.zeros(3), 0.05, grid.shape, np.argwhere(grid))
    g = GraphCut(temporal_weight=1.0)
    g._prev = (vol.centers, np.ones(len(vol.indices), dtype=np.int16))
    assert g._temporal_term(vol.centers, (1, 2)) is None
    g._prev = (vol.centers, np.where(vol.indices[:, 0] >= 10, 2, 1).astype(np.int16))
    assert g._temporal_term(vol.centers, (1, 2)).shape == (len(vol.indices), 2)
