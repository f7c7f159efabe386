"""Per-camera silhouettes of the live mode in worker processes (``--workers K``).

The silhouette stage is independent per camera (its background model is per view), so
each camera's frames can be processed where a core is free, as soon as the capture
thread has them, before the frame set is complete. ``SilhouettePool`` gives camera c to
worker ``c % K``; every worker builds the configured silhouette plugin once per camera
on a one-camera rig (the plugin's own per-view state: plates, online model, clean-up
areas, capture-volume mask) and returns [H,W] masks. The pipeline's silhouette stage is
then ``given`` (it reads the masks the workers put in ``MultiViewFrame.silhouettes``).

Backends:

- ``process`` (``multiprocessing``, spawn): images and masks travel through one
  ``SharedMemory`` ring of ``SLOTS`` slots per camera (each slot tagged with its frame
  number, so a slot overwritten by a worker that fell ``SLOTS`` frames behind is
  detected and that frame dropped as late); only (camera, slot, number) tuples go
  through the queues. A worker that finds several frames of a camera waiting does
  the newest only (the older ones would arrive late anyway; not with
  ``on_busy="queue"``, which wants every frame).
- ``ray``: one actor per worker (``ray.init`` local unless ``RAY_ADDRESS`` points at a
  cluster); images go through Ray's object store. This is the backend that spans
  machines: what it changes is in ``experiments/results/live_latency.md``.

Blob detection stays in the pipeline: its 2D labelling and the fusion share the
identity tracker's state (``plugins/blobs``), so it is not cleanly separable per view.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time
from collections.abc import Callable, Mapping
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from framework.data import MultiViewFrame
from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.stages import FrameResult, SequenceInfo

SLOTS = 8
"""Ring slots per camera (frames a worker may lag before its frames are dropped)."""


def _camera_info(info: SequenceInfo, c: int) -> SequenceInfo:
    """``info`` for camera ``c`` alone (its plate)."""
    bg = None if info.background is None else np.asarray(info.background)[c:c + 1]
    return SequenceInfo(name=info.name, num_persons=info.num_persons, fps=info.fps,
                        bounds=np.asarray(info.bounds), background=bg, seed=info.seed,
                        plugins=dict(info.plugins), num_frames=0, frame=None)


def build_camera_stages(cfg: Mapping[str, Any], rig: CameraRig, info: SequenceInfo,
                        cams: list[int], seed: int, module: str | None = None
                        ) -> dict[int, Any]:
    """{camera: silhouette stage prepared on a one-camera rig} (in the worker).

    ``module``: the plugin's module; only it is registered (a worker then imports
    what the silhouette plugin needs, not every plugin's dependencies). None: the full
    registry."""
    import importlib

    from framework.registry import Registry

    if module is None:
        registry = Registry()
    else:
        registry = Registry(builtins=False, entry_points=False)
        registry.register_plugin(importlib.import_module(module), name=module)
    out = {}
    for c in cams:
        stage = registry.build("silhouette", dict(cfg), seed=seed)
        stage.prepare(CameraRig([rig[c]]), _camera_info(info, c))
        stage.reset()
        out[c] = stage
    return out


def camera_mask(stage: Any, image: np.ndarray, seq: int) -> np.ndarray:
    """[H,W] bool silhouette of one camera's [H,W,3] image."""
    frame = MultiViewFrame(index=int(seq), time=0.0, images=image[None])
    return np.asarray(stage(FrameResult(frame=frame)))[0]


class _Ring:
    """One camera's shared ring: images [S,H,W,3] uint8, masks [S,H,W] uint8, and the
    frame number held by each image / mask slot [2,S] int64."""

    def __init__(self, h: int, w: int, name: str | None = None) -> None:
        self.shape = (h, w)
        n_img, n_mask, n_tag = SLOTS * h * w * 3, SLOTS * h * w, 2 * SLOTS * 8
        self.owner = name is None
        size = n_img + n_mask + n_tag
        self.shm = shared_memory.SharedMemory(name=name, create=self.owner, size=size)
        buf = self.shm.buf
        self.images = np.ndarray((SLOTS, h, w, 3), np.uint8, buf, 0)
        self.masks = np.ndarray((SLOTS, h, w), np.uint8, buf, n_img)
        self.tags = np.ndarray((2, SLOTS), np.int64, buf, n_img + n_mask)
        if self.owner:
            self.tags[:] = -1

    def close(self) -> None:
        del self.images, self.masks, self.tags
        self.shm.close()
        if self.owner:
            self.shm.unlink()


def _process_worker(cfg: dict, rig: CameraRig, info: SequenceInfo, cams: list[int],
                    seed: int, rings: dict[int, tuple[str, int, int]], inbox: Any,
                    outbox: Any, module: str | None, skip_stale: bool) -> None:
    """Worker process: masks for its cameras until it reads None."""
    stages = build_camera_stages(cfg, rig, info, cams, seed, module)
    shared = {c: _Ring(h, w, name) for c, (name, h, w) in rings.items()}
    outbox.put(("ready", cams))
    try:
        while True:
            items = [inbox.get()]
            while True:  # everything waiting: only each camera's newest is worth doing
                try:
                    items.append(inbox.get_nowait())
                except queue.Empty:
                    break
            if any(i is None for i in items):
                return
            todo: list[tuple[int, int, int]] = []
            for c, slot, seq in items:
                old = next((k for k, job in enumerate(todo) if job[0] == c), None)
                if skip_stale and old is not None:  # a newer frame of that camera waits
                    outbox.put((*todo.pop(old), -1.0))
                todo.append((c, slot, seq))
            for c, slot, seq in todo:
                ring = shared[c]
                t0 = time.perf_counter()
                if ring.tags[0, slot] != seq:  # overwritten: the worker fell behind
                    outbox.put((c, slot, seq, -1.0))
                    continue
                mask = camera_mask(stages[c], ring.images[slot], seq)
                ring.masks[slot] = mask
                ring.tags[1, slot] = seq
                outbox.put((c, slot, seq, (time.perf_counter() - t0) * 1e3))
    finally:
        for r in shared.values():
            r.close()


class _RayWorker:
    """The Ray actor: the same per-camera stages."""

    def __init__(self, cfg: dict, rig: CameraRig, info: SequenceInfo, cams: list[int],
                 seed: int, module: str | None) -> None:
        self.stages = build_camera_stages(cfg, rig, info, cams, seed, module)

    def mask(self, c: int, seq: int, image: np.ndarray) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        m = camera_mask(self.stages[c], image, seq)
        return m, (time.perf_counter() - t0) * 1e3


class SilhouettePool:
    """Silhouettes of every camera in ``workers`` processes (module docstring).

    ``start(push)`` starts the workers and the collector (``push`` gets each
    ``TimedFrame`` with its ``mask``); ``submit(frame)`` is called by the capture
    threads; ``drain()`` waits for the frames in flight; ``close()`` stops everything.
    """

    def __init__(self, cfg: Mapping[str, Any], rig: CameraRig, info: SequenceInfo,
                 workers: int, backend: str = "process", seed: int = 0,
                 module: str | None = None, skip_stale: bool = True) -> None:
        if backend not in ("process", "ray"):
            raise ConfigError(f"--worker-backend must be process or ray, got {backend!r}")
        self.cfg, self.rig, self.info = dict(cfg), rig, info
        self.k = max(1, min(int(workers), len(rig)))
        self.backend, self.seed, self.module = backend, int(seed), module
        self.skip_stale = bool(skip_stale)
        self.assign = {c: c % self.k for c in range(len(rig))}
        self.pending: dict[tuple[int, int], Any] = {}
        self.lock = threading.Lock()
        self.push: Callable[[Any], None] | None = None
        self.closed = False
        self.late = 0

    # ------------------------------------------------------------------ start / stop
    def start(self, push: Callable[[Any], None], on_drop: Callable[[], None] | None = None,
              timeout: float = 120.0) -> None:
        """Start the workers; ``push`` gets each frame with its mask, ``on_drop`` is
        called for a frame a worker skipped (it fell behind)."""
        self.push = push
        self.on_drop = on_drop or (lambda: None)
        cams = [[c for c in self.assign if self.assign[c] == w] for w in range(self.k)]
        if self.backend == "ray":
            self._start_ray(cams)
        else:
            self._start_processes(cams, timeout)
        self.collector = threading.Thread(target=self._collect, name="live-collect",
                                          daemon=True)
        self.collector.start()

    def _start_processes(self, cams: list[list[int]], timeout: float) -> None:
        ctx = mp.get_context("spawn")  # no fork of a process with threads running
        self.rings = {c: _Ring(cam.height, cam.width) for c, cam in enumerate(self.rig)}
        self.outbox = ctx.Queue()
        self.inboxes = [ctx.Queue() for _ in range(self.k)]
        info = _camera_info(self.info, 0)
        info.background = self.info.background  # the workers slice their cameras' plates
        self.procs = []
        for w in range(self.k):
            rings = {c: (self.rings[c].shm.name, *self.rings[c].shape) for c in cams[w]}
            p = ctx.Process(target=_process_worker, name=f"live-silhouette-{w}",
                            args=(self.cfg, self.rig, info, cams[w], self.seed, rings,
                                  self.inboxes[w], self.outbox, self.module,
                                  self.skip_stale),
                            daemon=True)
            p.start()
            self.procs.append(p)
        ready = 0
        deadline = time.monotonic() + timeout
        while ready < self.k:  # the workers import and prepare before frame 0
            try:
                msg = self.outbox.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                raise RuntimeError("live workers did not start within "
                                   f"{timeout:.0f} s") from None
            ready += msg[0] == "ready"

    def _start_ray(self, cams: list[list[int]]) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--worker-backend ray needs ray (pip install "
                              "'mvmocap[cluster]')") from None
        if not ray.is_initialized():
            ray.init(num_cpus=None, include_dashboard=False, log_to_driver=False)
        self.ray = ray
        actor = ray.remote(_RayWorker)
        self.actors = [actor.remote(self.cfg, self.rig, self.info, cams[w], self.seed,
                                    self.module)
                       for w in range(self.k)]
        self.refs: dict[Any, tuple[int, int]] = {}

    def drain(self, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if not self.pending:
                    return
            time.sleep(0.005)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.backend == "ray":
            self.collector.join(timeout=2.0)
            for a in self.actors:
                self.ray.kill(a)
            return
        for q in self.inboxes:
            q.put(None)
        for p in self.procs:
            p.join(timeout=5.0)
            if p.is_alive():
                p.terminate()
        self.outbox.put(None)
        self.collector.join(timeout=2.0)
        for r in self.rings.values():
            r.close()

    # ------------------------------------------------------------------ per frame
    def submit(self, frame: Any) -> None:
        """From a capture thread: send ``frame`` (a ``TimedFrame``) to its worker."""
        c, seq = frame.camera, frame.seq
        with self.lock:
            self.pending[(c, seq)] = frame
        if self.backend == "ray":
            ref = self.actors[self.assign[c]].mask.remote(c, seq, frame.image)
            with self.lock:
                self.refs[ref] = (c, seq)
            return
        slot = seq % SLOTS
        ring = self.rings[c]
        ring.tags[0, slot] = -1  # being written
        ring.images[slot] = frame.image
        ring.tags[0, slot] = seq
        self.inboxes[self.assign[c]].put((c, slot, seq))

    def _collect(self) -> None:
        if self.backend == "ray":
            return self._collect_ray()
        while True:
            msg = self.outbox.get()
            if msg is None:
                return
            c, slot, seq, ms = msg
            with self.lock:
                frame = self.pending.pop((c, seq), None)
            if frame is None:
                continue
            ring = self.rings[c]
            mask = ring.masks[slot].astype(bool) if ms >= 0 else None
            if mask is None or ring.tags[1, slot] != seq:  # skipped or overwritten
                self.late += 1
                self.on_drop()
                continue
            frame.mask, frame.worker_ms = mask, float(ms)
            self.push(frame)

    def _collect_ray(self) -> None:
        ray = self.ray
        while not self.closed or self.refs:
            with self.lock:
                refs = list(self.refs)
            if not refs:
                time.sleep(0.002)
                continue
            done, _ = ray.wait(refs, num_returns=1, timeout=0.05)
            for ref in done:
                with self.lock:
                    c, seq = self.refs.pop(ref)
                    frame = self.pending.pop((c, seq), None)
                mask, ms = ray.get(ref)
                if frame is not None:
                    frame.mask, frame.worker_ms = np.asarray(mask, dtype=bool), float(ms)
                    self.push(frame)
