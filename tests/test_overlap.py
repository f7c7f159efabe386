"""``runner.overlap``: the upstream stages one frame ahead on a worker thread give the plain
loop's results, keep each stage on one thread in frame order, honour the guard and pass
errors on."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from framework.cli import compose
from framework.pipeline import run_pipeline
from framework.stages import BlobStage, ReconstructionStage
from tests.test_framework import base_cfg, registry  # noqa: F401  (the fixture)

TINY = ["dataset.num_frames=4", "dataset.num_cameras=4", "dataset.width=160",
        "dataset.height=120", "dataset.focal=162", "output.progress=false",
        "reconstruction.resolution=32", "pose.particles.torso=30", "pose.particles.arms=20",
        "pose.particles.legs=20", "pose.rounds.torso=1", "pose.rounds.arms=1",
        "pose.rounds.legs=1", "pose.init_rounds=2"]


def _run(overrides: list[str]):
    cfg = compose(TINY + overrides)
    return run_pipeline(cfg, None, progress=False, keep_results=True)


def test_overlap_gives_the_plain_loops_results_on_the_studio():
    plain, ahead = _run(["runner.overlap=false"]), _run(["runner.overlap=true"])
    assert len(plain.results) == len(ahead.results) == 4
    for a, b in zip(plain.results, ahead.results, strict=True):
        np.testing.assert_array_equal(a.volume.indices, b.volume.indices)
        np.testing.assert_array_equal(a.segmentation.labels, b.segmentation.labels)
        np.testing.assert_array_equal([x.position for x in a.blobs.blobs3d],
                                      [x.position for x in b.blobs.blobs3d])
        for p, q in zip(a.poses, b.poses, strict=True):
            np.testing.assert_array_equal(p.params, q.params)
        for k in a.masks:
            np.testing.assert_array_equal(a.masks[k], b.masks[k])
    keys = [k for k in plain.metrics if not k.startswith("time_ms")]
    assert {k: plain.metrics[k] for k in keys} == {k: ahead.metrics[k] for k in keys}
    assert all(r["time_ms.wall"] > 0 for r in ahead.rows)


class _Recorder:
    """Which thread called a stage on which frame."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []

    def note(self, result) -> None:
        self.calls.append((int(result.frame.index), threading.get_ident()))


def _register(registry, hull_cls, blob_cls):  # noqa: F811
    made = {}

    def make(cls, key):
        def build(**kw):
            made[key] = cls(**kw)
            return made[key]
        return build

    registry.add("reconstruction", "rec_hull", make(hull_cls, "hull"), "recording hull")
    registry.add("blobs", "rec_blobs", make(blob_cls, "blobs"), "recording blobs")
    return made


class FullHull(ReconstructionStage):
    """Every voxel of a 10^3 grid on frame ``full``, else one voxel; fails on ``fail``."""

    def __init__(self, full: int = -1, fail: int = -1) -> None:
        super().__init__()
        self.full, self.fail, self.rec = full, fail, _Recorder()

    def __call__(self, result):
        from framework.data import VoxelVolume

        self.rec.note(result)
        i = int(result.frame.index)
        if i == self.fail:
            raise RuntimeError(f"hull broke at frame {i}")
        idx = np.indices((10, 10, 10)).reshape(3, -1).T if i == self.full else \
            np.array([[5, 5, 5]])
        return VoxelVolume(np.zeros(3), 0.1, (10, 10, 10), idx)


class CountingBlobs(BlobStage):
    def __init__(self) -> None:
        super().__init__()
        self.rec = _Recorder()

    def __call__(self, result):
        from framework.data import BlobDetections

        self.rec.note(result)
        return BlobDetections([[] for _ in range(result.frame.num_views)], [])


def _cfg(overlap: bool, **hull):
    cfg = base_cfg(reconstruction={"name": "rec_hull", **hull}, blobs={"name": "rec_blobs"},
                   segmentation={"name": "all_one"}, projection={"name": "none"})
    cfg["runner"] = {"overlap": overlap}
    cfg["diagnostics"] = {"max_hull_fraction": 0.5}
    return cfg


def test_upstream_stages_run_on_one_thread_in_order_and_the_guard_skips_blobs(registry):  # noqa: F811
    made = _register(registry, FullHull, CountingBlobs)
    run_pipeline(_cfg(False, full=2), None, registry=registry, progress=False)
    plain = [f for f, _ in made["blobs"].rec.calls]
    summary = run_pipeline(_cfg(True, full=2), None, registry=registry, progress=False)
    hull_calls, blob_calls = made["hull"].rec.calls, made["blobs"].rec.calls
    assert [f for f, _ in hull_calls] == [0, 1, 2, 3, 4]
    # frame 2's hull fills the grid: the guard skips its blobs in both loops
    assert [f for f, _ in blob_calls] == plain == [0, 1, 3, 4]
    worker = {t for _, t in hull_calls + blob_calls}
    assert len(worker) == 1 and worker != {threading.get_ident()}
    assert [r["diag.skipped"] for r in summary.rows] == [0, 0, 1, 0, 0]


def test_an_upstream_error_reaches_the_caller_after_the_frames_before_it(registry, tmp_path):  # noqa: F811
    _register(registry, FullHull, CountingBlobs)
    with pytest.raises(RuntimeError, match="hull broke at frame 3"):
        run_pipeline(_cfg(True, fail=3), tmp_path, registry=registry, progress=False)
    import json

    info = json.loads((tmp_path / "run.json").read_text())
    assert info["frames_done"] == 3 and not info["complete"]
    assert "hull broke at frame 3" in info["reason"]
