"""Colour classes learned from the take (``blobs=example_based blobs.model=auto``).

Small studio takes (6 cameras, 320x240, 8 frames) with appearance overrides: skin and
shoe colours the hand-set thresholds of ``skin_color`` miss, and a skin-coloured shirt
(bare arms and torso) where faces and hands must be told from other skin by geometry.
"""

from __future__ import annotations

import numpy as np
import pytest

from framework.cli import main
from framework.data import PARTS
from framework.pipeline import run_pipeline
from framework.registry import default_registry

SMALL = {"num_cameras": 6, "width": 320, "height": 240, "focal": 325.0, "num_frames": 8}
LOOKS = {
    # very dark skin, black shoes
    "dark": [{"skin": [62, 40, 30], "shoe": [22, 22, 24]},
             {"skin": [75, 48, 35], "shoe": [18, 18, 18]}],
    # very light skin, white shoes
    "light": [{"skin": [250, 228, 214], "shoe": [240, 240, 236]},
              {"skin": [246, 222, 206], "shoe": [235, 235, 235]}],
    # a skin-coloured shirt: bare arms and torso
    "bare": [{"shirt": [220, 170, 130]}, {"shirt": [220, 170, 130]}],
}


def _dataset(look: str) -> dict:
    return {"name": "synthetic_handshake", **SMALL, "appearance": LOOKS[look]}


def _run(look: str, blobs: dict, keep: bool = False):
    cfg = {"seed": 0, "dataset": _dataset(look), "silhouette": {"name": "given"},
           "reconstruction": {"name": "visual_hull"}, "blobs": blobs,
           "segmentation": {"name": "graph_cut"}}
    return run_pipeline(cfg, out_dir=None, progress=False, keep_results=keep)


@pytest.fixture(scope="module", autouse=True)
def _studio():
    if "synthetic_handshake" not in default_registry().names("dataset"):
        pytest.skip("synthetic studio not available")


@pytest.mark.parametrize("look", ["dark", "light"])
def test_learned_colours_find_what_the_thresholds_miss(look: str) -> None:
    old = _run(look, {"name": "skin_color"}).metrics
    new = _run(look, {"name": "example_based", "model": "auto"}).metrics
    assert old["blobs.recall"] < 0.4  # the hand-set thresholds miss these colours
    assert new["blobs.recall"] >= 0.75
    assert new["blobs.recall"] >= old["blobs.recall"] + 0.4
    assert new["blobs.part_accuracy"] >= 0.75  # light: 0.80 (white shoes and light skin meet)
    assert new["segmentation.voxel_accuracy"] >= 0.99


def test_bare_skin_does_not_become_hands_or_faces() -> None:
    """Shirt = skin colour: torso and arms are skin. The learned model says so, and the
    skin blobs that stay are at faces and hands; without the geometry they are not."""
    from plugins.blobs.learn_colours import learn_model

    ds = default_registry().build("dataset", _dataset("bare"), seed=0)
    model, _ = learn_model(ds.rig, ds.info(0))
    assert model.bare_skin
    s = _run("bare", {"name": "example_based", "model": "auto"}, keep=True)
    m = s.metrics
    assert m["blobs.part_accuracy"] >= 0.95
    assert m["blobs.error_mm"] <= 40.0
    skin_seen = 0
    for res in s.results:
        true = res.frame.gt.blobs  # [P,5,3], ids already matched to the estimate
        for b in res.blobs.blobs3d:
            if not (b.observed and b.kind == "skin" and b.part in PARTS and len(b.persons) == 1):
                continue
            p = next(iter(b.persons))
            skin_seen += 1
            # at its own face or hand, not on an arm or the chest
            assert np.linalg.norm(b.position - true[p - 1, PARTS.index(b.part)]) < 0.1
    assert skin_seen > 0  # faces are still found (top of the person)
    off = _run("bare", {"name": "example_based", "model": "auto",
                        "skin_geometry": False}).metrics
    assert off["blobs.part_accuracy"] < m["blobs.part_accuracy"] or (
        off["blobs.error_mm"] > m["blobs.error_mm"] + 10)


def test_model_file_round_trip(tmp_path) -> None:
    from plugins.blobs.example_based import ExampleBasedBlobs
    from plugins.blobs.learn_colours import ColourModel, learn_model

    ds = default_registry().build("dataset", _dataset("dark"), seed=0)
    model, prev = learn_model(ds.rig, ds.info(0))
    path = model.save(tmp_path / "dark.npz")
    back = ColourModel.load(path)
    for k in ("skin", "shoe"):
        assert np.array_equal(back.tables[k], model.tables[k])
        assert model.tables[k].any()
    assert back.bare_skin == model.bare_skin and back.meta["frames"] == model.meta["frames"]
    img = prev["frame"].images[0]
    for k, mask in model.classify(img).items():
        assert np.array_equal(back.classify(img)[k], mask)
    stage = ExampleBasedBlobs(model=str(path))  # blobs.model=FILE
    assert np.array_equal(stage.classify(img)["skin"], model.classify(img)["skin"])
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a model")
    from framework.errors import DataError
    with pytest.raises(DataError, match="not a colour model"):
        ColourModel.load(bad)
    with pytest.raises(DataError, match="no such file"):
        ExampleBasedBlobs(model=str(tmp_path / "missing.npz"))


def test_colours_command_writes_and_refuses_to_overwrite(tmp_path) -> None:
    out = tmp_path / "model.npz"
    args = ["colours", "synthetic_handshake", *(f"{k}={v}" for k, v in SMALL.items()),
            "--out", str(out)]
    assert main(args) == 0
    assert out.is_file() and out.with_suffix(".png").is_file()
    before = out.read_bytes()
    assert main(args) == 2  # exists: refused, untouched
    assert out.read_bytes() == before
    sheet = out.with_suffix(".png")
    out.unlink()
    assert main(args) == 2  # the sheet alone also blocks
    assert sheet.is_file()
    assert main([*args, "--force"]) == 0 and out.is_file()
    assert main(["colours", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


def test_auto_without_look_ahead_falls_back_to_the_sample_colours(rig) -> None:
    from framework.stages import SequenceInfo
    from plugins.blobs.example_based import ExampleBasedBlobs

    stage = ExampleBasedBlobs(model="auto")
    info = SequenceInfo("live", 2, 30.0, np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]]))
    with pytest.warns(UserWarning, match="no look-ahead"):
        stage.prepare(rig, info)  # a live source: SequenceInfo.frame is None
    assert stage.model is None
    skin = np.full((4, 4, 3), (220, 170, 130), np.uint8)  # the studio palette's skin
    assert stage.classify(skin)["skin"].all()


def test_a_head_cut_off_at_the_neck_is_no_speck() -> None:
    """A hull piece below ``SPECK_SHARE`` of the largest is a ghost speck and its blobs
    are dropped, unless it starts at most ``HEAD_GAP`` above the top of a body beneath
    it (a head whose neck two views lost): the face blob on it stays; the same piece
    1 m beside the body, or 0.5 m above it, goes."""
    from framework.data import Blob3D, VoxelVolume
    from plugins.blobs.example_based import ExampleBasedBlobs

    ix, iy, iz = np.meshgrid(np.arange(6), np.arange(6), np.arange(26), indexing="ij")
    body = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1)  # 0.3 x 0.3 x 1.3 m
    hx, hy, hz = np.meshgrid(np.arange(2, 4), np.arange(2, 4), np.arange(3), indexing="ij")
    head = np.stack([hx.ravel(), hy.ravel(), hz.ravel()], axis=1)  # 12 voxels < 2 %

    def vol(offset) -> VoxelVolume:
        return VoxelVolume(np.array([-0.15, -0.15, 0.0]), 0.05, (30, 6, 40),
                           np.concatenate([body, head + np.asarray(offset)]))

    def face(x: float, z: float) -> Blob3D:
        return Blob3D(np.array([x, 0.0, z]), "unknown", set(), "skin", (0, 1))

    stage = ExampleBasedBlobs(skin_geometry=True)
    hand = face(0.0, 0.8)
    on_neck = vol((0, 0, 28))  # starts 0.1 m over the body's top (1.275 -> 1.425)
    assert len(stage.sort_fused([hand, face(0.0, 1.47)], on_neck)) == 2
    beside = vol((20, 0, 28))  # the same piece 1 m away
    assert stage.sort_fused([hand, face(1.0, 1.47)], beside) == [hand]
    above = vol((0, 0, 36))  # 0.5 m over the body's top
    assert stage.sort_fused([hand, face(0.0, 1.87)], above) == [hand]


def test_skin_at_the_feet_becomes_a_foot() -> None:
    """Bare feet have the skin colour: with the position rules a fused skin blob low on
    its person (below ``foot_height`` of the voxels' height there) is a shoe blob, a
    hand at hip height stays skin, and a skin foot on top of a shoe blob is that shoe."""
    from framework.data import Blob3D, VoxelVolume
    from plugins.blobs.example_based import ExampleBasedBlobs

    # one person's column of voxels: 0.3 x 0.3 m, 1.7 m tall, 5 cm voxels
    ix, iy, iz = np.meshgrid(np.arange(6), np.arange(6), np.arange(34), indexing="ij")
    body = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1)
    vol = VoxelVolume(np.array([-0.15, -0.15, 0.0]), 0.05, (30, 6, 34), body)
    # the same with a ghost speck (2 voxels, a skin-coloured object) 1 m away
    specked = VoxelVolume(vol.origin, 0.05, (30, 6, 34),
                          np.concatenate([body, [[26, 2, 10], [26, 2, 11]]]))

    def blob(z: float, kind: str, x: float = 0.0) -> Blob3D:
        return Blob3D(np.array([x, 0.0, z]), "unknown", set(), kind, (0, 1))

    stage = ExampleBasedBlobs(skin_geometry=True)
    out = stage.sort_fused([blob(0.05, "skin"), blob(0.8, "skin"), blob(1.6, "skin"),
                            blob(0.06, "skin", 0.1), blob(0.05, "shoe", 0.12)], vol)
    assert [(b.kind, round(float(b.position[2]), 2)) for b in out] == [
        ("shoe", 0.05), ("skin", 0.8), ("skin", 1.6), ("shoe", 0.05)]
    on_speck = blob(0.55, "skin", 1.16)
    kept = stage.sort_fused([blob(0.8, "skin"), on_speck], specked)
    assert [round(float(b.position[0]), 2) for b in kept] == [0.0]
    # without the position rules (the studio's sample colours) nothing changes
    off = ExampleBasedBlobs(skin_geometry=False)
    same = [blob(0.05, "skin"), blob(0.8, "skin")]
    assert off.sort_fused(same, vol) == same
    assert ExampleBasedBlobs(skin_geometry=True, foot_height=0.0).sort_fused(same, vol) == same
