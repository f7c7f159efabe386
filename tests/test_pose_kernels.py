"""Compiled pose kernels (plugins/pose/kernels.py) against their numpy references, on
random inputs and on a small studio frame, and the numba and numpy pipelines' poses.

Equality is exact where numba's ``math.cos``/``sin``/``exp`` give numpy's bits (x86-64
without AVX512, this machine); elsewhere (numpy's own SIMD transcendentals) within 1e-12.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from framework.skeleton import N_DOF
from plugins.pose import kernels as K
from plugins.pose.annealing import _BETAS, annealing_weights, resample, systematic_offset
from plugins.pose.cues import DistanceField, person_cues
from plugins.pose.particle_filter import ParticleFilterPose
from tests.conftest import small_studio_until_pose

_PROBE = np.random.default_rng(7).uniform(-30, 3, 2000)
EXACT = all(np.array_equal(f(_PROBE), np.array([g(x) for x in _PROBE]))
            for f, g in ((np.cos, math.cos), (np.sin, math.sin), (np.exp, math.exp)))


def _same(a, b) -> None:
    """Bit-equal where the transcendentals agree (module docstring), else within 1e-12."""
    a, b = np.asarray(a), np.asarray(b)
    if EXACT:
        np.testing.assert_array_equal(a, b)
    else:  # pragma: no cover - other machines
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def studio():
    """Four frames of a small studio handshake (4 cameras 160x120) through the real
    stages up to the pose stage: FrameResults, rig, sequence info."""
    return small_studio_until_pose(6, 10)


def _stage(rig, info, **kw) -> ParticleFilterPose:
    st = ParticleFilterPose(particles={"torso": 40, "arms": 30, "legs": 30}, rounds=2,
                            init_rounds=2, **kw)
    st.prepare(rig, info)
    st.reset()
    return st


@pytest.fixture(scope="module")
def tracked(studio):
    """A numba stage after two frames (calibrated skeletons), its person 1 state and a
    function making the cues of the third frame (fresh: tests change them)."""
    results, rig, info = studio
    st = _stage(rig, info)
    for r in results[:2]:
        st(r)
    return st, st.states[1], lambda: person_cues(results[2], 1, True, False, st.field_margin)


def _particles(ps, groups, n: int, rng, spread: float = 0.6) -> np.ndarray:
    P = np.repeat(ps.params[None], n, axis=0)
    for g in groups:
        P[1:, g.dofs] += rng.standard_normal((n - 1, len(g.dofs))) * spread
    return np.clip(P, ps.sk.lower, ps.sk.upper)


def test_pairwise_sum_is_numpys_sum():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(3000) * np.exp(rng.uniform(-8, 8, 3000))  # spread magnitudes
    for n in list(range(0, 40)) + [127, 128, 129, 255, 256, 257, 1000, 2999]:
        assert K.pairwise_sum(x, 1, n) == x[1:1 + n].sum()


@pytest.mark.parametrize("level", ["torso", "arms", "legs"])
def test_body_points_equal_body_model(tracked, level):
    _, ps, _ = tracked
    rng = np.random.default_rng(1)
    groups = ps.groups[level]
    tab = K.LevelTables(ps.body, groups)
    lo = np.where(np.isfinite(ps.sk.lower), ps.sk.lower, -1.0)
    hi = np.where(np.isfinite(ps.sk.upper), ps.sk.upper, 1.0)
    for P in (rng.uniform(lo, hi, size=(25, N_DOF)),  # random poses: every frame moves
              _particles(ps, groups, 25, rng)):  # a level's batch: the rest is shared
        att, pts = tab.points(P)
        caps = np.unique(np.concatenate([g.caps for g in groups]))
        a, b, blob = ps.body.evaluate(P, caps)
        _same(pts, np.concatenate([ps.body.bone_points(a, b, g.caps) for g in groups], 1))
        idx = tab.blob_index
        _same(att[:, idx[idx >= 0]], blob[:, idx >= 0])


def test_sdf_lookup_equals_distance_field(tracked):
    rng = np.random.default_rng(2)
    sdf = rng.standard_normal((9, 7, 11)).astype(np.float32)
    fields = [DistanceField(np.array([0.1, -0.2, 0.3]), 0.05, sdf),
              tracked[2]().field]
    for fld in fields:
        lo = fld.origin - 0.2
        hi = fld.origin + np.array(fld.sdf.shape) * fld.voxel_size + 0.2
        pts = rng.uniform(lo, hi, size=(5000, 3))  # inside and outside the box
        _same(K.sdf_lookup(pts, fld.sdf, fld.origin, fld.voxel_size, fld._hi), fld(pts))
        cap = rng.uniform(0.02, 0.1, 50)
        cap[:10] = np.inf
        p3 = pts[:2500].reshape(50, 50, 3).transpose(1, 0, 2).copy()
        _same(K.voxel_point_costs(p3, fld.sdf, fld.origin, fld.voxel_size, fld._hi, cap),
              np.maximum(fld(p3), -cap) / fld.voxel_size)


def test_capsule_gaps_equal_point_segment_distance(tracked):
    """The body calibration's *filled* distances: random bodies (one segment of zero
    length) and the studio person's own voxels against a batch of their poses."""
    from plugins.pose.kinematics import point_segment_distance

    rng = np.random.default_rng(3)
    q = rng.normal(size=(300, 3))
    a, b = rng.normal(size=(7, 19, 3)), rng.normal(size=(7, 19, 3))
    b[:, 4] = a[:, 4]
    radii = rng.uniform(0.02, 0.1, 19)
    _, ps, make_cues = tracked
    P = _particles(ps, ps.groups["arms"], 9, rng)
    a2, b2, r2, _ = ps.sk.capsules(P)
    for pts, aa, bb, rr in ((q, a, b, radii), (make_cues().centers, a2, b2, r2)):
        ref = (point_segment_distance(pts, aa, bb) - rr[None, None]).min(-1)
        _same(K.capsule_gaps(pts, aa, bb, rr), ref)


def test_skeleton_frames_equal_forward_frames(tracked):
    """The proportion fit's compiled forward kinematics, capsule ends and blob points: a
    calibrated skeleton and one with other proportions, on random poses and on the
    tracked pose."""
    from plugins.pose.kinematics import Skeleton

    _, ps, _ = tracked
    rng = np.random.default_rng(5)
    X = np.concatenate([ps.params[None], rng.uniform(-2.0, 2.0, (40, N_DOF))])
    for sk in (ps.sk, Skeleton(height=1.9, segment_scale={"forearm": 1.2, "spine": 0.8})):
        frames = K.skeleton_frames(sk, X)
        for got, ref in zip(frames, sk.forward_frames(X), strict=True):
            _same(got, ref)
        a, b, _, _ = sk.capsules(X)
        for got, ref in zip(K.skeleton_capsules(sk, frames), (a, b), strict=True):
            _same(got, ref)
        _same(K.skeleton_blobs(sk, frames), sk.blob_points(X))


def test_body_calibration_equals_numpy(tracked):
    """The joint proportion fit on two frames gives the same skeleton and poses with the
    compiled residuals as with the numpy reference."""
    from plugins.pose.body_calibration import calibrate_frames

    st, ps, make_cues = tracked
    cues = make_cues()
    poses = [ps.params, ps.params + 0.02]
    out = {k: calibrate_frames(ps.sk, poses, [cues, cues], max_nfev=6, stature=1.7,
                               kernels=k) for k in ("numba", "numpy")}
    assert out["numba"][0].segment_scale == out["numpy"][0].segment_scale
    for x, y in zip(out["numba"][1], out["numpy"][1], strict=True):
        _same(x, y)


def test_signed_distance_equals_edt_field(studio):
    """The compiled field build against the numpy/OpenCV one (exact_edt), random boxes
    (both kinds of pass: direct minima and envelopes) and both persons of a studio frame."""
    from plugins.pose.cues import exact_edt, surface_voxels

    rng = np.random.default_rng(6)
    shapes = [tuple(rng.integers(1, 14, 3)) for _ in range(40)]
    # axes past _DIRECT_MAX (the envelope passes), flat and one-cell boxes
    shapes += [(70, 5, 9), (3, 80, 4), (90, 70, 3), (1, 1, 1), (1, 6, 1), (5, 1, 2)]
    for shape in shapes:
        occ = rng.random(shape) < rng.uniform(0.01, 0.95)
        if occ.any():
            d = exact_edt(surface_voxels(occ))
            ref = (np.where(occ, -d - 0.5, d - 0.5) * 0.03).astype(np.float32)
            np.testing.assert_array_equal(K.signed_distance(occ, 0.03), ref)
    results = studio[0]
    for p in (1, 2):
        ca = person_cues(results[3], p, True, False, 3)
        cb = person_cues(results[3], p, True, False, 3, compiled=True)
        a, b = ca.field, cb.field
        np.testing.assert_array_equal(a.sdf, b.sdf)
        np.testing.assert_array_equal(a.origin, b.origin)
        # the compiled voxel selection (person_voxels): the same voxel centres and top
        assert cb.centers.dtype == ca.centers.dtype and len(ca.centers) > 0
        np.testing.assert_array_equal(ca.centers, cb.centers)
        assert ca.top == cb.top
    for compiled in (False, True):  # a person with no voxel
        c = person_cues(results[3], 99, True, False, 3, compiled=compiled)
        assert c.empty and c.field is None and np.isnan(c.top)
    vol = results[3].volume
    sel = np.random.default_rng(2).random(len(vol)) < 0.3
    idx, centers, top = K.person_voxels(vol.indices, sel, vol.origin, float(vol.voxel_size))
    np.testing.assert_array_equal(idx, vol.indices[sel])
    np.testing.assert_array_equal(centers, vol.origin + (vol.indices[sel] + 0.5)
                                  * vol.voxel_size)
    assert top == centers[:, 2].max()
    lo, occ = K.occupancy_box(idx, 2)
    from framework.data import index_box

    want_lo, want_hi = index_box(idx)
    np.testing.assert_array_equal(lo, want_lo - 2)
    ref = np.zeros(tuple(want_hi - want_lo + 4), bool)
    ref[tuple((idx - lo).T)] = True
    np.testing.assert_array_equal(occ, ref)


@pytest.mark.parametrize("level", ["torso", "arms", "legs", "fused"])
def test_level_costs_equal_numpy(tracked, level):
    """The whole per-level cost (points, SDF, blob terms, collisions) of both paths."""
    st, ps, make_cues = tracked
    cues = make_cues()
    ps.targets = None
    rng = np.random.default_rng(3)
    groups = ps.groups["arms"] + ps.groups["legs"] if level == "fused" else ps.groups[level]
    P = _particles(ps, groups, 60, rng, spread=1.2)  # wide: some limbs hit the torso
    fast = st._costs(ps, cues, P, groups)
    st.kernels = "numpy"
    ref = st._costs(ps, cues, P, groups)
    for got, want in zip(fast, ref, strict=True):  # costs, shapes, gaps per group
        for g, w in zip(got, want, strict=True):
            assert (g is None) == (w is None)
            if g is not None:
                _same(g, w)
    if level != "torso":
        assert any(np.isinf(c).any() for c in ref[0]), "no collision tested"
    # and without blobs (no blob term, gaps None)
    cues.blobs = {}
    ps.targets = None
    st.kernels = "numba"
    fast = st._costs(ps, cues, P, groups)
    st.kernels = "numpy"
    ref = st._costs(ps, cues, P, groups)
    st.kernels = "numba"
    ps.targets = None
    for g, w in zip(fast[0], ref[0], strict=True):
        _same(g, w)
    assert all(g is None for g in fast[2])


def test_annealing_and_resampling_equal_numpy():
    rng = np.random.default_rng(4)
    for n in (5, 100, 150, 200):
        cost = rng.gamma(2.0, 3.0, n)
        cost[rng.random(n) < 0.2] = np.inf
        _same(K.annealing_weights(cost, 0.4, _BETAS), annealing_weights(cost, 0.4))
        P = rng.standard_normal((n, N_DOF))
        dofs = np.array([3, 7, 20])
        r1, r2 = np.random.default_rng(n), np.random.default_rng(n)
        ref = P.copy()
        idx = resample(annealing_weights(cost, 0.4), "systematic", r1)
        ref[:, dofs] = ref[np.ix_(idx, dofs)]
        K.anneal_resample(P, cost, dofs, 0.4, _BETAS, systematic_offset(r2))
        _same(P, ref)
    allinf = np.full(4, np.inf)
    _same(K.annealing_weights(allinf, 0.4, _BETAS), annealing_weights(allinf, 0.4))


def test_perturb_and_clip_equal_numpy():
    rng = np.random.default_rng(5)
    P = rng.standard_normal((30, N_DOF))
    z = rng.standard_normal((29, 4))
    dofs, std, best = np.array([2, 9, 10, 30]), rng.random(4), rng.random(4)
    ref = P.copy()
    step = z * (std * 0.6)
    step[:5] *= 4.0
    ref[1:, dofs] += step
    ref[0, dofs] = best
    K.perturb(P, z, dofs, std, 0.6, 5, 4.0, best)
    _same(P, ref)
    lo, hi = np.full(N_DOF, -0.5), np.full(N_DOF, 0.5)
    lo[:3], hi[:3] = -np.inf, np.inf
    ref = np.clip(P, lo, hi)
    K.clip_rows(P, lo, hi)
    _same(P, ref)


def test_mt_first_double_is_randomstates_first_draw():
    legacy = np.random.RandomState(0)
    seeds = [0, 1, 2**32 - 2, 5489] + np.random.default_rng(8).integers(2**32 - 1, size=300
                                                                        ).tolist()
    for seed in seeds:
        legacy.seed(seed)
        assert K.mt_first_double(seed) == legacy.random_sample()
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    assert K.mt_first_double(int(rng_a.integers(2**32 - 1))) == systematic_offset(rng_b)


def test_argmin_is_numpys():
    rng = np.random.default_rng(10)
    for n in (1, 2, 7, 100):
        for _ in range(30):
            c = rng.choice([0.0, 1.0, 2.0, np.inf, -np.inf, np.nan], n,
                           p=[0.3, 0.3, 0.2, 0.1, 0.05, 0.05])
            assert K.argmin(c) == np.argmin(c)
    c = rng.standard_normal(50)
    assert K.argmin(c) == np.argmin(c)


def test_perturb_groups_equal_perturb():
    """One draw for every group of a level = one draw per group, in turn."""
    rng = np.random.default_rng(11)
    n = 20
    dofs = [np.array([3, 4, 9]), np.array([20, 21, 22, 23, 24]), np.array([0])]
    std = [rng.random(len(d)) for d in dofs]
    best = [rng.random(len(d)) for d in dofs]
    P = rng.standard_normal((n, N_DOF))
    ref = P.copy()
    r1, r2 = np.random.default_rng(12), np.random.default_rng(12)
    for d, sd, b in zip(dofs, std, best, strict=True):
        K.perturb(ref, r1.standard_normal((n - 1, len(d))), d, sd, 0.7, 4, 3.0, b)
    ptr = np.cumsum([0] + [len(d) for d in dofs]).astype(np.int64)
    K.perturb_groups(P, r2.standard_normal((n - 1) * ptr[-1]), np.concatenate(dofs), ptr,
                     np.concatenate(std), 0.7, 4, 3.0, np.concatenate(best))
    np.testing.assert_array_equal(P, ref)


@pytest.mark.parametrize("level", ["torso", "arms", "legs"])
@pytest.mark.parametrize("last", [False, True])
def test_level_round_equals_numpy(tracked, level, last):
    """A fused round (clip, costs, best particle, resampling) against the numpy path's
    steps of ``_search`` (kernels=numpy costs, np.argmin, filterpy-rule systematic)."""
    st, ps, make_cues = tracked
    cues = make_cues()
    ps.targets = None
    groups = ps.groups[level]
    rng = np.random.default_rng(13)
    P = _particles(ps, groups, 60, rng, spread=1.2)
    P[1:, :3] += 0.02  # the clip has something to do on the limb levels too
    P[5] = np.where(np.isfinite(ps.sk.upper), ps.sk.upper + 1.0, P[5])  # beyond the limits
    tab, blob_att, targets = st._level_tables(ps, cues, groups)
    best0 = rng.standard_normal(len(tab.dof_flat))
    cost0 = np.array([np.inf] + [-np.inf] * (len(groups) - 1))  # group 1+: never better
    seeds = None if last else np.array([rng.integers(2**32 - 1) for _ in groups])
    # reference
    ref = np.clip(P, ps.sk.lower, ps.sk.upper)
    st.kernels, reach, st.reach = "numpy", st.reach, 0.0  # the fused rounds' costs
    costs, shapes, gaps = st._costs(ps, cues, ref, groups)
    st.kernels, st.reach = "numba", reach
    ref_best, ref_cost, ref_shape = best0.copy(), cost0.copy(), np.full(len(groups), np.inf)
    for gi, g in enumerate(groups):
        c = costs[gi]
        k = int(np.argmin(c))
        sl = slice(tab.dof_ptr[gi], tab.dof_ptr[gi + 1])
        if c[k] < ref_cost[gi]:
            ref_cost[gi], ref_shape[gi] = c[k], shapes[gi][k]
            ref_best[sl] = ref[k, g.dofs]
        if seeds is not None:
            legacy = np.random.RandomState(int(seeds[gi]))
            w = annealing_weights(c, st.survival)
            pos = (legacy.random_sample() + np.arange(len(w))) / len(w)
            idx = np.minimum(np.searchsorted(np.cumsum(w / w.sum()), pos, side="right"),
                             len(w) - 1)
            ref[:, g.dofs] = ref[np.ix_(idx, g.dofs)]
    best, cost, shape = best0.copy(), cost0.copy(), np.full(len(groups), np.inf)
    got_gaps = tab.round(P, ps.sk.lower, ps.sk.upper, cues.field, blob_att, targets,
                         st.blob_sigma, st.blob_weight, st.blob_cap, best, cost, shape,
                         st.survival, _BETAS, seeds)
    _same(P, ref)
    _same(best, ref_best)
    _same(cost, ref_cost)
    _same(shape, ref_shape)
    for gi, g in enumerate(gaps):
        if g is None:
            assert np.isnan(got_gaps[gi]).all()
        else:
            _same(got_gaps[gi], g)
    ps.targets = None


@pytest.mark.parametrize(("threads", "reach"), [(1, "auto"), (2, "auto"), (2, 0)])
def test_numba_and_numpy_pipelines_give_the_same_poses(studio, threads, reach):
    """Both kernels over three studio frames (initialisation, calibration, tracking):
    the same poses (bit for bit here; 1e-9 rad / m stated where the transcendentals
    differ). With 2 threads each person has their own streams: the same again, and the
    same in a second run (the threads' timing does not matter). ``reach`` 0: the fused
    rounds (``_search_fused``; the four cameras' ``auto`` reach keeps the round loop)."""
    results, rig, info = studio
    runs = {}
    names = ("numba", "numpy", "again") if threads > 1 else ("numba", "numpy")
    for name in names:
        st = _stage(rig, info, kernels="numpy" if name == "numpy" else "numba",
                    threads=threads, reach=reach)
        runs[name] = np.stack([np.stack([p.params for p in st(r)]) for r in results[:3]])
    assert np.isfinite(runs["numpy"]).any()
    if EXACT:
        np.testing.assert_array_equal(runs["numba"], runs["numpy"])
    else:  # pragma: no cover
        np.testing.assert_allclose(runs["numba"], runs["numpy"], atol=1e-9)
    if threads > 1:
        np.testing.assert_array_equal(runs["numba"], runs["again"])


def test_kernels_and_threads_are_checked():
    from framework.errors import ConfigError

    with pytest.raises(ConfigError, match="kernels"):
        ParticleFilterPose(kernels="cuda")
    with pytest.raises(ConfigError, match="threads"):
        ParticleFilterPose(threads=2, resampler="multinomial")


@pytest.mark.parametrize("compiled", [True, False])
def test_amodal_windows_equal_full_masks(studio, compiled):
    """``AmodalWindows.crop`` (the disc-stamping kernel, or cv2.dilate on the window) gives
    the full amodal masks' pixels in any window (clipped, negative stops, the whole
    image), and the head refinement finds the same head from the windows."""
    from plugins.pose.cues import add_refined_head
    from plugins.pose.kinematics import Skeleton
    from plugins.projection.amodal import AmodalWindows, project_person_masks

    results, rig, _ = studio
    rng = np.random.default_rng(3)
    W, H = rig[0].width, rig[0].height
    heads = drawn = 0
    for r in results:
        full = project_person_masks(rig, r.volume, r.segmentation, r.silhouettes)
        win = AmodalWindows(rig, r.volume, r.segmentation, r.silhouettes, compiled)
        for p, m in full.items():
            drawn += int(m.any())
            for v in range(len(rig)):
                np.testing.assert_array_equal(win.crop(p, v, slice(0, None), slice(0, None)),
                                              m[v])
                for _ in range(12):
                    y0, y1 = sorted(rng.integers(-20, H + 20, 2).tolist())
                    x0, x1 = sorted(rng.integers(-20, W + 20, 2).tolist())
                    sl = (slice(max(y0, 0), y1), slice(max(x0, 0), x1))
                    np.testing.assert_array_equal(win.crop(p, v, *sl), m[v][sl])
        sk = Skeleton(height=1.75)
        for p in full:
            a = person_cues(r, p, False, False)
            b = person_cues(r, p, False, False)
            add_refined_head(a, rig, full, sk)
            add_refined_head(b, rig, win, sk)
            assert ("head" in a.blobs) == ("head" in b.blobs)
            if "head" in a.blobs:
                heads += 1
                np.testing.assert_array_equal(a.blobs["head"], b.blobs["head"])
    assert heads > 0 and drawn > 0  # masks were drawn and the refinement ran


def test_opencv_single_thread_keeps_results_and_restores(studio):
    """``opencv_single_thread`` nests and restores OpenCV's thread count, and
    ``cv2.HoughCircles`` finds the same circles on one thread as on OpenCV's pool, in the
    head refinement's windows (blurred amodal masks around each person's face blob)."""
    import cv2

    from plugins.pose.cues import opencv_single_thread
    from plugins.projection.amodal import project_person_masks

    results, rig, _ = studio
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        with opencv_single_thread():
            with opencv_single_thread():
                assert cv2.getNumThreads() == 1
            assert cv2.getNumThreads() == 1
        assert cv2.getNumThreads() == 2
        windows = []
        for r in results:
            full = project_person_masks(rig, r.volume, r.segmentation, r.silhouettes)
            for p, m in full.items():
                face = person_cues(r, p, False, False).blobs.get("face")
                if face is None:
                    continue
                uv, depth = rig.project_with_depth(face[None])
                for v, cam in enumerate(rig):
                    rad = 0.5 * (cam.K[0, 0] + cam.K[1, 1]) * 0.11 / depth[v, 0]
                    w = int(np.ceil(2.5 * rad))
                    x, y = (int(round(c)) for c in uv[v, 0])
                    crop = m[v, max(y - w, 0):y + w + 1, max(x - w, 0):x + w + 1]
                    if crop.any():
                        windows.append((cv2.GaussianBlur(crop.astype(np.uint8) * 255, (5, 5),
                                                         1.5), rad))

        def hough(img, rad):
            return cv2.HoughCircles(img, cv2.HOUGH_GRADIENT, dp=1, minDist=max(rad, 1.0),
                                    param1=100, param2=max(4, int(0.5 * rad)),
                                    minRadius=int(0.7 * rad), maxRadius=int(np.ceil(1.4 * rad)))

        pool = [hough(*w) for w in windows]
        with opencv_single_thread():
            single = [hough(*w) for w in windows]
        assert sum(c is not None for c in pool) > 0
        for a, b in zip(pool, single, strict=True):
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a, b)
    finally:
        cv2.setNumThreads(before)
