"""Same-process timing of the pose stage's particle-filter levels (torso, arms, legs), old
(a frozen copy of git revision ``--rev``'s ``plugins/pose``, package ``oldpose`` in
``--ref``) vs new (this tree), on frames captured from one pipeline run of
synthetic_handshake (issue 20). Both stages run the whole sequence (they track), frame by
frame alternately; the poses must be equal bit for bit (asserted).

    python experiments/speed_levels.py --rev main [--reps 3] [--profile new|old]
    python experiments/speed_levels.py --set pose.threads=2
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


def make_ref(ref: Path, rev: str) -> None:
    """Write package ``oldpose`` into ``ref``: ``plugins/pose`` at git revision ``rev``."""
    frozen_package(ref, rev, "plugins/pose", "oldpose")


def capture(frames: int, path: Path, overrides: list[str]) -> dict:
    """FrameResults (pose field empty) of frames 0..frames-1, the pose config, rig, info."""
    if path.exists():
        return pickle.loads(path.read_bytes())
    built, summary = run_with_stages(registry_with_cache(frames), overrides, warmup=0)
    pose = built["pose"]
    pcfg = {k: v for k, v in dict(built["cfg"]["pose"]).items() if k != "name"}
    data = {"rig": pose.rig, "info": pose.info, "cfg": pcfg, "seed": pose.seed,
            "results": summary.results}
    path.write_bytes(pickle.dumps(data))
    return data


def stage(module, data: dict, over: dict):
    st = module.ParticleFilterPose(**dict(data["cfg"], **over), seed=data["seed"])
    st.prepare(data["rig"], data["info"])
    st.reset()
    return st


def sequence(stages: dict, results: list, reps: int, skip: int = 2,
             prof: cProfile.Profile | None = None) -> tuple[dict, dict]:
    """Run every stage over the frames, alternating per frame; per stage and level the
    median ms over frames >= ``skip`` (the first frames initialise and calibrate), the
    stage's CPU ms per frame, and the poses of the last rep; ``prof`` profiles the frames
    >= ``skip``."""
    ms = {k: {} for k in stages}
    poses = {k: [] for k in stages}
    for _ in range(reps):
        for st in stages.values():
            st.reset()
        for k in stages:
            poses[k] = []
        for i, r in enumerate(results):
            for k, st in stages.items():
                r2 = copy.copy(r)
                r2.extra = {}
                if prof is not None and i >= skip:
                    prof.enable()
                c0, t0 = time.process_time(), time.perf_counter()
                out = st(r2)
                wall = (time.perf_counter() - t0) * 1e3
                cpu = (time.process_time() - c0) * 1e3
                if prof is not None:
                    prof.disable()
                poses[k].append(out)
                if i < skip:
                    continue
                for lv, v in st.timings.items():
                    ms[k].setdefault(lv, []).append(v)
                ms[k].setdefault("levels", []).append(
                    sum(v for lv, v in st.timings.items() if lv != "cues"))
                ms[k].setdefault("wall", []).append(wall)
                ms[k].setdefault("cpu", []).append(cpu)
    return {k: {s: float(np.median(v)) for s, v in d.items()} for k, d in ms.items()}, poses


def same(poses: dict) -> None:
    a, b = poses["old"], poses["new"]
    for fa, fb in zip(a, b, strict=True):
        for pa, pb in zip(fa, fb, strict=True):
            assert np.array_equal(pa.params, pb.params, equal_nan=True), "poses differ"
            assert np.array_equal(pa.joints, pb.joints, equal_nan=True), "joints differ"
            assert pa.score == pb.score or (np.isnan(pa.score) and np.isnan(pb.score))
    print(f"same poses on {len(a)} frames: ok")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ref", default="/tmp/poselv/ref")
    ap.add_argument("--cap", default="/tmp/poselv/cap.pkl")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rev", default=None, help="write --ref from this git revision first")
    ap.add_argument("--profile", choices=["old", "new"])
    ap.add_argument("--set", nargs="*", default=[], help="pose.key=value for both stages")
    a = ap.parse_args()
    if a.rev:
        make_ref(Path(a.ref), a.rev)
    sys.path.insert(0, a.ref)
    data = capture(a.frames, Path(a.cap), [])
    over = {}
    for kv in a.set:
        k, v = kv.split("=", 1)
        over[k.removeprefix("pose.")] = int(v) if v.isdigit() else v
    mods = {"old": importlib.import_module("oldpose.particle_filter"),
            "new": importlib.import_module("plugins.pose.particle_filter")}
    results = data["results"]
    if a.profile:
        st = stage(mods[a.profile], data, over)
        sequence({a.profile: st}, results, 1)  # warm
        pr = cProfile.Profile()
        sequence({a.profile: st}, results, a.reps, prof=pr)
        pstats.Stats(pr).sort_stats("tottime").print_stats(30)
        return
    stages = {k: stage(m, data, over) for k, m in mods.items()}
    sequence(stages, results[:3], 1)  # compile / warm
    med, poses = sequence(stages, results, a.reps)
    same(poses)
    for s in med["old"]:
        o, n = med["old"][s], med["new"][s]
        print(f"{s:8s} old {o:7.2f} ms  new {n:7.2f} ms  old/new {o / max(n, 1e-9):5.2f}x")


if __name__ == "__main__":
    main()
