"""The pose stage's 2D keypoint reprojection term (plugins/pose/keypoint_term.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from capsule_scenes import skeleton_blobs, voxelize_skeletons
from conftest import ring_cameras

from framework.data import BlobDetections, GroundTruth, Keypoints2D, MultiViewFrame
from framework.errors import ConfigError
from framework.keypoints import format_index
from framework.stages import FrameResult, SequenceInfo
from plugins.dataset.keypoint_synth import KeypointErrors, KeypointSynth
from plugins.pose.body_model import BodyModel
from plugins.pose.cues import person_cues
from plugins.pose.keypoint_term import GROUP_JOINTS, KeypointTerm
from plugins.pose.kinematics import Skeleton
from plugins.pose.particle_filter import ParticleFilterPose
from plugins.projection.amodal import project_person_masks

SK = Skeleton(height=1.75)
SK2 = Skeleton(height=1.65)
BOUNDS = np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 2.0]])
EXACT = KeypointErrors(format="halpe26", noise_px=0.0, dropout=0.0, person_dropout=0.0,
                       swap_rate=0.0, wrong_limb_rate=0.0, false_positive_rate=0.0)
IDX = format_index("halpe26")


def _pose(sk: Skeleton, x: float, y: float, yaw: float) -> np.ndarray:
    p = sk.rest_params((x, y), yaw)
    d = sk.dof_index
    p[d("right_shoulder_flexion")] = 0.5
    p[d("right_elbow_flexion")] = 0.6
    p[d("left_shoulder_abduction")] = 0.5
    p[d("right_hip_flexion")] = 0.3
    p[d("right_knee_flexion")] = 0.4
    return p


@pytest.fixture(scope="module")
def rig():
    return ring_cameras(6, radius=3.5, height=1.5, size=(320, 240), focal=260.0)


def _result(rig, sks, params, kp: Keypoints2D | None) -> FrameResult:
    n = len(rig)
    frame = MultiViewFrame(0, 0.0, np.zeros((n, rig[0].height, rig[0].width, 3), np.uint8),
                           keypoints=kp)
    return FrameResult(frame=frame, blobs=BlobDetections([[] for _ in range(n)],
                                                         skeleton_blobs(sks, params)))


def _owner(rig, sks, params, kp: Keypoints2D) -> list[list[int]]:
    """Per view, the true person (1-based) of each detection (nearest projected wrists
    and ankles of the true poses; the synthetic detector shuffles its people)."""
    names = ["left_wrist", "right_wrist", "left_ankle", "right_ankle", "left_hip"]
    out = []
    for v, people in enumerate(kp.views):
        truth = [rig[v].project(sk.forward_frames(p[None])[1][0, [sk.joint_index(n)
                                                                   for n in names]])
                 for sk, p in zip(sks, params, strict=True)]
        out.append([1 + int(np.argmin([np.linalg.norm(d[[IDX[n] for n in names], :2] - t)
                                       for t in truth])) for d in people])
    return out


def test_zero_on_exact_keypoints_and_grows_with_a_displaced_joint(rig):
    gt = _pose(SK, 0.1, -0.2, 0.4)
    kp = KeypointSynth(EXACT).frame([SK], gt[None], rig, None, 0)
    term = KeypointTerm(weight=1.0, sigma_px=4.0)
    term.assign(_result(rig, [SK], gt[None], kp),
                {1: SimpleNamespace(sk=SK, params=gt, away=False)}, rig, [1])
    assert len(term.obs[1].views) == len(rig)
    body = BodyModel(SK, 4, "face")
    for group in GROUP_JOINTS:
        c = term.cost(1, body, gt[None], group)
        assert c is not None and c.shape == (1,)
        assert c[0] == pytest.approx(0.0, abs=1e-12), group
    # the right elbow bent further, more and more: the right arm's term grows, the
    # torso's (shoulders, hips) does not see it
    d = SK.dof_index("right_elbow_flexion")
    P = np.repeat(gt[None], 4, axis=0)
    P[:, d] += [0.0, 0.05, 0.2, 0.6]
    arm = term.cost(1, body, P, "right_arm")
    assert arm[0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(arm) > 0)
    assert np.allclose(term.cost(1, body, P, "torso"), 0.0, atol=1e-12)
    # bounded: a joint far off costs at most the truncated Huber value
    P2 = np.repeat(gt[None], 3, axis=0)
    P2[:, 0] += [0.5, 1.0, 2.5]
    far = term.cost(1, body, P2, "torso")
    cap = 9.0 + 6.0 * 7.0  # huber(10 sigmas, 3)
    assert np.all(far <= cap + 1e-9) and far[0] > 20.0
    # weight scales it; off (weight 0) adds nothing, the very same array
    term3 = KeypointTerm(weight=3.0, sigma_px=4.0)
    term3.obs, term3.rig = term.obs, rig
    assert np.allclose(term3.cost(1, body, P, "right_arm"), 3.0 * arm)
    off = KeypointTerm(weight=0.0)
    base = np.arange(4.0)
    assert off.add(base, 1, body, P, "right_arm") is base


def test_assignment_never_takes_another_persons_detection(rig):
    params = np.stack([_pose(SK, -0.55, 0.1, 0.3), _pose(SK2, 0.6, -0.1, 2.8)])
    sks = [SK, SK2]
    kp = KeypointSynth(EXACT).frame(sks, params, rig, None, 3)
    owner = _owner(rig, sks, params, kp)
    # a false-positive person (person 1 shifted by 90 px) in every view
    for people in kp.views:
        ghost = people[0].copy()
        ghost[ghost[:, 2] > 0, 0] += 90.0
        people.append(ghost)
    # view 0: person 1 is not detected; their previous estimate is closest to person 2's
    # detection there, but person 2 takes it
    own0 = owner[0]
    kp.views[0] = [d for d, o in zip(kp.views[0], own0 + [0], strict=True) if o != 1]
    owner[0] = [o for o in own0 if o != 1]
    # previous estimates: last frame's poses, a few centimetres off
    prev = params.copy()
    prev[:, 0] += 0.04
    states = {p + 1: SimpleNamespace(sk=sk, params=prev[p], away=False)
              for p, sk in enumerate(sks)}
    result = _result(rig, sks, params, kp)
    for st in (states, {}):  # tracked (previous poses), then first frame (blobs)
        term = KeypointTerm(weight=1.0, sigma_px=4.0, gate_px=40.0)
        term.assign(result, st, rig, [1, 2])
        for p in (1, 2):
            ob = term.obs[p]
            for v, det in zip(ob.views, ob.detection, strict=True):
                assert det < len(owner[v]), "a false-positive person was assigned"
                assert owner[v][det] == p, (v, det)
        assert 0 not in term.obs[1].views.tolist()
        assert sorted(term.obs[2].views.tolist()) == list(range(len(rig)))
        assert sorted(term.obs[1].views.tolist()) == list(range(1, len(rig)))


def test_assignment_gate_rejects_a_far_detection(rig):
    gt = _pose(SK, 0.0, 0.0, 0.0)
    kp = KeypointSynth(EXACT).frame([SK], gt[None], rig, None, 0)
    for people in kp.views:  # the only detection, 100 px to the side
        people[0][people[0][:, 2] > 0, 0] += 100.0
    term = KeypointTerm(weight=1.0, gate_px=60.0)
    term.assign(_result(rig, [SK], gt[None], kp),
                {1: SimpleNamespace(sk=SK, params=gt, away=False)}, rig, [1])
    assert 1 not in term.obs
    with pytest.raises(ConfigError, match="keypoint_joints"):
        KeypointTerm(joints=["left_toe"])
    with pytest.raises(ConfigError, match="keypoint_weight"):
        KeypointTerm(weight=-1.0)


def _capsule_frame(rig, params: np.ndarray, kp: Keypoints2D | None) -> FrameResult:
    vol, seg = voxelize_skeletons([SK], [params], 0.04, BOUNDS)
    r = _result(rig, [SK], params[None], kp)
    r.volume, r.segmentation = vol, seg
    r.frame.gt = GroundTruth(joints=SK.eval_joints(params)[None], touching=False)
    r.masks = project_person_masks(rig, vol, seg)
    return r


def _stage(rig, **kw) -> ParticleFilterPose:
    st = ParticleFilterPose(heights=[SK.height], face_target="face", masks="projection",
                            head_refine=False, calibrate=False,
                            particles={"torso": 40, "arms": 30, "legs": 30},
                            rounds=2, init_rounds=2, **kw)
    st.prepare(rig, SequenceInfo("test", 1, 10.0, BOUNDS))
    st.reset()
    return st


def test_weight_zero_leaves_the_pose_costs_and_poses_unchanged(rig):
    gt = _pose(SK, 0.05, -0.1, 0.6)
    kp = KeypointSynth(KeypointErrors(format="halpe26")).frame([SK], gt[None], rig, None, 0)
    with_kp = _capsule_frame(rig, gt, kp)
    without = _capsule_frame(rig, gt, None)
    P = np.repeat(gt[None], 12, axis=0)
    P[1:, 13:33] += np.random.default_rng(0).normal(0, 0.2, (11, 20))
    costs = {}
    for name, r, w in (("off, keypoints", with_kp, 0.0), ("off, none", without, 0.0),
                       ("on, none", without, 1.0), ("on, keypoints", with_kp, 1.0)):
        pf = _stage(rig, keypoint_weight=w)
        pf(r)  # a first frame: the person's state, then the assignment of the next
        pf.keypoint_term.assign(r, pf.states, rig, [1])
        cues = person_cues(r, 1, True, False)
        st = pf.states[1]
        costs[name] = [c for level in ("torso", "arms", "legs")
                       for c in pf._costs(st, cues, P, st.groups[level])[0]]
    for name in ("off, none", "on, none"):
        for a, b in zip(costs["off, keypoints"], costs[name], strict=True):
            assert np.array_equal(a, b), name
    assert any(not np.array_equal(a, b) for a, b in
               zip(costs["off, keypoints"], costs["on, keypoints"], strict=True))
    # whole frames: weight 0 with keypoints gives the poses of a frame without any
    poses = []
    for r in (with_kp, without):
        pf = _stage(rig, keypoint_weight=0.0)
        poses.append([pf(r)[0].params.copy() for _ in range(2)])
    assert all(np.array_equal(a, b) for a, b in zip(*poses, strict=True))


TINY = ["dataset.num_frames=6", "dataset.num_cameras=4", "dataset.width=160",
        "dataset.height=120", "dataset.focal=162", "output.progress=false",
        "output.artefacts=false", "reconstruction.resolution=32", "pose.particles.torso=30",
        "pose.particles.arms=20", "pose.particles.legs=20", "pose.rounds.torso=1",
        "pose.rounds.arms=1", "pose.rounds.legs=1", "pose.init_rounds=2",
        "dataset.keypoints.format=halpe26", "blobs=keypoints"]


def test_studio_keypoint_term_does_not_raise_mpjpe():
    """Four small cameras (a fat hull): the term, its sigma scaled to the 160 px images,
    lowers the MPJPE of the synthetic handshake (default detector errors)."""
    from framework.cli import compose
    from framework.pipeline import run_pipeline

    mpjpe = {}
    for w in (0.0, 1.0):
        s = run_pipeline(dict(compose(TINY + [f"pose.keypoint_weight={w}",
                                              "pose.keypoint_sigma_px=2.0",
                                              "pose.keypoint_gate_px=20.0"])),
                         progress=False)
        mpjpe[w] = float(s.metrics["pose.mpjpe_mm"])
    assert mpjpe[1.0] <= mpjpe[0.0], mpjpe


def test_offsets_reconcile_a_detector_hip_with_the_skeleton_hip(rig):
    """A detector whose hips sit 3 cm higher and 2 cm wider than the skeleton's hip
    joints: with those offsets the term is zero on the true pose; without, it is not."""
    gt = _pose(SK, 0.1, 0.2, -0.7)
    kp = KeypointSynth(EXACT).frame([SK], gt[None], rig, None, 0)
    rot, pos = SK.forward_frames(gt[None])
    off = {"left_hip": (0.0, 0.02, 0.03), "right_hip": (0.0, -0.02, 0.03)}
    for v, people in enumerate(kp.views):
        for name, o in off.items():
            j = SK.joint_index(name)
            X = pos[0, j] + rot[0, j] @ np.array(o)
            people[0][IDX[name], :2] = rig[v].project(X[None])[0]
    body = BodyModel(SK, 4, "face")
    st = {1: SimpleNamespace(sk=SK, params=gt, away=False)}
    costs = {}
    for name, offsets in (("with", off), ("without", None)):
        term = KeypointTerm(weight=1.0, sigma_px=2.0, offsets=offsets)
        term.assign(_result(rig, [SK], gt[None], kp), st, rig, [1])
        costs[name] = float(term.cost(1, body, gt[None], "torso")[0])
    assert costs["with"] == pytest.approx(0.0, abs=1e-9)
    assert costs["without"] > 0.3  # 3.6 cm off at ~3.5 m, sigma 2 px: hips only (of 4)
