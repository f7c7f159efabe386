"""BVH reading/writing and the CMU handshake recording converted to our skeleton."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from framework.bvh import Y_UP_FROM_Z_UP, bvh_joint_name, read_bvh, write_bvh
from framework.skeleton import EVAL_JOINTS, JOINT_NAMES, N_DOF
from plugins.pose.kinematics import Skeleton

CMU = Path(__file__).resolve().parents[1] / "plugins" / "dataset" / "data" / "cmu"
UNIT = 0.056444
E = {n: i for i, n in enumerate(EVAL_JOINTS)}


def random_in_limits(sk: Skeleton, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(sk.lower), sk.lower, -3.0)
    hi = np.where(np.isfinite(sk.upper), sk.upper, 3.0)
    return rng.uniform(lo, hi, size=(n, N_DOF))


def test_root_channels_and_gimbal_lock(tmp_path: Path):
    """The root's ZYX channels are (yaw, pitch, roll) in degrees; at gimbal lock (pitch
    90 deg, a hip flexed 90 deg) the file is written without warnings, X is 0 and Z takes
    the rest, and the poses read back unchanged."""
    sk = Skeleton()
    d = sk.dof_index
    params = np.stack([sk.rest_params((0.3, -0.2), 0.4) for _ in range(3)])
    params[:, d("root_pitch")], params[:, d("root_roll")] = 0.2, 0.1
    params[1, d("root_pitch")], params[1, d("root_roll")] = np.pi / 2, 0.3
    params[2, d("right_hip_flexion")] = np.pi / 2
    params[2, d("left_shoulder_flexion")] = np.pi / 2
    path = tmp_path / "lock.bvh"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_bvh(path, sk, params, 1 / 30)
    motion = read_bvh(path)
    np.testing.assert_allclose(motion.motion[:, 3:6], np.rad2deg(
        [[0.4, 0.2, 0.1], [0.4 - 0.3, np.pi / 2, 0.0], [0.4, 0.2, 0.1]]), atol=1e-6)
    idx = [motion.index(bvh_joint_name(n)) for n in JOINT_NAMES]
    np.testing.assert_allclose(motion.positions()[:, idx], sk.forward(params), atol=1e-5)
    inner = [i for i, n in enumerate(JOINT_NAMES) if bvh_joint_name(n) == n]
    np.testing.assert_allclose(motion.global_rotations()[:, [idx[i] for i in inner]],
                               sk.forward_frames(params)[0][:, inner], atol=1e-5)


@pytest.mark.parametrize(("y_up", "scale"), [(False, 1.0), (True, 100.0)])
def test_write_read_round_trip(tmp_path: Path, y_up: bool, scale: float):
    sk = Skeleton(height=1.82, segment_scale={"forearm": 0.9})
    params = random_in_limits(sk, 25, seed=2)
    path = tmp_path / "motion.bvh"
    write_bvh(path, sk, params, 1 / 120, y_up=y_up, scale=scale)
    motion = read_bvh(path)
    assert motion.n_frames == 25 and motion.frame_time == pytest.approx(1 / 120)
    pos = motion.positions(1.0 / scale)
    if y_up:
        pos = pos @ Y_UP_FROM_Z_UP  # back to our Z-up world
        assert pos[:, motion.index("head_end"), 2].mean() > 0.5  # file y is up
    idx = [motion.index(bvh_joint_name(n)) for n in JOINT_NAMES]
    err = np.linalg.norm(pos[:, idx] - sk.forward(params), axis=-1)
    assert err.max() < 1e-3
    rot = motion.global_rotations()
    ref, _ = sk.forward_frames(params)
    inner = [i for i, n in enumerate(JOINT_NAMES) if bvh_joint_name(n) == n]
    if y_up:
        rot = Y_UP_FROM_Z_UP.T @ rot @ Y_UP_FROM_Z_UP
    np.testing.assert_allclose(rot[:, [idx[i] for i in inner]], ref[:, inner], atol=1e-5)


def test_read_crlf_orders_and_position_channels(tmp_path: Path):
    text = "\r\n".join([
        "HIERARCHY", "ROOT base", "{", "  OFFSET 0 0 0",
        "  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation",
        "  JOINT slider", "  {", "    OFFSET 1 0 0",
        "    CHANNELS 4 Xposition Zrotation Xrotation Yrotation",
        "    End Site", "    {", "      OFFSET 0 2 0", "    }", "  }", "}",
        "MOTION", "Frames: 2", "Frame Time: 0.5",
        "0 0 0 0 0 0 0 0 0 0",
        "1 2 3 0 0 90 0.5 0 90 0", "",
    ])
    path = tmp_path / "tiny.bvh"
    path.write_bytes(text.encode())
    m = read_bvh(path)
    assert m.names == ["base", "slider", "slider_end"]
    assert m.parents.tolist() == [-1, 0, 1]
    assert m.channels[1] == ["Xposition", "Zrotation", "Xrotation", "Yrotation"]
    pos = m.positions()
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [1, 0, 0], [1, 2, 0]], atol=1e-12)
    # frame 1: root at (1,2,3) turned 90 deg about z; slider offset (1+0.5, 0, 0) becomes
    # (0, 1.5, 0); its own X rotation by 90 deg maps the end offset (0,2,0) to (0,0,2),
    # then the root's z turn leaves z alone.
    np.testing.assert_allclose(pos[1], [[1, 2, 3], [1, 3.5, 3], [1, 3.5, 5]], atol=1e-12)


def test_cmu_files_frames_units_and_heights():
    m18, m19 = read_bvh(CMU / "18_01.bvh"), read_bvh(CMU / "19_01.bvh")
    assert (m18.n_frames, m19.n_frames) == (303, 304)
    for m, head in ((m18, "head_end"), (m19, "Head_end")):
        assert sum(len(c) for c in m.channels) == m.motion.shape[1] == 96
        assert sum(1 for c in m.channels if c) == 31
        pos = m.positions(UNIT)  # metres, file Y up
        height = pos[:, m.index(head), 1].max() - pos[:, :, 1].min()
        assert 1.5 < height < 1.9
        # the floor is at y ~ 0
        assert abs(np.percentile(pos[:, :, 1].min(axis=1), 50)) < 0.08
    # 18_01's root Euler angles jump near frames 260-266 (gimbal lock); the rotation
    # matrices and the positions stay continuous
    root_angles = m18.motion[:, 3:6]
    assert np.abs(np.diff(root_angles[255:270], axis=0)).max() > 30
    rot = m18.global_rotations()[:, 0]
    rel = np.einsum("fab,fab->f", rot[1:], rot[:-1])  # trace(R_{f+1}^T R_f)
    turn = np.degrees(np.arccos(np.clip((rel - 1) / 2, -1, 1)))
    assert turn.max() < 5
    step = np.linalg.norm(np.diff(m18.positions(UNIT), axis=0), axis=-1)
    assert step.max() < 0.1


@pytest.fixture(scope="module")
def handshake():
    from plugins.dataset.cmu_motion import load_cmu_handshake

    return load_cmu_handshake(stride=4)


def test_load_cmu_handshake(handshake):
    seq = handshake
    n = len(seq.frames)
    assert n == 76 and seq.fps == pytest.approx(30.0)
    assert seq.eval_joints.shape == (n, 2, 15, 3) and seq.params.shape == (n, 2, 33)
    assert seq.fit_error_mm.shape == (n, 2)
    assert ((seq.heights > 1.5) & (seq.heights < 1.9)).all()
    pelvis = seq.eval_joints[:, :, E["pelvis"]]
    np.testing.assert_allclose(pelvis[..., :2].mean(axis=(0, 1)), 0.0, atol=1e-9)
    # they start apart, approach along X, and shake right hands around frames 120-145
    assert np.linalg.norm(pelvis[0, 0] - pelvis[0, 1]) >= 1.5
    assert pelvis[0, 0, 0] > pelvis[0, 1, 0]  # subject 18 starts at +X, walking to -X
    wrists = seq.eval_joints[:, :, E["right_wrist"]]
    gap = np.linalg.norm(wrists[:, 0] - wrists[:, 1], axis=-1)
    shake = (seq.frames >= 120) & (seq.frames <= 145)
    assert gap[shake].max() < 0.2
    assert gap[0] > 1.0
    # standing people: head high, ankles near the floor, Z up
    assert (seq.eval_joints[:, :, E["head"], 2] > 1.3).all()
    assert (seq.eval_joints[:, :, [E["right_ankle"], E["left_ankle"]], 2].min(axis=-1)
            < 0.2).all()


def test_cmu_fit_quality(handshake):
    seq = handshake
    assert seq.fit_error_mm.mean() < 40
    assert seq.fit_error_mm.max() < 60
    for i, sk in enumerate(seq.skeletons):
        assert sk.within_limits(seq.params[:, i]).all()
        assert sk.height == pytest.approx(seq.heights[i])
        fitted = sk.eval_joints(seq.params[:, i])
        err = np.linalg.norm(fitted - seq.eval_joints[:, i], axis=-1).mean(axis=-1) * 1e3
        np.testing.assert_allclose(err, seq.fit_error_mm[:, i])
        assert not sk.self_collisions(seq.params[:, i]).any()
    # subject 18 faces -X at the start, subject 19 faces +X (yaw 0)
    yaw = seq.params[0, :, 3]
    assert np.cos(yaw[0]) < -0.8 and np.cos(yaw[1]) > 0.8
