"""2D detector keypoints: formats and readers, folder layouts, the studio's synthetic
keypoints and the ``keypoints`` blob plugin (fusion, identities, bystanders, swaps)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from framework.data import PARTS, Keypoints2D
from framework.errors import DataError
from framework.keypoints import (
    FORMATS,
    KeypointFolder,
    detect_format,
    format_index,
    read_openpose_json,
    write_openpose_json,
)
from framework.registry import default_registry
from framework.stages import FrameResult, SequenceInfo

# The formats' orders as their own documentation spells them (OpenPose doc/02_output.md,
# Halpe-FullBody README, COCO-WholeBody / mmpose dataset info): an independent copy.
DOC = {
    "body25": "Nose Neck RShoulder RElbow RWrist LShoulder LElbow LWrist MidHip RHip RKnee "
              "RAnkle LHip LKnee LAnkle REye LEye REar LEar LBigToe LSmallToe LHeel RBigToe "
              "RSmallToe RHeel",
    "coco17": "Nose LEye REye LEar REar LShoulder RShoulder LElbow RElbow LWrist RWrist LHip "
              "RHip LKnee RKnee LAnkle RAnkle",
    "halpe26": "Nose LEye REye LEar REar LShoulder RShoulder LElbow RElbow LWrist RWrist LHip "
               "RHip LKnee RKnee LAnkle RAnkle Head Neck MidHip LBigToe RBigToe LSmallToe "
               "RSmallToe LHeel RHeel",
    "wholebody133": "Nose LEye REye LEar REar LShoulder RShoulder LElbow RElbow LWrist RWrist "
                    "LHip RHip LKnee RKnee LAnkle RAnkle LBigToe LSmallToe LHeel RBigToe "
                    "RSmallToe RHeel",
}
WORDS = {"Nose": "nose", "Neck": "neck", "MidHip": "mid_hip", "Head": "head",
         "Shoulder": "shoulder", "Elbow": "elbow", "Wrist": "wrist", "Hip": "hip",
         "Knee": "knee", "Ankle": "ankle", "Eye": "eye", "Ear": "ear", "BigToe": "big_toe",
         "SmallToe": "small_toe", "Heel": "heel"}


def doc_name(word: str) -> str:
    if word in WORDS:
        return WORDS[word]
    side = {"L": "left", "R": "right"}[word[0]]
    return f"{side}_{WORDS[word[1:]]}"


def hand_written(fmt: str) -> tuple[dict, dict[str, tuple[float, float, float]]]:
    """An OpenPose JSON of one person whose documented points are numbered: point i of
    the documentation at (100 + i, 200 + i) with confidence 0.5; the rest 0."""
    names = [doc_name(w) for w in DOC[fmt].split()]
    total = 133 if fmt == "wholebody133" else len(names)
    flat = [0.0] * (3 * total)
    want = {}
    for i, n in enumerate(names):
        flat[3 * i: 3 * i + 3] = [100.0 + i, 200.0 + i, 0.5]
        want[n] = (100.0 + i, 200.0 + i, 0.5)
    return {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": flat}]}, want


@pytest.mark.parametrize("fmt", sorted(DOC))
def test_reader_order_on_named_points(tmp_path, fmt):
    data, want = hand_written(fmt)
    (tmp_path / "f.json").write_text(json.dumps(data))
    people, got = read_openpose_json(tmp_path / "f.json")
    assert got == fmt  # detected from the count
    idx = format_index(fmt)
    for name, value in want.items():
        assert tuple(people[0][idx[name]]) == value, name
    if fmt == "wholebody133":  # the hands follow the 68 face points
        assert idx["left_hand_0"] == 91 and idx["right_hand_0"] == 112


def test_openpose_hands_and_round_trip(tmp_path):
    data, _ = hand_written("body25")
    left = [float(v) for i in range(21) for v in (10 + i, 20 + i, 0.9)]
    data["people"][0]["hand_left_keypoints_2d"] = left
    data["people"][0]["hand_right_keypoints_2d"] = [0.0] * 63
    data["people"].append({"pose_keypoints_2d": [0.0] * 75})  # a second, handless person
    (tmp_path / "h.json").write_text(json.dumps(data))
    people, fmt = read_openpose_json(tmp_path / "h.json")
    assert fmt == "body25_hands" and [p.shape for p in people] == [(67, 3), (67, 3)]
    idx = format_index(fmt)
    assert tuple(people[0][idx["left_hand_3"]]) == (13.0, 23.0, 0.9)
    write_openpose_json(tmp_path / "w.json", people, fmt)
    back, fmt2 = read_openpose_json(tmp_path / "w.json")
    assert fmt2 == fmt and all(np.array_equal(a, b) for a, b in zip(back, people, strict=True))


def test_bad_files_one_line_errors(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "nopeople.json").write_text('{"frames": []}')
    (tmp_path / "odd.json").write_text('{"people": [{"pose_keypoints_2d": [1, 2]}]}')
    (tmp_path / "n18.json").write_text(json.dumps({"people": [{"pose_keypoints_2d":
                                                                [0.0] * 54}]}))
    for name, words in (("bad", "not a keypoint JSON"), ("nopeople", "no \"people\""),
                        ("odd", "triples"), ("n18", "no known format"),
                        ("missing", "missing")):
        with pytest.raises(DataError) as e:
            read_openpose_json(tmp_path / f"{name}.json")
        assert words in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(DataError, match="format 'coco17' has 17"):
        detect_format(26, "coco17")


def _people_file(path, x):
    write_openpose_json(path, [np.tile([x, 2.0 * x, 0.8], (26, 1))], "halpe26")


def test_folder_layouts(tmp_path):
    # ours: keypoints/<camera>/<stem>_keypoints.json
    a = tmp_path / "a" / "keypoints"
    for cam in ("cam0", "cam1"):
        (a / cam).mkdir(parents=True)
        _people_file(a / cam / "000012_keypoints.json", 12.0)
    kp = KeypointFolder(a, ["cam0", "cam1"]).read(["000012"] * 2, [12, 12])
    assert kp.format == "halpe26" and kp.views[1][0][0, 0] == 12.0
    # OpenPose: <name>_<frame:012d>_keypoints.json
    b = tmp_path / "b" / "keypoints"
    for cam in ("cam0", "cam1"):
        (b / cam).mkdir(parents=True)
        for f in (3, 4):
            _people_file(b / cam / f"take_{f:012d}_keypoints.json", float(f))
    kp_b = KeypointFolder(b, ["cam0", "cam1"]).read(["000004"] * 2, [4, 4])
    assert kp_b.views[0][0][0, 0] == 4.0
    # Pose2Sim 0.10: pose/<video>_json/<video>_<frame:06d>.json
    c = tmp_path / "c" / "pose"
    for cam in ("cam01", "cam02"):
        (c / f"{cam}_json").mkdir(parents=True)
        _people_file(c / f"{cam}_json" / f"{cam}_{7:06d}.json", 7.0)
    kp_c = KeypointFolder(c, ["cam01", "cam02"]).read(["000007"] * 2, [7, 7])
    assert kp_c.views[1][0][0, 1] == 14.0
    # a missing camera and a missing frame: one line naming the fix
    with pytest.raises(DataError, match="no keypoint folder for camera 'cam9'") as e:
        KeypointFolder(a, ["cam0", "cam9"])
    assert "\n" not in str(e.value)
    with pytest.raises(DataError, match="no keypoint file for frame 5") as e:
        KeypointFolder(b, ["cam0", "cam1"]).read(["000005"] * 2, [5, 5])
    assert "\n" not in str(e.value)


# ------------------------------------------------------------------ the studio

SMALL = {"num_cameras": 8, "width": 320, "height": 240, "focal": 325.0}


def studio(name="synthetic_handshake", frames=4, cameras=8, **kp):
    reg = default_registry()
    cfg = {"name": name, "num_frames": frames, **SMALL, "num_cameras": cameras,
           "keypoints": {"format": "halpe26", **kp}}
    return reg, reg.build("dataset", cfg)


def test_generated_take_reads_back_identically(tmp_path):
    from framework.dataset_io import write_dataset

    reg, ds = studio(frames=4, cameras=4, noise_px=2.0)
    write_dataset(ds, tmp_path / "take", progress=False)
    assert (tmp_path / "take" / "keypoints" / "cam0" / "000000_keypoints.json").is_file()
    back = reg.build("dataset", {"name": "folder", "path": str(tmp_path / "take")})
    for i in (0, 3):
        a, b = ds[i].keypoints, back[i].keypoints
        assert a is not None
        assert b.format == a.format == "halpe26"
        for va, vb in zip(a.views, b.views, strict=True):
            assert len(va) == len(vb)
            assert all(np.array_equal(p, q) for p, q in zip(va, vb, strict=True))
    # a take whose keypoint camera is missing: one line at load when keypoints are asked
    # for; found by itself (auto), a warning and no keypoints
    (tmp_path / "take" / "keypoints" / "cam3").rename(tmp_path / "take" / "keypoints" / "x")
    with pytest.raises(DataError, match="cam3") as e:
        reg.build("dataset", {"name": "folder", "path": str(tmp_path / "take"),
                              "keypoints": "keypoints"})
    assert "\n" not in str(e.value)
    with pytest.warns(UserWarning, match="keypoints ignored"):
        auto = reg.build("dataset", {"name": "folder", "path": str(tmp_path / "take")})
    assert auto[0].keypoints is None


def test_synthetic_keypoints_are_the_body_points():
    from plugins.dataset.keypoint_synth import KeypointErrors, KeypointSynth

    _, ds = studio()
    exact = KeypointSynth(KeypointErrors(format="halpe26", noise_px=0, dropout=0,
                                         person_dropout=0, swap_rate=0, wrong_limb_rate=0,
                                         false_positive_rate=0, occluded_drop=0))
    X = exact.points3d(ds.skeletons, ds.params[0])
    idx = format_index("halpe26")
    eval_j = ds.eval_joints(0)
    assert np.allclose(X[:, idx["right_wrist"]], eval_j[:, 5])
    assert np.allclose(X[:, idx["left_ankle"]], eval_j[:, 14])
    kp = exact.frame(ds.skeletons, ds.params[0], ds.rig, None, 0)
    uv = ds.rig[2].project(X[1])
    assert any(np.allclose(p[:, :2], uv) for p in kp.views[2])


def _stages(reg, ds, blobs_cfg):
    info = SequenceInfo(name=ds.name, num_persons=ds.num_persons, fps=ds.fps,
                        bounds=ds.bounds())
    recon = reg.build("reconstruction", {"name": "visual_hull"})
    recon.prepare(ds.rig, info)
    blobs = reg.build("blobs", {"name": "keypoints", **blobs_cfg})
    blobs.prepare(ds.rig, info)
    return recon, blobs


def _run(recon, blobs, frame):
    res = FrameResult(frame=frame, silhouettes=frame.silhouettes)
    res.volume = recon(res)
    return blobs(res)


def _score(det, gt):
    """(identity accuracy, part accuracy, median error m) of the observed 3D blobs."""
    ok_id, ok_part, err = [], [], []
    for b in det.blobs3d:
        if not b.observed or len(b.persons) != 1:
            continue
        p = next(iter(b.persons))
        d = np.linalg.norm(gt.blobs - b.position, axis=2)  # [P,5]
        q, k = np.unravel_index(np.argmin(d), d.shape)
        ok_id.append(q + 1 == p)
        ok_part.append(PARTS[k] == b.part)
        err.append(d[p - 1, PARTS.index(b.part)])
    return float(np.mean(ok_id)), float(np.mean(ok_part)), float(np.median(err))


def test_plugin_on_a_studio_sequence_identity_and_parts():
    reg, ds = studio("synthetic_handshake", frames=12)
    # 320x240: half the studio's resolution, so half the plugin's pixel gate
    recon, blobs = _stages(reg, ds, {"fusion": {"max_reproj_px": 6.0}})
    scores, touching = [], []
    for i in range(9):  # up to the handshake
        fr = ds[i]
        scores.append(_score(_run(recon, blobs, fr), fr.gt))
        touching.append(fr.gt.touching)
    ids, parts, errs = np.array(scores).T
    apart = ~np.array(touching)
    assert apart.sum() >= 4 and ids[apart].min() == 1.0 and ids.mean() >= 0.97
    assert parts.mean() >= 0.95
    assert np.median(errs) < 0.03


def test_bystander_outside_the_volume_rejected_and_swap_does_not_flip():
    from plugins.dataset.keypoint_synth import KeypointErrors, KeypointSynth
    from plugins.pose.kinematics import Skeleton

    reg, ds = studio(noise_px=0.0, dropout=0.0, person_dropout=0.0, swap_rate=0.0,
                     false_positive_rate=0.0)
    fr = ds[0]
    recon, blobs = _stages(reg, ds, {})
    base = _run(recon, blobs, fr)
    # a bystander 2.6 m from the middle, beyond the capture volume, seen by every camera
    by = Skeleton(height=1.8)
    synth = KeypointSynth(KeypointErrors(format="halpe26", noise_px=0, dropout=0,
                                         person_dropout=0, swap_rate=0,
                                         false_positive_rate=0))
    far = by.rest_params((2.6, 0.3), yaw=np.pi)
    assert not (ds.bounds()[0, 0] <= 2.6 <= ds.bounds()[1, 0])
    extra = synth.frame([by], far[None], ds.rig, None, 0).views
    views = [list(a) + list(b) for a, b in zip(fr.keypoints.views, extra, strict=True)]
    fr.keypoints = Keypoints2D("halpe26", views)
    recon2, blobs2 = _stages(reg, ds, {})
    got = _run(recon2, blobs2, fr)
    X = synth.points3d([by], far[None])[0]
    for b in got.blobs3d:
        assert np.min(np.linalg.norm(X - b.position, axis=1)) > 0.3
    assert sorted((b.part, tuple(b.persons)) for b in got.blobs3d) == sorted(
        (b.part, tuple(b.persons)) for b in base.blobs3d)
    # left/right exchanged in one view for person 0 of that view: same 3D blobs
    fr = ds[0]
    idx = format_index("halpe26")
    pairs = [(i, idx["right_" + n[5:]]) for n, i in idx.items() if n.startswith("left_")]
    p = fr.keypoints.views[1][0]
    for a, b in pairs:
        p[[a, b]] = p[[b, a]]
    recon3, blobs3 = _stages(reg, ds, {})
    swapped = _run(recon3, blobs3, fr)
    A = {(b.part, tuple(b.persons)): b.position for b in base.blobs3d}
    B = {(b.part, tuple(b.persons)): b.position for b in swapped.blobs3d}
    assert A.keys() == B.keys()
    assert max(np.linalg.norm(A[k] - B[k]) for k in A) < 0.01
    blob2d = [b for b in swapped.blobs2d[1] if b.person == 0 and b.kind == "hand"]
    assert {b.part for b in blob2d} <= {"left_hand", "right_hand"}


def test_grouping_keeps_two_peoples_touching_hands_apart():
    """Two people's hands 2 cm apart, and in two of four views each person's 2D hand
    point sits on the other's hand (a wrong limb in contact): fused as one pool, a 3D
    hand draws on both people's 2D points; with the per-view person grouping every 3D
    hand comes from one person's 2D points."""
    reg, ds = studio(cameras=4, noise_px=0.0, dropout=0.0, person_dropout=0.0,
                     swap_rate=0.0, false_positive_rate=0.0)
    rig = ds.rig
    idx = format_index("halpe26")
    face = {"A": np.array([-0.5, 0.0, 1.65]), "B": np.array([0.5, 0.0, 1.62])}
    hand = {"A": np.array([0.0, 0.1, 1.0]), "B": np.array([0.0, 0.1, 1.02])}

    def person(view: int, who: str, hand_of: str) -> np.ndarray:
        p = np.zeros((len(FORMATS["halpe26"]), 3))
        f = rig[view].project(face[who][None])[0]
        for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear"):
            p[idx[n]] = (*f, 0.9)
        h = rig[view].project(hand[hand_of][None])[0]
        for n in ("right_wrist", "right_elbow"):  # the palm at the wrist (no forearm)
            p[idx[n]] = (*h, 0.9)
        return p

    views = [[person(v, "A", "B" if v < 2 else "A"), person(v, "B", "A" if v < 2 else "B")]
             for v in range(len(rig))]
    kp = Keypoints2D("halpe26", views)
    got = {}
    for grouping in (False, True):
        _, blobs = _stages(reg, ds, {"group_fusion": grouping})
        fused, persons, _ = blobs.fuse_persons(blobs.detect(kp), None)
        hands = [ps for b, ps in zip(fused, persons, strict=True) if b.kind == "skin"
                 and b.position[2] < 1.3]
        assert len(hands) == 2
        got[grouping] = [{j for _, j in ps} for ps in hands]
    assert any(len(js) == 2 for js in got[False])  # the pool mixes the two people
    assert all(len(js) == 1 for js in got[True])
    assert sorted(min(js) for js in got[True]) == [0, 1]


def test_missing_keypoints_one_line():
    reg = default_registry()
    ds = reg.build("dataset", {"name": "synthetic_handshake", "num_frames": 4, **SMALL,
                               "num_cameras": 4})
    recon, blobs = _stages(reg, ds, {})
    fr = ds[0]
    assert fr.keypoints is None  # off by default
    with pytest.raises(DataError, match="no keypoints") as e:
        _run(recon, blobs, fr)
    assert "\n" not in str(e.value)


def test_formats_are_unique_names():
    for fmt, names in FORMATS.items():
        assert len(set(names)) == len(names), fmt
