"""Same-process timing of the projection and pose-cue steps, old (a frozen copy of main's
modules, ``--ref DIR`` holding package ``oldproj``) vs new (this tree), alternating calls on
frames captured from one pipeline run of synthetic_handshake (issue 20).

    python experiments/speed_micro.py --rev main --ref /tmp/speed/ref2 [--reps 5] [--threads 1]
    python experiments/speed_micro.py --ref /tmp/speed/ref --profile new --what cues
    python experiments/speed_micro.py --ref /tmp/speed/ref --what cues --only old  # one side
    python experiments/speed_micro.py --ref /tmp/speed/ref --what cues --steps  # field, head
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import pickle
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # as a script: the repo root

from experiments.speed_profile import registry_with_cache, run_with_stages  # noqa: E402


def make_ref(ref: Path, rev: str) -> None:
    """Write package ``oldproj`` into ``ref``: the projection modules and pose cues of git
    revision ``rev``, their imports pointed at each other (the frozen 'old' side)."""
    import subprocess

    pkg = ref / "oldproj"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text("")
    root = Path(__file__).resolve().parents[1]
    # the pose kernels (the cues' distance field) as oldproj.pose_kernels
    names = {"plugins/pose/kernels.py": "pose_kernels.py"}
    for src in ("plugins/projection/visible.py", "plugins/projection/kernels.py",
                "plugins/projection/amodal.py", "plugins/pose/cues.py",
                "plugins/pose/kernels.py"):
        text = subprocess.run(["git", "show", f"{rev}:{src}"], cwd=root, check=True,
                              capture_output=True, text=True).stdout
        text = (text.replace("from plugins.projection import kernels as kern",
                             "from oldproj import kernels as kern")
                .replace("from plugins.projection.amodal import", "from oldproj.amodal import")
                .replace("from plugins.projection.kernels import",
                         "from oldproj.kernels import")
                .replace("from plugins.pose.kernels import", "from oldproj.pose_kernels import"))
        (pkg / names.get(src, Path(src).name)).write_text(text)


def capture(frames: int, path: Path) -> dict:
    if path.exists():
        return pickle.loads(path.read_bytes())
    built, summary = run_with_stages(registry_with_cache(frames), [])
    pose, proj = built["pose"], built["projection"]
    data = {
        "rig": proj.rig,
        "frames": [{"volume": r.volume, "segmentation": r.segmentation,
                    "silhouettes": r.silhouettes, "images": r.frame.images,
                    "masks": r.masks, "result": r} for r in summary.results[2:]],
        "sk": {p: s.sk for p, s in pose.states.items()},
        "pose": {"margin": pose.field_margin, "face_gate": pose.face_gate,
                 "needs_field": pose.terms.needs_field},
        "proj_cfg": {k: getattr(proj, k) for k in ("inset", "fill_px", "refine", "band_px",
                                                   "colour_weight", "prior_weight", "smooth",
                                                   "bins", "kernels", "threads")},
    }
    path.write_bytes(pickle.dumps(data))
    return data


def modules(prefix: str):
    vis = importlib.import_module(f"{prefix}.visible" if prefix == "oldproj"
                                  else "plugins.projection.visible")
    cues = importlib.import_module("oldproj.cues" if prefix == "oldproj"
                                   else "plugins.pose.cues")
    return vis, cues


def projection_fn(data, vis, **over):
    from framework.stages import SequenceInfo  # noqa: F401
    cfg = dict(data["proj_cfg"], **over)
    st = vis.Visible(**cfg)
    st.rig = data["rig"]
    st._normalised = {}

    def f(fr):
        return st.masks(fr["volume"], fr["segmentation"], fr["silhouettes"], fr["images"])
    f.stage = st
    return f


def steps(fns: dict, frames: list, reps: int) -> None:
    """Median ms of each step of ``Visible.timings`` (setup, rays, colours, cut, write),
    old and new called alternately on the same frames, and the old/new ratios."""
    ms = {k: {} for k in fns}
    for _ in range(reps):
        for fr in frames:
            for k, f in fns.items():
                f(fr)
                for step, v in f.stage.timings.items():
                    ms[k].setdefault(step, []).append(v)
    old, new = (k for k in fns)
    for step in ms[old]:
        a, b = float(np.median(ms[old][step])), float(np.median(ms[new][step]))
        print(f"{step:8s} old {a:7.2f} ms  new {b:7.2f} ms  old/new {a / max(b, 1e-9):5.2f}x")


def cues_fn(data, cues_mod):
    from plugins.pose.terms import gate_face_blob
    rig, pz = data["rig"], data["pose"]

    def f(fr):
        r = fr["result"]
        masks = cues_mod.AmodalWindows(rig, r.volume, r.segmentation, r.silhouettes)
        out = {}
        for p, sk in data["sk"].items():
            c = cues_mod.person_cues(r, p, pz["needs_field"], False, pz["margin"], masks,
                                     compiled=True)
            gate_face_blob(c, pz["face_gate"])
            cues_mod.add_refined_head(c, rig, masks, sk)
            out[p] = c
        return out
    return f


def cue_steps_fns(data, cues_mod) -> dict:
    """The cues step in two parts, each timed on its own: ``field`` (``person_cues``: the
    voxel selection and the distance field, both persons) and ``head`` (the amodal
    windows, the face gate and the head refinement, both persons, on cues made before the
    clock starts)."""
    from plugins.pose.terms import gate_face_blob
    rig, pz = data["rig"], data["pose"]

    def field(fr):
        r = fr["result"]
        for p in data["sk"]:
            cues_mod.person_cues(r, p, pz["needs_field"], False, pz["margin"], None,
                                 compiled=True)

    def head(fr, made):
        r = fr["result"]
        masks = cues_mod.AmodalWindows(rig, r.volume, r.segmentation, r.silhouettes)
        for p, sk in data["sk"].items():
            c = made[p]
            gate_face_blob(c, pz["face_gate"])
            cues_mod.add_refined_head(c, rig, masks, sk)

    def make(fr):
        r = fr["result"]
        return {p: cues_mod.person_cues(r, p, False, False, pz["margin"], None, compiled=True)
                for p in data["sk"]}
    return {"field": field, "head": head, "make": make}


def cue_steps(data, frames: list, reps: int, old_cues, new_cues) -> None:
    """Median CPU ms per frame of the cue sub-steps (``cue_steps_fns``), old and new
    called alternately, and the old/new ratios."""
    sides = {"old": cue_steps_fns(data, old_cues), "new": cue_steps_fns(data, new_cues)}
    ms = {(k, s): [] for k in sides for s in ("field", "head")}
    for f in sides.values():  # compile / warm
        f["field"](frames[0])
        f["head"](frames[0], f["make"](frames[0]))
    for _ in range(reps):
        for fr in frames:
            for k, f in sides.items():
                c0 = time.process_time()
                f["field"](fr)
                ms[(k, "field")].append((time.process_time() - c0) * 1e3)
                made = f["make"](fr)
                c0 = time.process_time()
                f["head"](fr, made)
                ms[(k, "head")].append((time.process_time() - c0) * 1e3)
    for s in ("field", "head"):
        a, b = float(np.median(ms[("old", s)])), float(np.median(ms[("new", s)]))
        print(f"cues.{s:6s} old {a:6.2f} ms  new {b:6.2f} ms  old/new {a / max(b, 1e-9):5.2f}x"
              " cpu")


def alternate(fns: dict, frames: list, reps: int) -> dict:
    """Median ms per frame of each fn, calls interleaved (old, new, old, new...)."""
    ms = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(reps):
        for fr in frames:
            for k, f in fns.items():
                c0, t0 = time.process_time(), time.perf_counter()
                f(fr)
                ms[k].append((time.perf_counter() - t0) * 1e3)
                cpu[k].append((time.process_time() - c0) * 1e3)
    out = {k: float(np.median(v)) for k, v in ms.items()}
    # CPU time of the process (all threads): on a shared, overloaded machine the wall
    # clock mostly measures preemption
    out.update({f"{k}.cpu": float(np.median(v)) for k, v in cpu.items()})
    return out


def check(fns: dict, frames: list, what: list[str]) -> None:
    """Old and new give the same masks / cues on every frame (assert), and say so."""
    # same results
    for fr in frames:
        if "projection" in what:
            a_, b_ = fns["projection.old"](fr), fns["projection.new"](fr)
            assert a_.keys() == b_.keys() and all(np.array_equal(a_[p], b_[p]) for p in a_), \
                "projection masks differ"
        if "cues" in what:
            a_, b_ = fns["cues.old"](fr), fns["cues.new"](fr)
            for p in a_:
                assert a_[p].blobs.keys() == b_[p].blobs.keys(), "cue blobs differ"
                assert all(np.array_equal(a_[p].blobs[k], b_[p].blobs[k]) for k in a_[p].blobs)
                assert np.array_equal(a_[p].field.sdf, b_[p].field.sdf)
    print("same results: ok")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ref", default="/tmp/speed/ref")
    ap.add_argument("--cap", default="/tmp/speed/cap.pkl")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--profile", choices=["old", "new"])
    ap.add_argument("--what", default="projection,cues")
    ap.add_argument("--threads", type=int, default=None, help="projection.threads")
    ap.add_argument("--rev", default=None, help="write --ref from this git revision first")
    ap.add_argument("--steps", action="store_true",
                    help="also per-step ratios (projection: its timings; cues: the field "
                         "and the head refinement)")
    ap.add_argument("--only", choices=["old", "new"],
                    help="time only this side, before the equality check: one side's OpenCV "
                         "thread switches change the other's OpenCV pool when interleaved")
    a = ap.parse_args()
    if a.rev:
        make_ref(Path(a.ref), a.rev)
    sys.path.insert(0, a.ref)
    data = capture(16, Path(a.cap))
    frames = data["frames"]
    old_vis, old_cues = modules("oldproj")
    new_vis, new_cues = modules("new")
    what = a.what.split(",")
    fns = {}
    if "projection" in what:
        over = {} if a.threads is None else {"threads": a.threads}
        fns["projection.old"] = projection_fn(data, old_vis, **over)
        fns["projection.new"] = projection_fn(data, new_vis, **over)
    if "cues" in what:
        fns["cues.old"] = cues_fn(data, old_cues)
        fns["cues.new"] = cues_fn(data, new_cues)
    if a.only:
        # this side alone, timed before the other side has run in the process (its
        # OpenCV thread switches would change this side's OpenCV pool); checked after
        timed = {k: f for k, f in fns.items() if k.endswith(a.only)}
        for f in timed.values():
            f(frames[0])
        med = alternate(timed, frames, a.reps)
    for f in fns.values():  # compile / warm
        f(frames[0])
    check(fns, frames, what)
    if a.only:
        for k, v in med.items():
            print(f"{k:18s} {v:7.2f} ms")
        return
    if a.profile:
        pr = cProfile.Profile()
        sel = {k: f for k, f in fns.items() if k.endswith(a.profile)}
        pr.enable()
        for _ in range(a.reps):
            for fr in frames:
                for f in sel.values():
                    f(fr)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(35)
        return
    if a.steps and "projection" in what:
        steps({k: f for k, f in fns.items() if k.startswith("projection")}, frames, a.reps)
    if a.steps and "cues" in what:
        cue_steps(data, frames, a.reps, old_cues, new_cues)
    med = alternate(fns, frames, a.reps)
    for k, v in med.items():
        print(f"{k:18s} {v:7.2f} ms")
    for s in ("projection", "cues"):
        if f"{s}.old" in med and f"{s}.new" in med:
            print(f"{s}: old/new = {med[s + '.old'] / med[s + '.new']:.2f}x wall, "
                  f"{med[s + '.old.cpu'] / med[s + '.new.cpu']:.2f}x cpu")


if __name__ == "__main__":
    main()
