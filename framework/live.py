"""``mvmocap live``: the pipeline online on N camera streams, no look-ahead anywhere.

Sources (``--source``, one per camera in the calibration's order): an OpenCV capture
device (an integer), a network stream URL (``rtsp://``, ``http://``, ...) or a video file,
replayed at its own frame rate (how the live mode is tested and measured).

Threads and timestamps:

1. **Capture**: one thread per camera. A device or a stream is read as fast as it
   delivers and each frame is stamped with the live clock (``time.perf_counter``) when
   it arrives. A file is decoded ahead and released at ``start + i / fps``, stamped with
   that scheduled time (the time a camera would have exposed it), so a replay that
   falls behind shows up as latency, not as a shifted clock.
2. **Assembly** (``FrameAssembler``, its own thread): frame sets by nearest timestamp.
   The first camera is the reference: for its oldest frame at time T, every other
   camera's frame nearest to T is taken once that camera has a frame at or after T (or
   it has been silent for ``silence`` seconds past T: a dead camera stalls the sets by
   that much, then they go on without it as incomplete). A set whose frames all lie within
   ``tolerance`` of T (default half a frame period) is emitted; otherwise the reference
   frame is dropped (``sets_incomplete``). Frames passed over, and frames arriving with
   a timestamp at or before the last emitted set's, are dropped (``frames_late``).
3. **Pipeline** (the main thread): one set at a time through the configured stages,
   built as the offline runner builds them (``framework.registry``, requirements checked
   by ``framework.pipeline.check_requirements``; the diagnostics guard of
   ``framework.diagnostics`` skips an absurd hull's later stages). A set completed
   while the pipeline is busy waits in a one-slot mailbox; a newer set replaces it and
   the replaced one counts as ``sets_dropped_busy`` (``on_busy="newest"``, the default:
   the pipeline always works on the freshest set, so the latency stays bounded).
   ``on_busy="queue"`` keeps every set instead (no busy drops; latency grows without
   bound when the pipeline is slower than the cameras: for replays and tests).

No look-ahead: ``SequenceInfo.frame`` is None, so stages that learn from the take
(background plates estimated over the take, colour models) use their online variants
(``silhouette=given``, the offline default, becomes ``background``: the given plates
when ``--plates`` / the take has them, else ``method=online``, plates estimated from past
frames in a background thread). Stateful stages (blob identity, temporal
segmentation, pose tracking) keep their state over the session as offline. Smoothing is
per frame: the ``smoothing`` plugin must be online (``one_euro``; its
``OneEuroFilter.step`` per person, at the sets' capture times, ``root_yaw`` unwrapped
on the fly, clipped to the joint limits, joints by forward kinematics) or ``none``.

Outputs per processed set: a JSON message (``framework.live_publish``: UDP datagrams,
a TCP line stream, optionally OSC), the rerun viewer (``--view``, when rerun is
installed: ``plugins.visualisation.rerun_view``), and the session's statistics
(capture-to-pose latency = publish time minus the set's oldest frame timestamp; drop
counts) printed at the end and written to ``--stats FILE.json``.

Per-camera work in worker processes: ``--workers K`` (``framework.live_workers``): a
silhouette thread between the mailbox and the pipeline thread has each set's masks
computed by K processes (or Ray actors) while the pipeline thread runs the later stages
of the previous set.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from framework.data import MultiViewFrame, PersonPose
from framework.diagnostics import DiagnosticsConfig, RunDiagnostics, blank_result
from framework.errors import ArgParser, ConfigError, DataError
from framework.geometry import CameraRig
from framework.pipeline import build_frame_stages
from framework.registry import Registry, _plain, default_registry
from framework.stages import FrameResult, SequenceInfo, Stage, StageSpec

__all__ = ["CaptureThread", "FrameAssembler", "LiveCounters", "LiveRunner", "LiveStats",
           "OnlineSmoother", "TimedFrame", "build_live_stages", "main", "open_capture",
           "parse_source", "run_live"]

clock = time.perf_counter
"""The live clock: seconds, monotonic, shared by every thread of the process."""


# --------------------------------------------------------------------------- counters


@dataclass
class LiveCounters:
    """Running totals of a session (thread-safe increments).

    Attributes:
        frames_captured: frames read from all cameras.
        frames_late: frames dropped by the assembler (older than the last emitted set,
            or passed over for a nearer one).
        sets_assembled: frame sets completed by the assembler.
        sets_incomplete: reference frames for which some camera had no frame within the
            tolerance (no set).
        sets_dropped_busy: complete sets dropped because the pipeline was busy and a
            newer set arrived (``on_busy="newest"``).
        sets_processed: sets that went through the pipeline (one message each).
    """

    frames_captured: int = 0
    frames_late: int = 0
    sets_assembled: int = 0
    sets_incomplete: int = 0
    sets_dropped_busy: int = 0
    sets_processed: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, name: str, n: int = 1) -> None:
        with self.lock:
            setattr(self, name, getattr(self, name) + n)

    def as_dict(self) -> dict[str, int]:
        with self.lock:
            return {k: int(getattr(self, k)) for k in (
                "frames_captured", "frames_late", "sets_assembled", "sets_incomplete",
                "sets_dropped_busy", "sets_processed")}


# --------------------------------------------------------------------------- capture


@dataclass
class TimedFrame:
    """One camera's frame: camera index, its number in that stream, timestamp (s, live
    clock), [H,W,3] uint8 RGB image, optional [H,W] bool silhouette (worker processes)
    and the worker's ms for it."""

    camera: int
    seq: int
    t: float
    image: np.ndarray
    mask: np.ndarray | None = None
    worker_ms: float = 0.0


def parse_source(text: str | int) -> int | str:
    """``"0"`` -> device 0; anything else (a URL or a file path) as it is."""
    s = str(text).strip()
    return int(s) if s.isdigit() else s


def is_file_source(source: int | str) -> bool:
    return isinstance(source, str) and "://" not in source


def open_capture(source: int | str) -> cv2.VideoCapture:
    """An opened ``cv2.VideoCapture`` of a device index, URL or file; DataError if not."""
    if is_file_source(source) and not Path(str(source)).is_file():
        raise DataError(f"--source {source}: no such video file (give a file, a device "
                        f"index like 0, or a stream URL)")
    cap = cv2.VideoCapture(source if isinstance(source, int) else str(source))
    if not cap.isOpened():
        cap.release()
        raise DataError(f"--source {source}: OpenCV cannot open it (device busy or absent, "
                        f"unreachable URL, or a codec its FFmpeg cannot decode)")
    return cap


class CaptureThread(threading.Thread):
    """Reads one camera and hands every frame, timestamped, to ``sink``.

    Args:
        camera: view index.
        source: device index, URL or video file.
        sink: called with each ``TimedFrame`` (from this thread).
        start_time: live-clock time of a file's frame 0 (files are replayed from it).
        fps: a file's replay rate (None: the file's own, else 30).
        size: (width, height) the calibration expects; another size is a DataError.
        max_frames: stop after this many frames (None: the end of the stream).
        stop: set it to end the thread.
    """

    def __init__(self, camera: int, source: int | str, sink: Callable[[TimedFrame], None],
                 start_time: float, fps: float | None = None,
                 size: tuple[int, int] | None = None, max_frames: int | None = None,
                 stop: threading.Event | None = None) -> None:
        super().__init__(name=f"live-capture-{camera}", daemon=True)
        self.camera, self.source, self.sink = camera, source, sink
        self.cap = open_capture(source)
        self.file = is_file_source(source)
        own = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = float(fps) if fps else (own if own > 0 else 30.0)
        self.start_time = float(start_time)
        self.size = size
        self.max_frames = max_frames
        self.stop = stop or threading.Event()
        self.frames = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # reported by the runner, never swallowed
            self.error = exc
        finally:
            self.cap.release()

    def _loop(self) -> None:
        i = 0
        while not self.stop.is_set() and (self.max_frames is None or i < self.max_frames):
            ok, bgr = self.cap.read()
            if not ok or bgr is None:
                return  # end of the file / stream
            if self.size is not None and (bgr.shape[1], bgr.shape[0]) != self.size:
                raise DataError(f"camera {self.camera} ({self.source}): frames are "
                                f"{bgr.shape[1]}x{bgr.shape[0]}, the calibration says "
                                f"{self.size[0]}x{self.size[1]}")
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            if self.file:  # released at its scheduled time, stamped with it
                t = self.start_time + i / self.fps
                wait = t - clock()
                if wait > 0 and self.stop.wait(wait):
                    return
            else:
                t = clock()
            self.sink(TimedFrame(self.camera, i, t, rgb))
            i += 1
            self.frames = i


# --------------------------------------------------------------------------- assembly


class FrameAssembler:
    """Frame sets by nearest timestamp (module docstring, step 2).

    ``push`` takes camera frames (any thread); complete sets go to ``emit`` (a list of
    ``TimedFrame`` in view order), on the thread that calls ``push`` / ``poll``. Frames
    must arrive per camera in timestamp order.

    Args:
        num_cameras: N.
        tolerance: largest |t - T| of a set's frame from the reference time T, s.
        emit: called with each complete set.
        counters: where drops are counted.
        silence: a camera with no frame at or after T this long after T is taken as
            missing for that set, s.
        now: the clock (tests may pass a simulated one).
    """

    def __init__(self, num_cameras: int, tolerance: float,
                 emit: Callable[[list[TimedFrame]], None], counters: LiveCounters,
                 silence: float = 0.25, now: Callable[[], float] = clock) -> None:
        self.n = int(num_cameras)
        self.tolerance = float(tolerance)
        self.silence = float(silence)
        self.emit = emit
        self.counters = counters
        self.now = now
        self.pending: list[collections.deque[TimedFrame]] = [
            collections.deque() for _ in range(self.n)]
        self.last_t = -math.inf
        self.lock = threading.Lock()

    def push(self, frame: TimedFrame) -> None:
        self.counters.add("frames_captured")
        with self.lock:
            if frame.t <= self.last_t:
                self.counters.add("frames_late")
                return
            self.pending[frame.camera].append(frame)
            ready = self._assemble()
        for s in ready:
            self.emit(s)

    def poll(self) -> None:
        """Re-check the pending frames (a silent camera times out by the clock)."""
        with self.lock:
            ready = self._assemble()
        for s in ready:
            self.emit(s)

    def flush(self) -> None:
        """At the end of the streams: assemble what can be, count the rest as late."""
        with self.lock:
            ready = self._assemble(final=True)
            left = sum(len(q) for q in self.pending)
            for q in self.pending:
                q.clear()
        if left:
            self.counters.add("frames_late", left)
        for s in ready:
            self.emit(s)

    def _assemble(self, final: bool = False) -> list[list[TimedFrame]]:
        out: list[list[TimedFrame]] = []
        tol = self.tolerance
        ref = self.pending[0]
        while ref:
            T = ref[0].t
            chosen: list[int | None] = []
            for c in range(self.n):
                q = self.pending[c]
                while len(q) > 1 and q[0].t < T - tol and q[1].t <= T + tol:
                    q.popleft()  # can never match this or a later reference
                    self.counters.add("frames_late")
                decided = final or any(f.t >= T for f in q) or self.now() > T + self.silence
                if not decided:
                    return out
                best = min(range(len(q)), key=lambda k: abs(q[k].t - T)) if q else None
                chosen.append(best if best is not None and abs(q[best].t - T) <= tol
                              else None)
            if any(k is None for k in chosen):
                ref.popleft()
                self.counters.add("sets_incomplete")
                continue
            frames = []
            for c, k in enumerate(chosen):
                q = self.pending[c]
                for _ in range(int(k)):  # passed over: a nearer frame was taken
                    q.popleft()
                    self.counters.add("frames_late")
                frames.append(q.popleft())
            self.last_t = max(f.t for f in frames)
            self.counters.add("sets_assembled")
            out.append(frames)
        return out


class SetMailbox:
    """Hand-over of complete sets to the pipeline thread.

    ``newest``: one slot; a set put while one waits replaces it (the replaced one counts
    as ``sets_dropped_busy``). ``queue``: every set is kept, in order."""

    def __init__(self, policy: str, counters: LiveCounters) -> None:
        if policy not in ("newest", "queue"):
            raise ConfigError(f"--on-busy must be newest or queue, got {policy!r}")
        self.policy = policy
        self.counters = counters
        self.items: collections.deque[tuple[int, list[TimedFrame]]] = collections.deque()
        self.cond = threading.Condition()
        self.closed = False
        self.next_number = 0

    def put(self, frames: list[TimedFrame]) -> None:
        with self.cond:
            if self.policy == "newest" and self.items:
                self.items.clear()
                self.counters.add("sets_dropped_busy")
            self.items.append((self.next_number, frames))
            self.next_number += 1
            self.cond.notify()

    def handoff(self, number: int, frames: list[TimedFrame]) -> None:
        """Put a set keeping its number; ``newest`` waits until the slot is free (the
        consumer took the previous set), ``queue`` appends."""
        with self.cond:
            while self.policy == "newest" and self.items and not self.closed:
                self.cond.wait(0.1)
            self.items.append((number, frames))
            self.cond.notify_all()

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def get(self, timeout: float = 0.1) -> tuple[int, list[TimedFrame]] | None:
        """The next set, None on timeout; raises EOFError once closed and empty."""
        with self.cond:
            if not self.items and not self.closed:
                self.cond.wait(timeout)
            if self.items:
                item = self.items.popleft()
                self.cond.notify_all()  # a handoff waiting for the slot
                return item
            if self.closed:
                raise EOFError
            return None


# --------------------------------------------------------------------------- smoothing


class OnlineSmoother:
    """Per-person per-frame smoothing with an online ``smoothing`` plugin (its
    ``online_filter()``: e.g. ``OneEuroFilter``). ``root_yaw`` is unwrapped on the fly
    and given back its branch; parameters are clipped to the joint limits and the
    joints recomputed by forward kinematics (``framework.trajectory``'s conventions)."""

    def __init__(self, plugin: Any, fps: float) -> None:
        from framework.trajectory import UNWRAP_DOFS

        plugin.prepare(fps)
        self.plugin = plugin
        self.unwrap = UNWRAP_DOFS
        self.filters: dict[int, Any] = {}
        self.last_raw: dict[int, np.ndarray] = {}
        self.unwrapped: dict[int, np.ndarray] = {}

    def __call__(self, poses: Sequence[PersonPose], t: float,
                 skeletons: Mapping[int, Any]) -> list[PersonPose]:
        out = []
        for p in poses:
            params = np.asarray(p.params, dtype=float)
            sk = skeletons.get(p.person)
            if not p.present or not np.all(np.isfinite(params)) or sk is None:
                out.append(p)  # held / unknown: published as it is, filter untouched
                continue
            f = self.filters.get(p.person)
            if f is None:
                f = self.filters[p.person] = self.plugin.online_filter()
            x = params.copy()
            u = self.unwrap
            if p.person in self.last_raw:  # continue the unwrapped yaw the short way
                d = np.angle(np.exp(1j * (x[u] - self.last_raw[p.person])))
                x[u] = self.unwrapped[p.person] + d
            self.last_raw[p.person] = params[u].copy()
            self.unwrapped[p.person] = x[u].copy()
            y = np.asarray(f.step(x, t), dtype=float)
            y[u] += params[u] - x[u]  # the estimator's own 2 pi branch
            keep = y[u].copy()
            y = np.clip(y, np.asarray(sk.lower), np.asarray(sk.upper))
            y[u] = keep
            joints = np.asarray(sk.eval_joints(y[None]))[0]
            out.append(PersonPose(p.person, y, joints, p.score, p.present))
        return out


# --------------------------------------------------------------------------- the stages


def build_live_stages(cfg: Mapping[str, Any], registry: Registry
                      ) -> list[tuple[StageSpec, Stage]]:
    """The enabled per-frame stages, built as the offline runner builds them
    (``framework.pipeline.build_frame_stages``)."""
    return build_frame_stages(cfg, registry)


def live_config(cfg: Mapping[str, Any], plates: bool) -> dict[str, Any]:
    """The run config for a live session: ``silhouette=given`` (masks that a camera
    does not deliver) becomes ``background`` with the given plates when ``plates``, else
    with ``method=online`` (plates estimated from past frames: on the studio take it
    reaches the given plates' mask IoU after a few seconds, where MOG2, which
    ``method=auto`` picks for a live source, absorbs people in view from the start;
    ``experiments/results/live_latency.md``)."""
    cfg = _plain(cfg)
    sil = cfg.get("silhouette") or {}
    if sil.get("name") == "given":
        cfg["silhouette"] = {"name": "background", "method": "plate" if plates else "online"}
    return cfg


# --------------------------------------------------------------------------- the session


@dataclass
class LiveStats:
    """What a session measured.

    Attributes:
        latency_ms: capture-to-pose latency of every processed set, ms.
        stage_ms: per processed set, {stage: ms}.
        counts: ``LiveCounters.as_dict`` at the end.
        duration_s: wall time from the first frame's scheduled time to the end.
        fps: the sources' frame rate (files: their own, or ``--fps``).
        warmup_ms: wall time of each warm-up set, ms (``LiveRunner`` ``warmup``).
        messages: the messages published (kept when ``keep_messages``).
    """

    latency_ms: list[float] = field(default_factory=list)
    stage_ms: list[dict[str, float]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0
    fps: float = 0.0
    messages: list[dict[str, Any]] = field(default_factory=list)
    warmup_ms: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """Median / 95th percentile latency, drop shares and counts (JSON-able)."""
        lat = np.asarray(self.latency_ms, dtype=float)
        c = self.counts
        reference = c.get("sets_assembled", 0) + c.get("sets_incomplete", 0)
        stages: dict[str, float] = {}
        for row in self.stage_ms:
            for k in row:
                stages.setdefault(k, 0.0)
        for k in stages:
            vals = [r[k] for r in self.stage_ms if k in r]
            stages[k] = round(float(np.median(vals)), 3)

        def q(p: float) -> float | None:
            return round(float(np.percentile(lat, p)), 3) if lat.size else None

        lost = c.get("sets_dropped_busy", 0) + c.get("sets_incomplete", 0)
        return {
            "fps": self.fps, "duration_s": round(self.duration_s, 3),
            "latency_ms": {"median": q(50), "p95": q(95), "max": q(100)},
            "dropped_share": round(lost / reference, 4) if reference else None,
            "busy_share": round(c.get("sets_dropped_busy", 0) / reference, 4)
            if reference else None,
            "counts": dict(c), "stage_ms_median": stages,
            "warmup_ms": [round(float(v), 1) for v in self.warmup_ms],
        }


class LiveRunner:
    """A live session: capture threads -> assembler -> pipeline -> publishers.

    Args:
        cfg: the composed run config (stages, smoothing, seed, diagnostics); its dataset
            is not used.
        rig: the cameras (the calibration), in source order.
        sources: one device index / URL / file per camera.
        bounds: [2,3] capture volume, metres.
        num_persons: P.
        plates: optional [N,H,W,3] uint8 background plates.
        fps: replay rate of files (None: each file's own).
        tolerance: frame-set tolerance, s (None: half a frame period).
        silence: how long the assembler waits for a silent camera, s.
        on_busy: ``newest`` or ``queue`` (module docstring).
        publisher: a ``framework.live_publish.Publisher`` (None: publish nowhere).
        on_message: called with each message (tests, the viewer).
        max_frames: stop each source after this many frames.
        duration: stop after this many seconds (devices and streams).
        workers: > 0 runs the silhouettes in that many worker processes
            (``framework.live_workers``); 0 in the pipeline thread.
        worker_backend: ``process`` or ``ray``.
        registry: defaults to the process-wide registry.
        keep_messages: keep every message in ``LiveStats.messages``.
        start_delay: s between building everything and the files' frame 0.
        warmup: frame sets run through the stages before the clock starts (files: their
            first frames, read separately, so the replay still starts at frame 0;
            devices and streams: their first frames): the first frames' one-off costs
            (the pose stage's initialisation and body calibration, compilation, caches)
            are paid before the session, and the stages keep the state they built (no
            reset), as a rig that is started before the performance. Not counted in
            the statistics; their wall times are in ``LiveStats.warmup_ms``.
    """

    def __init__(self, cfg: Mapping[str, Any], rig: CameraRig, sources: Sequence[int | str],
                 bounds: np.ndarray, num_persons: int = 2, plates: np.ndarray | None = None,
                 fps: float | None = None, tolerance: float | None = None,
                 silence: float = 0.25, on_busy: str = "newest", publisher: Any = None,
                 on_message: Callable[[dict[str, Any], FrameResult], None] | None = None,
                 max_frames: int | None = None, duration: float | None = None,
                 workers: int = 0, worker_backend: str = "process",
                 registry: Registry | None = None, keep_messages: bool = False,
                 start_delay: float = 0.3, warmup: int = 0) -> None:
        if len(sources) != len(rig):
            raise ConfigError(f"{len(sources)} sources for {len(rig)} calibrated cameras "
                              f"({', '.join(rig.names)}); give one --source per camera, "
                              f"in the calibration's order")
        self.cfg = live_config(cfg, plates is not None)
        self.rig, self.sources = rig, list(sources)
        self.registry = registry or default_registry()
        self.bounds = np.asarray(bounds, dtype=np.float64)
        self.num_persons = int(num_persons)
        self.plates = plates
        self.fps = fps
        self.tolerance = tolerance
        self.silence = float(silence)
        self.on_busy = on_busy
        self.publisher = publisher
        self.on_message = on_message
        self.max_frames = max_frames
        self.duration = duration
        self.workers = int(workers)
        self.worker_backend = worker_backend
        self.keep_messages = keep_messages
        self.start_delay = float(start_delay)
        self.warmup = int(warmup)
        self.counters = LiveCounters()
        self.stop = threading.Event()

    def _info(self, fps: float) -> SequenceInfo:
        return SequenceInfo(name="live", num_persons=self.num_persons, fps=fps,
                            bounds=self.bounds, background=self.plates,
                            seed=int(self.cfg.get("seed", 0)), num_frames=0, frame=None)

    def run(self) -> LiveStats:
        """Run until every source ends (files), ``max_frames`` / ``duration`` is reached or
        SIGINT / Ctrl-C; returns the statistics."""
        from framework.trajectory import build_smoother

        cfg = self.cfg
        stages = build_live_stages(cfg, self.registry)
        smoother = build_smoother(cfg, self.registry)
        if smoother is not None and not hasattr(smoother, "online_filter"):
            raise ConfigError(f"smoothing={cfg['smoothing']['name']} looks at future frames; "
                              "the live mode needs an online one: smoothing=one_euro (or none)")
        sizes = [(c.width, c.height) for c in self.rig]
        threads = [CaptureThread(i, s, lambda f: None, 0.0, self.fps, sizes[i],
                                 self.max_frames, self.stop)
                   for i, s in enumerate(self.sources)]
        fps = threads[0].fps
        info = self._info(fps)
        info.plugins = {spec.name: str(cfg[spec.name]["name"]) for spec, _ in stages}
        pool = None
        if self.workers > 0:
            from framework.live_workers import SilhouettePool

            spec = self.registry.get("silhouette", str(cfg["silhouette"]["name"]))
            module = spec.factory.__module__  # only it is imported in the workers
            pool = SilhouettePool(cfg["silhouette"], self.rig, info, self.workers,
                                  self.worker_backend, seed=int(cfg.get("seed", 0)),
                                  module=module if module.startswith("plugins.") else None)
            given = self.registry.build("silhouette", {"name": "given"})
            stages = [(spec, given if spec.name == "silhouette" else obj)
                      for spec, obj in stages]
        for _, obj in stages:
            obj.prepare(self.rig, info)
            obj.reset()
        smooth = OnlineSmoother(smoother, fps) if smoother is not None else None
        stats = LiveStats(fps=fps)
        diag = RunDiagnostics(DiagnosticsConfig.from_config(cfg.get("diagnostics")),
                              self.rig.names, self.num_persons, info.plugins, "live",
                              emit=lambda line: print(line, file=sys.stderr))
        if self.warmup > 0:
            stats.warmup_ms = self._warm_up(threads, stages, info, diag, pool is not None)
        tol = self.tolerance if self.tolerance is not None else 0.5 / fps
        mailbox = SetMailbox(self.on_busy, self.counters)
        assembler = FrameAssembler(len(self.rig), tol, mailbox.put, self.counters,
                                   self.silence)
        ready = mailbox  # what the pipeline thread reads
        if pool is not None:  # a silhouette thread between the assembler and the pipeline
            pool.start()
            ready = SetMailbox(self.on_busy, self.counters)
            masker = threading.Thread(target=self._masks, args=(pool, mailbox, ready),
                                      name="live-silhouettes", daemon=True)
            masker.start()
        start = clock() + self.start_delay
        for t in threads:  # every file's frame 0 at the same time
            t.sink = assembler.push
            t.start_time = start
            t.start()

        def assemble() -> None:  # polls for silent cameras; ends the sets at the end
            while any(t.is_alive() for t in threads):
                if self.duration is not None and clock() - start > self.duration:
                    self.stop.set()
                time.sleep(tol / 2)
                assembler.poll()
            assembler.flush()
            mailbox.close()

        feeder = threading.Thread(target=assemble, name="live-assemble", daemon=True)
        feeder.start()
        pose_stage = next((obj for spec, obj in stages if spec.name == "pose"), None)
        from framework.skeleton import EVAL_JOINTS

        try:
            while True:
                try:
                    item = ready.get(0.1)
                except EOFError:
                    break
                if item is None:
                    continue
                number, frames = item
                result = self._process(number, frames, start, stages, info, diag)
                poses = list(result.poses or [])
                if smooth is not None and pose_stage is not None and poses:
                    t_cap = min(f.t for f in frames)
                    poses = smooth(poses, t_cap, pose_stage.person_skeletons())
                published = clock()
                self.counters.add("sets_processed")
                t_cap = min(f.t for f in frames)
                msg = _message(number, t_cap, published, frames, self.rig.names, poses,
                               EVAL_JOINTS, self.counters.as_dict(), result.times_ms,
                               smooth is None)
                stats.latency_ms.append(1e3 * (published - t_cap))
                stats.stage_ms.append(dict(result.times_ms))
                if self.publisher is not None:
                    self.publisher.send(msg)
                if self.keep_messages:
                    stats.messages.append(msg)
                if self.on_message is not None:
                    self.on_message(msg, result)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop.set()
            for t in threads:
                t.join(timeout=2.0)
            feeder.join(timeout=2.0)
            if pool is not None:
                mailbox.close()
                masker.join(timeout=5.0)
                pool.close()
        errors = [t.error for t in threads if t.error is not None]
        if errors:
            raise errors[0]
        stats.counts = self.counters.as_dict()
        stats.duration_s = clock() - start
        return stats

    def _masks(self, pool: Any, sets: SetMailbox, ready: SetMailbox) -> None:
        """The silhouette thread (``workers`` > 0): the masks of each set the busy
        policy lets through, computed by the worker pool while the pipeline thread runs
        the previous set's later stages; handed on when the pipeline has taken the
        previous one (one set in flight: masks are not computed for sets that would
        be dropped)."""
        try:
            while True:
                try:
                    item = sets.get(0.1)
                except EOFError:
                    return
                if item is None:
                    continue
                number, frames = item
                masks, ms = pool.compute(frames)
                for f, m in zip(frames, masks, strict=True):
                    f.mask, f.worker_ms = m, ms
                ready.handoff(number, frames)
        finally:
            ready.close()

    def _warm_up(self, threads: list[CaptureThread], stages: list[tuple[StageSpec, Stage]],
                 info: SequenceInfo, diag: RunDiagnostics, masks: bool) -> list[float]:
        """The first ``warmup`` frame sets through the stages (``warmup`` argument);
        returns their wall times, ms. With worker processes the masks are computed here
        by a silhouette stage of this process."""
        sil = None
        if masks:
            sil = self.registry.build("silhouette", self.cfg["silhouette"],
                                      seed=int(self.cfg.get("seed", 0)))
            sil.prepare(self.rig, info)
            sil.reset()
        caps = [open_capture(t.source) if t.file else t.cap for t in threads]
        out = []
        try:
            for k in range(self.warmup):
                frames = []
                for c, cap in enumerate(caps):
                    ok, bgr = cap.read()
                    if not ok or bgr is None:
                        return out
                    frames.append(TimedFrame(c, k, clock(),
                                             cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
                t0 = clock()
                if sil is not None:
                    images = np.stack([f.image for f in frames])
                    m = sil(FrameResult(frame=MultiViewFrame(k, 0.0, images)))
                    for f, mask in zip(frames, m, strict=True):
                        f.mask = mask
                self._process(k, frames, frames[0].t, stages, info, diag)
                out.append((clock() - t0) * 1e3)
        finally:
            for t, cap in zip(threads, caps, strict=True):
                if t.file:
                    cap.release()
        return out

    def _process(self, number: int, frames: list[TimedFrame], start: float,
                 stages: list[tuple[StageSpec, Stage]], info: SequenceInfo,
                 diag: RunDiagnostics) -> FrameResult:
        """One frame set through the stages (the offline runner's per-frame loop,
        without ground truth or metrics)."""
        masks = [f.mask for f in frames]
        sil = np.stack(masks) if all(m is not None for m in masks) else None
        frame = MultiViewFrame(index=number, time=frames[0].t - start,
                               images=np.stack([f.image for f in frames]), silhouettes=sil)
        result = FrameResult(frame=frame)
        if sil is not None:
            result.times_ms["silhouette.worker"] = max(f.worker_ms for f in frames)
        diag.start_frame()
        skipped = False
        for spec, obj in stages:
            if skipped and spec.field != "poses":
                continue
            obj.timings = {}
            t0 = clock()
            if skipped:
                obj(blank_result(result, info.num_persons))
            else:
                setattr(result, spec.field, obj(result))
            result.times_ms[spec.name] = (clock() - t0) * 1e3
            for step, ms in obj.timings.items():
                result.times_ms[f"{spec.name}.{step}"] = float(ms)
            if not skipped:
                skipped = diag.check(spec.field, result)
        diag.end_frame(result, skipped)
        return result


def _message(number: int, t_cap: float, published: float, frames: list[TimedFrame],
             cameras: Sequence[str], poses: Sequence[PersonPose], joint_names: Sequence[str],
             counts: Mapping[str, int], times: Mapping[str, float], raw: bool
             ) -> dict[str, Any]:
    from framework.live_publish import pose_message

    ts = [f.t for f in frames]
    return pose_message(number, t_cap, published, cameras, poses, joint_names, counts,
                        times, 1e3 * (max(ts) - min(ts)), raw=raw)


# --------------------------------------------------------------------------- viewer


class LiveViewer:
    """Each processed set in the rerun viewer (``plugins.visualisation.rerun_view``):
    the 3D scene (voxels, labels, blobs, skeletons) and optionally one camera's image."""

    def __init__(self, rig: CameraRig, bounds: np.ndarray, save: str | None = None,
                 camera: int | None = None, image_scale: float = 0.5) -> None:
        import rerun as rr

        from plugins.visualisation.rerun_view import log_scene, viewer_blueprint

        self.rig, self.camera, self.image_scale = rig, camera, float(image_scale)
        views = [] if camera is None else [int(camera)]
        self.views = views
        self.rec = rr.RecordingStream("mvmocap-live")
        blueprint = viewer_blueprint(rig.names, views)
        if save:
            self.rec.save(save, default_blueprint=blueprint)
        else:
            self.rec.spawn(default_blueprint=blueprint)
        log_scene(self.rec, rig, bounds, self.image_scale)
        self.previous: set[str] = set()

    def __call__(self, message: Mapping[str, Any], result: FrameResult) -> None:
        from framework.pipeline import frame_artefacts
        from plugins.visualisation.rerun_view import log_frame

        art = frame_artefacts(result)
        images = result.frame.images if self.views else None
        self.previous = log_frame(self.rec, self.rig, art, int(result.frame.index),
                                  float(result.frame.time), images, self.views, None,
                                  self.image_scale, 80, self.previous)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


# --------------------------------------------------------------------------- entry points


def _take_defaults(take: Path | None) -> dict[str, Any]:
    """Calibration, videos, plates, bounds and persons of a take folder (the ``folder``
    dataset's layout), where it has them."""
    out: dict[str, Any] = {}
    if take is None:
        return out
    from framework.calibration import find_calibration
    from framework.toml_io import read_toml

    if not take.is_dir():
        raise DataError(f"--take {take}: not a folder")
    out["calibration"] = find_calibration(take)
    meta = read_toml(take / "dataset.toml") if (take / "dataset.toml").is_file() else {}
    if "bounds" in meta:
        out["bounds"] = np.asarray(meta["bounds"], dtype=np.float64)
    if "num_persons" in meta:
        out["num_persons"] = int(meta["num_persons"])
    out["take"] = take
    return out


def read_plates(folder: Path, rig: CameraRig) -> np.ndarray:
    """[N,H,W,3] uint8 RGB plates ``folder/<camera>.png`` (``mvmocap plate`` writes them)."""
    from framework.dataset_io import read_png

    missing = [n for n in rig.names if not (folder / f"{n}.png").is_file()]
    if missing:
        raise DataError(f"{folder}: no plate for camera(s) {', '.join(missing)} "
                        f"(expected <camera>.png; write them with: mvmocap plate TAKE)")
    return np.stack([read_png(folder / f"{n}.png") for n in rig.names])


def run_live(cfg: Mapping[str, Any], calibration: str | Path, sources: Sequence[int | str],
             bounds: np.ndarray | None = None, plates: str | Path | np.ndarray | None = None,
             **kwargs: Any) -> LiveStats:
    """Read the calibration (any format ``framework.calibration`` reads), the plates
    (a folder of ``<camera>.png`` or an array), default the bounds to the cameras'
    common view, and run a ``LiveRunner`` (``kwargs``: its other arguments)."""
    from framework.calibration import read_calibration

    rig = read_calibration(calibration)
    if bounds is None:
        from plugins.dataset.bounds import auto_bounds

        bounds = auto_bounds(rig)
    if plates is not None and not isinstance(plates, np.ndarray):
        plates = read_plates(Path(plates), rig)
    return LiveRunner(cfg, rig, [parse_source(s) for s in sources], bounds,
                      plates=plates, **kwargs).run()


def main(argv: Sequence[str]) -> int:
    from framework.cli import compose, normalise_overrides
    from framework.config_check import check_run_config

    ap = ArgParser(prog="mvmocap live", description=__doc__,
                   formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("overrides", nargs="*", help="config overrides, as for mvmocap run "
                    "(e.g. smoothing=one_euro pose.particles=100)")
    ap.add_argument("--source", action="append", default=[],
                    help="one per camera, in the calibration's order: device index, "
                    "stream URL or video file")
    ap.add_argument("--take", type=Path, default=None, help="a take folder: its "
                    "calibration, videos/<camera>.* (when no --source), background/ "
                    "plates and dataset.toml bounds / persons")
    ap.add_argument("--calibration", type=Path, default=None)
    ap.add_argument("--plates", type=Path, default=None,
                    help="folder of <camera>.png background plates (default: the take's)")
    ap.add_argument("--no-plates", action="store_true",
                    help="ignore the take's plates: learn the background online")
    ap.add_argument("--bounds", type=float, nargs=6, default=None,
                    metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"))
    ap.add_argument("--persons", type=int, default=None)
    ap.add_argument("--fps", type=float, default=None, help="replay rate of video files "
                    "(default: their own)")
    ap.add_argument("--tolerance-ms", type=float, default=None,
                    help="frame-set tolerance (default: half a frame period)")
    ap.add_argument("--on-busy", choices=("newest", "queue"), default="newest")
    ap.add_argument("--udp", default=None, help="HOST:PORT for JSON datagrams")
    ap.add_argument("--tcp", default=None, help="HOST:PORT to serve line-delimited JSON on")
    ap.add_argument("--osc", default=None, help="HOST:PORT for OSC bundles")
    ap.add_argument("--view", action="store_true", help="show the poses in rerun")
    ap.add_argument("--view-save", default=None, help="write the rerun recording to FILE.rrd")
    ap.add_argument("--view-camera", type=int, default=None,
                    help="log this camera's images in the viewer")
    ap.add_argument("--warmup", type=int, default=0, help="run the first N frame sets "
                    "through the stages before the clock starts (one-off first-frame costs)")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    ap.add_argument("--workers", type=int, default=0, help="silhouettes in K worker "
                    "processes (0: in the pipeline thread)")
    ap.add_argument("--worker-backend", choices=("process", "ray"), default="process")
    ap.add_argument("--stats", type=Path, default=None, help="write the statistics JSON")
    a = ap.parse_args(list(argv))

    take = _take_defaults(a.take)
    calibration = a.calibration or take.get("calibration")
    if calibration is None:
        raise ConfigError("live needs --calibration FILE (or --take DIR)")
    from framework.calibration import read_calibration

    rig = read_calibration(calibration)
    sources = list(a.source)
    if not sources and a.take is not None:
        from framework.video import find_camera_video

        sources = [str(find_camera_video(a.take / "videos", n)) for n in rig.names]
    if not sources:
        raise ConfigError("live needs one --source per camera (or --take DIR with videos/)")
    plates = a.plates
    if plates is None and a.take is not None and (a.take / "background").is_dir():
        plates = a.take / "background"
    if a.no_plates:
        plates = None
    bounds = np.asarray(a.bounds, dtype=float).reshape(2, 3) if a.bounds else \
        take.get("bounds")
    cfg = compose(normalise_overrides(a.overrides))
    registry = default_registry()
    from omegaconf import OmegaConf

    plain = live_config(OmegaConf.to_container(cfg, resolve=True), plates is not None)
    check_run_config(plain, registry)
    from framework.live_publish import Publisher

    publisher = Publisher(a.udp, a.tcp, a.osc)
    viewer = None
    if a.view or a.view_save:
        try:
            import rerun  # noqa: F401
        except ImportError:
            print("warning: --view needs rerun (pip install 'mvmocap[viewer]'); "
                  "running without the viewer", file=sys.stderr)
        else:
            if bounds is None:
                from plugins.dataset.bounds import auto_bounds

                bounds = auto_bounds(rig)
            viewer = LiveViewer(rig, bounds, a.view_save, a.view_camera)
    persons = a.persons or take.get("num_persons", 2)
    try:
        stats = run_live(plain, calibration, sources, bounds, plates, num_persons=persons,
                         fps=a.fps, tolerance=None if a.tolerance_ms is None
                         else a.tolerance_ms / 1e3, on_busy=a.on_busy, publisher=publisher,
                         on_message=viewer, max_frames=a.max_frames, duration=a.duration,
                         workers=a.workers, worker_backend=a.worker_backend,
                         registry=registry, warmup=a.warmup)
    finally:
        publisher.close()
        if viewer is not None:
            viewer.close()
    summary = stats.summary()
    lat = summary["latency_ms"]
    c = summary["counts"]
    print(f"live: {c['sets_processed']} frame sets processed of {c['sets_assembled']} "
          f"assembled at {stats.fps:g} fps; latency median {lat['median']} ms, p95 "
          f"{lat['p95']} ms; dropped {c['sets_dropped_busy']} busy + "
          f"{c['sets_incomplete']} incomplete sets, {c['frames_late']} late frames")
    if a.stats is not None:
        a.stats.parent.mkdir(parents=True, exist_ok=True)
        a.stats.write_text(json.dumps(summary, indent=2))
    return 0
