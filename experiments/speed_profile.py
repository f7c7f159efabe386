"""Profile of the projection and pose-cue steps (issue 20): per-stage medians of the default
pipeline on synthetic_handshake frames 0..15, optional cProfile of the whole run.

    python experiments/speed_profile.py [--frames 16] [--profile] [--set k=v ...]
"""

from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # as a script: the repo root

from experiments.benchmark import _cached, cache  # noqa: E402
from framework.cli import compose  # noqa: E402
from framework.pipeline import run_pipeline  # noqa: E402
from framework.registry import default_registry  # noqa: E402


def frozen_package(ref: Path, rev: str, folder: str, name: str) -> None:
    """Write package ``name`` into ``ref``: every module of ``folder`` (e.g.
    ``plugins/pose``) at git revision ``rev``, its imports of that package pointed at
    ``name`` and no plugin registration (an empty ``__init__``): the frozen 'old' side
    of a same-process old-vs-new timing."""
    root = Path(__file__).resolve().parents[1]
    pkg = ref / name
    pkg.mkdir(parents=True, exist_ok=True)
    dotted = folder.replace("/", ".")
    names = subprocess.run(["git", "ls-tree", "--name-only", rev, folder + "/"], cwd=root,
                           check=True, capture_output=True, text=True).stdout.split()
    for src in names:
        if not src.endswith(".py"):
            continue
        text = subprocess.run(["git", "show", f"{rev}:{src}"], cwd=root, check=True,
                              capture_output=True, text=True).stdout
        text = re.sub(rf"\b{re.escape(dotted)}\b", name, text)
        text = text.replace(f"from {dotted} import", f"from {name} import")
        if src.endswith("__init__.py"):
            text = ""
        (pkg / Path(src).name).write_text(text)

KEY = "speed_handshake"


def registry_with_cache(frames: int):
    reg = default_registry()
    if "cached" not in reg.names("dataset"):
        reg.add("dataset", "cached", _cached, "frames rendered once")
    cache(reg, KEY, ["dataset=synthetic_handshake"], list(range(frames)))
    return reg


def run(reg, overrides: list[str], keep: bool = False, warmup: int = 2):
    cfg = dict(compose(overrides + ["output.progress=false", "dataset=synthetic_handshake"]))
    cfg["dataset"] = {"name": "cached", "key": KEY}
    summary = run_pipeline(cfg, None, registry=reg, progress=False, evaluate=True,
                           keep_results=keep)
    rows = summary.rows[warmup:]
    med = {}
    for k in sorted({k for r in rows for k in r if k.startswith("time_ms.")}):
        vals = [r[k] for r in rows if k in r and math.isfinite(r[k])]
        med[k[8:]] = float(np.median(vals))
    acc = {k: float(np.nanmean([r.get(k, math.nan) for r in summary.rows]))
           for k in ("segmentation.voxel_accuracy", "pose.mpjpe_mm")}
    return med, acc, summary


def run_with_stages(reg, overrides: list[str], warmup: int = 2) -> tuple[dict, object]:
    """``run`` with the results kept, and the frame stages it built: ({stage name: stage
    object, "cfg": the composed config}, summary)."""
    import framework.pipeline as fp

    built: dict = {}
    orig = fp.build_frame_stages

    def spy(cfg, registry):
        out = orig(cfg, registry)
        built.update({spec.name: obj for spec, obj in out})
        built["cfg"] = dict(cfg)
        return out

    fp.build_frame_stages = spy
    try:
        _, _, summary = run(reg, overrides, keep=True, warmup=warmup)
    finally:
        fp.build_frame_stages = orig
    return built, summary


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--set", nargs="*", default=[])
    a = ap.parse_args()
    reg = registry_with_cache(a.frames)
    run(reg, a.set)  # warm the compiled kernels
    if a.profile:
        pr = cProfile.Profile()
        pr.enable()
    med, acc, _ = run(reg, a.set)
    if a.profile:
        pr.disable()
        pstats.Stats(pr).sort_stats("cumulative").print_stats(45)
        pstats.Stats(pr).sort_stats("tottime").print_stats(30)
    for k, v in med.items():
        print(f"{k:32s} {v:8.2f}")
    print(acc)


if __name__ == "__main__":
    main()
