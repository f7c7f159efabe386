"""The pipeline runner: one sequence, frame by frame, through the configured stages.

Writes into ``out_dir``: ``config.yaml`` (resolved), ``frames.csv`` (one row per frame:
per-stage ms, every metric, the ``diag.*`` counts and ``present_<p>``, 1 / 0 per person:
in the capture volume or absent, ``presence_columns``), ``metrics.json`` (medians of
per-stage ms as ``time_ms.<stage>`` and means of each metric, NaNs skipped; strict JSON:
a metric that does not apply, e.g. no frame had a value, is ``null``, never NaN /
Infinity),
``run.json`` and whatever the stages write in ``finish``. Every file is written to a
temporary name and renamed into place (``framework.atomic``). Before the metrics, the
ground truth's person ids are renumbered into the estimate's ids, fixed once per
sequence (``framework.evaluation``).

``run.json`` says whether the results are whole:

    complete       true when every selected frame was processed
    frames_done    frames processed (rows of frames.csv)
    frames_total   frames the config selects
    reason         null, "interrupted" (SIGINT / SIGTERM: the run stopped after the
                   current frame and wrote the results of the frames done), or the
                   message of the error that stopped the run
    warnings       {kind: {"message", "count", "first_frame"[, "views"]}}: the health
                   checks that fired (``framework.diagnostics``; may be empty): the
                   one-line message printed at the first frame, the number of frames
                   affected, the first one, and per camera for the view checks
    counts         what the run saw, for takes without ground truth too (``null`` where
                   a stage is off): frames_skipped, silhouette_pct {camera: {mean, min,
                   max}} (% of the image), voxels {mean, min, max} per frame,
                   blobs_per_frame {head, hands, feet, other, views_2d} (mean 3D blobs
                   found per frame by part, and 2D blobs in all views), persons_tracked
                   {mean, min, max, expected}

After each stage of a frame the runner runs the health checks of
``framework.diagnostics`` (thresholds: the config's ``diagnostics`` block). Each kind of
problem (empty or near-full silhouettes, an empty, tiny or absurd hull, a hull cut by
the bounds, bounds in millimetres, no blob found) prints one ``warning:`` line on stderr
at the first frame it happens. The guard: a hull over ``diagnostics.max_hull_fraction``
of the grid (all-white masks) skips the frame's blobs, segmentation and projection (the
graph cut would take seconds); the pose stage sees the frame as empty (nobody seen: a
held pose, so poses.json and the BVH keep one entry per frame) and its output is not
stored. ``frames.csv`` has ``diag.skipped`` (1 on such a frame) and, where the stage
ran, ``diag.silhouette_pct``, ``diag.voxels``, ``diag.blobs``, ``diag.persons``; the
skipped stages' cells (times, metrics) are empty.

A directory holding a finished run (``metrics.json`` or ``run.json``) is not run into
again unless ``output.overwrite`` is true; then, once the stages are built, the run's
own files (``RUN_FILES``, ``*.bvh``, ``frames/``, ``render/``, ``exports/``) are deleted,
not others.

``runner.overlap`` (``overlap_mode``) overlaps frames: ``false`` is the plain loop;
``true`` / ``thread`` runs frame t+1's read, silhouettes, hull and blobs on a worker thread
(``_Ahead``) while frame t's later stages run; ``process`` runs the stages before
``runner.overlap_split`` (default ``PROCESS_SPLIT``: the pose stage) in a forked worker
process up to two frames ahead (``_AheadProcess``, results back through
``framework.transfer.SlotRing``), and the rest, evaluation, artefacts and ``on_frame`` in
this process in frame order. Each stage object runs in one thread / process on the frames
in order, so every mode gives the plain loop's results. Rows get ``time_ms.wall`` (from
one frame done to the next: the throughput), ``time_ms.latency`` (read start to last
stage done) and with ``process`` ``time_ms.transfer`` (the results' pickling and copies,
both sides; ``.send`` / ``.receive``). The process variant needs ``fork`` (elsewhere:
the thread variant and a warning line) and results that pickle (else one error naming
the frame); the upstream stages' ``finish`` runs in the worker.

After the last frame (and the stages' ``finish``) the pose trajectories are
post-processed (``framework.trajectory``): short gaps filled (``gaps.max_frames``) and
smoothed (``smoothing``; then the ``pose.*`` metrics are those of the smoothed poses and
the pose stage's own are kept as ``pose.*_raw``), and the formats of ``output.exports``
are written into ``exports/`` (``framework.exports``).
"""

from __future__ import annotations

import contextlib
import copy
import csv
import json
import math
import os
import pickle
import shutil
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from framework.atomic import atomic_path, open_atomic, write_json_atomic, write_text_atomic
from framework.config_check import check_run_config
from framework.diagnostics import DiagnosticsConfig, RunDiagnostics, blank_result
from framework.errors import ConfigError
from framework.evaluation import match_persons, relabel_ground_truth
from framework.exports import check_exports, export_run
from framework.registry import NONE, Registry, _plain, default_registry
from framework.rows import RowStore
from framework.stages import (
    PRODUCERS,
    STAGE_SPECS,
    STAGE_TABLE,
    Dataset,
    FrameResult,
    Stage,
    StageSpec,
)
from framework.trajectory import TrajectoryRecorder, build_smoother, finish_trajectories
from framework.transfer import SlotRing


@dataclass
class RunSummary:
    """What a run produced: per-frame rows, the summary metrics and the results.

    ``rows`` is a ``RowStore`` (a list of row dicts kept as columns: flat memory over a
    long take); ``results`` stays empty unless ``keep_results``."""

    rows: RowStore = field(default_factory=RowStore)
    metrics: dict[str, float] = field(default_factory=dict)
    results: list[FrameResult] = field(default_factory=list)
    out_dir: Path | None = None
    frames_total: int = 0
    reason: str | None = None
    warnings: dict[str, dict[str, Any]] = field(default_factory=dict)
    counts: dict[str, Any] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        """Every selected frame was processed."""
        return self.reason is None and len(self.rows) == self.frames_total

    def run_info(self) -> dict[str, Any]:
        """The content of ``run.json`` (see the module docstring)."""
        return {"complete": self.complete, "frames_done": len(self.rows),
                "frames_total": self.frames_total, "reason": self.reason,
                "warnings": dict(self.warnings), "counts": dict(self.counts)}


RUN_FILES = ("config.yaml", "frames.csv", "metrics.json", "run.json", "poses.json")
"""Files of a run directory that mvmocap writes (besides ``*.bvh``, frames/, render/)."""
RUN_FOLDERS = ("frames", "render", "exports")


def finished_run_marker(out_dir: Path) -> Path | None:
    """``metrics.json`` or ``run.json`` of a run already in ``out_dir``, else None."""
    for name in ("metrics.json", "run.json"):
        if (Path(out_dir) / name).is_file():
            return Path(out_dir) / name
    return None


def check_run_dir(out_dir: Path, overwrite: bool) -> None:
    """Refuse (``ConfigError``) a directory holding a finished run unless ``overwrite``."""
    marker = finished_run_marker(out_dir)
    if marker is not None and not overwrite:
        raise ConfigError(
            f"{out_dir} already holds a run ({marker.name}); choose another "
            f"hydra.run.dir, or pass output.overwrite=true to replace that run")


def clear_run_dir(out_dir: Path) -> None:
    """Delete the files a run writes (``RUN_FILES``, ``*.bvh``, ``RUN_FOLDERS``) from
    ``out_dir``; other files in the directory are kept."""
    for name in RUN_FILES:
        (out_dir / name).unlink(missing_ok=True)
    for bvh in out_dir.glob("*.bvh"):
        bvh.unlink()
    for name in RUN_FOLDERS:
        if (out_dir / name).is_dir():
            shutil.rmtree(out_dir / name)


def read_run_info(out_dir: str | Path) -> dict[str, Any] | None:
    """The run's ``run.json`` as a dict, or None when it has none (or it is unreadable)."""
    path = Path(out_dir) / "run.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def incomplete_warning(out_dir: str | Path, info: Mapping[str, Any]) -> str:
    """One line naming an incomplete run, how far it got and why it stopped."""
    why = info.get("reason") or "unknown reason"
    return (f"warning: {out_dir} is an incomplete run ({info.get('frames_done')} of "
            f"{info.get('frames_total')} frames, {why}; run.json: complete=false)")


class _StopFlag:
    """SIGINT / SIGTERM handlers that set a flag, installed for a ``with`` block."""

    def __init__(self) -> None:
        self.set = False
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        self.set = True

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def frame_indices(n: int, frames: Mapping[str, Any] | None) -> range:
    """Apply the config's ``frames`` slice ({start, stop, step}) to ``n`` frames."""
    frames = frames or {}
    start, stop, step = (_frame_bound(frames, k) for k in ("start", "stop", "step"))
    if step is not None and step <= 0:
        raise ConfigError(f"frames.step must be a positive integer, got {step}")
    selected = range(n)[slice(start, stop, step)]
    if len(selected) == 0:
        take = f"{n} frames: 0..{n - 1}" if n else "0 frames"
        if start is not None and start >= n:
            raise ConfigError(f"frames.start={start} is past the end of the take ({take}); "
                              f"choose frames.start below {n}")
        raise ConfigError(f"frames start={start} stop={stop} step={step} selects no frame "
                          f"of the take ({take}); widen frames.start / frames.stop")
    return selected


def _frame_bound(frames: Mapping[str, Any], key: str) -> int | None:
    """``frames.<key>`` as an int (or None), else one ``ConfigError`` line naming the key."""
    value = frames.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(f"frames.{key} must be an integer or null, got {value!r}; "
                          f"e.g. frames.{key}=4")
    return int(value)


def build_stages(
    cfg: Mapping[str, Any], registry: Registry
) -> tuple[Dataset, list[tuple[StageSpec, Stage]]]:
    """Build the dataset and the enabled per-frame stages, in ``STAGE_TABLE`` order.

    A stage set to ``none`` is skipped. Every built stage's ``requires`` must be filled
    by an enabled earlier stage; otherwise one ``ConfigError`` line names the missing
    stage, how to switch it on, and which stages to switch off instead.
    """
    seed = int(cfg.get("seed", 0))
    if "dataset" not in cfg or cfg["dataset"].get("name", NONE) == NONE:
        raise ConfigError("no dataset configured; choose one, e.g. dataset=synthetic_handshake")
    dataset = registry.build("dataset", cfg["dataset"], seed=seed)
    if not isinstance(dataset, Dataset):
        raise ConfigError(f"dataset plugin {cfg['dataset']['name']!r} did not return a Dataset")
    return dataset, build_frame_stages(cfg, registry)


def build_frame_stages(cfg: Mapping[str, Any], registry: Registry
                       ) -> list[tuple[StageSpec, Stage]]:
    """The enabled per-frame stages in ``STAGE_TABLE`` order (no dataset: the live mode's
    frames come from cameras), their requirements checked (``check_requirements``)."""
    seed = int(cfg.get("seed", 0))
    stages: list[tuple[StageSpec, Stage]] = []
    for spec in STAGE_TABLE[1:]:
        scfg = cfg.get(spec.name)
        if scfg is None or scfg.get("name", NONE) == NONE:
            continue
        obj = registry.build(spec.name, scfg, seed=seed)
        if not isinstance(obj, spec.base):
            raise ConfigError(
                f"{spec.name} plugin {scfg['name']!r} returned {type(obj).__name__}, "
                f"not a {spec.base.__name__}"
            )
        stages.append((spec, obj))
    check_requirements(stages, cfg)
    return stages


def check_requirements(stages: list[tuple[StageSpec, Stage]], cfg: Mapping[str, Any]) -> None:
    """Raise ``ConfigError`` when a stage requires a field no enabled earlier stage fills.

    The message names the first such stage and the missing stage, suggests switching
    that one on, or switching off every enabled stage that depends on it (directly or
    through another stage).
    """
    filled = {STAGE_TABLE[0].field}
    broken: list[str] = []
    first: tuple[StageSpec, str] | None = None
    for spec, obj in stages:
        missing = [f for f in obj.requires if f not in filled]
        if missing:
            if first is None:
                first = (spec, missing[0])
            broken.append(spec.name)
        else:
            filled.add(spec.field)
    if first is None:
        return
    spec, need = first
    producer = STAGE_SPECS[PRODUCERS[need]]
    name = cfg[spec.name]["name"]
    state = "is off" if cfg.get(producer.name, {}).get("name", NONE) == NONE \
        else "cannot run"
    off = " ".join(f"{b}=none" for b in broken)
    raise ConfigError(
        f"{spec.name} plugin {name!r} needs {need} from the {producer.name} stage, which "
        f"{state}; switch it on (e.g. {producer.name}={producer.example}) or switch off "
        f"what needs it ({off})"
    )


def run_pipeline(
    cfg: Mapping[str, Any],
    out_dir: str | Path | None = None,
    registry: Registry | None = None,
    progress: bool = True,
    keep_results: bool = False,
    save_artefacts: bool | None = None,
    on_frame: Callable[[FrameResult], None] | None = None,
    evaluate: bool = True,
) -> RunSummary:
    """Run one sequence through the configured stages.

    Args:
        cfg: the composed config (``seed``, ``frames``, one entry per stage).
        out_dir: where to write config/frames/metrics/artefacts; None writes nothing.
        registry: defaults to the process-wide registry.
        progress: show a progress bar.
        keep_results: keep every ``FrameResult`` in the summary (memory grows with length).
        save_artefacts: write ``frames/<index>.npz`` per frame (voxels, labels, blobs,
            poses) for ``mvmocap render``; default: the config's ``output.artefacts``.
        on_frame: called with each frame's ``FrameResult`` once its metrics are in (to
            look at a few frames of a long take without keeping them all).
        evaluate: run the evaluation plugins per frame (False: no metrics against ground
            truth, for timing the pipeline alone).
    """
    cfg = _plain(cfg)
    registry = registry or default_registry()
    check_run_config(cfg, registry)  # every value against its declared type, before building
    if save_artefacts is None:
        save_artefacts = bool((cfg.get("output") or {}).get("artefacts", False))
    out = Path(out_dir) if out_dir is not None else None
    replace = out is not None and finished_run_marker(out) is not None
    if out is not None:
        check_run_dir(out, bool((cfg.get("output") or {}).get("overwrite", False)))
    diag_config = DiagnosticsConfig.from_config(cfg.get("diagnostics"))
    overlap, split = overlap_mode(cfg.get("runner"))
    dataset, stages = build_stages(cfg, registry)
    smoother = build_smoother(cfg, registry)
    exports = check_exports((cfg.get("output") or {}).get("exports"))
    indices = frame_indices(len(dataset), cfg.get("frames"))
    seed = int(cfg.get("seed", 0))
    info = dataset.info(seed=seed)
    info.plugins = {spec.name: str(cfg[spec.name]["name"]) for spec, _ in stages}
    rate = float(info.fps) / indices.step  # of the processed frames, Hz
    if smoother is not None:
        smoother.prepare(rate)  # checks its parameters against the rate before frame 0
    for _, obj in stages:
        obj.prepare(dataset.rig, info)
        obj.reset()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if replace:
            clear_run_dir(out)
        _write_config(cfg, out / "config.yaml")
    summary = RunSummary(out_dir=out, frames_total=len(indices))
    diag = RunDiagnostics(diag_config, dataset.rig.names, info.num_persons, info.plugins,
                          str(cfg["dataset"].get("name", "")))
    error: BaseException | None = None
    pose_stage = next((obj for spec, obj in stages if spec.name == "pose"), None)
    recorder = TrajectoryRecorder()

    def record(result: FrameResult) -> None:
        if pose_stage is not None:
            recorder.add(result)
        if on_frame is not None:
            on_frame(result)

    finished_here: list[Stage] = []  # finished in the runner.overlap=process worker
    with _StopFlag() as stop:
        try:
            # the images go to the main process only where the caller or a stage there
            # sees them
            _run_frames(dataset, stages, info, indices, registry, summary, stop, progress,
                        keep_results, out if save_artefacts else None, diag, record,
                        overlap=overlap, evaluate=evaluate, split=split,
                        images=keep_results or on_frame is not None, finish_dir=out,
                        finished_here=finished_here)
        except Exception as exc:
            error = exc
            summary.reason = str(exc).strip().splitlines()[0] if str(exc).strip() \
                else type(exc).__name__
        if stop.set and summary.reason is None and not summary.complete:
            summary.reason = "interrupted"
        try:
            for _, obj in stages:
                if out is not None and not any(obj is f for f in finished_here):
                    obj.finish(out)
            if error is None and pose_stage is not None:
                summary.rows = finish_trajectories(
                    recorder, pose_stage, smoother,
                    int((cfg.get("gaps") or {}).get("max_frames", 0)), rate, summary.rows,
                    out, info.plugins.get("pose", ""), cfg.get("smoothing"))
                if out is not None and exports:
                    export_run(out, exports, force=True)
        finally:
            summary.metrics = summarise(summary.rows)
            summary.warnings, summary.counts = diag.warnings(), diag.counts()
            if out is not None:
                write_rows(summary.rows, out / "frames.csv")
                write_json_atomic(out / "metrics.json", summary.metrics, indent=2,
                                  sort_keys=True)
                write_json_atomic(out / "run.json", summary.run_info(), indent=2)
    if error is not None:
        raise error
    return summary


UPSTREAM_FIELDS = ("silhouettes", "volume", "blobs")
"""Fields of the stages that ``runner.overlap=true`` (``thread``) runs one frame ahead on
a second thread."""

PROCESS_SPLIT = "pose"
"""The first stage ``runner.overlap=process`` runs in the main process (unless
``runner.overlap_split`` names another): every enabled stage before it in
``STAGE_TABLE`` order runs in the worker process. Before the pose stage is the balanced
split on the benchmark (silhouettes to projection ~16.6 ms, pose ~11.3 ms)."""

PROCESS_GRACE_S = 5.0
"""Seconds an early stop waits for the worker process to end before terminating it."""

OVERLAP_MODES = ("off", "thread", "process")
"""What ``overlap_mode`` returns: the plain loop, ``_Ahead`` (thread), ``_AheadProcess``."""


def overlap_mode(runner: Mapping[str, Any] | None) -> tuple[str, str | None]:
    """(mode, split) of the config's ``runner`` block: mode one of ``OVERLAP_MODES``
    (``runner.overlap``: false, true or ``thread``, ``process``), split the first stage
    of the main process (``runner.overlap_split``; None: the mode's default). Anything
    else is one ``ConfigError`` line."""
    runner = runner or {}
    value = runner.get("overlap", False)
    if isinstance(value, bool | np.bool_):
        mode = "thread" if value else "off"
    elif value in ("thread", "process"):
        mode = str(value)
    else:
        raise ConfigError(f"runner.overlap must be true, false, thread or process, got "
                          f"{value!r}; e.g. runner.overlap=process")
    split = runner.get("overlap_split")
    names = [s.name for s in STAGE_TABLE[1:]]
    if split is not None and split not in names:
        raise ConfigError(f"runner.overlap_split must name a stage ({', '.join(names)}) "
                          f"or be null, got {split!r}; e.g. runner.overlap_split=pose")
    if split is not None and mode != "process":
        raise ConfigError("runner.overlap_split applies to runner.overlap=process only, "
                          f"got runner.overlap={value!r}")
    return mode, split


def _process_upstream(stages: list[tuple[StageSpec, Stage]], split: str | None) -> int:
    """How many of ``stages`` (in table order) run in the worker process: those before
    ``split`` (default ``PROCESS_SPLIT``) in ``STAGE_TABLE``."""
    order = [s.name for s in STAGE_TABLE]
    cut = order.index(split or PROCESS_SPLIT)
    return sum(1 for spec, _ in stages if order.index(spec.name) < cut)


def _call_stage(spec: StageSpec, obj: Stage, result: FrameResult, blank: bool,
                num_persons: int) -> None:
    """One stage on one frame: its output into ``result`` (not when ``blank``: the guard's
    nobody-seen call), its time and sub-step timings into ``result.times_ms``."""
    obj.timings = {}
    t0 = time.perf_counter()
    if blank:
        obj(blank_result(result, num_persons))
    else:
        setattr(result, spec.field, obj(result))
    result.times_ms[spec.name] = (time.perf_counter() - t0) * 1e3
    for step, ms in obj.timings.items():
        result.times_ms[f"{spec.name}.{step}"] = float(ms)


def _read_frame(dataset: Dataset, i: int) -> FrameResult:
    # time.monotonic (CLOCK_MONOTONIC): one clock for the forked worker and the main
    # process, so the latency can span both
    started = time.monotonic()
    t0 = time.perf_counter()
    result = FrameResult(frame=dataset[i])
    result.times_ms["dataset"] = (time.perf_counter() - t0) * 1e3
    result._read_at = started  # not a field: the runner's, for time_ms.latency
    return result


def _upstream_frame(dataset: Dataset, i: int, stages: list[tuple[StageSpec, Stage]],
                    diag: RunDiagnostics) -> FrameResult:
    """Frame ``i`` read and put through the upstream ``stages`` of a ``runner.overlap``
    worker; after an absurd hull (the guard, ``RunDiagnostics.hull_absurd``, the test
    ``check`` applies) its later upstream stages are not called."""
    result = _read_frame(dataset, i)
    for spec, obj in stages:
        _call_stage(spec, obj, result, False, 0)
        if spec.field == "volume" and result.volume is not None \
                and diag.hull_absurd(result.volume):
            break
    return result


class _Ahead:
    """Frames read and put through the upstream stages (silhouette, reconstruction, blobs)
    on a worker thread, one frame ahead of the main thread's downstream stages.

    Each stage object is called by one thread only and on the frames in order, and no
    stage reads a later stage's output of an earlier frame (the stage contract,
    ``framework/stages.py``), so the results are those of the plain loop. The guard's
    skip (an absurd hull) is decided here with ``RunDiagnostics.hull_absurd``, the same
    test ``check`` applies, so a skipped frame's blobs stage is not called either.
    """

    def __init__(self, dataset: Dataset, stages: list[tuple[StageSpec, Stage]],
                 indices: range, diag: RunDiagnostics, depth: int = 2) -> None:
        import queue

        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._work, args=(dataset, stages, indices,
                                                                 diag),
                                        name="mvmocap-upstream", daemon=True)
        self._thread.start()

    def _put(self, item: tuple) -> bool:
        import queue

        while not self._halt.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _work(self, dataset, stages, indices, diag) -> None:
        try:
            for i in indices:
                if self._halt.is_set():
                    return
                result = _upstream_frame(dataset, i, stages, diag)
                if not self._put((result, None)):
                    return
        except BaseException as exc:  # re-raised on the main thread, in frame order
            self._put((None, exc))

    def next(self) -> FrameResult:
        result, exc = self._queue.get()
        if exc is not None:
            raise exc
        return result

    def close(self) -> None:
        self._halt.set()
        self._thread.join()


def _slot_bytes(dataset: Dataset, num_persons: int) -> int:
    """A slot's capacity for one frame's results: per pixel of all views the images (3
    bytes), the stage's and the frame's silhouettes, a mask per person, the ground-truth
    label map and two spare; 64 MB for the rest (volume, labels, blobs). Only the pages
    written are committed, so it may be generous."""
    pixels = sum(int(c.width) * int(c.height) for c in dataset.rig.cameras)
    return pixels * (3 + 2 + int(num_persons) + 1 + 2) + (64 << 20)


def _portable_error(exc: BaseException) -> bytes:
    """``exc`` pickled for the main process; an exception that does not survive the trip
    becomes a RuntimeError with its type's name and message."""
    try:
        data = pickle.dumps(exc)
        pickle.loads(data)
        return data
    except Exception:
        return pickle.dumps(RuntimeError(f"{type(exc).__name__}: {exc}"))


def _upstream_worker(conn: Any, ring: SlotRing, halt: Any, dataset: Dataset,
                     stages: list[tuple[StageSpec, Stage]], indices: range,
                     diag: RunDiagnostics, images: bool, finish_dir: Path | None,
                     parent: int) -> None:
    """The worker process of ``_AheadProcess`` (forked: the prepared stages and the dataset
    are this process's copies). Sends ("frame", index, pack message, image shape, send
    ms) per frame in order, then ("done", None), or ("error", pickled exception,
    traceback) and stops."""
    # Ctrl-C reaches the whole process group: the main process decides and stops us;
    # the runner's SIGTERM handler (a flag) is the main loop's, here SIGTERM ends us
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        try:
            for i in indices:
                if halt.is_set():
                    return
                result = _upstream_frame(dataset, i, stages, diag)
                shape = None
                if not images:  # nobody downstream looks at them: not sent
                    frame = copy.copy(result.frame)
                    shape = (frame.images.shape, frame.images.dtype.str)
                    frame.images = None
                    result.frame = frame
                while not ring.acquire(timeout=0.1):  # a free slot, or stop
                    if halt.is_set() or os.getppid() != parent:
                        return
                t0 = time.perf_counter()
                try:
                    message = ring.pack(result)
                except Exception as exc:
                    raise RuntimeError(
                        f"runner.overlap=process: frame {i}'s results cannot be sent to "
                        f"the main process ({type(exc).__name__}: {exc}); use "
                        "runner.overlap=thread") from exc
                conn.send(("frame", i, message, shape, (time.perf_counter() - t0) * 1e3))
        finally:
            if finish_dir is not None:  # this process's stage objects saw the frames
                for _, obj in stages:
                    obj.finish(finish_dir)
        conn.send(("done", None, None))
    except BaseException as exc:  # re-raised by the main process, in frame order
        with contextlib.suppress(Exception):
            conn.send(("error", _portable_error(exc), traceback.format_exc()))


class _AheadProcess:
    """Frames read and put through the upstream stages (those before
    ``runner.overlap_split``, default ``PROCESS_SPLIT``) in a forked worker process, up
    to ``depth`` frames ahead of the main process's stages.

    The same results as the plain loop for the reason ``_Ahead`` gives (each stage object
    lives in one process and sees the frames in order); the guard's skip is decided in
    the worker with ``RunDiagnostics.hull_absurd``. A frame's results come back through
    ``SlotRing`` (shared memory; ``time_ms.transfer`` = the worker's pickling and copy
    plus the main process's copy out and unpickling, ``transfer.send`` / ``.receive``
    each). Without ``images`` the frame's images stay in the worker and the main
    process's ``frame.images`` is a read-only zero array of their shape (the runner
    sends them when results are kept, ``on_frame`` is given or a main-process stage
    does not declare ``Stage.reads_images`` False). The upstream stages' ``finish``
    runs in the worker, after its last frame. A worker error is raised by ``next`` at
    its frame with the original message (the worker's traceback as a note). ``close``
    stops the worker after its current frame, and terminates one that does not stop
    within ``grace`` seconds (default ``PROCESS_GRACE_S``).
    """

    def __init__(self, dataset: Dataset, stages: list[tuple[StageSpec, Stage]],
                 indices: range, diag: RunDiagnostics, num_persons: int, images: bool,
                 finish_dir: Path | None, depth: int = 2, grace: float | None = None) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        self.grace = PROCESS_GRACE_S if grace is None else grace
        self._ring = SlotRing(depth, _slot_bytes(dataset, num_persons), ctx)
        self._halt = ctx.Event()
        self._conn, send = ctx.Pipe(duplex=False)
        _widen_pipe(send)
        for stream in (sys.stdout, sys.stderr):  # else the child flushes a copy at exit
            with contextlib.suppress(Exception):
                stream.flush()
        self._proc = ctx.Process(
            target=_upstream_worker, name="mvmocap-upstream", daemon=True,
            args=(send, self._ring, self._halt, dataset, stages, indices, diag, images,
                  finish_dir, os.getpid()))
        self._proc.start()
        send.close()  # the worker's end: EOF here once it is gone
        self._left = len(indices)
        self._ended = False  # the worker's last message ("done" / "error") was read

    def _receive(self, stop: _StopFlag | None) -> tuple | None:
        while not self._conn.poll(0.1):
            if stop is not None and stop.set:
                return None
        try:
            return self._conn.recv()
        except EOFError:
            self._proc.join(1.0)
            self._ended = True
            raise RuntimeError(f"runner.overlap=process: the upstream worker process "
                               f"ended (exit code {self._proc.exitcode}) without sending "
                               "its results") from None

    def _raise(self, data: bytes, trace: str) -> None:
        self._ended = True
        exc = pickle.loads(data)
        if hasattr(exc, "add_note"):  # Python >= 3.11
            exc.add_note("in the runner.overlap=process worker:\n" + trace.rstrip())
        raise exc

    def next(self, stop: _StopFlag | None = None) -> FrameResult | None:
        """The next frame's results in order; None when ``stop`` is set while waiting."""
        message = self._receive(stop)
        if message is None:
            return None
        if message[0] == "error":
            self._raise(message[1], message[2])
        _, _, packed, shape, send_ms = message
        t0 = time.perf_counter()
        result = self._ring.unpack(packed)
        if shape is not None:  # a zero stand-in: the shape without the pixels
            result.frame.images = np.broadcast_to(np.zeros((), np.dtype(shape[1])), shape[0])
        receive_ms = (time.perf_counter() - t0) * 1e3
        result.times_ms.update({"transfer": send_ms + receive_ms, "transfer.send": send_ms,
                                "transfer.receive": receive_ms})
        self._left -= 1
        return result

    def close(self, finished: bool = False) -> None:
        """Join the worker. ``finished`` (every frame taken, no error): wait for its
        ``finish`` and raise an error of it; else stop it (terminated after ``grace``)."""
        try:
            if finished and self._left == 0 and not self._ended:
                message = self._receive(None)
                self._ended = True
                if message is not None and message[0] == "error":
                    self._raise(message[1], message[2])
        finally:
            self._halt.set()
            deadline = time.monotonic() + self.grace
            while self._proc.is_alive() and time.monotonic() < deadline:
                # drain: a worker blocked on a full pipe sees the halt
                with contextlib.suppress(EOFError, OSError):
                    if self._conn.poll(0.05):
                        self._conn.recv_bytes()
            for end in (self._proc.terminate, self._proc.kill):
                if not self._proc.is_alive():
                    break
                end()
                self._proc.join(1.0)
            self._proc.join()
            self._conn.close()
            self._ring.close()


def _widen_pipe(conn: Any) -> None:
    """A 1 MB pipe buffer (Linux; default 64 KB), so that a frame's message does not wait
    for the main process to read the previous one."""
    with contextlib.suppress(Exception):
        import fcntl

        fcntl.fcntl(conn.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)


def _fork_available() -> bool:
    import multiprocessing

    return "fork" in multiprocessing.get_all_start_methods()


def _run_frames(dataset: Dataset, stages: list[tuple[StageSpec, Stage]], info: Any,
                indices: range, registry: Registry, summary: RunSummary, stop: _StopFlag,
                progress: bool, keep_results: bool, artefacts: Path | None,
                diag: RunDiagnostics,
                on_frame: Callable[[FrameResult], None] | None = None,
                overlap: bool | str = False, evaluate: bool = True,
                split: str | None = None, images: bool = True,
                finish_dir: Path | None = None,
                finished_here: list[Stage] | None = None) -> None:
    """The frame loop of ``run_pipeline``: appends to ``summary``; ends early on ``stop``.

    ``diag`` checks each stage's output. When it flags an absurd hull (the guard), the
    frame's later stages are not run (their fields stay None, so no metric of theirs),
    except the pose stage, which is given ``blank_result`` (nobody seen) so that its
    sequence exports keep one entry per frame; its output is not stored.

    ``overlap`` (``runner.overlap``, see ``overlap_mode``): true / ``"thread"``: the
    upstream stages (those filling ``UPSTREAM_FIELDS``, which come first) run one frame
    ahead on a worker thread (``_Ahead``); ``"process"``: the stages before ``split``
    (default ``PROCESS_SPLIT``) run up to two frames ahead in a forked worker process
    (``_AheadProcess``; ``images``: send the frames' images back, ``finish_dir``: where
    the worker's stages ``finish``; their objects are appended to ``finished_here``, as
    the caller must not finish them again). Without ``fork`` (not Linux / macOS) the
    process variant falls back to the thread one with a warning line. The same results
    in every mode. Each row gets ``time_ms.wall``: the wall-clock time since the previous
    frame was done (since the loop started for the first), which with an overlap is
    below the sum of the stages, and ``time_ms.latency``: from the start of the frame's
    read to the end of its last stage (with an overlap above ``wall``).
    """
    names = [s.name for s, _ in stages]
    mode = overlap if isinstance(overlap, str) else ("thread" if overlap else "off")
    if mode == "process" and not _fork_available():
        print("warning: runner.overlap=process needs the fork start method (Linux, "
              "macOS); running runner.overlap=thread instead", file=sys.stderr)
        mode = "thread"
    n_up = 0
    if mode == "thread":
        while n_up < len(stages) and stages[n_up][0].field in UPSTREAM_FIELDS:
            n_up += 1
    elif mode == "process":
        n_up = _process_upstream(stages, split)
    ahead: _Ahead | _AheadProcess | None = None
    if mode == "thread" and n_up:
        ahead = _Ahead(dataset, stages[:n_up], indices, diag)
    elif mode == "process":  # also with no upstream stage: the read alone goes ahead
        # the images go back when a main-process stage reads them (Stage.reads_images)
        images = images or any(getattr(obj, "reads_images", True) for _, obj in stages[n_up:])
        ahead = _AheadProcess(dataset, stages[:n_up], indices, diag, info.num_persons,
                              images, finish_dir)
        if finished_here is not None and finish_dir is not None:
            finished_here.extend(obj for _, obj in stages[:n_up])
    done = False
    perm = None  # estimated -> ground-truth person ids, fixed on the first frame that tells
    bar = tqdm(indices, desc=f"{dataset.name}", unit="frame", disable=not progress)
    last = time.perf_counter()
    try:
        for i in bar:
            if stop.set:
                break
            if isinstance(ahead, _AheadProcess):
                result = ahead.next(stop)
                if result is None:  # stopped while waiting
                    break
            else:
                result = ahead.next() if ahead is not None else _read_frame(dataset, i)
            diag.start_frame()
            skipped = False
            for k, (spec, obj) in enumerate(stages):
                if skipped and spec.field != "poses":
                    continue
                if ahead is None or k >= n_up:  # upstream outputs came from the worker
                    _call_stage(spec, obj, result, skipped, info.num_persons)
                if not skipped:
                    skipped = diag.check(spec.field, result)
            if perm is None:
                perm = match_persons(result, info.num_persons)
            if perm is not None and result.frame.gt is not None:
                result.frame.gt = relabel_ground_truth(result.frame.gt, perm)
                result.extra["person_map"] = {int(e): int(g) for e, g in enumerate(perm)
                                              if e}
            now = time.perf_counter()
            result.times_ms["wall"] = (now - last) * 1e3
            read_at = getattr(result, "_read_at", None)
            if read_at is not None:
                result.times_ms["latency"] = (time.monotonic() - read_at) * 1e3
            result.metrics = registry.evaluate(result) if evaluate else {}
            if perm is not None:
                result.metrics["eval.ids_permuted"] = float(np.any(perm != np.arange(len(perm))))
            if artefacts is not None:
                save_frame_artefacts(result, artefacts / "frames")
            row = {"frame": float(result.frame.index)}
            row.update({f"time_ms.{k}": v for k, v in result.times_ms.items()})
            row.update(result.metrics)
            row.update(diag.end_frame(result, skipped))
            row.update(presence_columns(result, info.num_persons))
            summary.rows.append(row)
            if keep_results:
                summary.results.append(result)
            if on_frame is not None:
                on_frame(result)
            bar.set_postfix_str(" ".join(f"{s}={result.times_ms[s]:.0f}ms" for s in names
                                         if s in result.times_ms))
            # evaluation, artefacts and the callback are not the pipeline's: the next
            # frame's wall time starts here
            last = time.perf_counter()
        else:
            done = True
    finally:
        try:
            if isinstance(ahead, _AheadProcess):
                ahead.close(finished=done)  # raises an error of the worker's finish
            elif ahead is not None:
                ahead.close()
        finally:
            bar.close()


def presence_columns(result: FrameResult, num_persons: int) -> dict[str, float]:
    """``present_<p>`` (1.0 / 0.0) per person for ``frames.csv``: the pose stage's
    ``PersonPose.present`` when it ran, else whether a blob carries the person's id
    (the identity tracker outputs none for a person out of the capture volume); {}
    without either stage."""
    if result.poses:
        return {f"present_{q.person}": float(q.present) for q in result.poses}
    if result.blobs is None:
        return {}
    ids = {q for b in result.blobs.blobs3d for q in b.persons}
    return {f"present_{q}": float(q in ids) for q in range(1, int(num_persons) + 1)}


def save_frame_artefacts(result: FrameResult, folder: Path) -> Path:
    """Write one frame's ``frame_artefacts`` as ``folder/<index:06d>.npz`` (read by
    ``load_frame_artefacts``)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{result.frame.index:06d}.npz"
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, **frame_artefacts(result))
    return path


def frame_artefacts(result: FrameResult) -> dict[str, np.ndarray]:
    """One frame's outputs as arrays (what ``plugins.visualisation.overlay`` draws).

    Arrays: ``voxel_indices`` [M,3], ``voxel_origin`` [3], ``voxel_size``, ``voxel_shape``,
    ``labels`` [M], ``secondary`` [M], ``blob_positions`` [B,3], ``blob_parts`` [B],
    ``blob_persons`` [B,2] (0 = none), ``pose_persons`` [P], ``pose_params`` [P,33],
    ``pose_joints`` [P,15,3]. A stage that did not run leaves its arrays out.
    """
    arrays: dict[str, np.ndarray] = {"index": np.array(result.frame.index)}
    vol = result.volume
    if vol is not None:
        arrays.update(voxel_indices=vol.indices, voxel_origin=vol.origin,
                      voxel_size=np.array(vol.voxel_size), voxel_shape=np.array(vol.shape))
    seg = result.segmentation
    if seg is not None:
        arrays["labels"] = seg.labels
        if seg.secondary is not None:
            arrays["secondary"] = seg.secondary
    if result.blobs is not None:
        b3 = result.blobs.blobs3d
        arrays["blob_positions"] = np.array([b.position for b in b3]).reshape(-1, 3)
        arrays["blob_parts"] = np.array([b.part for b in b3], dtype="U16")
        persons = np.zeros((len(b3), 2), dtype=np.int16)
        for i, b in enumerate(b3):
            ids = sorted(b.persons)[:2]
            persons[i, : len(ids)] = ids
        arrays["blob_persons"] = persons
    if result.poses:
        arrays["pose_persons"] = np.array([p.person for p in result.poses])
        arrays["pose_params"] = np.stack([p.params for p in result.poses])
        arrays["pose_joints"] = np.stack([p.joints for p in result.poses])
    return arrays


def load_frame_artefacts(path: str | Path) -> dict[str, np.ndarray]:
    """Read a file written by ``save_frame_artefacts`` into a dict of arrays."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def summarise(rows: list[dict[str, float]] | RowStore) -> dict[str, float]:
    """Medians of ``time_ms.*`` and NaN-skipping means of every other column, except the
    ``diag.*`` columns (their counts are in run.json's ``counts``)."""
    store = rows if isinstance(rows, RowStore) else None
    names = store.keys() if store is not None else {k for r in rows for k in r}
    keys = sorted(k for k in set(names) if k != "frame" and not k.startswith("diag."))
    out: dict[str, float] = {"frames": float(len(rows))}
    for k in keys:
        vals = np.array(store.column(k) if store is not None else
                        [r.get(k, math.nan) for r in rows], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        if vals.size == 0:
            out[k] = math.nan
        elif k.startswith("time_ms."):
            out[k] = float(np.median(vals))
        else:
            out[k] = float(np.mean(vals))
    return out


def write_rows(rows: list[dict[str, float]], path: Path) -> None:
    """Write per-frame rows as CSV (columns: union of keys, ``frame`` first)."""
    keys = ["frame"] + sorted({k for r in rows for k in r if k != "frame"})
    with open_atomic(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def _write_config(cfg: Mapping[str, Any], path: Path) -> None:
    from omegaconf import OmegaConf

    write_text_atomic(path, OmegaConf.to_yaml(OmegaConf.create(dict(cfg))))
