"""The compiled kernels of the blob stage (and of the visual hull it reads) equal their
numpy references, bit for bit: on random inputs and on studio frames.

``kernels: numba`` and ``kernels: numpy`` are the same plugins with the same config;
every comparison here is of exact bytes (no tolerance), since the kernels keep numpy's
arithmetic (its summation order, its SVD).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from framework.data import MultiViewFrame, VoxelVolume
from framework.registry import default_registry
from framework.stages import FrameResult, SequenceInfo
from plugins.blobs import kernels as K
from plugins.blobs.triangulation import FusionConfig, MultiViewFuser, Observations2D
from plugins.pose import kernels as PK
from tests.conftest import ring_cameras

BOUNDS = np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 2.2]])


def _stage(rig, kernels: str, num_persons: int = 2, **params):
    st = default_registry().build("blobs", {"name": "skin_color", "kernels": kernels, **params})
    st.prepare(rig, SequenceInfo("test", num_persons, 30.0, BOUNDS))
    st.reset()
    return st


def _same_kinds(a: dict, b: dict) -> None:
    """Two ``detect_kinds`` answers are bit-identical (kinds, order, dtypes, values)."""
    assert list(a) == list(b)
    for kind in a:
        for f in ("center", "view", "area", "color"):
            x, y = getattr(a[kind].obs, f), getattr(b[kind].obs, f)
            assert x.dtype == y.dtype and x.shape == y.shape, (kind, f)
            assert x.tobytes() == y.tobytes(), (kind, f)
        assert a[kind].bbox.dtype == b[kind].bbox.dtype
        assert a[kind].bbox.tobytes() == b[kind].bbox.tobytes(), kind


def _blob_bytes(blobs3d) -> list[tuple]:
    return [(b.position.tobytes(), b.part, sorted(b.persons), b.kind, b.views,
             np.float64(b.error_px).tobytes(), b.observed, np.asarray(b.color).tobytes())
            for b in blobs3d]


def _random_views(rng, n: int, h: int, w: int):
    """Images of skin-, shoe- and clothing-coloured patches with noise (so the colour
    classes have ragged edges and holes: the closing and labelling have work), and
    silhouettes of random ellipses (one view empty)."""
    palette = np.array([(220, 170, 130), (40, 170, 60), (40, 70, 160), (165, 163, 158)])
    small = palette[rng.integers(0, 4, (n, h // 6 + 1, w // 6 + 1))]
    imgs = np.repeat(np.repeat(small, 6, axis=1), 6, axis=2)[:, :h, :w].astype(float)
    imgs += rng.normal(0, 25, imgs.shape)
    imgs = np.clip(imgs, 0, 255).astype(np.uint8)
    sils = np.zeros((n, h, w), dtype=bool)
    yy, xx = np.mgrid[:h, :w]
    for v in range(n - 1):
        for _ in range(3):
            cy, cx = rng.uniform(0, h), rng.uniform(0, w)
            ry, rx = rng.uniform(5, h / 2), rng.uniform(5, w / 3)
            sils[v] |= ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1
    return imgs, sils


@pytest.mark.parametrize("w", [96, 77])  # whole 8-pixel words per row, and not
@pytest.mark.parametrize("morph_close", [0, 1, 2])
def test_detection_kernel_equals_numpy_on_random_views(w: int, morph_close: int) -> None:
    rng = np.random.default_rng(w + morph_close)
    rig = ring_cameras(4, size=(w, 64))
    imgs, sils = _random_views(rng, 4, 64, w)
    params = {"morph_close": morph_close, "min_area": 1e-4, "max_area": 0.2}
    ref = _stage(rig, "numpy", **params)
    for st in (_stage(rig, "numba", **params), _stage(rig, "numba", threads=2, **params)):
        _same_kinds(st.detect_kinds(imgs, sils), ref.detect_kinds(imgs, sils))
        _same_kinds(st.detect_kinds(imgs, None), ref.detect_kinds(imgs, None))
        valid = np.array([True, False, True, True])
        _same_kinds(st.detect_kinds(imgs, sils, valid), ref.detect_kinds(imgs, sils, valid))
    got = _stage(rig, "numba", **params).detect_kinds(imgs, sils)
    assert sum(len(k.obs) for k in got.values()) > 10  # the test has blobs to compare
    # nothing in any silhouette: no kinds at all, as the numpy path says
    empty = np.zeros_like(sils)
    assert _stage(rig, "numba", **params).detect_kinds(imgs, empty) == \
        ref.detect_kinds(imgs, empty) == {}


def test_sort_rows_kernel_equals_kind_blobs() -> None:
    """``kernels.sort_rows`` (the compiled detection's order and statistics) against
    ``reference.kind_blobs_plain`` on random rows with ties in every key."""
    from plugins.blobs.colour import _sorted_kind_blobs
    from plugins.blobs.reference import kind_blobs_plain

    rng = np.random.default_rng(5)
    kinds = ("skin", "shoe", "other")
    for n in (0, 1, 7, 60):
        found = []
        for v in rng.permutation(5)[:4]:
            rows = np.zeros((n, K.ROW), dtype=np.int64)
            rows[:, K.KIND] = rng.integers(0, 3, n)
            rows[:, K.COUNT] = rng.integers(1, 4, n)
            rows[:, [K.SUM_X, K.SUM_Y]] = rng.integers(0, 9, (n, 2))
            rows[:, [K.X0, K.Y0]] = rng.integers(0, 3, (n, 2))
            rows[:, [K.X1, K.Y1]] = rows[:, [K.X0, K.Y0]] + rng.integers(0, 3, (n, 2))
            rows[:, [K.SUM_R, K.SUM_G, K.SUM_B]] = rng.integers(0, 800, (n, 3))
            found.append((int(v), rows))
        ref = kind_blobs_plain(found, kinds)
        rows = np.concatenate([r for _, r in found])
        view = np.concatenate([np.full(len(r), v, dtype=np.int64) for v, r in found])
        _same_kinds(_sorted_kind_blobs(*K.sort_rows(rows, view, len(kinds)), kinds), ref)


def test_silhouette_box_is_opencv_bounding_rect() -> None:
    rng = np.random.default_rng(3)
    for w in (640, 77, 8, 13):
        for _ in range(20):
            m = np.zeros((31, w), dtype=np.uint8)
            k = rng.integers(0, 6)
            m[rng.integers(0, 31, k), rng.integers(0, w, k)] = 1
            assert K.silhouette_box(m) == cv2.boundingRect(m)


def test_colour_table_is_the_classifier() -> None:
    rig = ring_cameras(2)
    st = _stage(rig, "numba")
    kinds, table, coarse = st._table()
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, (64, 256, 3), dtype=np.uint8)
    code = table[(rgb[..., 0].astype(np.int64) << 16) | (rgb[..., 1].astype(np.int64) << 8)
                 | rgb[..., 2]]
    for bit, (kind, mask) in enumerate(st.classify(rgb).items()):
        assert kind == kinds[bit]
        assert np.array_equal((code >> bit) & 1, (mask > 0).astype(np.uint8))
    # a coarse cell that is not MIXED holds the class bits of all its colours
    cells = table.reshape(32, 8, 32, 8, 32, 8).transpose(0, 2, 4, 1, 3, 5).reshape(1 << 15, -1)
    uniform = coarse != K.MIXED
    assert uniform.mean() > 0.9
    assert np.all(cells[uniform] == coarse[uniform, None])


def test_pairwise_sum_is_numpys_sum() -> None:
    rng = np.random.default_rng(5)
    for n in list(range(0, 40)) + [127, 128, 129, 300, 1031, 5000]:
        a = rng.normal(size=n) * 10.0 ** rng.integers(-3, 4, n)
        assert K.pairwise_sum(a) == a.sum(), n


def _random_observations(rig, rng, points: int, outliers: int, kind: str = "skin"):
    pts = rng.uniform([-0.8, -0.8, 0.1], [0.8, 0.8, 1.8], (points, 3))
    center, view = [], []
    for v, cam in enumerate(rig):
        seen = rng.random(points) > 0.15  # some points hidden in some views
        uv = cam.project(pts[seen]) + rng.normal(0, 1.0, (int(seen.sum()), 2))
        uv = np.concatenate([uv, rng.uniform(0, [cam.width, cam.height], (outliers, 2))])
        center.append(uv)
        view.append(np.full(len(uv), v))
    c = np.concatenate(center)
    return Observations2D(kind, c, np.concatenate(view), rng.uniform(10, 60, len(c)),
                          rng.uniform(0, 255, (len(c), 3))), pts


@pytest.mark.parametrize("seed", range(4))
def test_fusion_kernels_equal_numpy_on_random_observations(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rig = ring_cameras(8, size=(320, 240), focal=300.0)
    obs, pts = _random_observations(rig, rng, points=6 + seed, outliers=seed)
    # a hull around the true points (voxels within 0.1 m), so the hull tests see both
    vs, origin = 0.05, BOUNDS[0]
    shape = tuple(int(s) for s in np.ceil((BOUNDS[1] - BOUNDS[0]) / vs))
    idx = np.indices(shape).reshape(3, -1).T
    cen = origin + (idx + 0.5) * vs
    near = (np.linalg.norm(cen[:, None] - pts[None], axis=2) < 0.1).any(1)
    vol = VoxelVolume(origin, vs, shape, idx[near])
    cfg = FusionConfig(max_ray_dist=0.05, max_reproj_px=4.0, min_views=3)
    fusers = {k: MultiViewFuser(cfg, kernels=k) for k in ("numba", "numpy")}
    for f in fusers.values():
        f.prepare(rig)
    found = 0
    for hull_on in (False, True):
        got = {}
        for k, f in fusers.items():
            hull = f.hull(vol) if hull_on else None
            got[k] = _blob_bytes(f.fuse(obs, hull))
        assert got["numba"] == got["numpy"]
        found += len(got["numba"])
    assert found >= 2 * len(pts) - 2


def test_fusion_kernels_on_no_and_few_observations() -> None:
    rig = ring_cameras(4)
    fusers = {k: MultiViewFuser(FusionConfig(), kernels=k) for k in ("numba", "numpy")}
    for f in fusers.values():
        f.prepare(rig)
    rng = np.random.default_rng(6)
    for obs in (Observations2D.empty("skin"),
                Observations2D("skin", rng.uniform(0, 100, (2, 2)), [0, 1], [1, 1],
                               np.zeros((2, 3)))):
        assert _blob_bytes(fusers["numba"].fuse(obs)) == _blob_bytes(fusers["numpy"].fuse(obs))


def _studio(num_cameras: int = 4):
    reg = default_registry()
    if "synthetic_handshake" not in reg.names("dataset"):
        pytest.skip("synthetic studio not available")
    return reg.build("dataset", {"name": "synthetic_handshake", "num_cameras": num_cameras})


def test_blob_stage_kernels_equal_numpy_on_studio_frames() -> None:
    """Apart (frame 0) and with the hands clasped (frame 8), through the whole stage
    (detection, fusion on the frame's visual hull, identities): the same blobs."""
    ds = _studio()
    reg = default_registry()
    hull = reg.build("reconstruction", {"name": "visual_hull"})
    hull.prepare(ds.rig, ds.info())
    stages = {}
    for k in ("numba", "numpy"):
        stages[k] = reg.build("blobs", {"name": "skin_color", "kernels": k})
        stages[k].prepare(ds.rig, ds.info())
        stages[k].reset()
    for i in (0, 4, 8):
        frame = ds[i]
        res = FrameResult(frame=frame, silhouettes=frame.silhouettes)
        vol = hull(res)
        _same_kinds(*(s.detect_kinds(frame.images, frame.silhouettes)
                      for s in stages.values()))
        out = {}
        for k, st in stages.items():
            # a fresh volume each: no run finds the other's cached voxel components
            r = FrameResult(frame=frame, silhouettes=frame.silhouettes,
                            volume=VoxelVolume(vol.origin, vol.voxel_size, vol.shape,
                                               vol.indices))
            out[k] = st(r)
        assert _blob_bytes(out["numba"].blobs3d) == _blob_bytes(out["numpy"].blobs3d)
        assert [[(b.kind, b.area, b.bbox, b.center.tobytes()) for b in v]
                for v in out["numba"].blobs2d] == \
            [[(b.kind, b.area, b.bbox, b.center.tobytes()) for b in v]
             for v in out["numpy"].blobs2d]
        assert sum(b.observed for b in out["numba"].blobs3d) >= 6  # of 10, 4 cameras


@pytest.mark.parametrize("margin", [0, 1, 2])
def test_near_dense_is_the_hull_table(margin: int) -> None:
    """``kernels._near_dense`` (the compiled fusion's hull test on the occupancy) gives
    ``HullMask``'s answer (its dilated table) for points in, next to and far from the
    voxels; and ``fuse_many`` through it gives the table's blobs."""
    from plugins.blobs.triangulation import HullMask

    rng = np.random.default_rng(margin)
    grid = np.zeros((20, 18, 24), dtype=bool)
    grid[4:15, 3:12, 5:20] = rng.random((11, 9, 15)) < 0.2
    vol = VoxelVolume.from_dense(grid, np.array([-0.5, -0.4, 0.0]), 0.05)
    dense = vol.dense()
    fast = K.dense_grid(vol.indices, vol.shape)  # the stage's dense grid, compiled
    assert fast.dtype == dense.dtype and fast.tobytes() == dense.tobytes()
    hull = HullMask(vol, margin, dense)
    d, lo, hi, m = hull.dense_tables()
    pts = vol.origin + rng.uniform(1, 22, (3000, 3)) * vol.voxel_size
    want = hull(pts)
    got = np.array([K._near_dense(p[0], p[1], p[2], d, lo, hi, m, vol.origin,
                                  vol.voxel_size) for p in pts])
    assert np.array_equal(got, want) and want.sum() > 50 and (~want).sum() > 50


def test_pinhole_normalise_is_opencvs() -> None:
    """On a distortion-free rig the compiled fuser undistorts by (u - cx) * (1 / fx)
    (``triangulation._is_pinhole``): cv2.undistortPoints' bits; with distortion it
    keeps cv2."""
    rig = ring_cameras(4, size=(96, 64))
    fast, ref = MultiViewFuser(kernels="numba"), MultiViewFuser(kernels="numpy")
    fast.prepare(rig)
    ref.prepare(rig)
    assert fast._pinhole and not ref._pinhole
    rng = np.random.default_rng(2)
    view = np.sort(rng.integers(0, 4, 500))
    pts = rng.uniform(-40, 140, (500, 2))
    assert fast.normalise(pts, view).tobytes() == ref.normalise(pts, view).tobytes()
    cam = rig[0]
    cam.dist = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    from plugins.blobs.triangulation import _is_pinhole

    assert not _is_pinhole(cam)


# ----------------------------------------------------------------------------- identity


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identity_kernels_equal_numpy_on_random_inputs(seed: int) -> None:
    """``point_components``, ``label_sums`` and ``head_band_mean`` against the numpy code
    of the tracker (``kernels="numpy"``): the same labels and the same bits."""
    from plugins.blobs.identity import IdentityTracker
    from plugins.blobs.persons import refined_facing
    from plugins.reconstruction.components import volume_components

    rng = np.random.default_rng(seed)
    grid = rng.random((24, 20, 30)) < 0.35
    vol = VoxelVolume.from_dense(grid, np.array([-1.2, -1.0, 0.05]), 0.05)
    comp = volume_components(vol, 26, vol.dense())
    tr = {k: IdentityTracker(2, kernels=k) for k in ("numba", "numpy")}
    lo, hi = vol.box()
    q = vol.origin + rng.uniform(lo - 3, hi + 3, (200, 3)) * vol.voxel_size
    got = {k: t._point_components(q, vol, comp.grid, comp.lo) for k, t in tr.items()}
    assert got["numba"].dtype == got["numpy"].dtype
    assert np.array_equal(got["numba"], got["numpy"]) and (got["numba"] > 0).sum() > 20
    assert len(tr["numba"]._point_components(q[:0], vol, comp.grid, comp.lo)) == 0
    c = vol.centers
    assert PK.voxel_centers(vol.indices, vol.origin, vol.voxel_size).tobytes() == c.tobytes()
    sums = K.label_sums(comp.labels, c, comp.count + 1)
    ref = np.stack([np.bincount(comp.labels, c[:, i], minlength=comp.count + 1)
                    for i in range(3)], 1)
    assert sums.tobytes() == ref.tobytes()
    for _ in range(40):
        face = c[rng.integers(len(c))] + rng.normal(0, 0.05, 3)
        old = None if rng.random() < 0.5 else np.array([0.6, 0.8])
        a = refined_facing(old, face, c, 0.0, compiled=True)
        b = refined_facing(old, face, c, 0.0, compiled=False)
        assert (a is None and b is None) or a.tobytes() == b.tobytes()
    far = c.mean(0) + 10.0
    assert refined_facing(None, far, c, 0.0, compiled=True) is None


@pytest.mark.parametrize("seed", [0, 1])
def test_match_tables_kernel_equals_numpy(seed: int) -> None:
    from plugins.blobs.identity import IdentityTracker

    rng = np.random.default_rng(seed)
    tr = {k: IdentityTracker(2, kernels=k) for k in ("numba", "numpy")}
    for nt, nb in ((5, 7), (0, 3), (4, 0), (1, 1)):
        T, B = rng.normal(0, 0.5, (nt, 3)), rng.normal(0, 0.5, (nb, 3))
        Tc, Bc = rng.uniform(0, 255, (nt, 3)), rng.uniform(0, 255, (nb, 3))
        pa = [None if rng.random() < 0.3 else rng.normal(0, 0.5, 2) for _ in range(nt)]
        gate = rng.uniform(0.1, 0.5, (nt, 1))
        tp = rng.integers(1, 3, (nt, 1))
        bwho = rng.integers(0, 3, nb)
        got = {k: t._tables(T, Tc, B, Bc, pa, gate, tp, bwho) for k, t in tr.items()}
        for a, b in zip(got["numba"], got["numpy"], strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# ----------------------------------------------------------------------------- visual hull


def _hulls(rig, info, **params):
    reg = default_registry()
    out = {}
    for k in ("numba", "numpy"):
        st = reg.build("reconstruction", {"name": "visual_hull", "kernels": k,
                                          "resolution": 24, **params})
        st.prepare(rig, info)
        out[k] = st
    return out


@pytest.mark.parametrize("params", [{}, {"test": "center"}, {"min_views": 3},
                                    {"outside": "keep", "min_views": 2},
                                    {"dilate_px": 1}, {"test": "corners"}])
def test_hull_kernel_equals_numpy_on_random_silhouettes(params) -> None:
    rng = np.random.default_rng(7)
    rig = ring_cameras(5, size=(96, 64))
    info = SequenceInfo("test", 1, 30.0, BOUNDS)
    imgs, sils = _random_views(rng, 5, 64, 96)
    sils[-1] = rng.random((64, 96)) > 0.3  # the view _random_views leaves empty
    stages = _hulls(rig, info, **params)
    for valid in (None, np.array([True, True, False, True, True])):
        frame = MultiViewFrame(0, 0.0, imgs, sils, valid_views=valid)
        got = {k: st(FrameResult(frame=frame, silhouettes=sils)).indices
               for k, st in stages.items()}
        assert got["numba"].tobytes() == got["numpy"].tobytes()
    empty = np.zeros_like(sils)
    frame = MultiViewFrame(0, 0.0, imgs, empty)
    assert all(len(st(FrameResult(frame=frame, silhouettes=empty))) == 0
               for st in stages.values())


def test_hull_kernel_equals_numpy_on_a_studio_frame() -> None:
    ds = _studio()
    stages = {}
    for k in ("numba", "numpy"):
        stages[k] = default_registry().build("reconstruction",
                                             {"name": "visual_hull", "kernels": k})
        stages[k].prepare(ds.rig, ds.info())
    frame = ds[8]
    got = {k: st(FrameResult(frame=frame, silhouettes=frame.silhouettes)).indices
           for k, st in stages.items()}
    assert len(got["numba"]) > 1000
    assert got["numba"].tobytes() == got["numpy"].tobytes()
