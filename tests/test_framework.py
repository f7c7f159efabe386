"""Registry, runner and evaluation hooks on a tiny scene with test plugins."""

from __future__ import annotations

import csv
import functools
import json
import sys

import numpy as np
import pytest

from framework.data import BlobDetections, GroundTruth, MultiViewFrame, Segmentation, VoxelVolume
from framework.errors import ConfigError
from framework.pipeline import frame_indices, load_frame_artefacts, run_pipeline, summarise
from framework.registry import Registry, hookimpl
from framework.stages import (
    BlobStage,
    Dataset,
    FrameResult,
    ReconstructionStage,
    SegmentationStage,
    SilhouetteStage,
)
from plugins.projection.amodal import Amodal
from tests.conftest import ring_cameras


def _sphere_labels(points: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    return (np.linalg.norm(points - center, axis=1) <= radius).astype(np.int16)


class SphereDataset(Dataset):
    """A sphere of radius 0.3 m moving along x, seen by 4 small cameras."""

    name = "sphere"
    num_persons = 1

    def __init__(self, num_frames: int = 5, radius: float = 0.3) -> None:
        self.rig = ring_cameras(n=4, size=(80, 60), focal=70.0)
        self.n, self.radius = num_frames, radius

    def __len__(self) -> int:
        return self.n

    def center(self, i: int) -> np.ndarray:
        return np.array([0.1 * i - 0.2, 0.0, 1.0])

    def __getitem__(self, i: int) -> MultiViewFrame:
        c = self.center(i)
        masks = []
        for cam in self.rig:
            u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
            o, d = cam.ray(np.stack([u.ravel(), v.ravel()], 1).astype(float))
            oc = o - c
            b = d @ oc
            disc = b * b - (oc @ oc - self.radius**2)
            masks.append((disc >= 0).reshape(cam.height, cam.width))
        masks = np.stack(masks)
        images = np.where(masks[..., None], 200, 30).astype(np.uint8).repeat(3, -1)

        # a partial, not a closure: picklable, as runner.overlap=process sends it
        label = functools.partial(_sphere_labels, center=c, radius=self.radius)
        gt = GroundTruth(label_maps=masks.astype(np.uint8), touching=(i == 2), label_points=label)
        return MultiViewFrame(i, i / 30.0, images, masks, gt)


class GivenMasks(SilhouetteStage):
    def __call__(self, result):
        return result.frame.silhouettes


class PointHull(ReconstructionStage):
    """Voxel grid over the bounds; keeps voxels whose centre projects inside all masks."""

    def __init__(self, resolution: int = 16) -> None:
        super().__init__()
        self.resolution = resolution
        self.resets = 0
        self.prepared = 0

    def prepare(self, rig, info):
        super().prepare(rig, info)
        self.prepared += 1
        lo, hi = info.bounds
        self.size = float((hi - lo).max() / self.resolution)
        self.origin = lo
        idx = np.indices((self.resolution,) * 3).reshape(3, -1).T
        self.idx = idx
        self.centers = lo + (idx + 0.5) * self.size

    def reset(self):
        self.resets += 1

    def __call__(self, result):
        keep = np.ones(len(self.centers), bool)
        for v, cam in enumerate(self.rig):
            uv = np.rint(cam.project(self.centers))
            ok = cam.in_image(uv)
            uvi = np.where(ok[:, None], uv, 0).astype(int)
            keep &= ok & result.silhouettes[v][uvi[:, 1], uvi[:, 0]]
        self.timings = {"carve": 0.5}
        return VoxelVolume(self.origin, self.size, (self.resolution,) * 3, self.idx[keep])


class NoBlobs(BlobStage):
    def __call__(self, result):
        return BlobDetections([[] for _ in range(result.frame.num_views)], [])


class AllOne(SegmentationStage):
    def __call__(self, result):
        return Segmentation(np.ones(len(result.volume), np.int16), (1,))


class SpherePlugins:
    """A plugin object (not a module) registering the test stages."""

    def __init__(self):
        self.hull = None

    @hookimpl
    def mvmocap_register(self, registry):
        def make_hull(resolution: int = 16):
            self.hull = PointHull(resolution)
            return self.hull

        registry.add("dataset", "sphere", SphereDataset, "a moving sphere")
        registry.add("silhouette", "given_test", GivenMasks, "dataset masks")
        registry.add("reconstruction", "point_hull", make_hull, "centre-projection hull")
        registry.add("blobs", "no_blobs", NoBlobs, "finds nothing")
        registry.add("segmentation", "all_one", AllOne, "everything is person 1")
        registry.add("projection", "amodal", Amodal, "the built-in amodal projection")

    @hookimpl
    def mvmocap_evaluate(self, result: FrameResult):
        if result.volume is None or result.frame.gt is None:
            return None
        lab = result.frame.gt.label_points(result.volume.centers)
        touching = result.frame.gt.touching
        return {"test.inside": float(np.mean(lab > 0)) if len(lab) else np.nan,
                "test.touching_only": 1.0 if touching else np.nan}


@pytest.fixture
def registry():
    reg = Registry(builtins=False, entry_points=False)
    plugins = SpherePlugins()
    reg.register_plugin(plugins, name="test")
    reg.test_plugins = plugins
    return reg


def base_cfg(**stages):
    cfg = {
        "seed": 0,
        "frames": {"start": 0, "stop": None, "step": 1},
        "dataset": {"name": "sphere", "num_frames": 5},
        "silhouette": {"name": "given_test"},
        "reconstruction": {"name": "point_hull", "resolution": 24},
        "blobs": {"name": "no_blobs"},
        "segmentation": {"name": "all_one"},
        "projection": {"name": "amodal"},
        "pose": {"name": "none"},
    }
    cfg.update(stages)
    return cfg


def test_registry_lists_and_rejects(registry):
    assert registry.names("segmentation") == ["all_one"]
    assert registry.get("dataset", "sphere").summary == "a moving sphere"
    with pytest.raises(ConfigError, match=r"unknown segmentation plugin 'nope'.*all_one"):
        registry.get("segmentation", "nope")
    with pytest.raises(ConfigError, match=r"'point_hull' has no parameter 'res'.*resolution"):
        registry.build("reconstruction", {"name": "point_hull", "res": 3})
    with pytest.raises(ConfigError, match="unknown stage"):
        registry.add("colour", "x", AllOne)
    with pytest.raises(ConfigError, match="reserved"):
        registry.add("segmentation", "none", AllOne)
    assert registry.get("reconstruction", "point_hull").parameters() == {"resolution": 16}


def test_late_registration_is_historic(registry):
    class Late:
        @hookimpl
        def mvmocap_register(self, registry):
            registry.add("segmentation", "late", AllOne, "registered after start-up")

    registry.register_plugin(Late(), name="late")
    assert "late" in registry.names("segmentation")


def test_runner_writes_files_times_and_metrics(registry, tmp_path):
    summary = run_pipeline(base_cfg(), tmp_path, registry=registry, progress=False,
                           keep_results=True, save_artefacts=True)
    hull = registry.test_plugins.hull
    assert hull.prepared == 1 and hull.resets == 1
    assert len(summary.rows) == 5
    for name in ("config.yaml", "frames.csv", "metrics.json"):
        assert (tmp_path / name).is_file()
    rows = list(csv.DictReader(open(tmp_path / "frames.csv")))
    assert [float(r["frame"]) for r in rows] == [0, 1, 2, 3, 4]
    for key in ("time_ms.silhouette", "time_ms.reconstruction", "time_ms.segmentation",
                "time_ms.projection", "time_ms.reconstruction.carve", "test.inside"):
        assert key in rows[0], key
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["frames"] == 5
    assert metrics["time_ms.reconstruction.carve"] == 0.5
    # the hull contains the sphere: most kept voxel centres are inside it
    assert 0.3 < metrics["test.inside"] <= 1.0
    # touching-only metric is NaN elsewhere, so its mean is over frame 2 alone
    assert metrics["test.touching_only"] == 1.0
    # projection produced a mask per person, inside the silhouettes
    res = summary.results[2]
    assert set(res.masks) == {1}
    m = res.masks[1]
    assert m.any() and not (m & ~res.silhouettes).any()
    assert (m.sum() / res.silhouettes.sum()) > 0.5
    assert res.poses is None  # pose stage is 'none'
    art = load_frame_artefacts(tmp_path / "frames" / "000002.npz")
    np.testing.assert_array_equal(art["voxel_indices"], res.volume.indices)
    np.testing.assert_array_equal(art["labels"], res.segmentation.labels)
    assert art["blob_positions"].shape == (0, 3) and "pose_params" not in art


def test_runner_frames_slice_and_stop_at_none(registry, tmp_path):
    cfg = base_cfg(frames={"start": 1, "stop": None, "step": 2},
                   segmentation={"name": "none"}, reconstruction={"name": "point_hull"})
    with pytest.raises(ConfigError, match="projection plugin 'amodal' needs segmentation"):
        run_pipeline(cfg, None, registry=registry, progress=False)
    cfg["projection"] = {"name": "none"}
    summary = run_pipeline(cfg, None, registry=registry, progress=False, keep_results=True)
    assert [r["frame"] for r in summary.rows] == [1.0, 3.0]
    assert summary.results[0].volume is not None
    assert summary.results[0].segmentation is None and summary.results[0].masks is None
    with pytest.raises(ConfigError, match="frames.step"):
        frame_indices(4, {"step": 0})


def test_a_disabled_stage_is_skipped_when_nothing_needs_it(registry):
    # all_one and the amodal projection read the volume and the segmentation only
    cfg = base_cfg(blobs={"name": "none"}, frames={"start": 0, "stop": 2, "step": 1})
    summary = run_pipeline(cfg, None, registry=registry, progress=False, keep_results=True)
    r = summary.results[0]
    assert r.blobs is None and r.segmentation is not None and r.masks[1].any()
    assert "time_ms.blobs" not in summary.rows[0]


def test_runner_is_deterministic(registry):
    a = run_pipeline(base_cfg(), None, registry=registry, progress=False)
    b = run_pipeline(base_cfg(), None, registry=registry, progress=False)
    assert a.metrics["test.inside"] == b.metrics["test.inside"]


def test_summarise_medians_and_means():
    rows = [{"frame": 0.0, "time_ms.a": 1.0, "m": 1.0}, {"frame": 1.0, "time_ms.a": 5.0,
            "m": np.nan}, {"frame": 2.0, "time_ms.a": 2.0, "m": 3.0}]
    s = summarise(rows)
    assert s["time_ms.a"] == 2.0 and s["m"] == 2.0 and s["frames"] == 3.0


def test_entry_point_discovery(tmp_path, monkeypatch):
    """A distribution on sys.path with an ``mvmocap`` entry point is found and runs."""
    from tests.test_cli import install_third_party

    install_third_party(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry(builtins=False, entry_points=True)
    assert "plane_split" in reg.names("segmentation")
    assert reg.get("segmentation", "plane_split").parameters() == {"offset": 0.0}
    sys.modules.pop("mvmocap_plane_split", None)


def test_parameters_forwarded_to_a_base_class_are_validated():
    """A plugin that forwards **kwargs to its base takes (and checks) the base's params."""

    class Base(SegmentationStage):
        def __init__(self, *, eps: float = 0.02, k: float = 1.0, seed: int = 0) -> None:
            super().__init__()
            self.eps, self.k, self.seed = eps, k, seed

        def __call__(self, result):
            return Segmentation(np.ones(len(result.volume), np.int16), (1,))

    class Child(Base):
        def __init__(self, mode: str = "a", **common) -> None:
            super().__init__(**common)
            self.mode = mode

    reg = Registry(builtins=False, entry_points=False)
    reg.add("segmentation", "child", Child, "inherits eps and k")
    spec = reg.get("segmentation", "child")
    assert spec.parameters() == {"mode": "a", "eps": 0.02, "k": 1.0}
    assert not spec.accepts_any()
    obj = reg.build("segmentation", {"name": "child", "k": 3.0, "mode": "b"}, seed=5)
    assert (obj.k, obj.eps, obj.mode) == (3.0, 0.02, "b")
    assert obj.seed == 5  # the run seed reaches a base that declares it
    with pytest.raises(ConfigError, match=r"no parameter 'kk'; it accepts: mode, eps, k"):
        reg.build("segmentation", {"name": "child", "kk": 3.0})
