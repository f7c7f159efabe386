"""Pose stage: likelihoods, constraints, tracking, BVH export, determinism, metrics.

Scenes are built here: capsule skeletons voxelised on a grid (capsule_scenes.py), masks
by projecting the voxels into a small camera ring, blobs from ``Skeleton.blob_points``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from capsule_scenes import skeleton_blobs, voxelize_skeletons
from conftest import ROOT, ring_cameras

from framework.bvh import bvh_joint_name, read_bvh
from framework.data import BlobDetections, GroundTruth, MultiViewFrame, PersonPose
from framework.errors import ConfigError
from framework.registry import default_registry
from framework.skeleton import JOINT_NAMES, N_DOF
from framework.stages import FrameResult, SequenceInfo
from plugins.evaluation.pose import mvmocap_evaluate
from plugins.pose.body_model import BodyModel
from plugins.pose.cues import person_cues, refine_head
from plugins.pose.kinematics import Skeleton
from plugins.pose.particle_filter import ParticleFilterPose
from plugins.pose.voxel_fit import VoxelFitPose
from plugins.projection.amodal import project_person_masks

BOUNDS = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])
VOXEL = 0.035
SK = Skeleton(height=1.75)


def _pose(f: int) -> np.ndarray:
    """A moving pose: walking forward, right arm raising, left arm out, right leg lifting."""
    p = SK.rest_params((0.05 + 0.02 * f, -0.1), 0.6)
    d = SK.dof_index
    p[d("right_shoulder_flexion")] = 0.3 + 0.12 * f
    p[d("right_elbow_flexion")] = 0.6
    p[d("left_shoulder_abduction")] = 0.4 + 0.04 * f
    p[d("right_hip_flexion")] = 0.08 * f
    p[d("right_knee_flexion")] = 0.12 * f
    p[d("lumbar_flexion")] = 0.03 * f
    return p


def _result(rig, params: np.ndarray, index: int = 0, masks: bool = True) -> FrameResult:
    vol, seg = voxelize_skeletons([SK], [params], VOXEL, BOUNDS)
    n = len(rig)
    frame = MultiViewFrame(index, index / 10.0,
                           np.zeros((n, rig[0].height, rig[0].width, 3), np.uint8),
                           gt=GroundTruth(joints=SK.eval_joints(params)[None], touching=False))
    r = FrameResult(frame=frame, volume=vol, segmentation=seg,
                    blobs=BlobDetections([[] for _ in range(n)], skeleton_blobs([SK], [params])))
    if masks:
        r.masks = project_person_masks(rig, vol, seg)
    return r


@pytest.fixture(scope="module")
def cams():
    return ring_cameras(6, radius=3.0, height=1.5, size=(200, 160), focal=190.0)


@pytest.fixture(scope="module")
def clip(cams):
    return [_result(cams, _pose(f), f) for f in range(6)]


def _info(n: int = 1) -> SequenceInfo:
    return SequenceInfo("test", n, 10.0, BOUNDS)


def _stage(cls, cams, **kw):
    st = cls(heights=[SK.height], face_target="face", **kw)
    st.prepare(cams, _info())
    st.reset()
    return st


def _mpjpe(poses: list[PersonPose], params: np.ndarray) -> float:
    return float(np.linalg.norm(poses[0].joints - SK.eval_joints(params), axis=1).mean() * 1e3)


def test_body_model_matches_skeleton():
    body = BodyModel(SK, n_per_bone=3)
    rng = np.random.default_rng(1)
    lo = np.where(np.isfinite(SK.lower), SK.lower, -1.0)
    hi = np.where(np.isfinite(SK.upper), SK.upper, 1.0)
    P = rng.uniform(lo, hi, size=(5, N_DOF))
    a, b, blobs = body.evaluate(P)
    allcaps = np.arange(a.shape[1])
    np.testing.assert_allclose(body.bone_points(a, b, allcaps), SK.sample_bone_points(P, 3),
                               atol=1e-9)
    np.testing.assert_allclose(blobs[:, :5], SK.blob_points(P), atol=1e-9)
    np.testing.assert_allclose(blobs[:, 5], SK.forward(P)[:, SK.joint_index("head")], atol=1e-9)
    head = BodyModel(SK, 3, face_target="head").evaluate(P)[2][:, 0]
    np.testing.assert_allclose(head, SK.forward(P)[:, SK.joint_index("head")], atol=1e-9)


@pytest.mark.parametrize("likelihood", ["voxel", "silhouette"])
def test_likelihood_is_best_at_ground_truth(cams, clip, likelihood):
    r = clip[2]
    gt = _pose(2)
    pf = _stage(ParticleFilterPose, cams, likelihood=likelihood, blob_weight=0.0)
    cues = person_cues(r, 1, likelihood == "voxel", likelihood == "silhouette")
    st = pf._state(1, cues)
    d = SK.dof_index
    perturbed = []
    for name, delta in (("root_x", 0.06), ("root_y", -0.06), ("root_z", -0.06),
                        ("root_yaw", 0.35), ("lumbar_flexion", 0.3),
                        ("right_shoulder_flexion", 0.5), ("right_elbow_flexion", 0.7),
                        ("left_shoulder_abduction", -0.35), ("right_hip_flexion", 0.4),
                        ("left_knee_flexion", 0.6)):
        q = gt.copy()
        q[d(name)] += delta
        perturbed.append(q)
    P = np.stack([gt] + perturbed)
    total = np.zeros(len(P))
    for level in ("torso", "arms", "legs"):
        _, shapes, _ = pf._costs(st, cues, P, st.groups[level])
        for s in shapes:
            total += s
    assert np.all(total[0] < total[1:]), total


def test_joint_limits_and_collisions_rejected(cams, clip):
    d = SK.dof_index
    bent_back = SK.rest_params()
    bent_back[d("right_elbow_flexion")] = -0.5  # an elbow does not bend backwards
    assert not SK.within_limits(bent_back)
    assert SK.clamp(bent_back)[d("right_elbow_flexion")] == 0.0
    through = SK.rest_params()  # forearm folded across the belly
    through[d("right_shoulder_rotation")] = 1.5
    through[d("right_elbow_flexion")] = 2.0
    through[d("right_shoulder_flexion")] = 0.5
    ok = SK.rest_params()
    body = BodyModel(SK)
    a, b, _ = body.evaluate(np.stack([ok, through]))
    assert list(body.limb_collisions(a, b, "right_arm")) == [False, True]
    assert list(body.limb_collisions(a, b, "left_arm")) == [False, False]
    assert list(SK.self_collisions(np.stack([ok, through]))) == [False, True]
    # the filter gives the colliding particle zero weight (infinite cost)
    pf = _stage(ParticleFilterPose, cams)
    cues = person_cues(clip[0], 1, True, False)
    st = pf._state(1, cues)
    costs, _, _ = pf._costs(st, cues, np.stack([ok, through]), st.groups["arms"])
    assert np.isfinite(costs[0][0]) and np.isinf(costs[0][1])
    assert np.isfinite(costs[1]).all()  # the left arm is fine in both


@pytest.mark.parametrize("likelihood", ["voxel", "silhouette"])
def test_particle_filter_tracks_clip(cams, clip, likelihood):
    pf = _stage(ParticleFilterPose, cams, likelihood=likelihood, seed=3,
                particles={"torso": 120, "arms": 80, "legs": 80})
    errs, fitting = [], []
    for f, r in enumerate(clip):
        errs.append(_mpjpe(pf(r), _pose(f)))
        fitting.append(pf.timings["calibrate"])
    assert max(errs) < 60.0, errs
    assert set(pf.timings) == {"cues", "calibrate", "torso", "arms", "legs"}
    # the proportions are fitted on the first frame only (6 frames: no joint fit yet)
    assert fitting[0] > 0 and fitting[1:] == [0.0] * 5, fitting


def test_voxel_fit_tracks_clip(cams, clip):
    vf = _stage(VoxelFitPose, cams, max_nfev=15)
    errs = [_mpjpe(vf(r), _pose(f)) for f, r in enumerate(clip)]
    assert np.mean(errs) < 60.0, errs


def test_height_estimated_from_voxels(cams, clip):
    pf = ParticleFilterPose(particles=40, rounds=1, init_rounds=1)
    pf.prepare(cams, _info())
    pf.reset()
    pf(clip[0])
    assert abs(pf.states[1].sk.height - SK.height) < 2 * VOXEL


def test_bvh_and_json_round_trip(cams, clip, tmp_path):
    pf = _stage(ParticleFilterPose, cams, particles=60, rounds=2, init_rounds=3)
    est = [pf(r)[0].params for r in clip[:4]]
    pf.finish(tmp_path)
    motion = read_bvh(tmp_path / "pose_person1.bvh")
    pos = motion.positions()
    sk = pf.states[1].sk  # the person's (calibrated) skeleton
    ours = sk.forward(np.stack(est))
    cols = [motion.index(bvh_joint_name(n)) for n in JOINT_NAMES]
    assert np.abs(pos[:, cols] - ours).max() < 1e-3
    doc = json.loads((tmp_path / "poses.json").read_text())
    assert [f["frame"] for f in doc["frames"]] == [0, 1, 2, 3]
    np.testing.assert_allclose(doc["frames"][2]["persons"]["1"]["params"], est[2], atol=1e-5)
    assert doc["segment_scale"]["1"] == pytest.approx(sk.segment_scale)
    assert np.array(doc["frames"][2]["persons"]["1"]["joints"]).shape == (15, 3)


def test_deterministic_with_seed(cams, clip):
    def run(seed):
        pf = _stage(ParticleFilterPose, cams, particles=50, rounds=2, init_rounds=3, seed=seed)
        out = [pf(r)[0].params for r in clip[:3]]
        pf.reset()
        again = pf(clip[0])[0].params
        return np.stack(out), again

    a, a0 = run(5)
    b, _ = run(5)
    c, _ = run(6)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a0, a[0])  # reset() reseeds
    assert not np.array_equal(a, c)


def test_pose_metrics():
    joints = SK.eval_joints(_pose(0))
    gt = GroundTruth(joints=np.stack([joints, joints + 1.0]), touching=True)
    r = FrameResult(frame=MultiViewFrame(0, 0.0, np.zeros((1, 2, 2, 3), np.uint8), gt=gt))
    off = joints.copy()
    off[:5, 0] += 0.06  # 5 joints 60 mm off, the rest exact
    r.poses = [PersonPose(1, _pose(0), off), PersonPose(2, _pose(0), joints + 1.0)]
    m = mvmocap_evaluate(r)
    assert m["pose.mpjpe_mm"] == pytest.approx((5 * 60.0 / 15) / 2)
    assert m["pose.mpjpe_mm_touching"] == pytest.approx(m["pose.mpjpe_mm"])
    assert np.isnan(m["pose.mpjpe_mm_not_touching"])
    assert m["pose.pck50"] == pytest.approx(25 / 30)
    assert m["pose.pck100"] == 1.0
    r.poses = None
    assert mvmocap_evaluate(r) is None


@pytest.mark.parametrize("name", ["particle_filter", "voxel_fit"])
def test_yaml_matches_factory_defaults(name):
    cfg = yaml.safe_load((ROOT / "conf" / "pose" / f"{name}.yaml").read_text())
    spec = default_registry().get("pose", name)
    params = spec.parameters()
    assert cfg.pop("name") == name
    assert set(cfg) == set(params)
    built = default_registry().build("pose", {"name": name, **cfg})
    defaults = spec.factory()
    for key in cfg:
        assert getattr(built, key) == getattr(defaults, key), key


def test_hough_head_refinement_finds_head_centre():
    """The face blob sits ~4 cm in front of the head; the fused Hough circles recover the
    head centre within 15 mm."""
    cams = ring_cameras(6, radius=3.0, height=1.5, size=(320, 240), focal=300.0)
    for yaw in (0.3, 2.5):
        p = SK.rest_params((0.1, -0.1), yaw)
        vol, seg = voxelize_skeletons([SK], [p], 0.02, BOUNDS)
        masks = project_person_masks(cams, vol, seg)[1]
        head = SK.forward(p)[SK.joint_index("head")]
        face = SK.blob_points(p)[0]
        found = refine_head(cams, masks, face, float(SK.radii[4]))
        assert found is not None
        assert np.linalg.norm(found - head) < 0.015
        assert np.linalg.norm(face - head) > 0.03


def _level_batch(rng: np.random.Generator, dofs: np.ndarray, n: int = 40) -> np.ndarray:
    """[n,33] particles that share one random pose except for ``dofs`` (as in one level)."""
    lo = np.where(np.isfinite(SK.lower), SK.lower, -1.0)
    hi = np.where(np.isfinite(SK.upper), SK.upper, 1.0)
    P = np.repeat(rng.uniform(lo, hi)[None], n, axis=0)
    P[:, dofs] = rng.uniform(lo[dofs], hi[dofs], size=(n, len(dofs)))
    return P


def test_fast_frames_and_subsets_match_skeleton():
    """The fast FK path (only the frames a level needs) equals Skeleton.forward_frames and
    the subset evaluation equals the full one on the requested capsules/blob points."""
    from plugins.pose.body_model import HEAD, LIMB_CAPSULES, TORSO_CAPSULES, capsule_indices

    body = BodyModel(SK, n_per_bone=4, face_target="head")
    rng = np.random.default_rng(7)
    for dofs, caps, parts in ((np.arange(0, 13), TORSO_CAPSULES, [0, HEAD]),
                              (np.arange(13, 23), LIMB_CAPSULES["right_arm"]
                               + LIMB_CAPSULES["left_arm"] + ("torso",), [1, 2]),
                              (np.arange(23, 33), LIMB_CAPSULES["right_leg"]
                               + LIMB_CAPSULES["left_leg"] + ("torso",), [3, 4])):
        P = _level_batch(rng, dofs)
        rot, pos = SK.forward_frames(P)
        rots, poss = body.frames(P, np.arange(len(JOINT_NAMES)))
        np.testing.assert_allclose(np.stack(rots).transpose(3, 0, 1, 2), rot, atol=1e-9)
        np.testing.assert_allclose(np.stack(poss).transpose(2, 0, 1), pos, atol=1e-9)
        np.testing.assert_allclose(SK.forward(P), np.stack(poss).transpose(2, 0, 1), atol=1e-9)
        ci, pa = np.unique(capsule_indices(caps)), np.array(parts)
        a, b, blob = body.evaluate(P, ci, pa)
        np.testing.assert_allclose(body.bone_points(a, b, ci),
                                   SK.sample_bone_points(P, 4).reshape(len(P), -1, 4, 3)[:, ci]
                                   .reshape(len(P), -1, 3), atol=1e-9)
        np.testing.assert_allclose(blob[:, pa], body.evaluate(P)[2][:, pa], atol=1e-9)
        assert np.isnan(a[:, np.setdiff1d(np.arange(a.shape[1]), ci)]).all()  # not computed


def test_batched_collisions_match_per_limb():
    body = BodyModel(SK)
    rng = np.random.default_rng(3)
    for limbs, dofs in ((("right_arm", "left_arm"), np.arange(13, 23)),
                        (("right_leg", "left_leg"), np.arange(23, 33))):
        a, b, _ = body.evaluate(_level_batch(rng, dofs, n=300))
        hits = body.collisions(a, b, limbs)
        for limb, hit in zip(limbs, hits, strict=True):
            np.testing.assert_array_equal(hit, body.limb_collisions(a, b, limb))
        assert any(h.any() for h in hits) and not all(h.all() for h in hits)


def test_vectorised_systematic_resampler_equals_filterpy():
    """resample(..., "systematic") draws the same indices as filterpy's loop with the same
    seed, and leaves numpy's global random state alone."""
    from filterpy.monte_carlo import systematic_resample

    from plugins.pose.annealing import resample

    state = np.random.get_state()
    for t in range(200):
        g = np.random.default_rng(t)
        w = g.random(50 + t) ** 3
        w[g.random(len(w)) < 0.3] = 0.0  # dead particles (broken constraints)
        got = resample(w, "systematic", np.random.default_rng(t))
        np.testing.assert_array_equal(np.random.get_state()[1], state[1])
        assert np.random.get_state()[2] == state[2]
        np.random.seed(int(np.random.default_rng(t).integers(2**32 - 1)))
        want = np.minimum(systematic_resample(w / w.sum()), len(w) - 1)
        np.random.set_state(state)
        np.testing.assert_array_equal(got, want)


def test_distance_field_trilinear_lookup():
    """The one-gather trilinear lookup interpolates the grid exactly (a linear field is
    reproduced) and adds the distance to the box outside it."""
    from plugins.pose.cues import DistanceField

    ax = [np.arange(n) for n in (6, 7, 8)]
    gx, gy, gz = np.meshgrid(*ax, indexing="ij")
    vs, origin = 0.05, np.array([0.1, -0.2, 0.3])
    sdf = (0.3 * gx - 0.2 * gy + 0.1 * gz).astype(np.float32)
    fld = DistanceField(origin, vs, sdf)
    rng = np.random.default_rng(0)
    g = rng.uniform(0, 5, size=(30, 3))
    np.testing.assert_allclose(fld(origin + g * vs), g @ [0.3, -0.2, 0.1], atol=1e-5)
    outside = origin + np.array([[-2.0, 0.0, 0.0]]) * vs  # 2 cells before the box
    np.testing.assert_allclose(fld(outside), [sdf[0, 0, 0] + 2 * vs], atol=1e-6)


def test_fused_limb_levels_track_clip(cams, clip):
    """fuse_limbs: arms and legs searched in one batch still track the clip, keep the
    per-level timings, and are deterministic; unequal limb settings fall back."""
    kw = dict(seed=3, particles={"torso": 120, "arms": 80, "legs": 80}, fuse_limbs=True)
    runs = []
    for _ in range(2):
        pf = _stage(ParticleFilterPose, cams, **kw)
        runs.append([pf(r)[0].params for r in clip])
        assert set(pf.timings) == {"cues", "calibrate", "torso", "arms", "legs"}
        assert pf.timings["arms"] == pf.timings["legs"]  # the fused batch, split evenly
    np.testing.assert_array_equal(np.stack(runs[0]), np.stack(runs[1]))
    errs = [_mpjpe([PersonPose(1, p, SK.eval_joints(p), 0.0)], _pose(f))
            for f, p in enumerate(runs[0])]
    assert max(errs) < 60.0, errs
    pf = _stage(ParticleFilterPose, cams, seed=3, fuse_limbs=True,
                particles={"torso": 60, "arms": 40, "legs": 30})
    pf(clip[0])
    assert pf.timings["arms"] != pf.timings["legs"]  # sequential levels


def test_exact_edt_and_surface_equal_scipy():
    """The OpenCV-slice EDT and the shifted-AND surface equal scipy's EDT and erosion bit
    for bit (random blobs, odd shapes, an empty slice along the short axis, a box whose
    shortest axis is not the first)."""
    from scipy import ndimage

    from plugins.pose.cues import exact_edt, surface_voxels

    rng = np.random.default_rng(3)
    for shape in ((9, 5, 12), (13, 17, 4), (6, 6, 6), (20, 3, 7)):
        occ = ndimage.binary_opening(rng.random(shape) < 0.55)
        occ[:, 0] = False  # an empty slice
        occ[shape[0] // 2, shape[1] // 2, shape[2] // 2] = True  # never empty
        surf = surface_voxels(occ)
        np.testing.assert_array_equal(surf, occ & ~ndimage.binary_erosion(occ, border_value=0))
        d = exact_edt(surf)
        ref = ndimage.distance_transform_edt(~surf)
        assert d.flags.c_contiguous and d.dtype == np.float64
        np.testing.assert_array_equal(d, ref)


def test_distance_field_equals_scipy_formula():
    """DistanceField.from_indices gives the same float32 SDF as the two-line scipy version
    (one EDT to the surface voxels, -d - 0.5 inside, d - 0.5 outside, times the voxel)."""
    from scipy import ndimage

    from plugins.pose.cues import DistanceField

    sk = Skeleton(1.75)
    vol, seg = voxelize_skeletons([sk], [sk.rest_params((0.0, 0.0), 0.4)], 0.04,
                                  np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]]))
    idx = vol.indices[seg.members(1)]
    fld = DistanceField.from_indices(idx, vol, margin=3)
    lo = idx.min(axis=0) - 3
    occ = np.zeros(fld.sdf.shape, dtype=bool)
    occ[tuple((idx - lo).T)] = True
    d = ndimage.distance_transform_edt(~(occ & ~ndimage.binary_erosion(occ, border_value=0)))
    ref = (np.where(occ, -d - 0.5, d - 0.5) * vol.voxel_size).astype(np.float32)
    assert fld.sdf.flags.c_contiguous
    np.testing.assert_array_equal(fld.sdf, ref)


def test_limb_ik_puts_the_limb_end_on_the_target():
    """For targets a random pose really reaches, one of the IK swivels reproduces the
    hand/foot point exactly; every solution keeps the other DOFs and the joint limits."""
    from framework.skeleton import DOF_GROUPS, PARTS
    from plugins.pose.body_model import LIMB_PART
    from plugins.pose.ik import limb_ik

    sk = Skeleton(height=1.72)
    rng = np.random.default_rng(3)
    for limb in ("right_arm", "left_arm", "right_leg", "left_leg"):
        k = PARTS.index(LIMB_PART[limb])
        for _ in range(20):
            p = sk.rest_params((0.2, -0.3), float(rng.uniform(-3, 3)))
            p[3:] = np.clip(p[3:] + rng.uniform(-0.5, 0.5, 30), sk.lower[3:], sk.upper[3:])
            target = sk.blob_points(p)[k]
            base = p.copy()
            base[DOF_GROUPS[limb][:4]] = 0.0  # root and middle joint forgotten
            sol = limb_ik(sk, base, limb, target, np.linspace(-np.pi, np.pi, 90, endpoint=False))
            err = np.linalg.norm(sk.blob_points(sol)[:, k] - target, axis=1)
            assert err.min() < 1e-6, (limb, err.min())
            other = np.setdiff1d(np.arange(33), DOF_GROUPS[limb][:4])
            np.testing.assert_array_equal(sol[:, other], np.repeat(base[None], 90, 0)[:, other])
            assert np.all(sk.within_limits(sol))
        # out of reach: the limb points straight at the target
        root = sk.forward(base)[Skeleton.joint_index(limb.replace("arm", "shoulder")
                                                     .replace("leg", "hip"))]
        sol = limb_ik(sk, base, limb, root + [0, 0, -3.0], np.zeros(1))
        end = sk.blob_points(sol)[0, k]
        down = (root - end) / np.linalg.norm(root - end)
        assert down[2] > np.cos(np.deg2rad(3.0)) and root[2] - end[2] > 0.5


def test_ik_helpers_equal_their_numpy_forms():
    """limb_ik's Python-float cross product, Rodrigues matrices and Euler angles (speed,
    issue 20) give numpy's bits: np.cross, the eye + sin K + (1 - cos) K^2 broadcast, and
    the stacked arctan/arcsin form."""
    from framework.skeleton import JOINT_DOFS
    from plugins.pose.ik import _clip, _cross, _euler, _norm, _rodrigues_batch

    rng = np.random.default_rng(4)
    for _ in range(200):
        u, v = rng.standard_normal(3), rng.standard_normal(3) * 10.0 ** rng.integers(-6, 3)
        np.testing.assert_array_equal(_cross(u, v), np.cross(u, v))
        assert _norm(v) == np.linalg.norm(v)
    vals = [-0.0, 0.0, -1.0, 1.0, 0.3, -2.5, np.inf, -np.inf, np.nan]
    for x in vals:
        for lo in vals[:6]:
            for hi in vals[:6]:
                want = np.clip(x, lo, hi)
                got = _clip(x, lo, hi)
                assert (np.isnan(want) and np.isnan(got)) or (
                    got == want and np.copysign(1, got) == np.copysign(1, want)), (x, lo, hi)
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    ang = rng.uniform(-np.pi, np.pi, 17)
    Kx = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    ref = np.eye(3)[None] + np.sin(ang)[:, None, None] * Kx[None] + (
        1.0 - np.cos(ang)[:, None, None]) * (Kx @ Kx)[None]
    np.testing.assert_array_equal(_rodrigues_batch(axis, ang), ref)
    M = ref @ _rodrigues_batch(np.array([0.0, 0.6, 0.8]), ang[:1])[0]
    for j in (Skeleton.joint_index("right_shoulder"), Skeleton.joint_index("left_hip")):
        (_, a, s0), (_, b, s1), (_, c, s2) = JOINT_DOFS[j]
        e = 1.0 if (b - a) % 3 == 1 else -1.0
        want = np.stack([np.arctan2(-e * M[:, b, c], M[:, c, c]) / s0,
                         np.arcsin(np.clip(e * M[:, a, c], -1.0, 1.0)) / s1,
                         np.arctan2(-e * M[:, a, b], M[:, a, a]) / s2], axis=1)
        np.testing.assert_array_equal(_euler(M, JOINT_DOFS[j]), want)


def test_body_calibration_recovers_proportions():
    """A person with a short spine and long shins, voxelised: fitting the proportions from
    the textbook skeleton (at the true pose) moves every fitted scale toward the truth and
    halves the joint error that the textbook proportions cause."""
    from plugins.pose.body_calibration import SEGMENTS, calibrate_skeleton

    truth = {"spine": 0.88, "thigh": 1.06, "shin": 1.12, "forearm": 0.9,
             "shoulder_width": 1.08}
    sk_true = Skeleton(height=1.75, segment_scale=truth)
    params = _pose(2)
    params[2] = sk_true.rest_pelvis_height + 0.02  # the longer legs reach the floor
    vol, seg = voxelize_skeletons([sk_true], [params], 0.02, BOUNDS)
    frame = MultiViewFrame(0, 0.0, np.zeros((1, 4, 4, 3), np.uint8))
    res = FrameResult(frame=frame, volume=vol, segmentation=seg,
                      blobs=BlobDetections([[]], skeleton_blobs([sk_true], [params])))
    cues = person_cues(res, 1, True, False)
    textbook = Skeleton(height=1.75)
    sk, fitted = calibrate_skeleton(textbook, params, cues, face_target="face", prior_sigma=1.0)
    before = np.abs(np.log([truth.get(n, 1.0) for n in SEGMENTS]))
    after = np.abs(np.log([sk.segment_scale[n] / truth.get(n, 1.0) for n in SEGMENTS]))
    assert np.all(after < np.maximum(before, 0.04)), dict(zip(SEGMENTS, after, strict=True))
    assert after.sum() < 0.6 * before.sum()
    err0 = np.linalg.norm(textbook.eval_joints(params) - sk_true.eval_joints(params), axis=1)
    err1 = np.linalg.norm(sk.eval_joints(fitted) - sk_true.eval_joints(params), axis=1)
    assert err1.mean() < 0.5 * err0.mean(), (err0.mean(), err1.mean())
    assert np.all(sk.within_limits(fitted))


def _stride_cues(sk: Skeleton, poses: list[np.ndarray], voxel: float = 0.03) -> list:
    """The cues of one person with skeleton ``sk`` voxelised (``voxel`` metres) at each
    pose [33]."""
    out = []
    for params in poses:
        vol, seg = voxelize_skeletons([sk], [params], voxel, BOUNDS)
        frame = MultiViewFrame(0, 0.0, np.zeros((1, 4, 4, 3), np.uint8))
        res = FrameResult(frame=frame, volume=vol, segmentation=seg,
                          blobs=BlobDetections([[]], skeleton_blobs([sk], [params])))
        out.append(person_cues(res, 1, True, False))
    return out


def test_body_calibration_on_several_frames_beats_one():
    """A short spine on long legs (the CMU subjects' build): standing, one frame cannot
    tell it from textbook proportions with a low pelvis; fitted together with three
    frames where the knees bend and the legs part, the spine, thigh and shin scales come
    nearer the truth (at the same prior), and every fitted pose stays within limits."""
    from plugins.pose.body_calibration import calibrate_frames, calibrate_skeleton

    truth = {"spine": 0.86, "thigh": 1.07, "shin": 1.12}
    sk_true = Skeleton(height=1.70, segment_scale=truth)
    d = sk_true.dof_index
    poses = []
    for hip, knee in ((0.0, 0.0), (0.6, 0.9), (-0.3, 0.5), (0.9, 1.4)):
        p = sk_true.rest_params((0.0, 0.0), 0.3)
        p[d("right_hip_flexion")], p[d("right_knee_flexion")] = hip, knee
        p[d("left_hip_flexion")], p[d("left_knee_flexion")] = -0.5 * hip, 0.3 * knee
        p[2] = sk_true.rest_pelvis_height + 0.02
        poses.append(p)
    cues = _stride_cues(sk_true, poses)
    textbook = Skeleton(height=1.70)
    one, _ = calibrate_skeleton(textbook, poses[0], cues[0], face_target="face",
                                prior_sigma=0.3)
    joint, fitted = calibrate_frames(textbook, poses, cues, face_target="face",
                                     prior_sigma=0.3)

    def error(sk: Skeleton) -> np.ndarray:
        return np.abs(np.log([sk.segment_scale[n] / truth[n] for n in truth]))

    assert error(joint).sum() < 0.7 * error(one).sum(), (error(one), error(joint))
    assert error(joint)[0] < 0.07  # the spine: 0.09 from one frame
    assert len(fitted) == len(poses) and all(joint.within_limits(x).all() for x in fitted)
    # one frame through the several-frame fit is the one-frame fit
    same, _ = calibrate_frames(textbook, poses[:1], cues[:1], face_target="face",
                               prior_sigma=0.3)
    assert same.segment_scale == one.segment_scale


@pytest.mark.parametrize("cls", [ParticleFilterPose, VoxelFitPose])
def test_joint_calibration_runs_once_on_spaced_frames(cams, clip, cls):
    """``calibrate_frames=3, calibrate_spacing=2``: the skeleton is fitted on the first
    frame, then once more on frames 0, 2 and 4 together (at frame 4), and never again;
    with ``calibrate_frames=1`` only the first frame's fit is made; ``auto`` is 1 below
    six cameras or for a live source, and 4 from six cameras on."""
    changed = {}
    for frames in (1, 3):
        st = _stage(cls, cams, calibrate_frames=frames, calibrate_spacing=2,
                    **({"reach": 0.0} if cls is ParticleFilterPose else {}))
        skeletons = []
        for r in clip:
            st(r)
            skeletons.append(st.person_skeletons()[1])
        changed[frames] = [f for f in range(1, len(clip))
                           if skeletons[f] is not skeletons[f - 1]]
    assert changed == {1: [], 3: [4]}, changed
    with pytest.raises(ConfigError, match="calibrate_frames"):
        cls(calibrate_frames=0)
    # auto: the joint fit from six cameras on (four make too fat a hull for it), offline
    # only (a live source, without ``info.frame``, would stall for it)
    offline = SequenceInfo("test", 1, 10.0, BOUNDS, num_frames=1, frame=lambda i: None)
    for n, info, frames in ((4, offline, 1), (5, offline, 1), (6, offline, 4),
                            (8, offline, 4), (8, _info(), 1)):
        st = cls(calibrate_frames="auto")
        st.prepare(ring_cameras(n, radius=3.0, height=1.5, size=(64, 48), focal=60.0), info)
        assert st.calibrate_frames == frames, (n, info.frame, st.calibrate_frames)


def test_ik_proposals_recover_a_jumped_arm(cams):
    """The right hand jumps 0.65 m in one frame (arm raised to the front): with the IK
    proposals onto the hand blob the filter follows it at once; the random walk alone
    is left far behind."""
    from framework.skeleton import EVAL_JOINTS

    d = SK.dof_index
    a = _pose(0)
    b = a.copy()
    b[d("right_shoulder_flexion")], b[d("right_elbow_flexion")] = 1.6, 0.1
    ra, rb = _result(cams, a, 0), _result(cams, b, 1)
    wrist = EVAL_JOINTS.index("right_wrist")
    err = {}
    for ik in (0.2, 0.0):
        e = []
        for seed in (0, 1):
            pf = _stage(ParticleFilterPose, cams, ik_fraction=ik, calibrate=False, seed=seed,
                        reach=0.0)  # the random walk alone, as measured before the reach
            pf(ra)
            pf(ra)
            e.append(np.linalg.norm(pf(rb)[0].joints[wrist] - SK.eval_joints(b)[wrist]))
        err[ik] = float(np.mean(e))
    assert err[0.2] < 0.04 and err[0.0] > 0.1, err


def test_body_calibration_ignores_ghosts_and_far_blobs():
    """A hull with a ghost block beside the person (few cameras, a wrong plate) and a
    hand blob on a wall a metre away: the gate leaves them out, so the proportions stay
    near the clean fit; without it (gate=inf) the segments stretch toward them."""
    from plugins.pose.body_calibration import SEGMENTS, calibrate_skeleton

    sk_true = Skeleton(height=1.75)
    params = _pose(2)
    vol, seg = voxelize_skeletons([sk_true], [params], 0.02, BOUNDS)
    c = vol.centers
    ghost_lo = np.array([c[:, 0].max() + 0.35, c[:, 1].mean() - 0.12, 0.6])
    gi = np.stack(np.meshgrid(*(np.arange(12),) * 3, indexing="ij"), -1).reshape(-1, 3)
    ghost = ghost_lo + (gi + 0.5) * vol.voxel_size  # a 0.24 m cube beside the body
    shape = tuple(np.round((BOUNDS[1] - BOUNDS[0]) / vol.voxel_size).astype(int))
    idx = np.floor((np.concatenate([c, ghost]) - BOUNDS[0]) / vol.voxel_size).astype(int)
    vol2 = type(vol)(BOUNDS[0], vol.voxel_size, shape, idx)
    seg2 = type(seg)(np.concatenate([np.asarray(seg.labels), np.ones(len(ghost),
                                     dtype=np.asarray(seg.labels).dtype)]), seg.persons)
    blobs = skeleton_blobs([sk_true], [params])
    for b in blobs:
        if b.part == "right_hand":
            b.position = b.position + np.array([0.0, 1.0, 0.3])
    frame = MultiViewFrame(0, 0.0, np.zeros((1, 4, 4, 3), np.uint8))

    def fit(volume, labels, gate):
        res = FrameResult(frame=frame, volume=volume, segmentation=labels,
                          blobs=BlobDetections([[]], blobs))
        cues = person_cues(res, 1, True, False)
        sk, _ = calibrate_skeleton(Skeleton(height=1.75), params, cues,
                                   face_target="face", gate=gate)
        return np.log([sk.segment_scale[n] for n in SEGMENTS])

    gated = fit(vol2, seg2, 0.3)
    loose = fit(vol2, seg2, np.inf)
    assert np.abs(gated).max() < 0.1, dict(zip(SEGMENTS, gated, strict=True))
    assert np.abs(loose).max() > np.abs(gated).max() + 0.05
