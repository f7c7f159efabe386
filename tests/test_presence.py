"""Presence: a person who leaves the capture volume is marked absent (blobs rejected
outside the volume, pose held and marked in poses.json, frames.csv and the BVH) and is
picked up again, with his own id, when he comes back (issue 15 item 11)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from framework.bvh import read_bvh
from framework.pipeline import run_pipeline
from framework.registry import Registry, hookimpl
from plugins.dataset.motions import pose
from plugins.dataset.synthetic import SyntheticStudio
from plugins.pose.kinematics import Skeleton

BOUNDS = np.array([[-1.2, -1.0, 0.0], [1.2, 1.0, 2.1]])
"""The capture volume of the scene: person 2's far positions (x = 2.3 m) lie outside."""
MARGIN = 0.1  # blobs.identity.bounds_margin (default)
F = 13
# person 2's root x per frame: in, out (frames 4-8 wholly outside), back in
X2 = np.interp(np.arange(F), [0, 1, 4, 8, 11, F - 1], [0.5, 0.5, 2.3, 2.3, 0.5, 0.5])
OUT = (X2 - 0.3 > BOUNDS[1, 0] + MARGIN)  # frames where no part of person 2 is inside


class Leaving(SyntheticStudio):
    """The studio with the capture volume fixed to ``BOUNDS``."""

    def bounds(self) -> np.ndarray:
        return BOUNDS.copy()


def leaving(num_cameras: int = 6, width: int = 240, height: int = 180,
            seed: int = 0) -> SyntheticStudio:
    """Person 1 stands at x = -0.5 m moving an arm; person 2 walks out along +x and back."""
    sks = [Skeleton(height=1.75), Skeleton(height=1.65)]
    params = np.zeros((F, 2, 33))
    for f in range(F):
        params[f, 0] = pose(sks[0], -0.5, 0.0, 0.0, right_shoulder_flexion=20 * np.sin(f / 3))
        params[f, 1] = pose(sks[1], float(X2[f]), 0.0, np.pi)
    return Leaving("leaving", sks, params, 10.0, seed, num_cameras=num_cameras, width=width,
                   height=height, focal=width * 650.0 / 640.0)


class ScenePlugin:
    @hookimpl
    def mvmocap_register(self, registry):
        registry.add("dataset", "leaving", leaving, "person 2 walks out of the volume and back")


def config(pose_cfg: dict) -> dict:
    return {"seed": 0, "frames": {}, "dataset": {"name": "leaving"},
            "silhouette": {"name": "given"},
            "reconstruction": {"name": "visual_hull", "resolution": 32},
            "blobs": {"name": "skin_color"}, "segmentation": {"name": "graph_cut"},
            "projection": {"name": "none"}, "pose": pose_cfg}


FAST_PF = {"name": "particle_filter", "particles": {"torso": 40, "arms": 25, "legs": 25},
           "rounds": {"torso": 2, "arms": 2, "legs": 2}, "init_rounds": 3,
           "calibrate": False, "head_refine": False}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    reg = Registry(builtins=True, entry_points=False)
    reg.register_plugin(ScenePlugin(), name="leaving")
    out = tmp_path_factory.mktemp("leaving")
    summary = run_pipeline(config(FAST_PF), out_dir=out, registry=reg, progress=False,
                           keep_results=True)
    return summary, out


def test_no_blob_outside_the_volume(run):
    summary, _ = run
    lo, hi = BOUNDS[0] - MARGIN, BOUNDS[1] + MARGIN
    for r in summary.results:
        for b in r.blobs.blobs3d:
            assert np.all(b.position >= lo) and np.all(b.position <= hi), (
                r.frame.index, b.part, b.persons, b.position)
        if OUT[r.frame.index]:  # nobody outside is given blobs, observed or coasted
            assert all(2 not in b.persons for b in r.blobs.blobs3d), r.frame.index


def test_absent_frames_marked_in_poses_json_and_frames_csv(run):
    summary, out = run
    doc = json.loads((out / "poses.json").read_text())
    present2 = np.array([f["persons"]["2"]["present"] for f in doc["frames"]])
    present1 = np.array([f["persons"]["1"]["present"] for f in doc["frames"]])
    assert present1.all()
    # absent exactly where he is wholly outside, present again after the return
    assert not present2[OUT].any()
    inside = X2 + 0.3 < BOUNDS[1, 0]  # wholly inside
    assert present2[inside].all()
    held = [f["frame"] for f in doc["frames"] if f["persons"]["2"]["held"]]
    assert doc["held_frames"]["2"] == held and doc["held_frames"]["1"] == []
    assert set(np.flatnonzero(OUT)) <= set(held)
    # held frames repeat the last pose of before the exit
    last = max(k for k in range(F) if present2[k] and k < np.argmax(OUT))
    for k in held:
        assert doc["frames"][k]["persons"]["2"]["params"] == \
            doc["frames"][last]["persons"]["2"]["params"]
    with open(out / "frames.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["present_2"]) for r in rows] == [float(v) for v in present2]
    assert all(float(r["present_1"]) == 1.0 for r in rows)
    assert [p.present for r in summary.results for p in r.poses if p.person == 2] == \
        present2.tolist()


def test_bvh_keeps_held_frames(run):
    _, out = run
    for p in (1, 2):
        bvh = read_bvh(out / f"pose_person{p}.bvh")
        assert bvh.motion.shape[0] == F


def test_returning_person_tracked_with_his_own_id(run):
    summary, _ = run
    back = [r for r in summary.results if r.frame.index >= 10]
    assert back
    for r in back:
        gt = r.frame.gt
        for p in (1, 2):
            # the blob stage: person p's face on p's ground-truth face (ids not swapped)
            face = [b for b in r.blobs.blobs3d if p in b.persons and b.part == "face"
                    and b.observed]
            assert face, (r.frame.index, p)
            assert np.linalg.norm(face[0].position - gt.blobs[p - 1, 0]) < 0.1
            # the pose stage: the root of p's skeleton near p's true root
            est = next(q for q in r.poses if q.person == p)
            assert est.present
            assert np.linalg.norm(est.params[:2] - gt.params[p - 1, :2]) < 0.15
        # the segmentation gives the returning person his voxels again
        assert np.count_nonzero(r.segmentation.labels == 2) > 50
