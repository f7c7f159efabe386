"""Compiled pose kernels (``pose.kernels=numba``) against the numpy reference
(``pose.kernels=numpy``): speed in the same process, and accuracy on the studio.

Speed: the handshake (8 cameras 640x480, 64^3, two people, conf/config.yaml defaults) is
run once up to the pose stage and its frames kept; then pose stages of every configuration
(numpy / numba, ``pose.threads`` 1 / 2) process the same frames, interleaved frame by
frame (all see the same machine load), ``--passes`` times; per frame and configuration
the minimum over the passes, then the median over the frames after ``--warmup``. Also
each kernel against its numpy reference on one level's particles (min of repeats, us).

Accuracy (``--accuracy``): MPJPE means over seeds 0, 1, 2 on the four studio sequences
with ``pose.kernels=numpy`` and ``numba`` (each (sequence, seed) rendered once, both
configurations run on the same frames; the same as ``mvmocap run dataset=D seed=S
pose.kernels=K output.artefacts=false``).

    python experiments/pose_kernels.py                  # speed, ~2 min
    python experiments/pose_kernels.py --accuracy       # + the accuracy table, ~15 min

Writes experiments/results/pose_kernels.md (``--out`` elsewhere).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from framework.cli import compose
from framework.experiment_tools import CachedFrames, machine
from framework.pipeline import run_pipeline
from framework.registry import default_registry
from framework.stages import Dataset

RESULTS = Path(__file__).resolve().parent / "results"
SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake")
CONFIGS = {"numpy": {"kernels": "numpy"}, "numba": {"kernels": "numba"},
           "numba, 2 threads": {"kernels": "numba", "threads": 2},
           "numpy, 2 threads": {"kernels": "numpy", "threads": 2}}
STEPS = ("cues", "torso", "arms", "legs")
_CACHE: dict[str, Dataset] = {}


def _registry():
    registry = default_registry()
    if "cached" not in registry.names("dataset"):
        registry.add("dataset", "cached", lambda key: _CACHE[key],
                     "frames rendered once (pose_kernels.py)")
    return registry


def pre_pose_frames(dataset: str, frames: int, seed: int = 0):
    """The FrameResults of ``frames`` frames of ``dataset`` filled up to the pose stage,
    with the rig and the sequence info the pose stage is prepared with."""
    registry = _registry()
    cfg = dict(compose([f"dataset={dataset}", "pose=none", "output.progress=false",
                        f"frames.stop={frames}", f"seed={seed}"]))
    summary = run_pipeline(cfg, None, registry=registry, progress=False, keep_results=True)
    ds = registry.build("dataset", cfg["dataset"], seed=seed)
    info = ds.info(seed=seed)
    info.plugins = {k: str(cfg[k]["name"]) for k in
                    ("silhouette", "reconstruction", "blobs", "segmentation", "projection")}
    return summary.results, ds.rig, info


def pose_stage(overrides: dict, rig, info, seed: int = 0):
    cfg = dict(compose([])["pose"])
    cfg.update(overrides)
    st = _registry().build("pose", cfg, seed=seed)
    st.prepare(rig, info)
    st.reset()
    return st


def speed(frames: int, passes: int, warmup: int) -> tuple[list[str], dict]:
    """Per-configuration pose ms (median over frames of the min over passes)."""
    results, rig, info = pre_pose_frames("synthetic_handshake", frames)
    ms = {c: np.full((passes, len(results), 1 + len(STEPS)), np.nan) for c in CONFIGS}
    params = {c: [] for c in CONFIGS}
    for k in range(passes):
        stages = {c: pose_stage(o, rig, info) for c, o in CONFIGS.items()}
        for i, r in enumerate(results):
            for c, st in stages.items():
                r.poses = None
                t0 = time.perf_counter()
                out = st(r)
                ms[c][k, i, 0] = (time.perf_counter() - t0) * 1e3
                ms[c][k, i, 1:] = [st.timings[s] for s in STEPS]
                if k == 0:
                    params[c].append(np.stack([p.params for p in out]))
    table = {c: np.median(np.min(v, axis=0)[warmup:], axis=0) for c, v in ms.items()}
    diff = {
        "threads 1": float(np.nanmax(np.abs(np.stack(params["numpy"])
                                            - np.stack(params["numba"])))),
        "threads 2": float(np.nanmax(np.abs(np.stack(params["numpy, 2 threads"])
                                            - np.stack(params["numba, 2 threads"])))),
    }
    ref = table["numpy"][0]
    lines = ["| configuration | pose ms | ratio to numpy | cues | torso | arms | legs |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for c, v in table.items():
        lines.append(f"| {c} | {v[0]:.2f} | {v[0] / ref:.2f} | "
                     + " | ".join(f"{x:.2f}" for x in v[1:]) + " |")
    lines += ["", "Largest |params numpy - numba| over all frames and persons: "
              f"{diff['threads 1']:g} (threads 1), {diff['threads 2']:g} (threads 2)."]
    return lines, {"table": table, "diff": diff, "results": results, "rig": rig,
                   "info": info}


def kernel_micro(results, rig, info, repeats: int = 200) -> list[str]:
    """Each kernel against its numpy reference on one level's particles, us per call."""
    from plugins.pose.cues import person_cues

    st = pose_stage({"kernels": "numba"}, rig, info)
    for r in results[:3]:
        r.poses = None
        st(r)
    ps = st.states[1]
    cues = person_cues(results[3], 1, True, False, st.field_margin)
    rng = np.random.default_rng(0)

    def best(f) -> float:
        out = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(repeats):
                f()
            out = min(out, (time.perf_counter() - t0) / repeats * 1e6)
        return out

    lines = ["| level (particles) | kernel | numpy us | numba us | ratio |",
             "|---|---|---:|---:|---:|"]
    for level in ("torso", "arms", "legs"):
        n = st.particles[level]
        for name, ref, fast in _level_rows(st, ps, cues, level, rng):
            if ref is None:
                continue
            t_ref, t_fast = best(ref), best(fast)
            lines.append(f"| {level} ({n}) | {name} | {t_ref:.1f} | {t_fast:.1f} | "
                         f"{t_ref / t_fast:.1f} |")
    return lines


def _level_rows(st, ps, cues, level: str, rng: np.random.Generator) -> list[tuple]:
    """(name, numpy call, numba call) of each kernel on one level's particles."""
    from plugins.pose import kernels as K
    from plugins.pose.annealing import _BETAS, annealing_weights

    fld = cues.field
    groups = ps.groups[level]
    n = st.particles[level]
    P = np.repeat(ps.params[None], n, axis=0)
    for g in groups:
        P[1:, g.dofs] += rng.standard_normal((n - 1, len(g.dofs))) * g.std
    tab = K.LevelTables(ps.body, groups)
    att, pts = tab.points(P)
    caps = np.unique(np.concatenate([g.caps for g in groups]))
    limbs = tuple(g.limb for g in groups if g.limb is not None)
    per = K.voxel_point_costs(pts, fld.sdf, fld.origin, fld.voxel_size, fld._hi,
                              tab.depth_cap)
    bi, tg = tab.blob_targets(groups, cues.blobs)
    a, b, _ = ps.body.evaluate(P, caps)
    cost = rng.random(n)

    def fk_numpy():
        a_, b_, _ = ps.body.evaluate(P, caps)
        return [ps.body.bone_points(a_, b_, g.caps) for g in groups]

    return [
        ("forward kinematics + bone points", fk_numpy, lambda: tab.points(P)),
        ("SDF look-up + voxel term",
         lambda: np.maximum(fld(pts), -tab.depth_cap) / fld.voxel_size,
         lambda: K.voxel_point_costs(pts, fld.sdf, fld.origin, fld.voxel_size, fld._hi,
                                     tab.depth_cap)),
        ("group means, blob term, collisions (numpy: collisions only)",
         (lambda: ps.body.collisions(a, b, limbs)) if limbs else None,
         lambda: tab.costs(per, att, bi, tg, 0.05, 1.0, 3.0)),
        ("whole level cost (_costs)", lambda: _numpy_costs(st, ps, cues, P, groups),
         lambda: st._costs_compiled(ps, cues, P, groups)),
        ("annealing weights", lambda: annealing_weights(cost, 0.4),
         lambda: K.annealing_weights(cost, 0.4, _BETAS)),
    ]


def _numpy_costs(st, ps, cues, P, groups):
    st.kernels = "numpy"
    try:
        return st._costs(ps, cues, P, groups)
    finally:
        st.kernels = "numba"


def accuracy(seeds: tuple[int, ...]) -> list[str]:
    """MPJPE (mm) per sequence, seed and kernels; three-seed means."""
    registry = _registry()
    mpjpe: dict[tuple[str, str], list[float]] = {}
    for ds in SEQUENCES:
        for seed in seeds:
            cfg = compose([f"dataset={ds}", f"seed={seed}"])
            base = registry.build("dataset", cfg.dataset, seed=seed)
            _CACHE["acc"] = CachedFrames(base, range(len(base)))
            for k in ("numpy", "numba"):
                run = dict(compose([f"dataset={ds}", f"seed={seed}", f"pose.kernels={k}",
                                    "output.artefacts=false", "output.progress=false"]))
                run["dataset"] = {"name": "cached", "key": "acc"}
                m = run_pipeline(run, None, registry=registry, progress=False).metrics
                mpjpe.setdefault((ds, k), []).append(float(m["pose.mpjpe_mm"]))
                print(ds, seed, k, f"{mpjpe[(ds, k)][-1]:.4f}", file=sys.stderr, flush=True)
    lines = ["| sequence | numpy: " + " / ".join(f"seed {s}" for s in seeds) + " | mean "
             "| numba: " + " / ".join(f"seed {s}" for s in seeds) + " | mean | difference |",
             "|---|---|---:|---|---:|---:|"]
    for ds in SEQUENCES:
        a, b = mpjpe[(ds, "numpy")], mpjpe[(ds, "numba")]
        lines.append(f"| {ds.removeprefix('synthetic_')} | "
                     + " / ".join(f"{x:.3f}" for x in a) + f" | {np.mean(a):.3f} | "
                     + " / ".join(f"{x:.3f}" for x in b) + f" | {np.mean(b):.3f} | "
                     f"{np.mean(b) - np.mean(a):+.4f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10, help="handshake frames (speed)")
    ap.add_argument("--warmup", type=int, default=2, help="frames not timed")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--accuracy", action="store_true", help="also the MPJPE table")
    ap.add_argument("--accuracy-only", action="store_true")
    ap.add_argument("--out", type=Path, default=RESULTS / "pose_kernels.md")
    args = ap.parse_args()
    cmd = "python experiments/pose_kernels.py " + " ".join(sys.argv[1:])
    doc = ["# Pose kernels: numba against the numpy reference", "",
           f"`{cmd.strip()}` on {machine()}.", ""]
    if not args.accuracy_only:
        lines, res = speed(args.frames, args.passes, args.warmup)
        doc += ["## Pose stage, handshake, two people (ms per frame)", "",
                f"Median over frames {args.warmup}..{args.frames - 1} of the minimum over "
                f"{args.passes} interleaved passes; per step summed over both persons "
                "(with 2 threads the steps overlap, so they sum above the pose time).", ""]
        doc += lines
        doc += ["", "## Kernels against their numpy reference (us per call, one level's "
                "particles, min of 5 x 200 calls)", ""]
        doc += kernel_micro(res["results"], res["rig"], res["info"])
        print("\n".join(doc))
    if args.accuracy or args.accuracy_only:
        acc = accuracy((0, 1, 2))
        doc += ["", "## Accuracy: MPJPE (mm), seeds 0, 1, 2, whole sequences", ""] + acc
        print("\n".join(acc))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(doc) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
