"""Same-process timing of the compiled (numba) kernels against their numpy references:
the blob, segmentation and reconstruction stages on studio frames.

    python experiments/cue_kernels.py                    # handshake, 12 frames, 5 rounds
    python experiments/cue_kernels.py --frames 20 --rounds 7 --sequences synthetic_kick

The frames (images, given silhouettes, and the visual hull, blobs and segmentation of
the default chain) are computed once. Then every stage runs the frames once per
configuration per round, the configurations interleaved and their order alternating
between rounds, so all of them see the same machine load; per frame the minimum over
the rounds is kept (the machine is shared: the minimum filters other processes' load),
and the median over the frames is printed, with the sub-steps the stage times itself
(``blobs.detect`` ...). The ratio numpy / numba does not drift with the machine.
Each configuration's outputs are compared with the numpy reference's: ``same`` says
whether they are bit-identical on every frame.

``--clock cpu`` (default) reads every timer (the stages' own sub-step timers too) as
the calling thread's CPU time (``time.thread_time``), so time the process spends
preempted by other processes does not count: on a shared, oversubscribed machine the
wall-clock minimum over a few rounds is still inflated, the CPU time is not. Threads
cannot be judged by one thread's CPU time, so the 2-thread configuration runs only with
``--clock wall``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from framework.data import VoxelVolume
from framework.pipeline import run_pipeline
from framework.registry import default_registry
from framework.stages import FrameResult

CONFIGS: dict[str, list[tuple[str, dict]]] = {
    "reconstruction": [("numpy", {"name": "visual_hull", "kernels": "numpy"}),
                       ("numba", {"name": "visual_hull", "kernels": "numba"})],
    "blobs": [("numpy", {"name": "skin_color", "kernels": "numpy"}),
              ("numba", {"name": "skin_color", "kernels": "numba"}),
              ("numba, 2 threads", {"name": "skin_color", "kernels": "numba", "threads": 2})],
    "segmentation": [("numpy", {"name": "graph_cut", "kernels": "numpy"}),
                     ("numba", {"name": "graph_cut", "kernels": "numba"})],
}


def _inputs(stage: str, r: FrameResult) -> FrameResult:
    """What ``stage`` reads of a frame of the default chain; a new volume each time, so
    no run finds another's per-volume cache (its voxel components)."""
    if stage == "reconstruction":
        return FrameResult(frame=r.frame, silhouettes=r.silhouettes)
    v = r.volume
    volume = VoxelVolume(v.origin, v.voxel_size, v.shape, v.indices)
    if stage == "blobs":
        return FrameResult(frame=r.frame, silhouettes=r.silhouettes, volume=volume)
    return FrameResult(frame=r.frame, silhouettes=r.silhouettes, volume=volume,
                       blobs=r.blobs)


def _fingerprint(stage: str, out) -> bytes:
    """Bytes that are equal iff two outputs of ``stage`` are bit-identical."""
    if stage == "reconstruction":
        return out.indices.tobytes()
    if stage == "blobs":
        parts = []
        for b in out.blobs3d:
            parts += [np.asarray(b.position).tobytes(), b.part.encode(),
                      str(sorted(b.persons)).encode(), b.kind.encode(), str(b.views).encode(),
                      np.float64(b.error_px).tobytes(), str(b.observed).encode(),
                      np.asarray(b.color).tobytes()]
        for view in out.blobs2d:
            for b in view:
                parts += [np.asarray(b.center).tobytes(), np.float64(b.area).tobytes(),
                          np.asarray(b.color).tobytes(), str(b.bbox).encode()]
        return b"".join(parts)
    sec = b"" if out.secondary is None else out.secondary.tobytes()
    return out.labels.tobytes() + sec + np.float64(out.energy).tobytes()


def bench_stage(stage: str, results: list[FrameResult], rig, info, rounds: int
                ) -> dict[str, dict[str, float]]:
    """{configuration: {step: median over frames of the min over rounds, ms}} of one
    stage (``CONFIGS``), plus ``same`` (1.0 when its outputs equal the numpy ones)."""
    reg = default_registry()
    built = {}
    for name, cfg in CONFIGS[stage]:
        st = reg.build(stage, cfg)
        st.prepare(rig, info)
        built[name] = st
    def one_pass(st) -> tuple[list[dict[str, float]], list[bytes]]:
        st.reset()
        times, prints = [], []
        for fr in (_inputs(stage, r) for r in results):
            st.timings = {}
            t0 = time.perf_counter()
            out = st(fr)
            t = {"total": (time.perf_counter() - t0) * 1e3}
            t.update({f"{stage}.{k}": v for k, v in getattr(st, "timings", {}).items()})
            times.append(t)
            prints.append(_fingerprint(stage, out))
        return times, prints

    ref = None
    best: dict[str, list[dict[str, float]]] = {}
    same: dict[str, bool] = {}
    for name, st in built.items():  # warm-up (compilation, tables) and the outputs
        _, prints = one_pass(st)
        ref = prints if ref is None else ref
        same[name] = prints == ref
    names = list(built)
    for k in range(rounds):
        for name in names if k % 2 == 0 else names[::-1]:
            times, _ = one_pass(built[name])
            if name not in best:
                best[name] = times
            else:
                best[name] = [{s: min(v, b.get(s, np.inf)) for s, v in t.items()}
                              for t, b in zip(times, best[name], strict=True)]
    out = {}
    for name in names:
        steps = sorted({s for t in best[name] for s in t})
        out[name] = {s: float(np.median([t[s] for t in best[name] if s in t])) for s in steps}
        out[name]["same"] = float(same[name])
    return out


def main(argv: list[str] | None = None, emit: Callable[[str], None] = print) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", nargs="+", default=["synthetic_handshake"])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--stages", nargs="+", default=list(CONFIGS))
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                    help="cpu: thread CPU time (preemption excluded); wall: perf_counter")
    args = ap.parse_args(argv)
    if args.clock == "cpu":
        # every timer of the process, the stages' own included, reads thread CPU time
        time.perf_counter = time.thread_time
        for stage in CONFIGS:
            CONFIGS[stage] = [(n, c) for n, c in CONFIGS[stage] if c.get("threads", 1) == 1]
    reg = default_registry()
    for seq in args.sequences:
        cfg = {"seed": 0, "frames": {"start": 0, "stop": args.frames, "step": 1},
               "dataset": {"name": seq}, "silhouette": {"name": "given"},
               "reconstruction": {"name": "visual_hull"}, "blobs": {"name": "skin_color"},
               "segmentation": {"name": "graph_cut"}, "projection": {"name": "none"},
               "pose": {"name": "none"}}
        s = run_pipeline(cfg, out_dir=None, progress=False, keep_results=True)
        ds = reg.build("dataset", {"name": seq}, seed=0)
        rig, info = ds.rig, ds.info()
        emit(f"\n{seq}, {len(s.results)} frames, min over {args.rounds} rounds per frame, "
             f"median over frames (ms, {args.clock} clock):\n")
        emit("| stage | kernels | step | ms | numpy / this | same output |")
        emit("|---|---|---|---:|---:|---|")
        for stage in args.stages:
            res = bench_stage(stage, s.results, rig, info, args.rounds)
            base = res["numpy"]
            for name, steps in res.items():
                for step, ms in steps.items():
                    if step == "same":
                        continue
                    ratio = base.get(step, np.nan) / ms if ms > 0 else np.nan
                    emit(f"| {stage} | {name} | {step} | {ms:.3f} | {ratio:.2f}x | "
                         f"{'yes' if steps['same'] else 'NO'} |")


if __name__ == "__main__":
    main()
