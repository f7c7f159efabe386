"""Bad input ends in one clear line (exit 2) or a marked partial result, never lost data."""

from __future__ import annotations

import csv
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import cli_env, mvmocap, one_error_line, snapshot

from framework.atomic import atomic_path, write_json_atomic, write_text_atomic
from framework.errors import ConfigError

SMALL = ["dataset.width=160", "dataset.height=120", "dataset.focal=160",
         "dataset.num_cameras=6"]
TINY = ["dataset.num_frames=4", "reconstruction.resolution=32", "pose=none",
        "output.progress=false", *SMALL]


def strict_loads(text: str):
    """``json.loads`` that rejects NaN / Infinity."""
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A tiny finished run (4 frames), shared by the tests that only read it."""
    base = tmp_path_factory.mktemp("finished")
    run = base / "run"
    r = mvmocap("run", *TINY, f"hydra.run.dir={run}", cwd=base)
    assert r.returncode == 0, r.stderr
    return run


# ------------------------------------------------------------------ 1. re-running a run dir


def test_rerun_into_finished_run_is_refused(finished_run, tmp_path):
    before = snapshot(finished_run)
    r = mvmocap("run", *TINY, f"hydra.run.dir={finished_run}", cwd=tmp_path)
    one_error_line(r, str(finished_run), "already holds a run", "output.overwrite=true")
    assert snapshot(finished_run) == before


def test_overwrite_deletes_only_the_runs_own_files(finished_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    (run / "notes.txt").write_text("mine")
    (run / "frames" / "000999.npz").write_bytes(b"stale")
    (run / "render").mkdir()
    (run / "render" / "old.png").write_bytes(b"stale")
    r = mvmocap("run", *TINY, "frames.stop=2", "output.overwrite=true",
                f"hydra.run.dir={run}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (run / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (run / "frames").iterdir()) == ["000000.npz", "000001.npz"]
    assert not (run / "render").exists()
    info = strict_loads((run / "run.json").read_text())
    assert info["complete"] is True and info["frames_done"] == info["frames_total"] == 2


def test_pipeline_refuses_a_finished_job_dir(tmp_path):
    """Each job's directory is checked by the runner (sweeps re-using hydra.sweep.dir)."""
    from framework.cli import compose
    from framework.pipeline import run_pipeline

    (tmp_path / "run.json").write_text("{}")
    before = snapshot(tmp_path)
    with pytest.raises(ConfigError, match="already holds a run.*output.overwrite=true"):
        run_pipeline(compose(TINY), tmp_path, progress=False)
    assert snapshot(tmp_path) == before


def test_sweep_dir_reused_is_refused(tmp_path):
    sweep = tmp_path / "sweep"
    args = ("run", "-m", *TINY, "frames.stop=1", f"hydra.sweep.dir={sweep}")
    r = mvmocap(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (sweep / "0" / "run.json").is_file()
    before = snapshot(sweep)
    r = mvmocap(*args, cwd=tmp_path)
    one_error_line(r, str(sweep / "0"), "already holds a run", "output.overwrite=true")
    assert snapshot(sweep) == before


# ------------------------------------------------------------------ 2./3. interrupt, run.json


def test_sigint_stops_after_the_frame_and_keeps_partial_results(tmp_path):
    run = tmp_path / "run"
    args = [a for a in TINY if not a.startswith("dataset.num_frames")]
    proc = subprocess.Popen(
        [sys.executable, "-m", "framework.cli", "run", *args, "dataset.num_frames=200",
         f"hydra.run.dir={run}"], cwd=tmp_path, env=cli_env(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list((run / "frames").glob("*.npz")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("interrupted after ") and "of 200 frames" in line
    assert str(run) in line and "complete=false" in line
    info = strict_loads((run / "run.json").read_text())
    assert info["complete"] is False and info["reason"] == "interrupted"
    assert 1 <= info["frames_done"] < 200 and info["frames_total"] == 200
    metrics = strict_loads((run / "metrics.json").read_text())
    assert metrics["frames"] == info["frames_done"]
    with open(run / "frames.csv") as fh:
        assert len(list(csv.DictReader(fh))) == info["frames_done"]
    # render names the incomplete run in one warning line
    r = mvmocap("render", str(run), "--no-progress", "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and str(run) in warnings[0] and "incomplete" in warnings[0]


def test_run_json_and_metrics_are_strict_json(finished_run):
    info = strict_loads((finished_run / "run.json").read_text())
    counts = info.pop("counts")  # what the run saw: tests/test_diagnostics.py
    assert info == {"complete": True, "frames_done": 4, "frames_total": 4, "reason": None,
                    "warnings": {}}
    assert counts["frames_skipped"] == 0 and counts["voxels"]["min"] > 0
    metrics = strict_loads((finished_run / "metrics.json").read_text())
    assert metrics["frames"] == 4


def test_metric_that_does_not_apply_is_null(tmp_path):
    from framework.pipeline import summarise

    metrics = summarise([{"frame": 0.0, "a": math.nan, "b": 1.0}])
    write_json_atomic(tmp_path / "metrics.json", metrics)
    assert strict_loads((tmp_path / "metrics.json").read_text())["a"] is None


def test_aggregate_reads_null_and_flags_incomplete_runs(tmp_path, capsys):
    from framework.aggregate import main

    for n, complete in (("0", True), ("1", False)):
        run = tmp_path / n
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(f"- seed={n}\n")
        (run / "metrics.json").write_text(json.dumps({"frames": 2.0, "m": None, "x": 1.0}))
        (run / "run.json").write_text(json.dumps(
            {"complete": complete, "frames_done": 2, "frames_total": 2 if complete else 5,
             "reason": None if complete else "interrupted", "warnings": {}}))
    assert main([str(tmp_path), "--metric", "x"]) == 0
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and str(tmp_path / "1") in warnings[0]
    with open(tmp_path / "aggregate.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["complete"] for r in rows] == ["True", "False"]
    assert rows[0]["m"] == "nan"


# ------------------------------------------------------------------ 4. atomic writes


def test_atomic_write_keeps_the_old_file_on_a_crash(tmp_path):
    path = tmp_path / "metrics.json"
    write_text_atomic(path, "old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


# ------------------------------------------------------------------ 5. generate


def test_generate_refuses_non_empty_dir_and_force_replaces(tmp_path):
    out = tmp_path / "take"
    r = mvmocap("generate", "dataset=synthetic_handshake", f"out={out}",
                "dataset.num_frames=5", "output.progress=false", *SMALL, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (out / "notes.txt").write_text("mine")
    before = snapshot(out)
    r = mvmocap("generate", "dataset=synthetic_handshake", f"out={out}",
                "dataset.num_frames=4", "output.progress=false", *SMALL, cwd=tmp_path)
    one_error_line(r, str(out), "not empty", "--force")
    assert snapshot(out) == before
    r = mvmocap("generate", "dataset=synthetic_handshake", f"out={out}", "--force",
                "dataset.num_frames=4", "output.progress=false", *SMALL, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert not (out / "notes.txt").exists()
    cams = sorted((out / "images").iterdir())
    assert cams and all(len(list(c.iterdir())) == 4 for c in cams)


# ------------------------------------------------------------------ 6. frames slice


def test_frames_start_past_the_end_is_one_line(tmp_path):
    run = tmp_path / "run"
    r = mvmocap("run", *TINY, "frames.start=40", f"hydra.run.dir={run}", cwd=tmp_path)
    one_error_line(r, "frames.start=40 is past the end of the take", "(4 frames: 0..3)")
    assert not (run / "config.yaml").exists() and not (run / "metrics.json").exists()


@pytest.mark.parametrize("frames, words", [
    ({"start": 3, "stop": 1}, ["selects no frame", "(4 frames: 0..3)"]),
    ({"stop": "abc"}, ["frames.stop", "'abc'", "integer"]),
    ({"stop": 1e9}, ["frames.stop", "integer"]),
    ({"step": 1.5}, ["frames.step", "integer"]),
    ({"start": True}, ["frames.start", "integer"]),
])
def test_bad_frames_slice_names_the_key(frames, words):
    from framework.pipeline import frame_indices

    with pytest.raises(ConfigError) as exc:
        frame_indices(4, frames)
    assert "\n" not in str(exc.value)
    for w in words:
        assert w in str(exc.value)


def test_bad_frames_value_through_the_cli(tmp_path):
    r = mvmocap("run", *TINY, "frames.stop=abc", f"hydra.run.dir={tmp_path / 'run'}",
                cwd=tmp_path)
    one_error_line(r, "frames.stop", "'abc'")


def test_error_mid_run_is_recorded_and_signal_handlers_restored(tmp_path, monkeypatch):
    """A run stopped by an error writes the frames done, run.json names the error, and
    the runner's SIGINT / SIGTERM handlers are removed again."""
    import framework.pipeline as pipeline
    from framework.cli import compose

    real, calls = pipeline.save_frame_artefacts, []

    def failing(result, folder):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return real(result, folder)

    monkeypatch.setattr(pipeline, "save_frame_artefacts", failing)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(RuntimeError, match="disk full"):
        pipeline.run_pipeline(compose(TINY), tmp_path, progress=False)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    info = strict_loads((tmp_path / "run.json").read_text())
    assert info["complete"] is False and info["reason"] == "disk full"
    assert info["frames_done"] == 1 and info["frames_total"] == 4
    assert strict_loads((tmp_path / "metrics.json").read_text())["frames"] == 1
