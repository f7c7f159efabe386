"""The 33-DOF skeleton: forward kinematics against hand-computed poses, limits, shape."""

from __future__ import annotations

import numpy as np
import pytest

from framework.skeleton import (
    DOF_GROUPS,
    DOF_NAMES,
    EVAL_JOINTS,
    JOINT_NAMES,
    JOINT_PARENTS,
    N_DOF,
    PARTS,
)
from plugins.pose.kinematics import Skeleton, capsule_distance

J = {n: i for i, n in enumerate(JOINT_NAMES)}
D = {n: i for i, n in enumerate(DOF_NAMES)}


@pytest.fixture
def sk() -> Skeleton:
    return Skeleton(height=1.70)


def random_in_limits(sk: Skeleton, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(sk.lower), sk.lower, -2.0)
    hi = np.where(np.isfinite(sk.upper), sk.upper, 2.0)
    return rng.uniform(lo, hi, size=(n, N_DOF))


def test_dof_layout():
    assert N_DOF == len(DOF_NAMES) == 33
    groups = np.concatenate(list(DOF_GROUPS.values()))
    assert sorted(groups.tolist()) == list(range(33))
    assert len(DOF_GROUPS["torso"]) == 4
    assert len(DOF_GROUPS["root_translation"]) + len(DOF_GROUPS["root_rotation"]) == 6
    assert PARTS == ("face", "right_hand", "left_hand", "right_foot", "left_foot")
    assert set(EVAL_JOINTS) <= set(JOINT_NAMES) and len(EVAL_JOINTS) == 15
    assert all(p < i for i, p in enumerate(JOINT_PARENTS))  # topological order


def test_rest_pose_geometry(sk: Skeleton):
    x = sk.rest_params()
    p = sk.forward(x)
    assert p.shape == (len(JOINT_NAMES), 3)
    assert p[J["head_top"], 2] == pytest.approx(1.70)
    assert p[J["pelvis"], 2] == pytest.approx(sk.rest_pelvis_height) == pytest.approx(0.53 * 1.7)
    assert p[J["right_ankle"], 2] == pytest.approx(0.039 * 1.7)
    assert p[J["head"], 2] > p[J["neck"], 2] > p[J["chest"], 2] > p[J["pelvis"], 2]
    # left side toward +Y, facing +X (toes ahead of the ankles)
    assert p[J["left_hip"], 1] > 0 > p[J["right_hip"], 1]
    assert p[J["left_shoulder"], 1] > 0 > p[J["right_shoulder"], 1]
    assert p[J["right_toe"], 0] - p[J["right_ankle"], 0] > 0.15
    # arms hang straight down (no T-pose)
    for side in ("right", "left"):
        arm = p[[J[f"{side}_shoulder"], J[f"{side}_elbow"], J[f"{side}_wrist"]]]
        np.testing.assert_allclose(arm[:, :2], arm[[0, 0, 0], :2], atol=1e-12)
        assert arm[0, 2] > arm[1, 2] > arm[2, 2]
    # the soles touch the floor
    a, b, r, names = sk.capsules(x)
    feet = [names.index("right_foot"), names.index("left_foot")]
    np.testing.assert_allclose(np.minimum(a[feet, 2], b[feet, 2]) - r[feet], 0.0, atol=1e-12)
    assert (np.minimum(a[:, 2], b[:, 2]) - r >= -1e-12).all()
    assert not sk.self_collisions(x)


def test_lengths_scale_with_height():
    small, tall = Skeleton(height=1.5), Skeleton(height=1.9)
    ps, pt = small.forward(small.rest_params()), tall.forward(tall.rest_params())
    np.testing.assert_allclose(ps * 1.9 / 1.5, pt, atol=1e-12)
    np.testing.assert_allclose(small.capsules(small.rest_params())[2] * 1.9 / 1.5,
                               tall.capsules(tall.rest_params())[2])
    fat = Skeleton(height=1.5, girth=1.2)
    np.testing.assert_allclose(fat.radii, small.radii * 1.2)
    lengths = Skeleton(segment_scale={"forearm": 0.5}).bone_lengths()
    assert lengths["forearm"] == pytest.approx(0.5 * 0.146 * 1.7)
    assert lengths["thigh"] == pytest.approx(0.245 * 1.7)
    with pytest.raises(ValueError, match="unknown segments"):
        Skeleton(segment_scale={"tail": 2.0})


def test_elbow_flexion_90_puts_wrist_forward(sk: Skeleton):
    x = sk.rest_params()
    x[D["right_elbow_flexion"]] = np.pi / 2
    p = sk.forward(x)
    forearm = sk.bone_lengths()["forearm"]
    np.testing.assert_allclose(p[J["right_wrist"]], p[J["right_elbow"]] + [forearm, 0, 0],
                               atol=1e-12)
    # the rest of the body is unchanged
    rest = sk.forward(sk.rest_params())
    np.testing.assert_allclose(p[J["left_wrist"]], rest[J["left_wrist"]])
    np.testing.assert_allclose(p[J["right_elbow"]], rest[J["right_elbow"]])


def test_limb_directions(sk: Skeleton):
    L = sk.bone_lengths()
    # knee flexion sends the shin backward
    x = sk.rest_params()
    x[D["left_knee_flexion"]] = np.pi / 2
    p = sk.forward(x)
    np.testing.assert_allclose(p[J["left_ankle"]] - p[J["left_knee"]], [-L["shin"], 0, 0],
                               atol=1e-12)
    # hip flexion lifts the thigh forward
    x = sk.rest_params()
    x[D["right_hip_flexion"]] = np.pi / 2
    p = sk.forward(x)
    np.testing.assert_allclose(p[J["right_knee"]] - p[J["right_hip"]], [L["thigh"], 0, 0],
                               atol=1e-12)
    # shoulder abduction raises each arm sideways, away from the body
    x = sk.rest_params()
    x[D["right_shoulder_abduction"]] = np.pi / 2
    x[D["left_shoulder_abduction"]] = np.pi / 2
    p = sk.forward(x)
    np.testing.assert_allclose(p[J["right_elbow"]] - p[J["right_shoulder"]],
                               [0, -L["upper_arm"], 0], atol=1e-12)
    np.testing.assert_allclose(p[J["left_elbow"]] - p[J["left_shoulder"]],
                               [0, L["upper_arm"], 0], atol=1e-12)
    # forward pitch of the root tilts the head forward about the pelvis
    x = sk.rest_params()
    x[D["root_pitch"]] = np.pi / 2
    p = sk.forward(x)
    up = p[J["head_top"]] - p[J["pelvis"]]
    np.testing.assert_allclose(up, [1.70 - sk.rest_pelvis_height, 0, 0], atol=1e-12)


def test_yaw_turns_facing_from_x_to_y(sk: Skeleton):
    p = sk.forward(sk.rest_params(position_xy=(1.0, 2.0), yaw=np.pi / 2))
    toe = p[J["right_toe"]] - p[J["right_ankle"]]
    assert toe[1] > 0.15 and abs(toe[0]) < 1e-12
    assert p[J["left_hip"], 0] < 1.0 < p[J["right_hip"], 0]  # left side now toward -X
    np.testing.assert_allclose(p[J["pelvis"]], [1.0, 2.0, sk.rest_pelvis_height])


def test_batched_equals_single(sk: Skeleton):
    xs = random_in_limits(sk, 7)
    batch = sk.forward(xs)
    rot_b, pos_b = sk.forward_frames(xs)
    assert batch.shape == (7, len(JOINT_NAMES), 3)
    for i, x in enumerate(xs):
        np.testing.assert_allclose(sk.forward(x), batch[i], atol=1e-12)
        rot, pos = sk.forward_frames(x)
        np.testing.assert_allclose(rot, rot_b[i], atol=1e-12)
        np.testing.assert_allclose(pos, batch[i], atol=1e-12)
    np.testing.assert_allclose(sk.eval_joints(xs),
                               batch[:, [J[n] for n in EVAL_JOINTS]])
    assert sk.blob_points(xs).shape == (7, 5, 3)


def test_frames_are_rotations_and_chain_offsets(sk: Skeleton):
    xs = random_in_limits(sk, 5, seed=3)
    rot, pos = sk.forward_frames(xs)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3),
                               rot.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    for j in range(1, len(JOINT_NAMES)):
        par = JOINT_PARENTS[j]
        expect = pos[:, par] + np.einsum("pab,b->pa", rot[:, par], sk.offsets[j])
        np.testing.assert_allclose(pos[:, j], expect, atol=1e-12)
    # bone lengths are preserved by any pose
    rest = sk.forward(sk.rest_params())
    for j in range(1, len(JOINT_NAMES)):
        par = JOINT_PARENTS[j]
        np.testing.assert_allclose(np.linalg.norm(pos[:, j] - pos[:, par], axis=-1),
                                   np.linalg.norm(rest[j] - rest[par]), atol=1e-12)


def test_limits_clamp_and_within(sk: Skeleton):
    rest = sk.rest_params(position_xy=(100.0, -50.0), yaw=7.0)
    assert sk.within_limits(rest)
    knee_back = rest.copy()
    knee_back[D["right_knee_flexion"]] = -0.3  # knee bent backwards
    elbow_hyper = rest.copy()
    elbow_hyper[D["left_elbow_flexion"]] = -0.2
    ok_bend = rest.copy()
    ok_bend[D["right_knee_flexion"]] = np.deg2rad(120)
    batch = np.stack([rest, knee_back, elbow_hyper, ok_bend])
    np.testing.assert_array_equal(sk.within_limits(batch), [True, False, False, True])
    clamped = sk.clamp(batch)
    assert sk.within_limits(clamped).all()
    assert clamped[1, D["right_knee_flexion"]] == 0.0
    assert clamped[2, D["left_elbow_flexion"]] == 0.0
    np.testing.assert_array_equal(clamped[3], ok_bend)
    assert sk.upper[D["right_knee_flexion"]] == pytest.approx(np.deg2rad(150))
    assert np.isinf(sk.lower[:3]).all() and np.isinf(sk.upper[D["root_yaw"]])


def test_self_collisions(sk: Skeleton):
    rest = sk.rest_params()
    arm_in = rest.copy()
    arm_in[D["right_shoulder_abduction"]] = np.deg2rad(-45)  # swung into the torso
    forearm_in = rest.copy()  # elbow bent so that the forearm points through the belly
    forearm_in[D["left_shoulder_rotation"]] = np.deg2rad(90)
    forearm_in[D["left_elbow_flexion"]] = np.deg2rad(90)
    forearm_in[D["left_shoulder_abduction"]] = np.deg2rad(-20)
    legs_crossed = rest.copy()
    legs_crossed[D["right_hip_abduction"]] = np.deg2rad(-25)
    legs_crossed[D["left_hip_abduction"]] = np.deg2rad(-25)
    arm_forward = rest.copy()  # a handshake-like arm is free
    arm_forward[D["right_shoulder_flexion"]] = np.deg2rad(40)
    arm_forward[D["right_elbow_flexion"]] = np.deg2rad(50)
    batch = np.stack([rest, arm_in, forearm_in, legs_crossed, arm_forward])
    np.testing.assert_array_equal(sk.self_collisions(batch), [False, True, True, True, False])
    assert sk.self_collisions(arm_in)  # single pose


def test_capsule_distance_hand_cases():
    o = np.zeros(3)
    ex, ey, ez = np.eye(3)
    assert capsule_distance(o, ex, o + ey, ex + ey) == pytest.approx(1.0)  # parallel
    # crossing at right angles, one above the other
    assert capsule_distance(-ex, ex, -ey + 2 * ez, ey + 2 * ez) == pytest.approx(2.0)
    # collinear, end to end with a gap of 0.5
    assert capsule_distance(o, ex, 1.5 * ex, 3 * ex) == pytest.approx(0.5)
    # point to segment (degenerate a), and point to point
    assert capsule_distance(ey * 3, ey * 3, -ex, ex) == pytest.approx(3.0)
    assert capsule_distance(o, o, ez, ez) == pytest.approx(1.0)
    # skew segments whose closest points are endpoints
    assert capsule_distance(o, ex, 2 * ex + ey, 2 * ex + 5 * ey) == pytest.approx(np.sqrt(2))
    # intersecting segments
    assert capsule_distance(-ex, ex, -ey, ey) == pytest.approx(0.0)
    # broadcasting: [4,3] against [3]
    shifts = np.arange(4)[:, None] * ez
    d = capsule_distance(o + shifts, ex + shifts, o, ey)
    np.testing.assert_allclose(d, np.arange(4.0))


def test_blobs_capsules_and_samples(sk: Skeleton):
    x = sk.rest_params()
    p = sk.forward(x)
    blobs = sk.blob_points(x)
    face, rh, lh, rf, lf = blobs
    assert face[0] > p[J["head"], 0] + 0.03 and abs(face[2] - p[J["head"], 2]) < 0.05
    assert p[J["right_hand"], 2] < rh[2] < p[J["right_wrist"], 2] and rh[1] < 0 < lh[1]
    assert 0 < rf[2] < p[J["right_ankle"], 2] and rf[0] > p[J["right_ankle"], 0]
    assert lf[1] > 0 > rf[1]
    a, b, r, names = sk.capsules(x[None].repeat(3, axis=0))
    assert a.shape == b.shape == (3, len(names), 3) and r.shape == (len(names),)
    assert {"torso", "head", "right_forearm", "left_shin", "right_foot"} <= set(names)
    pts = sk.sample_bone_points(x, 1)
    np.testing.assert_allclose(pts, 0.5 * (a[0] + b[0]))
    pts4 = sk.sample_bone_points(np.stack([x, x]), 4)
    assert pts4.shape == (2, 4 * len(names), 3)
    # every sample lies on its capsule axis
    seg = np.repeat(np.arange(len(names)), 4)
    d = capsule_distance(pts4[0], pts4[0], a[0, seg], b[0, seg])
    np.testing.assert_allclose(d, 0.0, atol=1e-12)
