"""Colour blobs: 2D detection, multi-view triangulation, identity tracking.

The scenes are tiny sphere-people ray-cast in the test (numpy): a clothing-coloured body
of spheres, a skin head, skin hands at the end of sphere arms, green shoes, on a grey
textured background, seen by a ring of cameras.
"""

from __future__ import annotations

import numpy as np
import pytest

from framework.data import PARTS, Blob2D, MultiViewFrame, VoxelVolume
from framework.registry import default_registry
from framework.stages import FrameResult, SequenceInfo
from plugins.blobs.labelling import column_parts
from plugins.blobs.reference import detect_plain, near_hull, triangulate_dlt
from plugins.blobs.triangulation import FusionConfig, MultiViewFuser, Observations2D
from tests.conftest import ring_cameras

SKIN = (220, 170, 130)
SHOE = (40, 170, 60)
SHIRTS = ((40, 70, 160), (90, 60, 160))
LIGHT = np.array([0.4, 0.3, 1.0]) / np.linalg.norm([0.4, 0.3, 1.0])
BOUNDS = np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 2.2]])


def person(base, facing, right_hand=None, shirt=SHIRTS[0]):
    """Spheres (centre, radius, rgb) of one person and its 5 true blob centres [5,3]."""
    base = np.array([base[0], base[1], 0.0])
    f = np.array([facing[0], facing[1], 0.0]) / np.linalg.norm(facing)
    r = np.cross(f, [0, 0, 1.0])
    head = base + [0, 0, 1.62]
    rh = base + 0.3 * r + 0.1 * f + [0, 0, 1.0] if right_hand is None else np.asarray(right_hand)
    lh = base - 0.3 * r + 0.1 * f + [0, 0, 1.0]
    rf = base + 0.12 * r + 0.08 * f + [0, 0, 0.06]
    lf = base - 0.12 * r + 0.08 * f + [0, 0, 0.06]
    sph = [(head, 0.1, SKIN), (rh, 0.05, SKIN), (lh, 0.05, SKIN), (rf, 0.06, SHOE),
           (lf, 0.06, SHOE)]
    for z, rad in ((1.0, 0.18), (1.28, 0.17), (1.46, 0.07)):
        sph.append((base + [0, 0, z], rad, shirt))
    for side in (1, -1):
        sph += [(base + side * 0.11 * r + [0, 0, z], 0.08, (75, 78, 88)) for z in (0.2, 0.45, 0.7)]
        shoulder = base + side * 0.2 * r + [0, 0, 1.36]
        hand = rh if side == 1 else lh
        for a in np.linspace(0.0, 0.8, 5):
            sph.append((shoulder + a * (hand - shoulder), 0.045, shirt))
    return sph, np.stack([head, rh, lh, rf, lf])


def render(rig, spheres, seed=0):
    """Ray-cast spheres: images [N,H,W,3] uint8, silhouettes [N,H,W] bool."""
    C = np.array([s[0] for s in spheres])
    Rad = np.array([s[1] for s in spheres])
    A = np.array([s[2] for s in spheres], dtype=np.float64)
    rng = np.random.default_rng(seed)
    imgs, sils = [], []
    for cam in rig:
        u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
        o, d = cam.ray(np.stack([u.ravel(), v.ravel()], 1).astype(float))
        oc = o[None, :] - C  # [S,3]
        b = d @ oc.T  # [M,S]
        c = (oc * oc).sum(1) - Rad**2
        disc = b * b - c[None]
        t = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
        t = np.where(t > 0, t, np.inf)
        k = np.argmin(t, axis=1)
        tk = t[np.arange(len(t)), k]
        hit = np.isfinite(tk)
        p = o + d * np.where(hit, tk, 0)[:, None]
        n = (p - C[k]) / Rad[k][:, None]
        shade = 0.5 + 0.5 * np.clip(n @ LIGHT, 0, None)
        bg = np.array([165, 163, 158.0]) + rng.normal(0, 6, (len(d), 1))
        img = np.where(hit[:, None], A[k] * shade[:, None], bg)
        imgs.append(np.clip(img, 0, 255).astype(np.uint8).reshape(cam.height, cam.width, 3))
        sils.append(hit.reshape(cam.height, cam.width))
    return np.stack(imgs), np.stack(sils)


def volume_of(spheres, voxel=0.04):
    """Occupied voxels of the sphere union (a stand-in for the visual hull)."""
    shape = tuple(int(s) for s in np.ceil((BOUNDS[1] - BOUNDS[0]) / voxel))
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    cen = BOUNDS[0] + (idx + 0.5) * voxel
    occ = np.zeros(len(idx), bool)
    for c, r, _ in spheres:
        occ |= ((cen - c) ** 2).sum(1) <= (r + 0.5 * voxel) ** 2
    return VoxelVolume(BOUNDS[0], voxel, shape, idx[occ])


def build_stage(rig, num_persons=2, name="skin_color", **params):
    stage = default_registry().build("blobs", {"name": name, **params})
    stage.prepare(rig, SequenceInfo("test", num_persons, 30.0, BOUNDS))
    stage.reset()
    return stage


def run_frame(stage, rig, spheres, index=0):
    imgs, sils = render(rig, spheres, seed=index)
    res = FrameResult(MultiViewFrame(index, index / 30, imgs, sils))
    res.silhouettes = sils
    res.volume = volume_of(spheres)
    return stage(res)


def lookup(blobs3d, p, part):
    hits = [b for b in blobs3d if p in b.persons and b.part == part]
    assert len(hits) <= 1, f"person {p} has {len(hits)} blobs for {part}"
    return hits[0] if hits else None


# ----------------------------------------------------------------------------- fusion


def _fuser_input(rig, pts, noise, rng):
    per_view = []
    for v, cam in enumerate(rig):
        uv = cam.project(pts) + rng.normal(0, noise, (len(pts), 2))
        per_view.append([Blob2D(v, "skin", uv[i], 50.0, np.array(SKIN, float))
                         for i in range(len(pts))])
    return per_view


def test_triangulation_recovers_points_under_noise():
    rig = ring_cameras(n=8, size=(640, 480), focal=500.0, dist=(-0.1, 0.01, 0, 0, 0))
    rng = np.random.default_rng(1)
    pts = rng.uniform([-0.8, -0.8, 0.1], [0.8, 0.8, 1.8], (20, 3))
    errs = []
    for X in pts:
        xn = []
        for cam in rig:
            uv = cam.project(X[None]) + rng.normal(0, 0.5, (1, 2))
            und = cv2_undistort(cam, uv)
            xn.append(und)
        Rt = np.stack([np.concatenate([c.R, c.t[:, None]], 1) for c in rig])
        errs.append(np.linalg.norm(triangulate_dlt(np.concatenate(xn), Rt) - X))
    assert np.median(errs) < 0.003 and max(errs) < 0.01
    # the fuser finds all of them from unlabelled blobs, including the cross-view matching
    fuser = MultiViewFuser(FusionConfig(max_reproj_px=3.0, min_views=2))
    fuser.prepare(rig)
    spread = np.array([[-0.6, -0.4, 1.6], [0.5, 0.3, 1.0], [0.0, 0.6, 0.3], [-0.2, -0.5, 0.9]])
    obs = Observations2D.from_blobs(_fuser_input(rig, spread, 0.5, rng), "skin")
    out = fuser.fuse(obs)
    assert len(out) == len(spread)
    got = np.array([b.position for b in out])
    d = np.linalg.norm(got[:, None] - spread[None], axis=2).min(0)
    assert d.max() < 0.01
    assert all(len(b.views) == 8 for b in out)
    # fuse_sources: each blob's own observations, one per supporting view
    blobs, sources = fuser.fuse_sources(obs)
    assert len(sources) == len(blobs) == len(spread)
    for b, src in zip(blobs, sources, strict=True):
        assert tuple(obs.view[src].tolist()) == b.views
        uv = np.stack([rig[v].project(b.position[None])[0] for v in b.views])
        assert np.abs(obs.center[src] - uv).max() < 3.0


def cv2_undistort(cam, uv):
    import cv2

    return cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)


def test_missing_view_and_outlier_view():
    rig = ring_cameras(n=6, size=(640, 480), focal=500.0)
    rng = np.random.default_rng(2)
    X = np.array([[0.1, -0.2, 1.1], [-0.4, 0.3, 1.5]])
    per_view = _fuser_input(rig, X, 0.3, rng)
    per_view[1] = per_view[1][1:]  # blob 0 missing in view 1
    per_view[2][0].center = per_view[2][0].center + [25.0, -18.0]  # wrong match in view 2
    fuser = MultiViewFuser(FusionConfig(max_reproj_px=4.0, min_views=2))
    fuser.prepare(rig)
    obs = Observations2D.from_blobs(per_view, "skin")
    out = fuser.fuse(obs)
    assert len(out) == 2
    b0 = min(out, key=lambda b: np.linalg.norm(b.position - X[0]))
    assert np.linalg.norm(b0.position - X[0]) < 0.005
    assert 1 not in b0.views and 2 not in b0.views and len(b0.views) == 4
    assert b0.error_px < 1.5
    # the hull test: a volume far from the blobs rejects them
    far = VoxelVolume(BOUNDS[0], 0.05, (60, 60, 44), np.array([[0, 0, 0]]))
    assert fuser.fuse(obs, fuser.hull(far)) == []


def test_nested_config_partial_defaults_and_unknown_keys():
    from framework.errors import ConfigError
    from plugins.blobs.identity import IdentityConfig
    from plugins.blobs.skin_color import SkinColorBlobs

    reg = default_registry()
    stage = reg.build("blobs", {"name": "skin_color", "identity": {"max_jump": 0.5}})
    assert stage.identity_config == IdentityConfig(max_jump=0.5)
    assert stage.fuser.config == FusionConfig()
    with pytest.raises(ConfigError, match=r"has no parameter 'fusion.max_ray'; blobs.fusion "
                                          r"accepts: max_ray_dist, max_reproj_px, min_views"):
        reg.build("blobs", {"name": "skin_color", "fusion": {"max_ray": 1}})
    with pytest.raises(ConfigError, match=r"blobs.identity has no key 'gate'; it accepts: "
                                          r"max_jump, merge_gate"):
        SkinColorBlobs(identity={"gate": 1})
    with pytest.raises(ConfigError, match="min_views must be an integer >= 2"):
        reg.build("blobs", {"name": "example_based", "fusion": {"min_views": 1}})


def test_min_views_auto_fuses_a_face_two_of_four_cameras_see():
    """``min_views=auto`` is 2 on a 4-camera rig (a face faces about half the ring) and
    3 from 5 cameras on: a point seen in two of four views is fused where it is, and
    not with ``min_views=3``."""
    from plugins.dataset.studio_render import ring_rig

    X = np.array([0.1, 0.2, 1.6])
    rig = ring_rig(4)
    obs = Observations2D("skin", np.stack([rig[v].project(X[None])[0] for v in (0, 1)]),
                         np.array([0, 1]), np.ones(2), np.zeros((2, 3)))
    got = {}
    for mv in ("auto", 3):
        fuser = MultiViewFuser(FusionConfig(min_views=mv))
        fuser.prepare(rig)
        got[mv] = fuser.fuse(obs)
    assert len(got[3]) == 0
    assert len(got["auto"]) == 1 and got["auto"][0].views == (0, 1)
    np.testing.assert_allclose(got["auto"][0].position, X, atol=1e-6)
    eight = MultiViewFuser(FusionConfig(min_views="auto"))
    eight.prepare(ring_rig(8))
    assert eight.min_views == 3


# ----------------------------------------------------------------------------- 2D detection


def test_min_view_share_raises_the_views_on_big_rigs():
    """``min_view_share`` 0.3: 3 views up to 11 cameras, 4 at 12-14, 5 at 15-16; with
    ``auto`` 2 at 4 cameras; a share outside [0, 1] is refused in one line."""
    from framework.errors import ConfigError
    from plugins.blobs.triangulation import required_views

    share = FusionConfig(min_view_share=0.3)
    got = {n: required_views(share, n) for n in (4, 8, 11, 12, 14, 15, 16)}
    assert got == {4: 3, 8: 3, 11: 3, 12: 4, 14: 4, 15: 5, 16: 5}
    assert required_views(FusionConfig(min_views="auto", min_view_share=0.3), 4) == 2
    assert required_views(FusionConfig(), 16) == 3
    fuser = MultiViewFuser(share)
    fuser.prepare(ring_cameras(n=12))
    assert fuser.min_views == 4
    with pytest.raises(ConfigError, match="min_view_share"):
        FusionConfig(min_view_share=1.5)


def test_detection_finds_skin_and_shoe_discs():
    rig = ring_cameras(n=4, size=(160, 120), focal=150.0)
    spheres = [(np.array([0.0, 0.0, 1.2]), 0.12, SKIN), (np.array([0.3, -0.3, 0.7]), 0.1, SHOE),
               (np.array([-0.3, 0.3, 0.8]), 0.15, SHIRTS[0])]
    imgs, sils = render(rig, spheres)
    for name in ("skin_color", "example_based"):
        stage = build_stage(rig, name=name)
        per_view = stage.detect(imgs, sils)
        for v, cam in enumerate(rig):
            for (c, _, col) in spheres[:2]:
                kind = "skin" if col == SKIN else "shoe"
                found = [b for b in per_view[v] if b.kind == kind]
                uv = cam.project(c[None])[0]
                d = min(np.linalg.norm(b.center - uv) for b in found)
                assert d < 1.5, (name, v, kind, d)
            assert len(per_view[v]) <= 2 or name == "example_based"
            assert sum(b.kind == "shoe" for b in per_view[v]) <= 1
        shoe = next(b for b in per_view[0] if b.kind == "shoe")
        assert np.linalg.norm(shoe.color - np.array(SHOE) * 0.8) < 60


def test_detect_arrays_are_the_blobs2d():
    """The per-kind arrays the stage passes to the triangulator hold exactly its 2D blobs
    (per kind, in view order)."""
    rig = ring_cameras(n=4, size=(160, 120), focal=150.0)
    spheres = person((-0.4, 0.0), (1.0, 0.0))[0] + person((0.4, 0.1), (-1.0, 0.0))[0]
    imgs, sils = render(rig, spheres)
    for threads in (1, 3):
        stage = build_stage(rig, threads=threads)
        kinds = stage.detect_kinds(imgs, sils)
        per_view = stage.detect(imgs, sils)
        assert set(kinds) == {"skin", "shoe"}
        for kind, kb in kinds.items():
            ref = Observations2D.from_blobs(per_view, kind)
            assert len(ref) > 4
            for f in ("center", "view", "area", "color"):
                np.testing.assert_array_equal(getattr(kb.obs, f), getattr(ref, f))
            boxes = [b.bbox for bl in per_view for b in bl if b.kind == kind]
            assert [tuple(b) for b in kb.bbox.tolist()] == boxes


def test_detect_in_threads_equals_serial():
    """Views detected by a thread pool give the same blobs, in the same order, as one view
    after the other."""
    rig = ring_cameras(n=6, size=(160, 120), focal=150.0)
    spheres = person((-0.4, 0.0), (1.0, 0.0))[0] + person((0.4, 0.1), (-1.0, 0.0))[0]
    imgs, sils = render(rig, spheres)
    key = [[(b.kind, tuple(b.center), b.area, b.bbox) for b in v]
           for v in build_stage(rig, threads=1).detect(imgs, sils)]
    assert sum(map(len, key)) > 10
    for threads in (2, 3):
        got = build_stage(rig, threads=threads).detect(imgs, sils)
        assert [[(b.kind, tuple(b.center), b.area, b.bbox) for b in v] for v in got] == key


# ----------------------------------------------------------------------------- identity


_RENDERS: dict = {}


def handshake_frame(rig, alpha, index):
    """Rendered handshake frame (cached: both plugins see the same images)."""
    key = (len(rig), alpha, index)
    if key not in _RENDERS:
        spheres, gt = handshake_scene(alpha)
        imgs, sils = render(rig, spheres, seed=index)
        _RENDERS[key] = (imgs, sils, volume_of(spheres), gt)
    return _RENDERS[key]


def handshake_scene(alpha):
    """Two people facing each other; right hands move to a common point at alpha = 1."""
    meet = np.array([0.0, 0.0, 1.1])
    rh1 = np.array([-0.5, -0.3, 1.0]) + [0.1, 0, 0]
    rh2 = np.array([0.5, 0.3, 1.0]) + [-0.1, 0, 0]
    s1, g1 = person((-0.5, 0.0), (1, 0), rh1 + alpha * (meet - rh1), SHIRTS[0])
    s2, g2 = person((0.5, 0.0), (-1, 0), rh2 + alpha * (meet - rh2), SHIRTS[1])
    return s1 + s2, np.stack([g1, g2])


@pytest.mark.parametrize("name", ["skin_color", "example_based"])
def test_identity_through_merge_and_separation(name):
    rig = ring_cameras(n=6, size=(160, 120), focal=150.0)
    stage = build_stage(rig, name=name, fusion={"max_reproj_px": 2.5, "min_views": 2})  # 6 cameras
    alphas = [0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 0.75, 0.5, 0.25, 0.0]
    merged_seen = 0
    for i, a in enumerate(alphas):
        imgs, sils, vol, gt = handshake_frame(rig, a, i)
        res = FrameResult(MultiViewFrame(i, i / 30, imgs, sils))
        res.silhouettes, res.volume = sils, vol
        det = stage(res)
        for p in (1, 2):
            for k, part in enumerate(PARTS):
                b = lookup(det.blobs3d, p, part)
                assert b is not None and b.observed, (i, p, part)
                # hands about to touch merge in some views: coarser there (1 px = 2 cm)
                tol = 0.07 if part == "right_hand" and 0 < a < 1 else 0.03
                assert np.linalg.norm(b.position - gt[p - 1, k]) < tol, (i, p, part)
        rh = lookup(det.blobs3d, 1, "right_hand")
        if a == 1.0:
            assert rh.persons == {1, 2}
            assert lookup(det.blobs3d, 2, "right_hand") is rh
            merged_seen += 1
        else:
            assert rh.persons == {1}
    assert merged_seen == 2
    # reset forgets the tracks: the next frame is a first frame again
    stage.reset()
    assert stage.tracker.tracks == {}


def test_unseen_blob_keeps_last_position():
    rig = ring_cameras(n=6, size=(160, 120), focal=150.0)
    stage = build_stage(rig, num_persons=1, fusion={"min_views": 2})
    spheres, gt = person((0.0, 0.0), (0, 1))
    det = run_frame(stage, rig, spheres, 0)
    lh = lookup(det.blobs3d, 1, "left_hand")
    assert lh is not None and np.linalg.norm(lh.position - gt[2]) < 0.05
    # facing +y: the right hand is on the +x side
    assert lookup(det.blobs3d, 1, "right_hand").position[0] > 0
    # the left hand turns clothing-coloured (e.g. a glove): seen nowhere
    hidden = [(c, r, SHIRTS[0] if np.allclose(c, gt[2]) else col) for c, r, col in spheres]
    det = run_frame(stage, rig, hidden, 1)
    lh2 = lookup(det.blobs3d, 1, "left_hand")
    assert lh2 is not None and not lh2.observed
    np.testing.assert_allclose(lh2.position, lh.position)
    assert sum(b.observed for b in det.blobs3d) == 4


# ----------------------------------------------------------------------------- studio


def test_handshake_studio_identity():
    """Full chain on the studio handshake (6 cameras, 320x240): ids persist through the
    contact, and the hands that fuse into one 3D blob carry both ids."""
    reg = default_registry()
    if "synthetic_handshake" not in reg.names("dataset"):
        pytest.skip("synthetic studio not available")
    from framework.pipeline import run_pipeline

    cfg = {
        "seed": 0,
        "dataset": {"name": "synthetic_handshake", "num_cameras": 6, "width": 320,
                    "height": 240, "focal": 325.0},
        "silhouette": {"name": "given"},
        "reconstruction": {"name": "visual_hull"},
        "blobs": {"name": "skin_color", "fusion": {"max_reproj_px": 3.0, "min_views": 2}},
        "segmentation": {"name": "none"},
    }
    summary = run_pipeline(cfg, out_dir=None, progress=False, keep_results=True)
    merged = 0
    for res in summary.results:
        for p in (1, 2):
            for part in PARTS:  # every person keeps one blob per part, always
                assert lookup(res.blobs.blobs3d, p, part) is not None
        for b in res.blobs.blobs3d:
            if b.observed and b.merged:
                merged += 1
                assert b.persons == {1, 2} and b.part == "right_hand"
    assert merged >= 1
    m = summary.metrics
    assert m["blobs.identity_accuracy"] >= 0.98
    assert m["blobs.part_accuracy"] >= 0.98
    assert m["blobs.error_mm"] < 30.0


@pytest.mark.parametrize("name", ["skin_color", "example_based"])
def test_detect_equals_plain_detector_on_studio_frames(name):
    """On studio frames (apart, and with the hands clasped) the one-canvas detector finds
    exactly the blobs of the plain per-view detector, for both colour plugins."""
    reg = default_registry()
    if "synthetic_handshake" not in reg.names("dataset"):
        pytest.skip("synthetic studio not available")
    ds = reg.build("dataset", {"name": "synthetic_handshake", "num_cameras": 4})
    stage = reg.build("blobs", {"name": name})
    stage.prepare(ds.rig, ds.info())
    found = 0
    for i in (0, 8):  # apart; touching
        frame = ds[i]
        got = stage.detect(frame.images, frame.silhouettes)
        ref = detect_plain(stage, frame.images, frame.silhouettes)
        for g, r in zip(got, ref, strict=True):
            assert [(b.kind, b.area, b.bbox) for b in g] == [(b.kind, b.area, b.bbox) for b in r]
            for b, c in zip(g, r, strict=True):
                np.testing.assert_allclose(b.center, c.center, atol=1e-9)
                np.testing.assert_allclose(b.color, c.color, atol=1e-9)
            found += len(g)
    assert found >= 4 * 2 * 5  # about 5 blobs per person, view and frame


# ----------------------------------------------------------------------------- tracker

WALK = 1.4 / 30.0  # walking speed at 30 fps, metres per frame


def walker_scene(x1, x2, lateral):
    """Two box-people facing each other along x (person 1 at x1 facing +x, person 2 at
    x2 facing -x), right hands reaching towards x = (x1 + x2) / 2 at +-``lateral`` in y.

    Returns (voxel volume, fused-blob list [Blob3D] (no persons), truth {(person, part):
    [3] position})."""
    from framework.data import Blob3D

    vs, origin = 0.04, np.array([-1.6, -0.8, 0.0])
    shape = (80, 40, 46)
    grid = np.zeros(shape, dtype=bool)
    ix = lambda x: int(np.floor((x - origin[0]) / vs))  # noqa: E731
    iy = lambda y: int(np.floor((y - origin[1]) / vs))  # noqa: E731
    iz = lambda z: int(np.floor((z - origin[2]) / vs))  # noqa: E731
    truth = {}
    mid = 0.5 * (x1 + x2)
    for p, x, f in ((1, x1, 1.0), (2, x2, -1.0)):
        r = -f  # right axis y component: facing +x -> right is -y
        grid[ix(x - 0.14):ix(x + 0.14) + 1, iy(-0.2):iy(0.2) + 1, 0:iz(1.7) + 1] = True
        hand = np.array([x + f * min(0.45, abs(mid - x) - 0.01), r * lateral, 1.0])
        lo, hi = sorted((x + f * 0.14, hand[0]))
        y0 = hand[1]
        grid[ix(lo):ix(hi) + 1, iy(min(y0, 0.0) - 0.04):iy(max(y0, 0.0) + 0.04) + 1,
             iz(0.96):iz(1.04) + 1] = True
        truth[(p, "face")] = np.array([x + f * 0.12, 0.0, 1.6])
        truth[(p, "right_hand")] = hand
        truth[(p, "left_hand")] = np.array([x + f * 0.1, -r * 0.25, 0.9])
        truth[(p, "right_foot")] = np.array([x + f * 0.05, r * 0.1, 0.05])
        truth[(p, "left_foot")] = np.array([x + f * 0.05, -r * 0.1, 0.05])
    vol = VoxelVolume.from_dense(grid, origin, vs)
    skin, shoe = np.array(SKIN, float), np.array(SHOE, float)
    blobs = [Blob3D(pos.copy(), "unknown", set(), "shoe" if "foot" in part else "skin",
                    (0, 1, 2), 1.0, True, shoe if "foot" in part else skin)
             for (_, part), pos in sorted(truth.items())]
    return vol, blobs, truth


def _owner(blob, truth):
    """(person, part) of the true blob nearest to an output blob."""
    return min(truth, key=lambda k: np.linalg.norm(truth[k] - blob.position))


def test_tracker_walk_towards_touch_and_part():
    """Two people walk towards each other at 1.4 m/s (30 fps), shake hands (one voxel
    component, hands 3.6 cm apart) and step back: every observed blob keeps its person
    and part, the clasped hands come out as one merged blob."""
    from plugins.blobs.identity import IdentityTracker

    tracker = IdentityTracker(2)
    xs = [-0.9 + WALK * i for i in range(12)]  # person 1 walks in, person 2 mirrors
    xs += [xs[-1]] * 4 + xs[::-1]
    merged = 0
    for i, x in enumerate(xs):
        lateral = 0.015 if i in range(11, 17) else 0.15
        vol, blobs, truth = walker_scene(x, -x, lateral)
        out = tracker.update(blobs, vol)
        for b in out:
            assert b.observed, (i, b.part)
            if b.merged:
                merged += 1
                assert b.part == "right_hand" and b.persons == {1, 2}
                continue
            assert (next(iter(b.persons)), b.part) == _owner(b, truth), (i, b.part)
    assert merged >= 4


def test_tracker_components_restore_swapped_ids():
    """People apart, each in its own voxel component: even when the right-hand tracks
    were swapped (as a contact can leave them), the next frame gives each hand back to
    the person whose body it is attached to."""
    from plugins.blobs.identity import IdentityTracker

    tracker = IdentityTracker(2)
    vol, blobs, truth = walker_scene(-0.7, 0.7, 0.15)
    tracker.update(blobs, vol)
    t = tracker.tracks
    t[(1, "right_hand")], t[(2, "right_hand")] = t[(2, "right_hand")], t[(1, "right_hand")]
    vol, blobs, truth = walker_scene(-0.7 + WALK, 0.7 - WALK, 0.15)
    out = tracker.update(blobs, vol)
    for b in out:
        assert b.observed and not b.merged
        assert (next(iter(b.persons)), b.part) == _owner(b, truth), b.part


def test_tracker_source_groups_restore_swapped_ids_in_contact():
    """People touching (one voxel component, so the components cannot help) with the
    right-hand tracks swapped: without source groups the swap stays; with each blob's 2D
    detections (a keypoint detector's people, the faces as seeds), every hand goes back
    to the person whose face it was detected with."""
    from plugins.blobs.identity import IdentityTracker, SourceGroups
    from plugins.reconstruction.components import volume_components

    xs = [-0.9 + WALK * i for i in range(13)]
    got = {}
    for grouped in (False, True):
        tracker = IdentityTracker(2)
        for x in xs[:-1]:
            vol, blobs, _ = walker_scene(x, -x, 0.04)
            tracker.update(blobs, vol)
        t = tracker.tracks
        t[(1, "right_hand")], t[(2, "right_hand")] = t[(2, "right_hand")], t[(1, "right_hand")]
        vol, blobs, truth = walker_scene(xs[-1], -xs[-1], 0.04)
        assert volume_components(vol, 26).count == 1
        keys = sorted(truth)  # walker_scene's blob order
        groups = SourceGroups([frozenset((v, k[0]) for v in range(4)) for k in keys],
                              tuple(i for i, k in enumerate(keys) if k[1] == "face"))
        out = tracker.update(blobs, vol, groups=groups if grouped else None)
        got[grouped] = {(next(iter(b.persons)), b.part): _owner(b, truth) for b in out
                        if b.observed and not b.merged}
    assert got[False][(1, "right_hand")] == (2, "right_hand")  # the swap survives
    assert len(got[True]) == 10
    assert all(k == v for k, v in got[True].items())


def test_tracker_hidden_foot_ignores_duplicate_ghost():
    """A foot at rest hidden for a frame does not jump to a ghost 0.15 m away that sits
    next to the other foot (a triangulation of merged 2D blobs, closer to a matched
    shoe blob than two shoes can be)."""
    from dataclasses import replace

    from plugins.blobs.identity import IdentityTracker

    tracker = IdentityTracker(1)
    vol, blobs, truth = walker_scene(-0.5, 2.0, 0.15)  # person 2 is outside the grid
    keep = [b for b in blobs if np.linalg.norm(b.position[:2] - [-0.5, 0.0]) < 0.6]
    assert len(keep) == 5
    tracker.update(keep, vol)
    tracker.update(keep, vol)
    rf, lf = truth[(1, "right_foot")], truth[(1, "left_foot")]
    frame = [b for b in keep if not np.allclose(b.position, rf)]
    shoe = next(b for b in keep if np.allclose(b.position, lf))
    ghost = lf + [0.06, -0.06, 0.0]
    assert 0.14 < np.linalg.norm(ghost - rf) < 0.2
    frame.append(replace(shoe, position=ghost))
    out = tracker.update(frame, vol)
    foot = next(b for b in out if b.part == "right_foot")
    assert not foot.observed
    np.testing.assert_allclose(foot.position, rf, atol=0.01)
    assert sum(b.observed for b in out) == 4


def test_tracker_first_frame_ignores_midpoint_ghost_of_two_feet():
    """Two feet side by side merge into one 2D blob in some views; that blob pair
    triangulates half-way between the feet, seen in as many views and with a smaller
    error than the real feet. On the first frame it must not take a foot's place."""
    from dataclasses import replace

    from plugins.blobs.identity import IdentityTracker

    vol, blobs, truth = walker_scene(-0.7, 0.7, 0.15)
    rf, lf = truth[(1, "right_foot")], truth[(1, "left_foot")]
    shoe = next(b for b in blobs if np.allclose(b.position, rf))
    blobs = [replace(b, error_px=2.0) if b.kind == "shoe" else b for b in blobs]
    blobs.append(replace(shoe, position=0.5 * (rf + lf), error_px=0.3, views=(4, 5, 6)))
    out = IdentityTracker(2).update(blobs, vol)
    feet = {b.part: b.position for b in out if b.persons == {1} and b.kind == "shoe"}
    np.testing.assert_allclose(feet["right_foot"], rf)
    np.testing.assert_allclose(feet["left_foot"], lf)


def test_first_frame_never_takes_a_low_hand_for_an_unseen_face():
    """A person whose face is not found on the first frame (few cameras, hair) has his
    highest skin blob at hand height: it stays a hand, and his hands keep their sides
    (a hand taken for the face would also turn his facing, left and right, around)."""
    from plugins.blobs.identity import IdentityTracker

    vol, blobs, truth = walker_scene(-0.7, 0.7, 0.15)
    face = truth[(1, "face")]
    blobs = [b for b in blobs if not np.allclose(b.position, face)]
    out = IdentityTracker(2).update(blobs, vol)
    mine = {b.part: b.position for b in out if b.persons == {1} and b.observed}
    assert "face" not in mine
    for part in ("right_hand", "left_hand"):
        np.testing.assert_allclose(mine[part], truth[(1, part)])
    other = {b.part for b in out if b.persons == {2} and b.observed}
    assert {"face", "right_hand", "left_hand"} <= other


def test_a_face_seen_split_in_two_gives_no_hand():
    """Person 1's face comes out as two skin blobs 8.5 cm apart (face and neck) while his
    left hand is not seen: on the first frame and on the frames after it the second blob
    is no hand (no left hand is born at his head), the other parts keep theirs."""
    from dataclasses import replace

    from plugins.blobs.identity import IdentityTracker
    from plugins.blobs.persons import FACE_SPLIT

    tracker = IdentityTracker(2)
    for i in range(3):
        vol, blobs, truth = walker_scene(-0.7 + 0.01 * i, 0.7, 0.15)
        face, lh = truth[(1, "face")], truth[(1, "left_hand")]
        skin = next(b for b in blobs if np.allclose(b.position, face))
        split = face + [0.01, -0.06, -0.06]
        assert 0.06 < np.linalg.norm(split - face) < FACE_SPLIT
        frame = [b for b in blobs if not np.allclose(b.position, lh)]
        frame.append(replace(skin, position=split))
        out = tracker.update(frame, vol)
        mine = {b.part: b for b in out if b.persons == {1}}
        assert "left_hand" not in mine or not mine["left_hand"].observed, i
        np.testing.assert_allclose(mine["face"].position, face)
        np.testing.assert_allclose(mine["right_hand"].position, truth[(1, "right_hand")])
        assert not any(np.allclose(b.position, split) and b.part for b in out if b.persons)
        assert {b.part for b in out if b.persons == {2} and b.observed} == {
            "face", "right_hand", "left_hand", "right_foot", "left_foot"}


def test_tracker_reacquires_far_hand_inside_own_component():
    """A hand hidden for a few frames while it drops from a reach to the knee (0.6 m from
    where its track coasted) is picked up again as soon as it is seen, because it lies in
    its own person's voxel component next to that person's body (people apart)."""
    from dataclasses import replace

    from plugins.blobs.identity import IdentityTracker

    tracker = IdentityTracker(2)
    for i in range(2):
        vol, blobs, truth = walker_scene(-0.7 + WALK * i, 0.7, 0.15)
        tracker.update(blobs, vol)
    reach = truth[(1, "right_hand")]
    x1 = -0.7 + WALK
    for _ in range(3):  # the hand is hidden: every other blob is seen
        vol, blobs, truth = walker_scene(x1, 0.7, 0.15)
        hidden = [b for b in blobs if not np.allclose(b.position, truth[(1, "right_hand")])]
        out = tracker.update(hidden, vol)
        assert not next(b for b in out if b.part == "right_hand" and 1 in b.persons).observed
    vol, blobs, truth = walker_scene(x1, 0.7, 0.15)
    knee = np.array([x1 + 0.02, -0.22, 0.5])
    assert np.linalg.norm(knee - reach) > tracker.reacquire_gate
    blobs = [replace(b, position=knee) if np.allclose(b.position, truth[(1, "right_hand")])
             else b for b in blobs]
    out = tracker.update(blobs, vol)
    hand = next(b for b in out if b.part == "right_hand" and 1 in b.persons)
    assert hand.observed and hand.persons == {1}
    np.testing.assert_allclose(hand.position, knee)
    assert all(b.observed for b in out)


def _approach():
    """A two-person tracker after person 1's four strides of 0.2 m towards person 2,
    who stands at x = 0.05 (``walker_scene``, people apart)."""
    from plugins.blobs.identity import IdentityTracker

    tracker = IdentityTracker(2)
    for x in (-1.05, -0.85, -0.65, -0.45):
        vol, blobs, _ = walker_scene(x, 0.05, 0.15)
        tracker.update(blobs, vol)
    return tracker


def _head_on(face_seen: bool, twice: bool):
    """Person 1 strides at 0.2 m per frame up to person 2, who stands; on the last frame
    he has nearly stopped, arms joined (one voxel component), faces 0.21 m apart. With
    ``twice`` person 2's face comes out as two triangulations 8.5 cm apart (half-hidden
    behind person 1's head, merged with his face in some views); person 1's face is
    seen only with ``face_seen``. Returns (the last frame's output blobs, truth)."""
    from dataclasses import replace

    from plugins.reconstruction.components import volume_components

    tracker = _approach()
    vol, blobs, truth = walker_scene(-0.40, 0.05, 0.015)
    assert volume_components(vol, 26).count == 1
    f1, f2 = truth[(1, "face")], truth[(2, "face")]
    frame = [b for b in blobs if (face_seen or not np.allclose(b.position, f1))
             and not (twice and np.allclose(b.position, f2))]
    if twice:
        two = next(b for b in blobs if np.allclose(b.position, f2))
        frame += [replace(two, position=f2 + [0.0, 0.04, 0.0]),
                  replace(two, position=f2 + [0.0, -0.045, 0.0])]
    return tracker.update(frame, vol), truth


def test_tracker_faces_in_a_head_on_meeting():
    """Extrapolated at his walking speed, person 1's face would land on person 2's (seen
    twice there) and take one triangulation of it, person 2's track the other: each
    face goes to its own person (the prediction is held, and two faces within a head
    are one)."""
    out, truth = _head_on(face_seen=True, twice=True)
    faces = {next(iter(b.persons)): b.position for b in out
             if b.part == "face" and b.observed and not b.merged}
    np.testing.assert_allclose(faces[1], truth[(1, "face")])
    assert np.linalg.norm(faces[2] - truth[(2, "face")]) < 0.05
    assert sum(b.part == "face" and b.observed for b in out) == 2


def test_held_predictions_stop_at_the_other_head():
    """The constant-velocity guess of a face that would come within 0.15 m of another
    person's face is its last position; the other person's, the hands' and feet that
    stay clear keep theirs."""
    tracker = _approach()
    keys = sorted(tracker.tracks)
    T = np.array([tracker.tracks[k].predict() for k in keys])
    held = tracker._held_predictions(keys, T)
    face1 = keys.index((1, "face"))
    assert np.linalg.norm(T[face1] - tracker.tracks[(2, "face")].position) < 0.15
    np.testing.assert_allclose(held[face1], tracker.tracks[(1, "face")].position)
    rest = [i for i in range(len(keys)) if i != face1]
    np.testing.assert_array_equal(held[rest], T[rest])


def test_tracker_two_faces_within_a_head_are_one():
    """With person 1's face hidden, his track would take one of the two triangulations
    of person 2's face: two people's faces 8.5 cm apart are one face, so it goes to the
    person whose face was there, and person 1's face coasts."""
    out, truth = _head_on(face_seen=False, twice=True)
    mine = [b for b in out if b.part == "face" and 1 in b.persons]
    assert len(mine) == 1 and not mine[0].observed
    theirs = [b for b in out if b.part == "face" and b.observed]
    assert len(theirs) == 1 and theirs[0].persons == {2}
    assert np.linalg.norm(theirs[0].position - truth[(2, "face")]) < 0.05


# ----------------------------------------------------------------- fast paths = reference


def test_hull_mask_matches_near_hull():
    """The per-frame dilated look-up table answers exactly like the 27-neighbour test,
    also for points off the grid, at the grid border and for an empty volume."""
    from plugins.blobs.triangulation import HullMask

    rng = np.random.default_rng(3)
    grid = np.zeros((12, 10, 14), dtype=bool)
    grid[rng.integers(0, 12, 40), rng.integers(0, 10, 40), rng.integers(0, 14, 40)] = True
    grid[0, 0, 0] = grid[11, 9, 13] = True  # occupied grid corners
    vol = VoxelVolume.from_dense(grid, np.array([-0.3, 0.2, 0.0]), 0.05)
    lo, hi = vol.origin - 0.2, vol.origin + np.array(grid.shape) * 0.05 + 0.2
    pts = rng.uniform(lo, hi, size=(3000, 3))
    for margin in (0, 1, 2):
        hull = HullMask(vol, margin)
        ref = near_hull(pts, vol, vol.dense(), margin)
        assert ref.any() and not ref.all()
        assert np.array_equal(hull(pts), ref)
        assert [hull.contains(p) for p in pts[:300]] == list(ref[:300])
    empty = VoxelVolume(vol.origin, 0.05, grid.shape, np.zeros((0, 3)))
    assert not HullMask(empty, 1)(pts).any()
    assert not HullMask(empty, 1).contains(pts[0])


def test_row_keys_dedup_matches_unique_rows():
    """One integer key per row keeps the same first occurrences as np.unique(axis=0)."""
    from plugins.blobs.triangulation import _row_keys

    rng = np.random.default_rng(4)
    near = rng.integers(-1, 3, size=(500, 8))
    _, ref = np.unique(near, axis=0, return_index=True)
    _, got = np.unique(_row_keys(near, 3), return_index=True)
    assert len(ref) < 500
    assert np.array_equal(np.sort(ref), np.sort(got))


def test_column_parts_cut_wide_empty_bands_only():
    occ = np.zeros(40, dtype=bool)
    occ[[0, 5, 6, 20, 39]] = True  # empty runs: 1-4 (4), 7-19 (13), 21-38 (18)
    assert column_parts(occ, 3) == [(0, 10), (17, 24), (36, 40)]  # 3 empty columns kept
    assert column_parts(occ, 9) == [(0, 40)]  # no run of 19 or more
    parts = column_parts(occ, 2)
    covered = np.zeros(40, dtype=bool)
    for a, b in parts:
        covered[a:b] = True
    assert covered[occ].all() and all(b > a for a, b in parts)


@pytest.mark.parametrize("morph_close", [0, 1, 2])
def test_detect_matches_whole_box_reference(morph_close):
    """Detection on one canvas of all the views (silhouette boxes cut at wide empty
    bands), cut to the masks' non-empty rows and columns (closing, labelling, colours),
    gives the blobs of the plain per-view computation on the whole silhouette box: ragged
    discs with one-pixel gaps (the closing joins them), blobs on the box border and
    beside a cut, specks below the area limit."""
    rig = ring_cameras(n=2, size=(96, 72))
    stage = build_stage(rig, morph_close=morph_close, min_area=2e-4)
    rng = np.random.default_rng(5)
    images = np.full((2, 72, 96, 3), 120, dtype=np.uint8)
    images += rng.integers(0, 6, images.shape, dtype=np.uint8)
    sils = np.zeros((2, 72, 96), dtype=bool)
    sils[:, 4:72, 0:90] = True
    yy, xx = np.mgrid[:72, :96]
    for v, (cx, cy) in enumerate(((30, 20), (5, 60))):
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 < 36
        disc &= (xx + yy) % 5 != 0  # one-pixel gaps for the closing
        images[v][disc] = SKIN
        images[v][(xx - cx - 30) ** 2 + (yy - cy) ** 2 < 20] = SHOE
        images[v][(xx - 80) ** 2 + (yy - 70) ** 2 < 16] = SKIN  # on the border
        ragged = ((xx - 88) ** 2 + (yy - 38) ** 2 < 20) & ((xx + 2 * yy) % 4 != 0)
        images[v][ragged] = SKIN  # cut by the silhouette box's right edge (x = 90)
        images[v][50, 60] = SKIN  # a speck
        ragged = ((xx - 41) ** 2 + (yy - 50) ** 2 < 16) & ((xx + yy) % 3 != 0)
        images[v][ragged] = SKIN  # beside the empty band below
    sils[0, :, 44:56] = False  # an empty band (two people apart): the box is cut there
    got = stage.detect(images, sils)
    ref = detect_plain(stage, images, sils)
    assert sum(len(b) for b in got) >= 4
    for g, r in zip(got, ref, strict=True):
        assert len(g) == len(r)
        for b, c in zip(g, r, strict=True):
            assert (b.view, b.kind, b.area, b.bbox) == (c.view, c.kind, c.area, c.bbox)
            np.testing.assert_allclose(b.center, c.center, atol=1e-9)
            np.testing.assert_allclose(b.color, c.color, atol=1e-9)


def test_example_based_classify_equals_the_bin_tables():
    """The (H, S)-byte-pair table gives, pixel for pixel, the class tables' verdict on
    the hue and saturation bins of each bright enough pixel."""
    import cv2

    rig = ring_cameras(n=2, size=(96, 72))
    stage = build_stage(rig, name="example_based")
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (61, 83, 3), dtype=np.uint8)
    shade = rng.uniform(0.3, 1.15, (61, 83, 1))
    rgb[::3] = np.clip(np.array(SKIN) * shade[::3], 0, 255).astype(np.uint8)  # shaded palette
    rgb[1::3] = np.clip(np.array(SHOE) * shade[1::3], 0, 255).astype(np.uint8)
    got = stage.classify(rgb[:, 3:])  # a strided crop, as the detector passes
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb[:, 3:]), cv2.COLOR_RGB2HSV).astype(np.int64)
    hb, sb = stage.bins
    idx = np.minimum(hsv[..., 0] * hb // 180, hb - 1) * sb + hsv[..., 1] * sb // 256
    for k, table in stage.tables.items():
        ref = np.where(hsv[..., 2] >= stage.min_value, table[idx], 0)
        np.testing.assert_array_equal(got[k], ref)
    assert sum(int((m > 0).sum()) for m in got.values()) > 20
