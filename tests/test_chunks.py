"""One take in chunks: cuts where the people stand apart, ids matched across chunks,
outputs joined into one run (serial and, when Ray is installed, on a local Ray instance)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from framework.bvh import read_bvh
from framework.chunks import match_ids, people_apart, run_chunked
from framework.cli import compose
from framework.data import VoxelVolume

TINY = ["dataset.num_frames=6", "dataset.num_cameras=4", "dataset.width=160",
        "dataset.height=120", "dataset.focal=162", "output.progress=false",
        "reconstruction.resolution=32", "pose.particles.torso=30", "pose.particles.arms=20",
        "pose.particles.legs=20", "pose.rounds.torso=1", "pose.rounds.arms=1",
        "pose.rounds.legs=1", "pose.init_rounds=2"]


def test_people_apart_counts_large_components():
    two = np.array([[0, 0, 0], [0, 0, 1], [5, 5, 5], [5, 5, 6]])
    vol = VoxelVolume(np.zeros(3), 0.1, (8, 8, 8), two)
    assert people_apart(vol, 2)
    one = VoxelVolume(np.zeros(3), 0.1, (8, 8, 8), np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2]]))
    assert not people_apart(one, 2) and people_apart(one, 1)
    column = np.stack([np.zeros(40, int), np.zeros(40, int), np.arange(40)], 1)
    speck = VoxelVolume(np.zeros(3), 0.1, (8, 8, 41), np.vstack([column, [[6, 6, 6]]]))
    assert not people_apart(speck, 2)  # a one-voxel speck is not a second person


def test_match_ids_follows_the_joints_not_the_numbers():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(15, 3)), rng.normal(size=(15, 3)) + 3.0
    assert match_ids({1: a, 2: b}, {1: b + 0.01, 2: a - 0.01}) == {1: 2, 2: 1}
    assert match_ids({1: a, 2: b}, {1: a, 2: b}) == {1: 1, 2: 2}
    nan = np.full((15, 3), np.nan)
    assert match_ids({1: a, 2: b}, {1: nan, 2: a}) == {2: 1, 1: 2}


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _check_joined(out: Path, n: int) -> dict:
    rows = _rows(out / "frames.csv")
    assert [int(float(r["frame"])) for r in rows] == list(range(n))  # each frame once
    assert {r["chunk"] for r in rows} == {"0", "1"}
    poses = json.loads((out / "poses.json").read_text())
    assert [f["frame"] for f in poses["frames"]] == list(range(n))
    assert set(poses["frames"][0]["persons"]) == {"1", "2"}
    for p in (1, 2):
        assert read_bvh(out / f"pose_person{p}.bvh").motion.shape[0] == n
    info = json.loads((out / "run.json").read_text())
    assert info["complete"] and info["frames_done"] == n == info["frames_total"]
    assert len(list((out / "frames").glob("*.npz"))) == n
    plan = json.loads((out / "chunks.json").read_text())
    cut = plan["cut_frames"][1]
    assert 0 < cut < n - 1 and plan["cuts_where_people_apart"] == [True]
    assert plan["chunks"][0]["last"] == cut == plan["chunks"][1]["first"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == n
    return metrics


def test_chunked_run_joins_two_chunks_into_one_run(tmp_path):
    # six cameras: at four this tiny grid's hull fuses the people at the cut, so chunk 1
    # starts with half-swapped voxels (accuracy 0.55) and poses 350-700 mm off, too rough
    # to tell who moves where
    cfg = compose(TINY + ["dataset.num_cameras=6"])
    out = tmp_path / "joined"
    metrics, plan = run_chunked(cfg, out, chunks=2, workers=1, backend="serial")
    m = _check_joined(out, 6)
    # the joined metrics are the chunks' rows (the shared frame counted once)
    rows = [r for j in ("00", "01") for r in _rows(out / "chunks" / j / "frames.csv")]
    acc: dict[int, float] = {}
    for r in rows:  # the shared frame from the chunk before
        acc.setdefault(int(float(r["frame"])), float(r["segmentation.voxel_accuracy"]))
    assert m["segmentation.voxel_accuracy"] == pytest.approx(np.mean(list(acc.values())))
    # the joined poses follow the people: at the shared frame both chunks agree on who
    # is who (chunk 1's ids were mapped onto chunk 0's)
    cut = plan["frames"][plan["cuts"][1]]
    a = json.loads((out / "chunks" / "00" / "poses.json").read_text())
    joined = json.loads((out / "poses.json").read_text())
    for p in ("1", "2"):
        ja = np.array(next(f for f in a["frames"] if f["frame"] == cut)["persons"][p]["joints"])
        jj = np.array(joined["frames"][cut]["persons"][p]["joints"])
        assert np.allclose(ja, jj, atol=1e-3)
    # and each joined person moves on from the cut as himself, not as the other one
    at = {p: np.array(joined["frames"][cut]["persons"][p]["joints"]) for p in ("1", "2")}
    nxt = {p: np.array(joined["frames"][cut + 1]["persons"][p]["joints"]) for p in ("1", "2")}
    for p, q in (("1", "2"), ("2", "1")):
        assert np.linalg.norm(nxt[p] - at[p], axis=1).mean() \
            < np.linalg.norm(nxt[p] - at[q], axis=1).mean()
    with pytest.raises(Exception, match="already holds a run"):
        run_chunked(cfg, out, chunks=2, workers=1, backend="serial")


def test_chunked_run_on_local_ray(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    run_chunked(compose(TINY), out, chunks=2, workers=2, backend="ray")
    _check_joined(out, 6)
    assert json.loads((out / "chunks.json").read_text())["backend"] == "ray"


def test_too_many_chunks_is_one_line_error(tmp_path):
    from tests.conftest import mvmocap, one_error_line

    r = mvmocap("chunked", *TINY, "--chunks", "5", "--out", str(tmp_path / "x"), cwd=tmp_path)
    one_error_line(r, "too few", "chunks")
