"""Person-id alignment between an estimate and the ground truth."""

import numpy as np

from framework.data import GroundTruth, MultiViewFrame, Segmentation, VoxelVolume
from framework.evaluation import match_persons, relabel_ground_truth
from framework.stages import FrameResult


def two_boxes_result(swap: bool) -> FrameResult:
    grid = np.zeros((10, 4, 4), bool)
    grid[0:4] = True
    grid[6:10] = True
    vol = VoxelVolume.from_dense(grid, np.zeros(3), 0.1)
    left = vol.indices[:, 0] < 5
    labels = np.where(left, 2 if swap else 1, 1 if swap else 2)

    def label_points(p):  # ground truth: person 1 at x < 0.5 m, person 2 beyond
        return np.where(p[:, 0] < 0.5, 1, 2)

    joints = np.stack([np.full((15, 3), 0.2), np.full((15, 3), 0.8)])
    lm = np.zeros((1, 2, 2), np.uint8)
    lm[0, 0, 0], lm[0, 1, 1] = 1, 2
    gt = GroundTruth(label_maps=lm, joints=joints, label_points=label_points)
    frame = MultiViewFrame(0, 0.0, np.zeros((1, 2, 2, 3), np.uint8), gt=gt)
    return FrameResult(frame=frame, volume=vol, segmentation=Segmentation(labels, (1, 2)))


def test_identity_when_ids_agree():
    res = two_boxes_result(swap=False)
    perm = match_persons(res, 2)
    assert perm.tolist() == [0, 1, 2]
    assert relabel_ground_truth(res.frame.gt, perm) is res.frame.gt


def test_swapped_ids_are_renumbered_everywhere():
    res = two_boxes_result(swap=True)
    perm = match_persons(res, 2)
    assert perm.tolist() == [0, 2, 1]
    gt = relabel_ground_truth(res.frame.gt, perm)
    truth = gt.label_points(res.volume.centers)
    np.testing.assert_array_equal(truth, res.segmentation.labels)
    np.testing.assert_allclose(gt.joints[0], 0.8)  # estimated person 1 is the right box
    assert gt.label_maps[0, 0, 0] == 2 and gt.label_maps[0, 1, 1] == 1


def test_no_ground_truth_no_match():
    res = two_boxes_result(swap=False)
    res.frame.gt = None
    assert match_persons(res, 2) is None


def test_blob_part_accuracy_counts_a_blob_halfway_between_two_feet_as_right():
    from framework.data import PARTS, Blob3D, BlobDetections, GroundTruth, MultiViewFrame
    from framework.stages import FrameResult
    from plugins.evaluation.cues_blobs import mvmocap_evaluate

    true = np.zeros((1, 5, 3))
    true[0, :3] = [[0, 0, 1.6], [0.3, 0, 1.0], [-0.3, 0, 1.0]]  # face, hands
    true[0, 3], true[0, 4] = [0.1, 0, 0.05], [-0.1, 0, 0.05]  # right, left foot
    left = PARTS.index("left_foot")

    def accuracy(position):
        frame = MultiViewFrame(0, 0.0, np.zeros((1, 2, 2, 3), np.uint8), None,
                               GroundTruth(blobs=true))
        blob = Blob3D(np.asarray(position, float), PARTS[left], {1}, kind="shoe")
        res = FrameResult(frame=frame, blobs=BlobDetections([[]], [blob]))
        return mvmocap_evaluate(res)["blobs.part_accuracy"]

    assert accuracy([0.0, 0.0, 0.05]) == 1.0  # halfway: both feet are as near
    assert accuracy([-0.09, 0.0, 0.05]) == 1.0
    assert accuracy([0.09, 0.0, 0.05]) == 0.0  # nearer the right foot
