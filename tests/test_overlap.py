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


# --------------------------------------------------------------------------- process


def _json(path):
    import json

    return json.loads(path.read_text())


def test_process_overlap_gives_the_plain_loops_results_on_the_studio(tmp_path):
    import multiprocessing

    def run(overrides, out, keep):
        return run_pipeline(compose(TINY + overrides), tmp_path / out, progress=False,
                            keep_results=keep)

    plain = run(["runner.overlap=false"], "plain", True)
    ahead = run(["runner.overlap=process"], "process", True)  # images sent: kept results
    blind = run(["runner.overlap=process"], "blind", False)  # images stay in the worker
    assert multiprocessing.active_children() == []
    assert len(plain.results) == len(ahead.results) == 4
    for a, b in zip(plain.results, ahead.results, strict=True):
        np.testing.assert_array_equal(a.frame.images, b.frame.images)
        np.testing.assert_array_equal(a.silhouettes, b.silhouettes)
        np.testing.assert_array_equal(a.volume.indices, b.volume.indices)
        np.testing.assert_array_equal(a.segmentation.labels, b.segmentation.labels)
        np.testing.assert_array_equal([x.position for x in a.blobs.blobs3d],
                                      [x.position for x in b.blobs.blobs3d])
        for p, q in zip(a.poses, b.poses, strict=True):
            assert np.array_equal(p.params, q.params) and np.array_equal(p.joints, q.joints)
        assert a.masks.keys() == b.masks.keys()
        for k in a.masks:
            np.testing.assert_array_equal(a.masks[k], b.masks[k])
    keys = [k for k in plain.metrics if not k.startswith("time_ms")]
    for other in (ahead, blind):
        assert {k: plain.metrics[k] for k in keys} == {k: other.metrics[k] for k in keys}
        assert all(r["time_ms.transfer"] > 0 and r["time_ms.wall"] > 0 for r in other.rows)
    assert (tmp_path / "blind" / "poses.json").read_bytes() == \
        (tmp_path / "plain" / "poses.json").read_bytes()
    assert _json(tmp_path / "blind" / "run.json")["counts"] == \
        _json(tmp_path / "plain" / "run.json")["counts"]
    # the worker's stage timings are in the rows, as in the plain loop
    assert all(r["time_ms.projection"] > 0 and r["time_ms.latency"] >= r["time_ms.pose"]
               for r in blind.rows)


class PidBlobs(CountingBlobs):
    """Puts the process it runs in into its timings (``time_ms.blobs.pid``)."""

    def __call__(self, result):
        import os

        out = super().__call__(result)
        self.timings = {"pid": float(os.getpid())}
        return out


def test_process_overlap_sends_the_images_to_a_main_process_stage_that_reads_them(tmp_path):
    """A pose plugin that does not declare ``reads_images = False`` (a third party's
    default) sees the real images in the main process; ours see none sent."""
    from framework.registry import default_registry
    from plugins.pose.particle_filter import ParticleFilterPose

    seen: list[int] = []

    class ImagePose(ParticleFilterPose):
        reads_images = True

        def __call__(self, result):
            seen.append(int(result.frame.images.astype(np.int64).sum()))
            return super().__call__(result)

    assert ParticleFilterPose.reads_images is False
    reg = default_registry()
    reg.add("pose", "image_pose", ImagePose, "particle filter that reads the images")
    cfg = TINY + ["pose.name=image_pose"]
    run_pipeline(compose(cfg + ["runner.overlap=false"]), None, registry=reg, progress=False)
    plain, seen[:] = list(seen), []
    run_pipeline(compose(cfg + ["runner.overlap=process"]), tmp_path, registry=reg,
                 progress=False)
    assert len(plain) == 4 and min(plain) > 0 and seen == plain


def test_process_overlap_runs_the_upstream_stages_in_the_worker_and_keeps_the_guard(registry):  # noqa: F811
    import multiprocessing
    import os

    _register(registry, FullHull, PidBlobs)
    plain = run_pipeline(_cfg(False, full=2), None, registry=registry, progress=False)
    ahead = run_pipeline(_cfg("process", full=2), None, registry=registry, progress=False)
    assert multiprocessing.active_children() == []
    # frame 2's hull fills the grid: the guard skips its blobs in both loops
    assert [r["diag.skipped"] for r in ahead.rows] == [r["diag.skipped"] for r in plain.rows] \
        == [0, 0, 1, 0, 0]
    assert ["time_ms.blobs" in r for r in ahead.rows] == [True, True, False, True, True]
    pids = {r["time_ms.blobs.pid"] for r in ahead.rows if "time_ms.blobs.pid" in r}
    assert len(pids) == 1 and pids != {float(os.getpid())}
    assert [r["time_ms.blobs.pid"] for r in plain.rows if "time_ms.blobs.pid" in r] == \
        [float(os.getpid())] * 4
    ignore = ("time_ms", "frame")
    for a, b in zip(plain.rows, ahead.rows, strict=True):
        np.testing.assert_equal({k: v for k, v in a.items() if not k.startswith(ignore)},
                                {k: v for k, v in b.items() if not k.startswith(ignore)})


def test_process_overlap_reraises_a_worker_error_at_its_frame(registry, tmp_path):  # noqa: F811
    import multiprocessing

    _register(registry, FullHull, CountingBlobs)
    with pytest.raises(RuntimeError, match="hull broke at frame 3"):
        run_pipeline(_cfg("process", fail=3), tmp_path, registry=registry, progress=False)
    assert multiprocessing.active_children() == []
    info = _json(tmp_path / "run.json")
    assert info["frames_done"] == 3 and not info["complete"]
    assert "hull broke at frame 3" in info["reason"]


class SlowHull(FullHull):
    """Sleeps ``sleep`` seconds on frame ``slow`` (a stage the worker is stuck in)."""

    def __init__(self, slow: int = -1, sleep: float = 0.0) -> None:
        super().__init__()
        self.slow, self.sleep = slow, sleep

    def __call__(self, result):
        import time

        if int(result.frame.index) == self.slow:
            time.sleep(self.sleep)
        return super().__call__(result)


@pytest.mark.parametrize("how", ["interrupt", "error"])
def test_process_overlap_stops_its_worker_on_an_early_stop(registry, how, monkeypatch):  # noqa: F811
    import multiprocessing
    import os
    import signal
    import time

    from framework import pipeline

    monkeypatch.setattr(pipeline, "PROCESS_GRACE_S", 0.5)
    _register(registry, SlowHull, CountingBlobs)
    cfg = _cfg("process")
    cfg["reconstruction"].update(slow=3, sleep=60.0)  # the worker is stuck when we stop
    cfg["dataset"]["num_frames"] = 8

    def on_frame(result):
        if int(result.frame.index) == 1:
            if how == "interrupt":
                os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C does: the flag is set
            else:
                raise ValueError("callback broke")

    t0 = time.monotonic()
    if how == "interrupt":
        summary = run_pipeline(cfg, None, registry=registry, progress=False,
                               on_frame=on_frame)
        assert summary.reason == "interrupted" and len(summary.rows) == 2
    else:
        with pytest.raises(ValueError, match="callback broke"):
            run_pipeline(cfg, None, registry=registry, progress=False, on_frame=on_frame)
    assert time.monotonic() - t0 < 20  # not the stuck stage's 60 s
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize("runner", [{"overlap": "procss"}, {"overlap": 1},
                                    {"overlap": "process", "overlap_split": "hull"},
                                    {"overlap": True, "overlap_split": "pose"}])
def test_an_invalid_overlap_is_one_config_error_line(registry, runner):  # noqa: F811
    from framework.errors import ConfigError
    from framework.pipeline import overlap_mode

    with pytest.raises(ConfigError, match="runner.overlap") as err:
        overlap_mode(runner)
    assert "\n" not in str(err.value)
    _register(registry, FullHull, CountingBlobs)
    cfg = _cfg(False)
    cfg["runner"] = runner
    with pytest.raises(ConfigError, match="runner.overlap") as err:
        run_pipeline(cfg, None, registry=registry, progress=False)
    assert "\n" not in str(err.value)


def test_overlap_modes():
    from framework.pipeline import overlap_mode

    assert overlap_mode(None) == ("off", None)
    assert overlap_mode({"overlap": True}) == overlap_mode({"overlap": "thread"}) == \
        ("thread", None)
    assert overlap_mode({"overlap": "process", "overlap_split": "projection"}) == \
        ("process", "projection")


def test_slot_ring_round_trip():
    """What the worker sends comes back equal and writable; an object too large for its
    slot goes whole through the pipe."""
    import multiprocessing

    from framework.data import MultiViewFrame
    from framework.stages import FrameResult
    from framework.transfer import SlotRing

    rng = np.random.default_rng(0)
    sil = rng.random((3, 101, 333)) < 0.3
    images = rng.integers(0, 255, (3, 101, 333, 3), dtype=np.uint8)
    result = FrameResult(frame=MultiViewFrame(7, 0.25, images, silhouettes=sil),
                         silhouettes=sil, masks={1: rng.random((3, 101, 333)) < 0.1})
    ring = SlotRing(2, 4 << 20, multiprocessing.get_context())
    try:
        for _ in range(3):  # the slots are reused in turn
            assert ring.acquire(1.0)
            back = ring.unpack(ring.pack(result))
            np.testing.assert_array_equal(back.silhouettes, sil)
            assert back.frame.silhouettes is back.silhouettes  # one array, as sent
            assert back.silhouettes.flags.writeable
            np.testing.assert_array_equal(back.masks[1], result.masks[1])
            np.testing.assert_array_equal(back.frame.images, images)
        big = np.arange(5 << 20, dtype=np.uint8)  # above the slot: whole in the stream
        assert ring.acquire(1.0)
        message = ring.pack({"big": big})
        assert message[2] is None
        np.testing.assert_array_equal(ring.unpack(message)["big"], big)
    finally:
        ring.close()
