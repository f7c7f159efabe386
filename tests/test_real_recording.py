"""The excerpt of a real recording (tests/data/pose2sim_excerpt: six frames of the
Pose2Sim demo, four cameras, quarter size, Qualisys calibration, no clean plate) through
the whole pipeline: plates estimated from the take, colours learned from it, a skeleton
fitted. The checks are what a user can check without ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from framework.cli import compose
from framework.pipeline import run_pipeline
from framework.registry import default_registry

EXCERPT = Path(__file__).parent / "data" / "pose2sim_excerpt"


@pytest.fixture(scope="module")
def frames():
    over = [f"dataset.path={EXCERPT}", "dataset=folder", "dataset.num_persons=1",
            "silhouette=background", "blobs=example_based", "blobs.model=auto",
            "pose=particle_filter", "output.progress=false"]
    seen = []
    with pytest.warns(UserWarning, match="cropped"):  # cam01/cam02 lost 2 columns
        summary = run_pipeline(dict(compose(over)), progress=False,
                               on_frame=lambda r: seen.append(r))
    return summary, seen


def test_silhouettes_cover_the_man_and_little_else(frames):
    _, seen = frames
    assert len(seen) == 6
    for r in seen:
        share = r.silhouettes.mean(axis=(1, 2))
        # the man is 6-12 % of a view; plates from six frames leave some clutter in
        assert np.all((share > 0.04) & (share < 0.30)), share


def test_hull_is_one_person_sized_body(frames):
    _, seen = frames
    for r in seen:
        vol = len(r.volume) * r.volume.voxel_size ** 3
        # one person is about 0.07 m^3; four cameras leave a fat hull, never a room
        # (0.30-0.38 m^3; 0.6-0.75 before the plates kept the background a man's limbs
        # swept past)
        assert 0.05 < vol < 0.5, vol
        top = (r.volume.centers[:, 2]).max()
        assert 1.4 < top < 2.3, top  # his head, not the ceiling


def test_face_and_hands_found_and_the_skeleton_on_the_body(frames):
    _, seen = frames
    faces = [sum(b.part == "face" for b in r.blobs.blobs3d) for r in seen]
    # 4 of 6: the plates from six frames leave the face to the third frame
    assert sum(f == 1 for f in faces) >= 4, faces
    hands = [sum(b.part.endswith("hand") for b in r.blobs.blobs3d) for r in seen]
    assert np.mean(hands) >= 1.0, hands
    rig = default_registry().build(
        "dataset", {"name": "folder", "path": str(EXCERPT), "num_persons": 1}).rig
    share = []
    for r in seen:
        (pose,) = r.poses
        joints = np.asarray(pose.joints, dtype=float)
        assert np.all(np.isfinite(joints))
        assert np.all(np.abs(joints - r.volume.centers.mean(axis=0)) < 1.2)
        row = []
        for v, cam in enumerate(rig):
            uv = cam.project(joints)
            ok = cam.in_image(uv)
            x = np.where(ok, np.rint(uv[:, 0]), 0).astype(int)
            y = np.where(ok, np.rint(uv[:, 1]), 0).astype(int)
            row.append(np.mean(ok & r.silhouettes[v][y, x]))
        share.append(row)
    # most of the skeleton's joints land inside every view's silhouette
    assert np.all(np.mean(share, axis=0) > 0.6), np.mean(share, axis=0)


def test_skeleton_stands_at_the_mans_height(frames):
    """Issue 16: on the fat four-camera hull the skeleton sank into the trunk's ghost mass
    (head at the chest, legs folded; here the last frame's head centre 0.31 m below the
    hull's top before the fix). Its head centre now sits within 0.25 m of the top on
    every frame (a standing man's is ~0.12 m below it; the reach slack allows 3 voxels
    more). The feet are not checked: the blob stage labels a bare shin as a foot, and
    the foot follows its blob."""
    _, seen = frames
    for r in seen:
        joints = np.asarray(r.poses[0].joints, dtype=float)
        top = r.volume.centers[:, 2].max() + 0.5 * r.volume.voxel_size
        assert top - joints[0, 2] < 0.25, (top, joints[:, 2])
