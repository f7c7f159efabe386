"""Same-process timing of the blobs stage's steps (detect, fuse, identity), old (a frozen
copy of git revision ``--rev``'s ``plugins/blobs``, package ``oldblobs`` in ``--ref``) vs
new (this tree), on the blob stage's inputs captured from one pipeline run of
synthetic_handshake (issue 20). Both stages run the whole sequence (they track), frame by
frame alternately, each call on a fresh copy of the frame's volume (its cache as the
pipeline had it when the blobs stage ran); the 2D and 3D blobs must be equal bit for bit
(asserted).

    python experiments/speed_blobs.py --rev main [--reps 5] [--profile new|old]
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import importlib
import pickle
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # as a script: the repo root

from experiments.speed_profile import (  # noqa: E402
    frozen_package,
    registry_with_cache,
    run_with_stages,
)
from framework.data import VoxelVolume


def make_ref(ref: Path, rev: str) -> None:
    """Write package ``oldblobs`` into ``ref``: ``plugins/blobs`` at git revision ``rev``."""
    frozen_package(ref, rev, "plugins/blobs", "oldblobs")


def capture(frames: int, path: Path, overrides: list[str]) -> dict:
    """The blob stage's inputs of frames 0..frames-1 (images, silhouettes, volume and
    its cache at the stage's call), its config, rig and info."""
    if path.exists():
        return pickle.loads(path.read_bytes())
    import framework.pipeline as fp

    inputs = []
    orig = fp._call_stage

    def spy(spec, obj, result, blank, num_persons):
        if spec.name == "blobs" and not blank:
            v = result.volume
            inputs.append({"frame": result.frame, "silhouettes": result.silhouettes,
                           "volume": None if v is None else
                           (v.origin, v.voxel_size, v.shape, v.indices, dict(v.cache))})
        return orig(spec, obj, result, blank, num_persons)

    fp._call_stage = spy
    try:
        built, _ = run_with_stages(registry_with_cache(frames), overrides, warmup=0)
    finally:
        fp._call_stage = orig
    st = built["blobs"]
    cfg = {k: v for k, v in dict(built["cfg"]["blobs"]).items() if k != "name"}
    data = {"rig": st.rig, "info": st.info, "cfg": cfg, "inputs": inputs,
            "cls": type(st).__name__, "module": type(st).__module__.rsplit(".", 1)[-1]}
    path.write_bytes(pickle.dumps(data))
    return data


def result_of(inp: dict):
    from framework.stages import FrameResult

    r = FrameResult(frame=inp["frame"])
    r.silhouettes = inp["silhouettes"]
    if inp["volume"] is not None:
        o, s, sh, idx, cache = inp["volume"]
        v = VoxelVolume(o, s, sh, idx)
        v.cache.update(cache)
        r.volume = v
    return r


def stage(module, data: dict):
    cls = getattr(module, data["cls"])
    cfg = copy.deepcopy(data["cfg"])
    st = cls(**cfg)
    st.prepare(data["rig"], data["info"])
    st.reset()
    return st


def sequence(stages: dict, inputs: list, reps: int, skip: int = 2,
             prof: cProfile.Profile | None = None) -> tuple[dict, dict]:
    ms = {k: {} for k in stages}
    outs = {k: [] for k in stages}
    for rep in range(reps):
        for st in stages.values():
            st.reset()
        for k in stages:
            outs[k] = []
        order = list(stages) if rep % 2 == 0 else list(stages)[::-1]
        for i, inp in enumerate(inputs):
            for k in order:
                st = stages[k]
                r = result_of(inp)
                if prof is not None and i >= skip:
                    prof.enable()
                t0 = time.perf_counter()
                out = st(r)
                wall = (time.perf_counter() - t0) * 1e3
                if prof is not None:
                    prof.disable()
                outs[k].append(out)
                if i < skip:
                    continue
                for s, v in st.timings.items():
                    ms[k].setdefault(s, []).append(v)
                ms[k].setdefault("total", []).append(wall)
    return {k: {s: float(np.median(v)) for s, v in d.items()} for k, d in ms.items()}, outs


def _eq(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    return a == b


def same(outs: dict) -> None:
    a, b = outs["old"], outs["new"]
    for fa, fb in zip(a, b, strict=True):
        for va, vb in zip(fa.blobs2d, fb.blobs2d, strict=True):
            assert len(va) == len(vb), "2D blob counts differ"
            for x, y in zip(va, vb, strict=True):
                for f in ("view", "kind", "center", "area", "color", "bbox"):
                    assert _eq(getattr(x, f), getattr(y, f)), f"2D {f} differs"
        assert len(fa.blobs3d) == len(fb.blobs3d), "3D blob counts differ"
        for x, y in zip(fa.blobs3d, fb.blobs3d, strict=True):
            for f in ("position", "part", "persons", "kind", "views", "error_px", "observed",
                      "color"):
                assert _eq(getattr(x, f), getattr(y, f)), f"3D {f} differs"
    print(f"same 2D and 3D blobs on {len(a)} frames: ok")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ref", default="/tmp/blobsp/ref")
    ap.add_argument("--cap", default="/tmp/blobsp/cap.pkl")
    ap.add_argument("--frames", type=int, default=18)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--rev", default=None, help="write --ref from this git revision first")
    ap.add_argument("--profile", choices=["old", "new"])
    ap.add_argument("--sort", default="tottime")
    ap.add_argument("--set", nargs="*", default=[], help="overrides of the captured run")
    a = ap.parse_args()
    if a.rev:
        make_ref(Path(a.ref), a.rev)
    sys.path.insert(0, a.ref)
    Path(a.cap).parent.mkdir(parents=True, exist_ok=True)
    data = capture(a.frames, Path(a.cap), a.set)
    mods = {"old": importlib.import_module(f"oldblobs.{data['module']}"),
            "new": importlib.import_module(f"plugins.blobs.{data['module']}")}
    inputs = data["inputs"]
    if a.profile:
        st = stage(mods[a.profile], data)
        sequence({a.profile: st}, inputs, 1)  # warm
        pr = cProfile.Profile()
        sequence({a.profile: st}, inputs, a.reps, prof=pr)
        pstats.Stats(pr).sort_stats(a.sort).print_stats(40)
        return
    stages = {k: stage(m, data) for k, m in mods.items()}
    sequence(stages, inputs[:4], 1)  # compile / warm
    med, outs = sequence(stages, inputs, a.reps)
    same(outs)
    for s in med["old"]:
        o, n = med["old"][s], med["new"][s]
        print(f"{s:9s} old {o:7.3f} ms  new {n:7.3f} ms  old/new {o / max(n, 1e-9):5.2f}x")


if __name__ == "__main__":
    main()
