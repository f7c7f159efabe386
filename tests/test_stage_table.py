"""The stage table drives the registry, the runner and FrameResult; requirements are
checked when the pipeline is built."""

from __future__ import annotations

import dataclasses

import pytest

from framework.cli import compose
from framework.errors import ConfigError
from framework.pipeline import build_stages, run_pipeline
from framework.registry import default_registry
from framework.stages import PRODUCERS, STAGE_TABLE, STAGES, FrameResult


def test_table_is_the_one_list_of_stages():
    assert STAGES == tuple(s.name for s in STAGE_TABLE)
    assert STAGES[0] == "dataset" and "projection" in STAGES
    fields = [f.name for f in dataclasses.fields(FrameResult)]
    assert fields[: len(STAGE_TABLE)] == [s.field for s in STAGE_TABLE]
    assert PRODUCERS["masks"] == "projection"
    reg = default_registry()
    for spec in STAGE_TABLE:
        assert reg.names(spec.name), f"no plugin registered for {spec.name}"
        for name in reg.names(spec.name):
            factory = reg.get(spec.name, name).factory
            if isinstance(factory, type):
                assert issubclass(factory, spec.base), (spec.name, name)
    with pytest.raises(ConfigError, match="unknown stage"):
        reg.add("colour_grading", "x", object)


def test_runner_fills_every_enabled_stage_field():
    cfg = dict(compose(["dataset.num_frames=4", "frames.stop=1", "pose=none",
                        "output.progress=false", "reconstruction.resolution=32"]))
    summary = run_pipeline(cfg, progress=False, keep_results=True)
    r = summary.results[0]
    for spec in STAGE_TABLE:
        if spec.name != "pose":
            assert getattr(r, spec.field) is not None, spec.field
            assert f"time_ms.{spec.name}" in summary.rows[0] or spec.name == "dataset"
    assert r.poses is None
    assert set(r.masks) == set(r.segmentation.persons)


@pytest.mark.parametrize("overrides, needs, switch_on", [
    (["blobs=none"], "needs blobs from the blobs stage", "blobs=skin_color"),
    (["segmentation=none"], "needs segmentation from the segmentation stage",
     "segmentation=graph_cut"),
    (["projection=none", "pose.masks=projection"],
     "needs masks from the projection stage", "projection=visible"),
])
def test_missing_requirement_is_one_line(overrides, needs, switch_on):
    cfg = dict(compose(["dataset.num_frames=4"] + overrides))
    with pytest.raises(ConfigError) as err:
        build_stages(cfg, default_registry())
    msg = str(err.value)
    assert "\n" not in msg and needs in msg and switch_on in msg
    assert "=none" in msg.split("switch off")[-1]


def test_pose_reads_amodal_masks_without_a_projection_stage():
    cfg = dict(compose(["dataset.num_frames=4", "frames.stop=2", "projection=none",
                        "reconstruction.resolution=32", "output.progress=false"]))
    summary = run_pipeline(cfg, progress=False, keep_results=True)
    r = summary.results[-1]
    assert r.masks is None and len(r.poses) == 2


def test_pose_reads_the_amodal_projection_stage_masks_when_it_runs():
    from framework.data import MultiViewFrame
    from framework.stages import SequenceInfo
    from tests.conftest import ring_cameras

    rig = ring_cameras(n=2)
    pose = default_registry().build("pose", {"name": "particle_filter"})
    masks = {1: None}
    result = FrameResult(frame=MultiViewFrame(0, 0.0, None), masks=masks)
    info = SequenceInfo("s", 1, 10.0, None, plugins={"projection": "amodal"})
    pose.prepare(rig, info)
    assert pose.person_masks(result) is masks
