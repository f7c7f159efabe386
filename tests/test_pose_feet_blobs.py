"""The limb-end blob rules of the pose cues: side labels (resolve_sides) and a foot blob
that two shoes side by side made (drop_between_feet)."""

import numpy as np

from plugins.pose.cues import drop_between_feet, resolve_sides

# predicted limb ends in PARTS order: face, right hand, left hand, right foot, left foot
ENDS = np.array([[0.0, 0.0, 1.6], [0.0, -0.2, 0.8], [0.0, 0.2, 0.8],
                 [0.0, -0.09, 0.04], [0.0, 0.09, 0.04]])


def test_swapped_feet_are_relabelled():
    blobs = {"right_foot": ENDS[4] + 0.01, "left_foot": ENDS[3] - 0.01}
    out = resolve_sides(blobs, ENDS)
    assert np.allclose(out["right_foot"], ENDS[3] - 0.01)
    assert np.allclose(out["left_foot"], ENDS[4] + 0.01)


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
