"""The limb-end blob rules of the pose cues: side labels (resolve_sides), a foot blob
that two shoes side by side made (drop_between_feet) and foot blobs that two people's
shoes toe to toe made (drop_contested_feet)."""

import numpy as np

from plugins.pose.cues import drop_between_feet, drop_contested_feet, resolve_sides

# predicted limb ends in PARTS order: face, right hand, left hand, right foot, left foot
ENDS = np.array([[0.0, 0.0, 1.6], [0.0, -0.2, 0.8], [0.0, 0.2, 0.8],
                 [0.0, -0.09, 0.04], [0.0, 0.09, 0.04]])


def test_swapped_feet_are_relabelled():
    blobs = {"right_foot": ENDS[4] + 0.01, "left_foot": ENDS[3] - 0.01}
    out = resolve_sides(blobs, ENDS)
    assert np.allclose(out["right_foot"], ENDS[3] - 0.01)
    assert np.allclose(out["left_foot"], ENDS[4] + 0.01)


# predicted hips (right, left) of a person facing +x: right is -y
HIPS = np.array([[0.0, -0.1, 0.9], [0.0, 0.1, 0.9]])


def test_feet_on_their_hips_sides_keep_labels_against_crossed_legs():
    """A prediction with crossed legs (its right ankle on the left) would swap foot blobs
    that lie on their hips' sides; with the hips they keep their labels, and a pair on
    the wrong sides is still swapped."""
    crossed = ENDS.copy()
    crossed[[3, 4]] = ENDS[[4, 3]]
    blobs = {"right_foot": ENDS[3], "left_foot": ENDS[4]}  # right foot at y = -0.09
    assert np.allclose(resolve_sides(blobs, crossed)["right_foot"], ENDS[4])
    kept = resolve_sides(blobs, crossed, HIPS)
    assert np.allclose(kept["right_foot"], ENDS[3]) and np.allclose(kept["left_foot"], ENDS[4])
    wrong = {"right_foot": ENDS[4], "left_foot": ENDS[3]}
    fixed = resolve_sides(wrong, ENDS, HIPS)
    assert np.allclose(fixed["right_foot"], ENDS[3]) and np.allclose(fixed["left_foot"], ENDS[4])


def test_feet_in_a_stride_still_follow_the_prediction():
    """Feet nearly in line along the facing (4 cm apart across the hips, less than
    FEET_SIDE_MARGIN) go by the predicted feet, as without the hips."""
    ends = ENDS.copy()
    ends[3], ends[4] = [0.25, -0.02, 0.04], [-0.25, 0.02, 0.04]
    blobs = {"right_foot": ends[4] + 0.01, "left_foot": ends[3] - 0.01}
    out = resolve_sides(blobs, ends, HIPS)
    assert np.allclose(out["right_foot"], ends[3] - 0.01)
    assert np.allclose(out["left_foot"], ends[4] + 0.01)


def test_a_lone_foot_blob_midway_between_the_feet_is_dropped():
    mid = {"right_foot": np.array([0.01, 0.005, 0.04]), "face": ENDS[0]}
    out = drop_between_feet(mid, ENDS)
    assert "right_foot" not in out and "face" in out
    assert "right_foot" in mid  # the input is not changed


def test_foot_blobs_that_can_be_one_foot_are_kept():
    # on its foot, both feet seen, or feet too close to tell apart: kept
    on_foot = {"left_foot": ENDS[4] + np.array([0.02, 0.01, 0.0])}
    assert drop_between_feet(on_foot, ENDS) == on_foot
    both = {"right_foot": np.array([0.0, 0.0, 0.04]), "left_foot": ENDS[4]}
    assert drop_between_feet(both, ENDS) == both
    together = ENDS.copy()
    together[3, 1], together[4, 1] = -0.04, 0.04
    lone = {"right_foot": np.array([0.0, 0.0, 0.04])}
    assert drop_between_feet(lone, together) == lone


def test_foot_blobs_next_to_another_persons_feet_are_dropped():
    """Person 1 at x = 0 and person 2 at x = 0.24 toe to toe: the blob triangulated
    between their shoes (x = 0.12) is dropped, so is one on his own foot that close to
    the other's; a foot in the air (a kick), a foot blob 0.4 m from the other's feet,
    the hands and no other person keep their blobs."""
    others = np.array([[0.24, -0.09, 0.04], [0.24, 0.09, 0.04]])
    ghost = {"right_foot": np.array([0.12, -0.08, 0.01]), "left_foot": ENDS[4],
             "right_hand": ENDS[1]}
    out = drop_contested_feet(ghost, others)
    assert set(out) == {"right_hand"}
    assert set(ghost) == {"right_foot", "left_foot", "right_hand"}  # input unchanged
    kick = {"right_foot": np.array([0.15, -0.08, 0.45])}
    assert drop_contested_feet(kick, others) == kick
    apart = {"left_foot": ENDS[4]}
    assert drop_contested_feet(apart, others + [0.4, 0.0, 0.0]) == apart
    assert drop_contested_feet(ghost, None) is ghost
    assert drop_contested_feet(ghost, np.zeros((0, 3))) is ghost
    lifted = others + [0.0, 0.0, 0.3]  # the other person's feet in the air: no contest
    assert drop_contested_feet(ghost, lifted) is ghost


def test_the_filter_gives_each_person_the_others_last_feet():
    """``ParticleFilterPose._share_feet``: each tracked person gets the last feet of the
    others (not their own), a person away from the scene gives none."""
    from framework.data import PARTS
    from plugins.pose.particle_filter import ParticleFilterPose

    pf = ParticleFilterPose(heights=[1.7, 1.8, 1.6])
    pf.reset()
    feet = [PARTS.index("right_foot"), PARTS.index("left_foot")]
    for p, x in ((1, 0.0), (2, 0.5), (3, 1.0)):
        st = pf._state(p, None)
        st.params = np.zeros(33)
        st.params[0] = x
    pf.states[3].away = True
    pf._share_feet()
    mine = {p: st.sk.blob_points(st.params)[feet] for p, st in pf.states.items()}
    assert np.allclose(pf.states[1].others, mine[2])
    assert np.allclose(pf.states[2].others, mine[1])
    assert np.allclose(pf.states[3].others, np.concatenate([mine[1], mine[2]]))
    assert not np.allclose(mine[1], mine[2])


def test_first_frame_tries_both_foot_labellings_of_a_stride():
    """A person in a stride (right foot 0.3 m ahead, the feet nearly in line with his
    facing) whose foot blobs come labelled the wrong way round, as a facing a few
    degrees off makes them: on his first frame the filter fits both labellings and
    keeps the one that fits the body, so the legs do not cross."""
    from capsule_scenes import skeleton_blobs, voxelize_skeletons
    from conftest import ring_cameras

    from framework.data import BlobDetections, MultiViewFrame
    from framework.skeleton import EVAL_JOINTS
    from framework.stages import FrameResult, SequenceInfo
    from plugins.pose.kinematics import Skeleton
    from plugins.pose.particle_filter import ParticleFilterPose

    bounds = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])
    sk = Skeleton(height=1.75)
    truth = sk.rest_params((0.0, 0.0), 0.0)  # facing +x
    d = sk.dof_index
    truth[d("right_hip_flexion")], truth[d("left_hip_flexion")] = 0.35, -0.35
    vol, seg = voxelize_skeletons([sk], [truth], 0.03, bounds)
    blobs = skeleton_blobs([sk], [truth])
    feet = [b for b in blobs if b.part.endswith("foot")]
    feet[0].part, feet[1].part = feet[1].part, feet[0].part
    frame = FrameResult(frame=MultiViewFrame(0, 0.0, np.zeros((1, 4, 4, 3), np.uint8)),
                        volume=vol, segmentation=seg, blobs=BlobDetections([[]], blobs))
    pf = ParticleFilterPose(heights=[sk.height], face_target="face", head_refine=False,
                            calibrate=False, seed=0)
    pf.prepare(ring_cameras(8, radius=3.0, height=1.5), SequenceInfo("test", 1, 30.0, bounds))
    pf.reset()
    joints = pf(frame)[0].joints
    want = sk.eval_joints(truth)
    ankles = [EVAL_JOINTS.index("right_ankle"), EVAL_JOINTS.index("left_ankle")]
    err = np.linalg.norm(joints[ankles] - want[ankles], axis=1)
    assert np.all(err < 0.1), err


def test_in_stride_only_for_feet_in_line_with_the_facing():
    from plugins.pose.cues import in_stride

    side = {"right_foot": np.array([0.0, -0.09, 0.04]), "left_foot": np.array([0.0, 0.09, 0.04])}
    ahead = {"right_foot": np.array([0.27, -0.05, 0.04]), "left_foot": np.array([0.0, 0.1, 0.04])}
    assert not in_stride(side, 0.0) and in_stride(ahead, 0.0)
    assert in_stride(side, np.pi / 2)  # facing along the line between them
    assert not in_stride({"right_foot": ahead["right_foot"]}, 0.0)


def test_trunk_axis_is_the_chest_slices_minor_axis():
    """An elliptical trunk 0.44 m wide and 0.24 m deep (facing x) with an arm reaching
    forward at chest height: the axis is x; a round trunk shows none."""
    from plugins.pose.initialisation import torso_axis

    g = np.mgrid[-0.4:0.8:0.02, -0.4:0.4:0.02, 0.0:1.7:0.02].reshape(3, -1).T
    x, y, z = g.T
    trunk = ((x / 0.12) ** 2 + (y / 0.22) ** 2 <= 1) & (z > 0.8)
    arm = (np.abs(y + 0.18) < 0.04) & (np.abs(z - 1.15) < 0.04) & (x > 0) & (x < 0.6)
    legs = (np.hypot(x, np.abs(y) - 0.1) < 0.07) & (z <= 0.8)
    ax = torso_axis(g[trunk | arm | legs])
    assert ax is not None and abs(ax[0]) > 0.98
    round_trunk = (np.hypot(x, y) < 0.15) & (z > 0.8)
    assert torso_axis(g[round_trunk | legs]) is None
