"""Visual hull plugins on analytic scenes: a sphere and a box seen by synthetic cameras.

The silhouettes are rasterised exactly (a pixel is foreground when its ray, through the
lens distortion, hits the shape), so the carved hull can be bracketed precisely: with the
centre test, a voxel survives when its centre projects within ~0.7 px of a pixel whose
ray hits the shape, so  VH(shape shrunk by d) <= carved <= VH(shape grown by d)  with
d = 1.5 px at the farthest depth, where VH is the analytic visual hull of the cameras.
"""

from __future__ import annotations

import numpy as np
import pytest

import plugins.reconstruction.visual_hull as vh
from framework.data import GroundTruth, MultiViewFrame, VoxelVolume
from framework.errors import ConfigError, DataError
from framework.geometry import Camera, CameraRig
from framework.registry import default_registry
from framework.stages import FrameResult, SequenceInfo
from plugins.evaluation.cues_hull import hull_scores

W, H, F = 160, 120, 130.0
BOUNDS = np.array([[-0.6, -0.6, 0.4], [0.6, 0.6, 1.6]])
SPHERE = (np.array([0.05, -0.02, 1.0]), 0.35)
BOX = (np.array([-0.3, -0.2, 0.6]), np.array([0.25, 0.15, 1.3]))


def make_rig(n: int = 8, dist=(-0.05, 0.01, 0.0, 0.0, 0.0)) -> CameraRig:
    """n cameras around the volume at alternating heights, with lens distortion."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        c = np.array([3.0 * np.cos(a), 3.0 * np.sin(a), 0.4 + 1.4 * (i % 2)])
        fwd = np.array([0.0, 0.0, 1.0]) - c
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(fwd, right), fwd])
        K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
        cams.append(Camera(f"cam{i}", K, np.asarray(dist), R, -R @ c, W, H))
    return CameraRig(cams)


def sphere_hit(origin: np.ndarray, dirs: np.ndarray, center: np.ndarray, r: float) -> np.ndarray:
    """bool [M]: rays origin + s*dirs (unit, s>0) hit the sphere."""
    oc = center - origin
    s = dirs @ oc
    return (s > 0) & (np.sum(oc * oc) - s * s <= r * r)


def box_hit(origin: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """bool [M]: rays hit the axis-aligned box (slab test)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t1, t2 = (lo - origin) * inv, (hi - origin) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return (tmax >= np.maximum(tmin, 0.0))


def render(rig: CameraRig, hit) -> np.ndarray:
    """[N,H,W] bool silhouettes: pixel rays (through the distortion) that hit the shape."""
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    pix = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    out = []
    for cam in rig:
        o, d = cam.ray(pix)
        out.append(hit(o, d).reshape(H, W))
    return np.stack(out)


def analytic_hull(rig: CameraRig, points: np.ndarray, hit) -> np.ndarray:
    """bool [M]: points inside every camera's visual cone of the shape."""
    ok = np.ones(len(points), dtype=bool)
    for cam in rig:
        d = points - cam.center
        ok &= hit(cam.center, d / np.linalg.norm(d, axis=1, keepdims=True))
    return ok


def build(name: str, rig: CameraRig, **params):
    stage = default_registry().build("reconstruction", {"name": name, **params})
    stage.prepare(rig, SequenceInfo("test", 1, 30.0, BOUNDS))
    stage.reset()
    return stage


def run(stage, sil: np.ndarray, valid=None) -> VoxelVolume:
    frame = MultiViewFrame(0, 0.0, np.zeros((*sil.shape, 3), np.uint8), valid_views=valid)
    return stage(FrameResult(frame=frame, silhouettes=sil))


def grid_points(vol: VoxelVolume) -> np.ndarray:
    ijk = np.indices(vol.shape).reshape(3, -1).T
    return vol.origin + (ijk + 0.5) * vol.voxel_size


def iou(a: VoxelVolume, b: VoxelVolume) -> float:
    A, B = a.dense(), b.dense()
    return float((A & B).sum() / max((A | B).sum(), 1))


@pytest.fixture(scope="module")
def rig() -> CameraRig:
    return make_rig()


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_hull_matches_analytic_visual_hull(rig, shape):
    d = 1.5 * 4.0 / F  # 1.5 px at the farthest voxel (< 4 m from every camera), metres
    if shape == "sphere":
        c, r = SPHERE
        hit, shrunk, grown = (
            (lambda o, dd, rr=rr: sphere_hit(o, dd, c, rr)) for rr in (r, r - d, r + d)
        )
        inside = lambda p, e=0.0: np.linalg.norm(p - c, axis=1) < r - e  # noqa: E731
    else:
        lo, hi = BOX
        hit, shrunk, grown = (
            (lambda o, dd, e=e: box_hit(o, dd, lo - e, hi + e)) for e in (0.0, -d, d)
        )
        inside = lambda p, e=0.0: np.all((p > lo + e) & (p < hi - e), axis=1)  # noqa: E731
    sil = render(rig, hit)
    vol = run(build("visual_hull", rig, resolution=40), sil)
    assert vol.shape == (40, 40, 40) and vol.voxel_size == pytest.approx(1.2 / 40)
    pts = grid_points(vol)
    carved = vol.dense().ravel()
    # precise bracket around the analytic visual hull
    assert np.all(carved[analytic_hull(rig, pts, shrunk)])
    assert not np.any(carved[~analytic_hull(rig, pts, grown)])
    # the hull contains the shape (up to the pixel rounding d) and is larger than it
    assert np.all(carved[inside(pts, d)])
    body = inside(pts)
    assert body.sum() < carved.sum() < 1.6 * body.sum()


def test_open3d_agrees_with_visual_hull(rig):
    c, r = SPHERE
    lo, hi = BOX + np.array([0.35, 0.0, 0.0])
    c = c + [-0.25, 0.0, 0.1]
    sil = render(rig, lambda o, d: sphere_hit(o, d, c, 0.2) | box_hit(o, d, lo, hi))
    ref = run(build("open3d_carve", rig, resolution=32), sil)
    corners = run(build("visual_hull", rig, resolution=32, test="corners"), sil)
    center = run(build("visual_hull", rig, resolution=32), sil)
    assert len(ref) > 500
    assert ref.voxel_size == corners.voxel_size and np.allclose(ref.origin, corners.origin)
    assert iou(ref, corners) >= 0.95  # Open3D's rule: any corner in the mask
    # the centre test is a subset of the corner test
    assert np.all(ref.dense()[tuple(center.indices.T)])


def test_min_views_and_missing_views(rig):
    c, r = SPHERE
    sil = render(rig, lambda o, d: sphere_hit(o, d, c, r))
    bad = sil.copy()
    bad[0, :, : W // 2 + 10] = False  # camera 0 loses half of the sphere
    strict = build("visual_hull", rig, resolution=32)
    full = run(strict, sil)
    hurt = run(strict, bad)
    assert len(hurt) < 0.8 * len(full)
    tolerant = run(build("visual_hull", rig, resolution=32, min_views=len(rig) - 1), bad)
    assert set(map(tuple, full.indices)) <= set(map(tuple, tolerant.indices))
    # one rejection is tolerated, two are not: with camera 1 rejecting everything (it sees
    # the whole grid), the tolerant hull is the strict hull of the other cameras
    worse = bad.copy()
    worse[1] = False
    tol = run(build("visual_hull", rig, resolution=32, min_views=len(rig) - 1), worse)
    others = [0, *range(2, len(rig))]
    strict_others = run(build("visual_hull", rig.subset(others), resolution=32), bad[others])
    assert rig[1].visible(grid_points(tol)).all()
    assert np.array_equal(tol.dense(), strict_others.dense())
    # a missing view does not vote: same as carving with the other cameras only
    valid = np.ones(len(rig), bool)
    valid[0] = False
    skipped = run(strict, bad, valid=valid)
    others = build("visual_hull", rig.subset(range(1, len(rig))), resolution=32)
    assert np.array_equal(skipped.dense(), run(others, sil[1:]).dense())


def test_tolerate_fills_holes_inside_a_views_outline(rig):
    """A hole inside one view's silhouette (a person's colours matching the background
    behind him) carves a tunnel through the strict hull; ``tolerate=1`` lets that view
    miss voxels its outline encloses, not voxels outside it."""
    c, r = SPHERE
    sil = render(rig, lambda o, d: sphere_hit(o, d, c, r))
    holed = sil.copy()
    y0, x0 = np.nonzero(sil[0])
    yy, xx = np.mgrid[:H, :W]
    holed[0, (yy - int(y0.mean())) ** 2 + (xx - int(x0.mean())) ** 2 <= 36] = False  # enclosed
    strict = build("visual_hull", rig, resolution=32)
    full, tunnel = run(strict, sil), run(strict, holed)
    assert len(tunnel) < len(full) - 20
    for kernels in ("numba", "numpy"):
        tol = build("visual_hull", rig, resolution=32, tolerate=1, kernels=kernels,
                    tolerate_where="everywhere")
        assert np.array_equal(run(tol, holed).dense(), full.dense()), kernels
        assert np.array_equal(run(tol, sil).dense(), full.dense()), kernels  # convex: same
    # a view that loses half the sphere (open to the background) is not forgiven
    cut = sil.copy()
    cut[0, :, : W // 2 + 10] = False
    tol = build("visual_hull", rig, resolution=32, tolerate=1, tolerate_where="everywhere")
    assert len(run(tol, cut)) < 0.8 * len(full)
    # the hole in two views: one rejection is forgiven, two are not (tolerate=2 is)
    yy4, xx4 = np.nonzero(sil[4])
    holed[4, (yy - int(yy4.mean())) ** 2 + (xx - int(xx4.mean())) ** 2 <= 36] = False
    assert len(run(tol, holed)) < len(full)
    tol2 = build("visual_hull", rig, resolution=32, tolerate=2, tolerate_where="everywhere")
    assert np.array_equal(run(tol2, holed).dense(), full.dense())


def test_tolerate_truncated_rejoins_a_body_cut_in_two(rig):
    """A band across one view's mask of a standing body (a shirt like the wall behind it)
    carves a slab out of the strict hull, cutting the body into an upper and a lower
    part; ``tolerate_where=truncated`` takes the tolerant voxels there (those of
    ``tolerate`` everywhere), but keeps the strict hull where one view's hole only
    tunnels into it."""
    lo, hi = np.array([-0.1, -0.1, 0.5]), np.array([0.1, 0.1, 1.5])
    sil = render(rig, lambda o, d: box_hit(o, d, lo, hi))
    strict = build("visual_hull", rig, resolution=32)
    full = run(strict, sil)
    ys, xs = np.nonzero(sil[0])
    mid = (ys.min() + ys.max()) // 2
    cut = sil.copy()
    cut[0, mid - 1:mid + 2, :] = False  # three rows across the body
    cut_strict = run(strict, cut)
    assert len(cut_strict) < len(full) - 40
    for kernels in ("numba", "numpy"):
        trunc = build("visual_hull", rig, resolution=32, tolerate=1,
                      tolerate_where="truncated", kernels=kernels)
        everywhere = build("visual_hull", rig, resolution=32, tolerate=1, kernels=kernels,
                    tolerate_where="everywhere")
        rejoined = run(trunc, cut)
        assert len(rejoined) > len(cut_strict) + 30, kernels
        assert np.array_equal(rejoined.dense(), run(everywhere, cut).dense()), kernels
    # a hole inside the outline that does not cut the body in two: the strict hull stays
    holed = sil.copy()
    yy, xx = np.mgrid[:H, :W]
    holed[0, (yy - mid) ** 2 + (xx - int(xs.mean())) ** 2 <= 4] = False
    tunnel = run(strict, holed)
    assert len(tunnel) < len(full)
    trunc = build("visual_hull", rig, resolution=32, tolerate=1, tolerate_where="truncated")
    assert np.array_equal(run(trunc, holed).dense(), tunnel.dense())
    everywhere = build("visual_hull", rig, resolution=32, tolerate=1, tolerate_where="everywhere")
    assert np.array_equal(run(everywhere, holed).dense(), full.dense())
    with pytest.raises(ConfigError, match="tolerate_where"):
        default_registry().build("reconstruction", {"name": "visual_hull",
                                                    "tolerate_where": "nowhere"})


def test_tolerate_heads_restores_a_head_one_view_lost(rig):
    """A standing body whose head one view misses (hair like the wall behind it) ends at
    the chin in the strict hull, and its outline does not enclose the notch; with
    ``tolerate_heads`` the space just above the body's top takes one miss from the raw
    masks, so the head comes back. A body with its head, or a low box, gets nothing."""
    floor = np.array([[-0.6, -0.6, 0.0], [0.6, 0.6, 2.0]])
    lo, hi = np.array([-0.13, -0.1, 0.0]), np.array([0.13, 0.1, 1.55])
    head_c, head_r = np.array([0.0, 0.0, 1.68]), 0.12

    def body(o, d):
        return box_hit(o, d, lo, hi) | sphere_hit(o, d, head_c, head_r)

    def stage(**params):
        st = default_registry().build("reconstruction", {"name": "visual_hull",
                                                         "resolution": 64, **params})
        st.prepare(rig, SequenceInfo("test", 1, 30.0, floor))
        st.reset()
        return st

    def above(vol: VoxelVolume, z: float = hi[2] + 0.03) -> np.ndarray:
        return vol.centers[:, 2] > z

    sil = render(rig, body)
    head_only = render(rig, lambda o, d: sphere_hit(o, d, head_c, head_r)
                       & ~box_hit(o, d, lo, hi))
    lost = sil.copy()
    lost[0] &= ~head_only[0]
    full = run(stage(), sil)
    top = above(full)
    assert top.sum() > 40
    # the strict hull ends at the chin (but for what view 0 sees of the head over the box)
    assert above(run(stage(), lost)).sum() < 0.25 * top.sum()
    no_heads = stage(tolerate=1, tolerate_heads=False)
    assert above(run(no_heads, lost)).sum() < 0.25 * top.sum()  # no outline encloses it
    full_head = {tuple(i) for i in full.indices[top]}
    box = render(rig, lambda o, d: box_hit(o, d, np.array([-0.2, -0.2, 0.0]),
                                           np.array([0.2, 0.2, 0.6])))
    for kernels in ("numba", "numpy"):
        heads = stage(tolerate=1, kernels=kernels)
        got = run(heads, lost)
        got_head = {tuple(i) for i in got.indices[above(got)]}
        assert len(full_head & got_head) >= 0.9 * len(full_head), kernels
        assert len(got_head) <= 1.5 * len(full_head), kernels
        assert np.array_equal(run(heads, sil).dense(), full.dense()), kernels  # nothing lost
        assert np.array_equal(run(heads, box).dense(), run(stage(), box).dense()), kernels


def test_tolerate_heads_stacks_caps_over_a_body_cut_in_slices(rig, monkeypatch):
    """A striped top that one view loses to the wall cuts the hull across at the waist
    (var. 12 of the varied studio): the first cap, over the cut columns' tops, bridges
    the cut; the next ones, from the new top, reach the chest and the head. Given that
    cut hull without its head and masks that accept the whole body, ``_heads`` returns
    the whole body (and a few voxels beside it that one view rejects: the caps take one
    miss)."""
    floor = np.array([[-0.6, -0.6, 0.0], [0.6, 0.6, 2.0]])
    lo, hi = np.array([-0.13, -0.1, 0.0]), np.array([0.13, 0.1, 1.55])
    head_c, head_r = np.array([0.0, 0.0, 1.68]), 0.12
    sil = render(rig, lambda o, d: box_hit(o, d, lo, hi) | sphere_hit(o, d, head_c, head_r))
    for kernels in ("numba", "numpy"):
        st = default_registry().build("reconstruction", {"name": "visual_hull",
                                                         "resolution": 64, "tolerate": 1,
                                                         "kernels": kernels})
        st.prepare(rig, SequenceInfo("test", 1, 30.0, floor))
        st.reset()
        full = run(st, sil)
        ids = np.ravel_multi_index(full.indices.T, full.shape)
        waist = np.abs(full.centers[:, 2] - 1.15) < 0.05
        head = full.centers[:, 2] > 1.57
        cut = np.sort(ids[~waist & ~head])  # cut at the waist, and the head lost
        st._load(sil, np.arange(len(rig)))
        views, allowed = np.arange(len(rig)), 0
        whole = st._heads(cut, views, allowed)
        assert np.isin(ids, whole).all() and len(whole) < 1.05 * len(ids), kernels
        z = st.origin[2] + (np.unravel_index(whole, full.shape)[2] + 0.5) * st.voxel_size
        with monkeypatch.context() as m:
            m.setattr(vh, "HEAD_PASSES", 1)  # one cap bridges the waist only: no head
            one = st._heads(cut, views, allowed)
        z1 = st.origin[2] + (np.unravel_index(one, full.shape)[2] + 0.5) * st.voxel_size
        assert (z > 1.6).sum() > 40 and (z1 > 1.6).sum() == 0, kernels
        assert np.isin(ids[waist], one).all(), kernels


def test_tolerate_auto_follows_the_silhouette_plugin(rig):
    def tolerate(plugin: str, cams: CameraRig, live: bool = False) -> int:
        stage = default_registry().build("reconstruction",
                                         {"name": "visual_hull", "tolerate": "auto"})
        stage.prepare(cams, SequenceInfo("test", 1, 30.0, BOUNDS,
                                         plugins={"silhouette": plugin},
                                         frame=None if live else (lambda i: None)))
        return stage.tolerate

    assert tolerate("background", rig) == 1  # estimated masks, 8 cameras, a take
    assert tolerate("given", rig) == 0
    assert tolerate("background", rig.subset(range(4))) == 0  # few views: fat already
    assert tolerate("background", rig, live=True) == 0  # a live source: no time for it
    with pytest.raises(ConfigError, match="tolerate"):
        default_registry().build("reconstruction", {"name": "visual_hull", "tolerate": -1})


def test_outside_reject_and_dilate(rig):
    c, r = SPHERE
    sil = render(rig, lambda o, d: sphere_hit(o, d, c, r))
    wide = [[-3.0, -3.0, 0.0], [3.0, 3.0, 3.0]]  # reaches behind and beside the cameras
    keep = run(build("visual_hull", rig, resolution=32, bounds=wide, outside="keep"), sil)
    reject = run(build("visual_hull", rig, resolution=32, bounds=wide, outside="reject"), sil)
    assert len(reject) < len(keep)
    assert np.all(np.all(rig.project(reject.centers) == rig.project(reject.centers), axis=2))
    assert all(cam.visible(reject.centers).all() for cam in rig)
    base = run(build("visual_hull", rig, resolution=32), sil)
    dil = run(build("visual_hull", rig, resolution=32, dilate_px=2), sil)
    assert len(dil) > len(base)
    assert set(map(tuple, base.indices)) <= set(map(tuple, dil.indices))


@pytest.mark.parametrize("name", ["visual_hull", "open3d_carve"])
def test_empty_masks_and_bad_input(rig, name):
    stage = build(name, rig, resolution=24)
    empty = run(stage, np.zeros((len(rig), H, W), bool))
    assert len(empty) == 0 and empty.shape == (24, 24, 24)
    with pytest.raises(DataError, match="7 silhouettes for 8 cameras"):
        run(stage, np.zeros((len(rig) - 1, H, W), bool))
    with pytest.raises(DataError, match="camera 'cam0'"):
        run(stage, np.zeros((len(rig), H, W + 2), bool))
    with pytest.raises(DataError, match="needs silhouettes"):
        stage(FrameResult(frame=MultiViewFrame(0, 0.0, np.zeros((len(rig), H, W, 3), np.uint8))))


def test_completeness_metric_and_yaml_defaults(rig):
    c, r = SPHERE
    sil = render(rig, lambda o, d: sphere_hit(o, d, c, r))
    def label(p):
        return (np.linalg.norm(p - c, axis=1) < r).astype(np.int16)

    vol = run(build("visual_hull", rig, resolution=32, test="center"), sil)
    scores = hull_scores(vol, label)
    # centre test: only pixel rounding at the rim loses body voxels (1 px ~ 0.6 voxel here)
    assert scores["reconstruction.completeness"] > 0.95
    assert 0.0 < scores["reconstruction.excess"] < 0.6
    # the default 2x2 (bilinear) test keeps them
    default = hull_scores(run(build("visual_hull", rig, resolution=32), sil), label)
    assert default["reconstruction.completeness"] >= 0.99
    # a one-pixel dilation makes the hull contain every body voxel
    dil = hull_scores(run(build("visual_hull", rig, resolution=32, dilate_px=1), sil), label)
    assert dil["reconstruction.completeness"] == 1.0
    frame = MultiViewFrame(0, 0.0, np.zeros((len(rig), H, W, 3), np.uint8),
                           gt=GroundTruth(label_maps=sil.astype(np.uint8),
                                          label_points=lambda p: np.zeros(len(p), np.int16)))
    metrics = default_registry().evaluate(FrameResult(frame=frame, silhouettes=sil, volume=vol))
    assert metrics["silhouette.iou"] == 1.0
    assert np.isnan(metrics["reconstruction.completeness"])  # no body voxels in this GT
    # each YAML holds exactly the factory's parameters with the same defaults
    import yaml

    from framework.cli import conf_dir

    for name in ("visual_hull", "open3d_carve"):
        spec = default_registry().get("reconstruction", name)
        cfg = yaml.safe_load((conf_dir() / "reconstruction" / f"{name}.yaml").read_text())
        assert cfg.pop("name") == name
        assert cfg == spec.parameters()


def test_studio_frame_open3d_agreement_and_completeness():
    """One small frame of the synthetic studio (skipped when that plugin is absent)."""
    reg = default_registry()
    if "synthetic_handshake" not in reg.names("dataset"):
        pytest.skip("synthetic studio not available")
    ds = reg.build("dataset", {"name": "synthetic_handshake", "width": 160, "height": 120,
                               "focal": 162.5, "num_frames": 4})
    frame = ds[2]
    info = ds.info()

    def hull(name, **params):
        stage = reg.build("reconstruction", {"name": name, "resolution": 40, **params})
        stage.prepare(ds.rig, info)
        return stage(FrameResult(frame=frame, silhouettes=frame.silhouettes))

    ref = hull("open3d_carve")
    assert iou(ref, hull("visual_hull", test="corners")) >= 0.95
    center = hull("visual_hull", test="center")
    assert len(center) > 100
    scores = hull_scores(center, frame.gt.label_points)
    # the centre test loses only rim voxels within one pixel of the mask (1 px ~ 0.5 voxel
    # at 160x120; 0.987-0.99 at 640x480, see experiments/bench_cues.py)
    assert scores["reconstruction.completeness"] >= 0.85
    dilated = hull_scores(hull("visual_hull", dilate_px=1), frame.gt.label_points)
    assert dilated["reconstruction.completeness"] >= 0.99
    # the 2x2 bilinear test contains the centre test and keeps nearly every body voxel,
    # with less excess than a one-pixel dilation
    bilinear = hull("visual_hull")  # the default test
    assert set(map(tuple, center.indices)) <= set(map(tuple, bilinear.indices))
    bil = hull_scores(bilinear, frame.gt.label_points)
    assert bil["reconstruction.completeness"] >= 0.99
    assert bil["reconstruction.excess"] < dilated["reconstruction.excess"]
