"""Body-extent (reach) costs of the particle filter and the stature-keeping calibration,
on a hull much fatter than the body (issue 16, the real recording): a capsule person
voxelised with a block of ghost voxels in front of the trunk, as four cameras and a
background leaking into the silhouettes carve it.

Without the reach costs the deepest place for the torso is the ghost block, so a skeleton
sunk into it (head at the chest height, legs folded) scores better than the person; with
them the upright person wins and the filter finds them from the initialisation.
"""

from __future__ import annotations

import numpy as np
import pytest
from capsule_scenes import voxelize_skeletons
from conftest import ring_cameras

from framework.data import BlobDetections, MultiViewFrame, Segmentation, VoxelVolume
from framework.errors import ConfigError
from framework.stages import FrameResult, SequenceInfo
from plugins.pose.body_calibration import calibrate_skeleton, standing_height
from plugins.pose.cues import person_cues
from plugins.pose.kinematics import Skeleton
from plugins.pose.particle_filter import (
    ParticleFilterPose,
    auto_reach,
    capsule_z_range,
    reach_cost,
)

BOUNDS = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])
VOXEL = 0.035
SK = Skeleton(height=1.75)
TRUTH = SK.rest_params((0.0, 0.0), 0.0)  # facing +x, feet apart (0.4 m)
TRUTH[SK.dof_index("right_hip_abduction")] = TRUTH[SK.dof_index("left_hip_abduction")] = 0.15
SUNK = TRUTH.copy()
SUNK[:3] = (0.4, 0.0, 0.5)  # torso and head inside the ghost block


def _fat_frame(ghost: bool = True) -> FrameResult:
    """The person at TRUTH; with ``ghost``, a 0.7 x 0.7 x 0.9 m block of ghost voxels in
    front of the trunk (z 0.45-1.35 m) labelled as the person. No blobs."""
    vol, seg = voxelize_skeletons([SK], [TRUTH], VOXEL, BOUNDS)
    idx = vol.indices
    if ghost:
        lo = np.floor((np.array([0.05, -0.35, 0.45]) - BOUNDS[0]) / VOXEL).astype(int)
        hi = np.floor((np.array([0.75, 0.35, 1.35]) - BOUNDS[0]) / VOXEL).astype(int)
        box = np.stack(np.meshgrid(*[np.arange(lo[k], hi[k]) for k in range(3)],
                                   indexing="ij"), -1).reshape(-1, 3)
        idx = np.unique(np.concatenate([idx, box]), axis=0)
    vol = VoxelVolume(BOUNDS[0], VOXEL, vol.shape, idx)
    seg = Segmentation(np.ones(len(idx), dtype=np.asarray(seg.labels).dtype), (1,))
    frame = MultiViewFrame(0, 0.0, np.zeros((1, 4, 4, 3), np.uint8))
    return FrameResult(frame=frame, volume=vol, segmentation=seg,
                       blobs=BlobDetections([[]], []))


def _stage(**kw) -> ParticleFilterPose:
    st = ParticleFilterPose(heights=[SK.height], face_target="face", head_refine=False,
                            **kw)
    st.prepare(ring_cameras(4, radius=3.0, height=1.5), SequenceInfo("test", 1, 10.0, BOUNDS))
    st.reset()
    return st


def _level_cost(pf: ParticleFilterPose, cues, P: np.ndarray, level: str) -> np.ndarray:
    st = pf._state(1, cues)
    return sum(pf._costs(st, cues, P, st.groups[level])[0])


@pytest.mark.parametrize("kernels", ["numba", "numpy"])
def test_sunk_skeleton_wins_without_reach_and_loses_with_it(kernels):
    """Torso level on the fat hull: the sunk torso is cheaper than the person's without
    the reach cost (the bug) and dearer with it; on the clean hull it changes nothing
    at the truth (the head reaches the top, the soles the bottom)."""
    cues = person_cues(_fat_frame(), 1, True, False)
    P = np.stack([TRUTH, SUNK])
    off = _level_cost(_stage(reach=0.0, head_reach=0.0, kernels=kernels), cues, P, "torso")
    on = _level_cost(_stage(kernels=kernels), cues, P, "torso")
    assert off[1] < off[0], off
    assert on[0] < on[1] - 3.0, on
    clean = person_cues(_fat_frame(ghost=False), 1, True, False)
    for level in ("torso", "legs"):
        np.testing.assert_array_equal(
            _level_cost(_stage(kernels=kernels), clean, TRUTH[None], level),
            _level_cost(_stage(reach=0.0, head_reach=0.0, kernels=kernels), clean,
                        TRUTH[None], level))


@pytest.mark.parametrize("kernels", ["numba", "numpy"])
def test_head_reach_only_where_the_head_is_unseen(kernels):
    """``head_reach`` (``reach`` off): on the fat hull without blobs the sunk torso is
    dearer than the person's; with a face blob at the person's face the torso costs are
    those without it, bit for bit (the blob says where the head is)."""
    cues = person_cues(_fat_frame(), 1, True, False)
    P = np.stack([TRUTH, SUNK])
    on = _level_cost(_stage(reach=0.0, kernels=kernels), cues, P, "torso")
    assert on[0] < on[1] - 3.0, on
    cues.blobs["face"] = SK.blob_points(TRUTH)[0]
    np.testing.assert_array_equal(
        _level_cost(_stage(reach=0.0, kernels=kernels), cues, P, "torso"),
        _level_cost(_stage(reach=0.0, head_reach=0.0, kernels=kernels), cues, P, "torso"))


def test_folded_leg_pays_for_the_low_voxels_it_leaves():
    """Leg level on the fat hull: a left leg folded up into the ghost block (its thigh
    forward, shin hanging in the block) leaves the left foot's voxels unexplained: cheaper
    than the straight leg without the reach costs, dearer with them, while the right leg,
    the same in both, costs the same (the lower sole is the right one)."""
    d = SK.dof_index
    folded = TRUTH.copy()
    folded[d("left_hip_flexion")], folded[d("left_knee_flexion")] = 1.6, 1.5
    cues = person_cues(_fat_frame(), 1, True, False)
    P = np.stack([TRUTH, folded])
    costs = {}
    for reach in (0.0, 1.0):
        pf = _stage(reach=reach)
        st = pf._state(1, cues)
        costs[reach] = pf._costs(st, cues, P, st.groups["legs"])[0]
    assert costs[0.0][1][1] < costs[0.0][1][0], costs  # folded is cheaper without
    right, left = costs[1.0]
    assert left[1] > left[0] + 2.0, left
    assert right[0] == pytest.approx(right[1])


@pytest.mark.parametrize(("reach", "head_reach"), [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)])
def test_filter_stands_up_in_a_fat_hull(reach, head_reach):
    """From the initialisation on the fat hull: with the reach costs the head ends within
    12 cm of its height and both ankles within 20 cm of theirs (the slack is 3 voxels,
    10 cm); with the head's alone (no head blob here) the head within 12 cm; without
    them the skeleton sinks into the ghost block (the head 30 cm or more too low: 49 cm)."""
    pf = _stage(reach=reach, head_reach=head_reach, calibrate=False, seed=0)
    joints = pf(_fat_frame())[0].joints
    want = SK.eval_joints(TRUTH)
    head_drop = want[0, 2] - joints[0, 2]
    if reach or head_reach:
        assert abs(head_drop) < 0.12, joints[:, 2]
    if reach:
        assert np.all(np.abs(joints[[11, 14], 2] - want[[11, 14], 2]) < 0.2), joints[:, 2]
    if not (reach or head_reach):
        assert head_drop > 0.3, joints[:, 2]


def test_reach_helpers():
    """capsule_z_range from bone points is the capsule's own extent; reach_cost is zero
    within the slack and linear (in voxels) beyond."""
    a, b, r = np.array([0.1, 0.0, 1.0]), np.array([0.0, 0.2, 1.3]), 0.05
    t = (np.arange(4) + 0.5) / 4
    pts = (a + t[:, None] * (b - a))[None]
    lo, hi = capsule_z_range(pts, t, r)
    np.testing.assert_allclose([lo[0], hi[0]], [1.0 - r, 1.3 + r])
    np.testing.assert_allclose(reach_cost(np.array([-0.1, 0.02, 0.1]), 0.02, 1.0),
                               [0.0, 0.0, 4.0])
    np.testing.assert_allclose(reach_cost(np.array([0.06, 0.1]), 0.02, 3.0), [0.0, 2.0])
    with pytest.raises(ConfigError, match="reach"):
        ParticleFilterPose(reach=-1.0)
    with pytest.raises(ConfigError, match="head_reach"):
        ParticleFilterPose(head_reach=-1.0)
    with pytest.raises(ConfigError, match="reach_slack"):
        ParticleFilterPose(reach_slack=-1.0)
    with pytest.raises(ConfigError, match="points_per_bone"):
        ParticleFilterPose(points_per_bone=1)


def test_calibration_keeps_the_stature():
    """The proportions fitted on the fat hull: with ``stature`` the standing height stays
    the measured one (within 1 cm) and the legs and spine stay within 15 % of the
    textbook; free, the filled term stretches the skeleton toward the ghost."""
    cues = person_cues(_fat_frame(), 1, True, False)
    free, _ = calibrate_skeleton(SK, TRUTH, cues, face_target="face")
    kept, pose = calibrate_skeleton(SK, TRUTH, cues, face_target="face", stature=SK.height)
    assert standing_height(SK) == pytest.approx(SK.height)
    assert abs(standing_height(kept) - SK.height) < 0.01, kept.segment_scale
    assert abs(standing_height(free) - SK.height) > 0.03, free.segment_scale
    for seg in ("spine", "thigh", "shin"):
        assert abs(np.log(kept.segment_scale[seg])) < np.log(1.15), kept.segment_scale
    assert np.all(kept.within_limits(pose))


def test_reach_auto_by_camera_count():
    """``reach: auto`` is on with at most five cameras and off from six on (tighter
    hulls), where the costs are the reach-free ones exactly."""
    assert (auto_reach(3), auto_reach(4), auto_reach(5), auto_reach(6), auto_reach(16)) == (
        1.0, 1.0, 1.0, 0.0, 0.0)
    info = SequenceInfo("test", 1, 10.0, BOUNDS)
    for n, want in ((4, 1.0), (6, 0.0), (8, 0.0)):
        pf = ParticleFilterPose(heights=[SK.height], face_target="face", head_refine=False)
        pf.prepare(ring_cameras(n, radius=3.0, height=1.5), info)
        assert pf.reach == want
    pf.reset()
    cues = person_cues(_fat_frame(), 1, True, False)
    P = np.stack([TRUTH, SUNK])
    np.testing.assert_array_equal(_level_cost(pf, cues, P, "torso"),
                                  _level_cost(_stage(reach=0.0), cues, P, "torso"))
