"""Per-camera silhouettes of the live mode in worker processes (``--workers K``).

The silhouette stage is independent per camera (its background model is per view), so
a frame set's views can be processed side by side. ``SilhouettePool`` gives camera c to
worker ``c % K``; every worker builds the configured silhouette plugin once per camera
on a one-camera rig (the plugin's own per-view state: plates, online model, clean-up
areas, capture-volume mask; only the plugin's module is imported) and returns [H,W]
masks. ``compute(frames)`` sends one frame set's images to the workers and waits for
its masks. The live runner calls it from a thread of its own between the assembler and
the pipeline thread (``framework.live``), so that the next set's silhouettes are
computed while the pipeline thread runs the later stages of the current one (a
two-stage frame pipeline, one set in flight); the pipeline's silhouette stage is then
``given`` (it reads the masks put in ``MultiViewFrame.silhouettes``).

Only the sets that the busy policy lets through are computed: feeding every captured
frame to the workers as it arrives (measured first) spent the cores on masks of frames
that were then dropped, and workers that skipped frames to keep up skipped different
frames per camera, so no set was complete.

Backends:

- ``process`` (``multiprocessing``, spawn): the images and masks travel through one
  ``SharedMemory`` block per camera; only (camera, frame number) tuples go through the
  queues.
- ``ray``: one actor per worker (``ray.init`` local unless ``RAY_ADDRESS`` points at a
  cluster); images go through Ray's object store. This is the backend that spans
  machines: what that changes is in ``experiments/results/live_latency.md``.

Blob detection stays in the pipeline: its 2D labelling and the fusion share the
identity tracker's state (``plugins/blobs``), so it is not cleanly separable per view.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
from collections.abc import Mapping, Sequence
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from framework.data import MultiViewFrame
from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.stages import FrameResult, SequenceInfo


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


class _Shared:
    """One camera's shared block: the image [H,W,3] uint8 and the mask [H,W] uint8."""

    def __init__(self, h: int, w: int, name: str | None = None) -> None:
        self.shape = (h, w)
        self.owner = name is None
        self.shm = shared_memory.SharedMemory(name=name, create=self.owner,
                                              size=h * w * 4)
        self.image = np.ndarray((h, w, 3), np.uint8, self.shm.buf, 0)
        self.mask = np.ndarray((h, w), np.uint8, self.shm.buf, h * w * 3)

    def close(self) -> None:
        del self.image, self.mask
        self.shm.close()
        if self.owner:
            self.shm.unlink()


def _process_worker(cfg: dict, rig: CameraRig, info: SequenceInfo, cams: list[int],
                    seed: int, blocks: dict[int, tuple[str, int, int]], inbox: Any,
                    outbox: Any, module: str | None) -> None:
    """Worker process: masks for its cameras until it reads None."""
    stages = build_camera_stages(cfg, rig, info, cams, seed, module)
    shared = {c: _Shared(h, w, name) for c, (name, h, w) in blocks.items()}
    outbox.put(("ready", cams, 0.0))
    try:
        while True:
            item = inbox.get()
            if item is None:
                return
            c, seq = item
            t0 = time.perf_counter()
            shared[c].mask[:] = camera_mask(stages[c], shared[c].image, seq)
            outbox.put((c, seq, (time.perf_counter() - t0) * 1e3))
    finally:
        for blk in shared.values():
            blk.close()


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
    """Silhouettes of every camera in ``workers`` processes or Ray actors (module
    docstring): ``start()``, then ``compute(frames)`` per set, ``close()`` at the end."""

    def __init__(self, cfg: Mapping[str, Any], rig: CameraRig, info: SequenceInfo,
                 workers: int, backend: str = "process", seed: int = 0,
                 module: str | None = None) -> None:
        if backend not in ("process", "ray"):
            raise ConfigError(f"--worker-backend must be process or ray, got {backend!r}")
        self.cfg, self.rig, self.info = dict(cfg), rig, info
        self.k = max(1, min(int(workers), len(rig)))
        self.backend, self.seed, self.module = backend, int(seed), module
        self.assign = {c: c % self.k for c in range(len(rig))}
        self.closed = True

    def start(self, timeout: float = 120.0) -> None:
        """Start the workers and wait until each has built its stages."""
        cams = [[c for c in self.assign if self.assign[c] == w] for w in range(self.k)]
        self.closed = False
        if self.backend == "ray":
            self._start_ray(cams)
        else:
            self._start_processes(cams, timeout)

    def _start_processes(self, cams: list[list[int]], timeout: float) -> None:
        ctx = mp.get_context("spawn")  # no fork of a process with threads running
        self.blocks = {c: _Shared(cam.height, cam.width) for c, cam in enumerate(self.rig)}
        self.outbox = ctx.Queue()
        self.inboxes = [ctx.Queue() for _ in range(self.k)]
        self.procs = []
        for w in range(self.k):
            blocks = {c: (self.blocks[c].shm.name, *self.blocks[c].shape) for c in cams[w]}
            p = ctx.Process(target=_process_worker, name=f"live-silhouette-{w}",
                            args=(self.cfg, self.rig, self.info, cams[w], self.seed,
                                  blocks, self.inboxes[w], self.outbox, self.module),
                            daemon=True)
            p.start()
            self.procs.append(p)
        deadline = time.monotonic() + timeout
        ready = 0
        while ready < self.k:  # the workers import and prepare before frame 0
            try:
                msg = self.outbox.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                raise RuntimeError(f"live workers did not start within {timeout:.0f} s"
                                   ) from None
            ready += msg[0] == "ready"

    def _start_ray(self, cams: list[list[int]]) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--worker-backend ray needs ray (pip install "
                              "'mvmocap[cluster]')") from None
        if not ray.is_initialized():
            ray.init(include_dashboard=False, log_to_driver=False)
        self.ray = ray
        actor = ray.remote(_RayWorker)
        self.actors = [actor.remote(self.cfg, self.rig, self.info, cams[w], self.seed,
                                    self.module) for w in range(self.k)]

    def compute(self, frames: Sequence[Any]) -> tuple[list[np.ndarray], float]:
        """The masks [H,W] bool of one set's frames (``TimedFrame``, view order) and the
        slowest worker's ms."""
        if self.backend == "ray":
            refs = [self.actors[self.assign[f.camera]].mask.remote(f.camera, f.seq, f.image)
                    for f in frames]
            out = self.ray.get(refs)
            return [np.asarray(m, dtype=bool) for m, _ in out], max(ms for _, ms in out)
        for f in frames:
            self.blocks[f.camera].image[:] = f.image
            self.inboxes[self.assign[f.camera]].put((f.camera, f.seq))
        masks: dict[int, np.ndarray] = {}
        slowest = 0.0
        while len(masks) < len(frames):
            c, seq, ms = self.outbox.get(timeout=60.0)
            masks[c] = self.blocks[c].mask.astype(bool)
            slowest = max(slowest, float(ms))
        return [masks[f.camera] for f in frames], slowest

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.backend == "ray":
            for a in self.actors:
                self.ray.kill(a)
            return
        for q in self.inboxes:
            q.put(None)
        for p in self.procs:
            p.join(timeout=5.0)
            if p.is_alive():
                p.terminate()
        for blk in self.blocks.values():
            blk.close()
