"""The varied studio: every appearance and capture parameter changes the images the way it
says, the seeded draw is deterministic and in range, ground truth stays consistent, and
the default studio datasets render the same images as before the variations existed."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from framework.registry import default_registry
from plugins.dataset import motions, variations
from plugins.dataset.studio_render import skin_rgb
from plugins.dataset.synthetic import SyntheticStudio
from plugins.pose.kinematics import Skeleton


def build(name: str = "synthetic_handshake", **params):
    return default_registry().build("dataset", {"name": name, **params}, seed=0)


@functools.cache
def _handshake() -> tuple[list[Skeleton], np.ndarray]:
    sks = [Skeleton(height=1.75), Skeleton(height=1.65)]
    return sks, motions.SEQUENCES["handshake"](sks, 4)  # the contact solve: once


def small(**params) -> SyntheticStudio:
    """The 4-frame handshake at 4 cameras 200x150, no sensor noise (motion solved once)."""
    sks, prm = _handshake()
    kw = {"num_cameras": 4, "width": 200, "height": 150, "focal": 200.0, "noise_std": 0.0}
    return SyntheticStudio("small", sks, prm, 10.0, 0, **{**kw, **params})


@functools.cache
def _default(name: str) -> SyntheticStudio:
    return build(name)


def changed(a: np.ndarray, b: np.ndarray, tol: int = 8) -> np.ndarray:
    """[N,H,W] pixels where two renders differ by more than ``tol`` in some channel."""
    return (np.abs(a.astype(int) - b.astype(int)) > tol).any(axis=-1)


# ------------------------------------------------------------------ default studio unchanged

# The default studio's frames, summarised (``_summary``) in tests/data/default_studio.npz:
# exact hashes of the images differ between CPUs (numpy's vectorised sin/exp/sqrt differ
# in the last bits between instruction sets), so the reference holds per-view block means
# and label counts, compared with tolerances far below any change a person could see.
# Rewrite it only for an intended change of the default studio:
#     python -m tests.test_varied_studio
REFERENCE = Path(__file__).parent / "data" / "default_studio.npz"
DEFAULT_FRAMES = (("synthetic_handshake", 0), ("synthetic_handshake", 7), ("synthetic_kick", 10))
BLOCK = 16


def _summary(name: str, index: int) -> dict[str, np.ndarray]:
    """Block means [N,H/16,W/16,3] of the images, label pixel counts [N,L] and block means
    of the plate, float64."""
    ds = _default(name)
    f = ds[index]

    def blocks(img: np.ndarray) -> np.ndarray:
        n, h, w, c = img.shape
        return img.reshape(n, h // BLOCK, BLOCK, w // BLOCK, BLOCK, c).astype(np.float64) \
            .mean(axis=(2, 4))

    labels = f.gt.label_maps
    counts = np.stack([np.bincount(v.ravel(), minlength=4)[:4] for v in labels])
    return {"images": blocks(f.images), "labels": counts.astype(np.float64),
            "plate": blocks(ds.background())}


@pytest.mark.parametrize("name,index", DEFAULT_FRAMES)
def test_default_studio_renders_the_same_images(name, index):
    ref = np.load(REFERENCE)
    got = _summary(name, index)
    key = f"{name}_{index}"
    # a block mean moves by well under 0.5 grey levels from rounding; a changed colour,
    # light, pose or camera moves many by tens
    np.testing.assert_allclose(got["images"], ref[f"{key}_images"], atol=0.5, rtol=0)
    np.testing.assert_allclose(got["plate"], ref[f"{key}_plate"], atol=0.5, rtol=0)
    # label pixels per person and view: within 0.2 % (edge pixels of the silhouettes)
    np.testing.assert_allclose(got["labels"], ref[f"{key}_labels"], rtol=2e-3, atol=20)


# ------------------------------------------------------------------ the draw


def test_draw_is_deterministic_and_in_range():
    draws = [variations.draw(v) for v in range(60)]
    assert draws == [variations.draw(v) for v in range(60)]
    assert draws[0] != draws[1]
    for p in draws:
        assert 6 <= p["num_cameras"] <= 16
        assert 640 <= p["width"] <= 1920 and 480 <= p["height"] <= 1080
        assert p["plate"] is False
        assert p["motion"] in variations.MOTIONS
    assert {p["motion"] for p in draws} == set(variations.MOTIONS)
    assert {p["layout"] for p in draws} == {"ring", "mixed"}
    assert any(p["distortion"][0] != 0 for p in draws)
    skins = np.array([np.mean(lk["skin"]) for p in draws for lk in p["appearance"]])
    assert skins.min() < 70 and skins.max() > 220  # very dark to very light
    shoes = {tuple(lk["shoe"]) for p in draws for lk in p["appearance"]}
    assert tuple(float(c) for c in variations.SHOES["black"]) in shoes
    assert tuple(float(c) for c in variations.SHOES["white"]) in shoes
    looks = [lk for p in draws for lk in p["appearance"]]
    assert any(lk["bare_arms"] for lk in looks) and any(lk["bare_torso"] for lk in looks)
    assert {lk["shirt_pattern"] for lk in looks} == set(("none", "stripes", "checks"))


def test_skin_ramp_spans_very_light_to_very_dark():
    assert np.mean(skin_rgb(0.0)) > 220 and np.mean(skin_rgb(1.0)) < 50
    means = [np.mean(skin_rgb(t)) for t in np.linspace(0, 1, 11)]
    assert np.all(np.diff(means) < 0)
    with pytest.raises(ValueError, match="skin tone"):
        skin_rgb(1.5)


def test_varied_dataset_is_deterministic_and_overridable():
    kw = {"variation": 6, "num_cameras": 3, "width": 160, "height": 120, "num_frames": 4}
    a, b = build("synthetic_varied", **kw), build("synthetic_varied", **kw)
    fa, fb = a[1], b[1]
    assert np.array_equal(fa.images, fb.images)
    assert np.array_equal(fa.gt.label_maps, fb.gt.label_maps)
    assert len(a.rig) == 3 and a.rig[0].size == (160, 120)
    # another variation; a drawn parameter overridden, the rest of the draw stays
    other = build("synthetic_varied", **{**kw, "variation": 7}, light_gain=0.5)
    assert other.variation["motion"] == variations.draw(7)["motion"]
    assert other.variation["light_gain"] == 0.5
    assert other.variation["backdrop"] == variations.draw(7)["backdrop"]
    assert not np.array_equal(other[1].images, fa.images)


def test_varied_take_no_plate_people_in_every_view_from_frame_0_and_mixed_rig():
    ds = build("synthetic_varied", variation=1, width=240, height=180, num_frames=4)
    assert ds.background() is None  # no clean plate in the draw
    p = variations.draw(1)
    assert len(ds.rig) == p["num_cameras"] and p["layout"] == "mixed"
    heights = ds.rig.centers[:, 2]
    assert heights.max() - heights.min() > 0.5  # mixed heights
    d = np.linalg.norm(ds.rig.centers[:, :2] - ds.bounds()[:, :2].mean(0), axis=1)
    assert d.max() - d.min() > 0.3  # and distances
    for cam in ds.rig:
        assert np.allclose(cam.dist, p["distortion"])
    labels = ds[0].gt.label_maps
    for person in (1, 2):
        assert ((labels == person).sum(axis=(1, 2)) > 20).all()


# ------------------------------------------------------------------ each parameter


def test_skin_tone_darkens_skin_pixels_only():
    light, dark = small(skin_tone=0.0)[2], small(skin_tone=1.0)[2]
    diff = changed(light.images, dark.images)
    assert diff.sum() > 100
    assert np.array_equal(light.gt.label_maps, dark.gt.label_maps)
    assert (light.gt.label_maps[diff] > 0).all()  # only body pixels change
    assert light.images[diff].mean() > dark.images[diff].mean() + 100
    # one tone per person: only person 2's skin changes
    mixed = small(skin_tone=[0.0, 1.0])[2]
    d2 = changed(light.images, mixed.images)
    assert d2.any() and (light.gt.label_maps[d2] == 2).all()


@pytest.mark.parametrize("shoe", [(20, 20, 20), (240, 240, 240), skin_rgb(0.5)])
def test_shoe_colours(shoe):
    base = small()[1]
    f = small(appearance=[{"shoe": list(shoe)}, {}])[1]
    diff = changed(base.images, f.images)
    assert diff.sum() > 10 and (base.gt.label_maps[diff] == 1).all()
    # shaded shoe pixels: a positive multiple of the albedo, so the same chromaticity
    px = f.images[diff].astype(float)
    chroma = px / np.maximum(px.sum(1, keepdims=True), 1)
    ref = np.asarray(shoe, float) / sum(shoe)
    assert np.abs(np.median(chroma, axis=0) - ref).max() < 0.03


@pytest.mark.parametrize("pattern", ["stripes", "checks"])
def test_clothing_pattern_is_a_texture_on_the_shirt(pattern):
    look = {"shirt": [200, 40, 40], "pattern_rgb": [240, 240, 240], "pattern_period": 0.1}
    plain = small(appearance=[look, {}])[2]
    blue = small(appearance=[{**look, "shirt": [40, 40, 200]}, {}])[2]
    shirt = changed(plain.images, blue.images)  # person 1's shirt pixels
    f = small(appearance=[{**look, "shirt_pattern": pattern}, {}])[2]
    white = changed(plain.images, f.images) & shirt
    share = white.sum() / shirt.sum()
    assert 0.2 < share < 0.8  # about half the shirt in the second colour
    px = f.images[white].astype(float)
    assert (px.min(axis=1) > 0.6 * px.max(axis=1)).mean() > 0.9  # white-ish, not red


def test_bare_arms_and_torso_show_skin():
    look = {"shirt": [40, 70, 160]}
    dressed = small(appearance=[look, {}])[2]
    arms = small(appearance=[{**look, "bare_arms": True}, {}])[2]
    torso = small(appearance=[{**look, "bare_torso": True}, {}])[2]
    d_arms = changed(dressed.images, arms.images)
    d_torso = changed(dressed.images, torso.images)
    assert d_arms.sum() > 20 and d_torso.sum() > 2 * d_arms.sum()
    for f, d in ((arms, d_arms), (torso, d_torso)):
        px = f.images[d].astype(float)
        assert np.median(px[:, 0] / np.maximum(px[:, 2], 1)) > 1.4  # skin: red over blue


def test_lighting_gain_cast_exposure_and_flicker():
    base = small()
    ref = base[1].images.astype(float)
    dim = small(light_gain=0.5)[1].images.astype(float)
    assert abs(dim.mean() / ref.mean() - 0.5) < 0.01
    warm = small(light_cast=[1.2, 1.0, 0.8])[1].images.astype(float)
    assert warm[..., 0].mean() > 1.15 * ref[..., 0].mean()
    assert warm[..., 2].mean() < 0.85 * ref[..., 2].mean()
    exp = small(exposure_spread=0.3)[1].images.astype(float)
    ratios = exp.mean(axis=(1, 2, 3)) / ref.mean(axis=(1, 2, 3))
    assert ratios.max() / ratios.min() > 1.1  # cameras differ in exposure
    wb = small(white_balance_spread=0.1)[1].images.astype(float)
    rb = wb[..., 0].mean(axis=(1, 2)) / wb[..., 2].mean(axis=(1, 2))
    assert rb.max() / rb.min() > 1.03
    flick = small(flicker=0.1, flicker_period=8.0)
    means = [flick[i].images.mean() for i in range(4)]
    steady = [base[i].images[:, :20, :20].mean() for i in range(4)]
    assert np.ptp(means) > 2.0 and np.ptp(steady) == 0.0
    assert np.array_equal(flick[3].images, small(flicker=0.1, flicker_period=8.0)[3].images)


def test_distractor_and_clutter_visible_but_not_in_ground_truth():
    base = small(textured_background=False)
    scene = small(textured_background=False, distractor=True, clutter=6, scene_seed=3)
    fb, fs = base[0], scene[0]
    diff = changed(fb.images, fs.images)
    assert diff.sum() > 200  # static objects in the images
    assert np.array_equal(fb.gt.label_maps, fs.gt.label_maps)  # but not persons
    pts = np.random.default_rng(0).uniform([-6, -6, 0], [6, 6, 2], (2000, 3))
    assert np.array_equal(fb.gt.label_points(pts), fs.gt.label_points(pts))
    assert (fs.gt.label_maps[diff] == 0).all()
    # the distractor alone: skin-coloured person-like pixels in the background
    dis = small(textured_background=False, distractor=True, scene_seed=3)[0]
    assert changed(fb.images, dis.images).sum() > 50
    # the plate holds the static scene (people absent), and plate=false removes it
    assert changed(scene.background(), base.background()).sum() > 200
    assert small(plate=False).background() is None


def test_room_backdrop_is_textured_3d_and_consistent():
    room = small(backdrop="room", scene_seed=1)
    plate = room.background()
    assert plate.std() > 20  # tiles, walls: a textured backdrop
    f = room[0]
    assert np.array_equal(f.gt.label_maps, small()[0].gt.label_maps)
    # people drawn over the room where labelled; the room elsewhere (noise 0)
    bg = f.gt.label_maps == 0
    assert np.array_equal(f.images[bg], plate[bg])


def test_ground_truth_label_maps_match_the_bodies():
    ds = build("synthetic_varied", variation=4, num_cameras=4, width=240, height=160,
               num_frames=4)
    f = ds[2]
    bodies = ds.bodies(2)
    for k, cam in enumerate(ds.rig):
        lab = f.gt.label_maps[k]
        v, u = np.nonzero(lab)
        pick = np.random.default_rng(k).choice(len(u), size=min(100, len(u)), replace=False)
        o, d = cam.ray(np.stack([u[pick], v[pick]], 1).astype(float))
        # march each labelled pixel's ray: the first body point on it is the labelled person
        ts = np.linspace(0.5, 15.0, 1500)
        pts = o[None, None] + ts[None, :, None] * d[:, None, :] if o.ndim == 1 else (
            o[:, None, :] + ts[None, :, None] * d[:, None, :])
        who = bodies.label_points(pts.reshape(-1, 3)).reshape(len(pick), len(ts))
        first = np.array([row[np.flatnonzero(row)[0]] if row.any() else 0 for row in who])
        assert (first == lab[v[pick], u[pick]]).mean() > 0.97


# ------------------------------------------------------------------ the benchmark script


def test_generalisation_script_writes_its_tables(tmp_path):
    import csv
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "generalisation.py"
    spec = importlib.util.spec_from_file_location("generalisation", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert len(mod.VARIATIONS) >= 20
    assert all(variations.draw(v)["num_cameras"] >= 6 for v in mod.VARIATIONS)
    tiny = ["dataset.motion=handshake", "dataset.num_frames=4", "dataset.num_cameras=6",
            "dataset.width=200", "dataset.height=150", "pose=none"]
    rc = mod.main(["--variations", "2", "--frames", "2", "--no-sheet", "--out", str(tmp_path),
                   "--pipeline", "silhouette=given", "--set", *tiny])
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "generalisation.csv")))
    assert [r["variation"] for r in rows] == ["2", "median", "worst"]
    assert float(rows[0]["silhouette.iou"]) == 1.0  # given silhouettes
    assert 0.5 < float(rows[0]["segmentation.voxel_accuracy"]) <= 1.0
    assert (tmp_path / "generalisation.md").read_text().count("| 2 |") == 1
    assert (tmp_path / "generalisation.png").stat().st_size > 1000
    # a stage parameter that does not exist stops before any run, exit status 2
    assert mod.main(["--variations", "2", "--out", str(tmp_path), "--pipeline",
                     "blobs.no_such_key=1"]) == 2


if __name__ == "__main__":  # rewrite the default studio's reference summary
    out = {f"{n}_{i}_{k}": v for n, i in DEFAULT_FRAMES for k, v in _summary(n, i).items()}
    np.savez_compressed(REFERENCE, **out)
    print(f"wrote {REFERENCE}")
