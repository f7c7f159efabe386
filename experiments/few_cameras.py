"""Few cameras: hull excess, segmentation accuracy, MPJPE and re-initialisations against
the camera count and the rig layout, before and after the few-camera refinements.

Rigs: ``dataset.num_cameras`` 4, 5, 6, 8, 12 on the ring, and 4 / 8 cameras at the
corners, on a half circle and on one wall (``dataset.layout``, studio_render.layout_rig).
Pipelines (``VARIANTS``): ``base`` (today's defaults), ``ghosts``
(``reconstruction=ghost_hull``), ``photo`` (``reconstruction=photo_hull``) and ``all``
(ghost removal after photo-consistency, plus the graph cut's temporal term). Sequences:
the four studio sequences (handshake, shoulder touch, kick, CMU handshake), seeds
``--seeds`` (default 0).

Per run: ``reconstruction.excess`` (hull voxels outside every body / body voxels, the
bodies from ``gt.label_points``), ``reconstruction.completeness``,
``segmentation.voxel_accuracy``, ``pose.mpjpe_mm``, the number of pose
re-initialisations (calls of the particle filter's ``initial_params`` beyond each
person's first; counted here because the pose plugin has no metric for it), and the
median reconstruction time with its ``hull`` / refinement sub-steps (the refinement's
cost as a ratio to the hull stage in the same process: this machine is shared, so
absolute times mean little).

    python experiments/few_cameras.py --quick          # 4 frames, 4/6/8 ring + 4 corners,
                                                       # base / ghosts / all
    python experiments/few_cameras.py                  # every rig and variant, 8 frames
    python experiments/few_cameras.py --frames 16 --out /tmp/fc
    python experiments/few_cameras.py --rigs 4:ring 4:wall --variants base ghosts
    python experiments/few_cameras.py --quick --no-pose   # hull / segmentation only

Writes ``few_cameras.csv``, ``few_cameras.md`` and ``few_cameras.png`` into
``experiments/results/`` (or ``--out``); ``--tag T`` writes ``few_cameras_T.*``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys
import time
from pathlib import Path

import numpy as np

from framework.cli import compose
from framework.experiment_tools import machine
from framework.pipeline import run_pipeline

SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake")
RIGS = tuple((n, "ring") for n in (4, 5, 6, 8, 12)) + tuple(
    (n, lay) for n in (4, 8) for lay in ("corners", "half", "wall"))
QUICK_RIGS = ((4, "ring"), (4, "corners"), (6, "ring"), (8, "ring"))
TEMPORAL_WEIGHT = 0.1
VARIANTS: dict[str, list[str]] = {
    "base": [],  # the defaults: segmentation.temporal_weight auto (on at <= 6 cameras)
    "no_temporal": ["segmentation.temporal_weight=0"],
    # 3D blobs from two views (a face faces about half the cameras: 2 of 4)
    "two_views": ["blobs.fusion.min_views=2"],
    "three_views": ["blobs.fusion.min_views=3"],
    "ghosts": ["reconstruction=ghost_hull"],
    "photo": ["reconstruction=photo_hull"],
    "all": ["reconstruction=ghost_hull", "reconstruction.photo=true",
            f"segmentation.temporal_weight={TEMPORAL_WEIGHT}"],
}
QUICK_VARIANTS = ("base", "ghosts", "all")
METRICS = (  # (key, column, format)
    ("reconstruction.excess", "excess", "{:.3f}"),
    ("reconstruction.completeness", "completeness", "{:.3f}"),
    ("segmentation.voxel_accuracy", "voxel_acc", "{:.4f}"),
    ("pose.mpjpe_mm", "mpjpe_mm", "{:.1f}"),
)
TARGETS = "4 cams ring/corners: excess <= 0.4, voxel accuracy >= 0.98, MPJPE <= 60 mm; " \
          "6 cams MPJPE <= 30 mm; 8 cams within 1 mm of base; refinement <= 5 ms/frame"


class ReinitCounter:
    """Counts the particle filter's initialisations (``initial_params`` calls) while
    active, by wrapping the name the pose plugin calls; None when it has no such name."""

    def __init__(self) -> None:
        self.calls = 0
        self.module = None
        try:
            import plugins.pose.particle_filter as pf
        except ImportError:
            return
        if hasattr(pf, "initial_params"):
            self.module = pf

    def __enter__(self) -> ReinitCounter:
        if self.module is not None:
            self._orig = self.module.initial_params

            def counted(*a, **k):
                self.calls += 1
                return self._orig(*a, **k)

            self.module.initial_params = counted
        return self

    def __exit__(self, *exc) -> None:
        if self.module is not None:
            self.module.initial_params = self._orig


NO_POSE = ["pose=none", "projection=none"]
"""``--no-pose``: hull and segmentation only (the pose stage dominates the run time)."""


def overrides(seq: str, cams: int, layout: str, variant: str, frames: int,
              pose: bool = True, seed: int = 0) -> list[str]:
    return [f"dataset={seq}", f"dataset.num_cameras={cams}", f"dataset.layout={layout}",
            f"frames.stop={frames}", f"seed={seed}", "output.progress=false",
            "output.artefacts=false",
            *VARIANTS[variant], *([] if pose else NO_POSE)]


def run_one(seq: str, cams: int, layout: str, variant: str, frames: int,
            pose: bool = True, seed: int = 0) -> dict:
    row: dict = {"sequence": seq.replace("synthetic_", ""), "cameras": cams,
                 "layout": layout, "variant": variant, "frames": frames, "pose": pose,
                 "seed": seed}
    t0 = time.perf_counter()
    try:
        with ReinitCounter() as rc:
            m = run_pipeline(dict(compose(overrides(seq, cams, layout, variant, frames,
                                                    pose, seed))), progress=False).metrics
        persons = 3 if seq == "synthetic_three" else 2
        row["reinit"] = (rc.calls - persons) if rc.module is not None and pose \
            else math.nan
        row["error"] = ""
    except Exception as exc:  # noqa: BLE001 - a failing rig is a result
        m = {}
        row["reinit"] = math.nan
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:160]
    for key, col, _ in METRICS:
        row[col] = float(m.get(key, math.nan))
    hull = m.get("time_ms.reconstruction.hull", m.get("time_ms.reconstruction", math.nan))
    total = m.get("time_ms.reconstruction", math.nan)
    row["recon_ms"] = float(total)
    row["hull_ms"] = float(hull)
    row["refine_ms"] = float(total - hull) if "time_ms.reconstruction.hull" in m else 0.0
    row["refine_ratio"] = row["refine_ms"] / hull if hull and math.isfinite(hull) else math.nan
    row["wall_s"] = time.perf_counter() - t0
    return row


def _typed(row: dict) -> dict:
    """A CSV row back to numbers (the columns ``run_one`` writes)."""
    out = dict(row)
    out.setdefault("seed", "0")  # CSVs written before the seed column: seed 0
    for k in ("cameras", "frames", "seed"):
        out[k] = int(out[k])
    for k, v in row.items():
        if k not in ("sequence", "layout", "variant", "error", "cameras", "frames", "pose",
                     "seed"):
            out[k] = float(v) if v not in ("", None) else math.nan
    return out


def write_outputs(rows: list[dict], out: Path, tag: str, command: str) -> None:
    stem = "few_cameras" + (f"_{tag}" if tag else "")
    out.mkdir(parents=True, exist_ok=True)
    cols = list(rows[0].keys())
    with open(out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    # mean over the sequences per (rig, variant)
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["cameras"], r["layout"], r["variant"], int(r["frames"]),
                           str(r["pose"]) == "True"), []).append(r)

    def mean(rs, col):
        v = np.array([r[col] for r in rs], dtype=float)
        v = v[np.isfinite(v)]
        return float(v.mean()) if v.size else math.nan

    lines = [f"# Few cameras ({machine()})", "", f"Command: `{command}`", "",
             f"Targets (issue 18): {TARGETS}.", "",
             f"Means over the sequences run (seeds "
             f"{', '.join(str(s) for s in sorted({int(r.get('seed', 0)) for r in rows}))}"
             f"); `reinit` is the total of pose "
             "re-initialisations; `refine/hull` is the refinement's median time as a ratio "
             "to the hull step of the same run.", "",
             "| cameras | layout | variant | frames | pose | sequences | excess | completeness "
             "| voxel acc. | MPJPE mm | reinit | refine/hull |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (cams, lay, var, nf, pose), rs in sorted(groups.items(), key=lambda kv: (kv[0][1] != "ring",
                                                                        kv[0][1], kv[0][0],
                                                                        list(VARIANTS).index(
                                                                            kv[0][2]),
                                                                        kv[0][4])):
        ri = np.array([r["reinit"] for r in rs], dtype=float)
        reinit = "n/a" if np.isnan(ri).all() else f"{np.nansum(ri):.0f}"
        seqs = ", ".join(sorted({r["sequence"] for r in rs}))
        lines.append(f"| {cams} | {lay} | {var} | {nf} | {'yes' if pose else 'no'} | {seqs} | "
                     f"{mean(rs, 'excess'):.3f} | "
                     f"{mean(rs, 'completeness'):.3f} | {mean(rs, 'voxel_acc'):.4f} | "
                     f"{mean(rs, 'mpjpe_mm'):.1f} | {reinit} | "
                     f"{mean(rs, 'refine_ratio'):.2f} |")
    lines += ["", "Per sequence:", "",
              "| sequence | cameras | layout | variant | seed | excess | voxel acc. | MPJPE mm | "
              "reinit | error |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['sequence']} | {r['cameras']} | {r['layout']} | {r['variant']} "
                     f"| {r.get('seed', 0)} | {r['excess']:.3f} | {r['voxel_acc']:.4f} | "
                     f"{r['mpjpe_mm']:.1f} | "
                     f"{r['reinit']} | {r['error']} |")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    variants = [v for v in VARIANTS if any(k[2] == v for k in groups)]
    for ax, (col, label, target) in zip(axes, (("excess", "hull excess", 0.4),
                                               ("voxel_acc", "voxel accuracy", 0.98),
                                               ("mpjpe_mm", "MPJPE mm", 60.0)), strict=True):
        # MPJPE from the runs with pose; the hull / segmentation figures from the runs
        # without it where there are any (more sequences), so no rig is drawn twice
        want = True if col == "mpjpe_mm" else not any(not k[4] for k in groups)
        sel = {k: rs for k, rs in groups.items() if k[4] == want}
        for var in variants:
            ring = sorted((k[0], mean(rs, col)) for k, rs in sel.items()
                          if k[1] == "ring" and k[2] == var)
            if ring:
                ax.plot(*zip(*ring, strict=True), "o-", label=f"ring {var}")
            other = sorted((k[0], mean(rs, col), k[1]) for k, rs in sel.items()
                           if k[1] != "ring" and k[2] == var)
            for n, y, lay in other:
                # one colour per layout in every panel (the default cycle follows the order)
                ax.scatter([n], [y], marker={"corners": "s", "half": "^", "wall": "v"}[lay],
                           color={"corners": "tab:green", "half": "tab:purple",
                                  "wall": "tab:orange"}[lay], s=25, label=f"{lay} {var}")
        ax.axhline(target, color="grey", ls=":", lw=1)
        ax.set_xlabel("cameras")
        ax.set_title(label)
    h, lab = axes[0].get_legend_handles_labels()
    uniq = dict(zip(lab, h, strict=True))
    fig.legend(uniq.values(), uniq.keys(), loc="center right", fontsize=7)
    fig.tight_layout(rect=(0, 0, 0.86, 1))
    fig.savefig(out / f"{stem}.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="4 frames; 4/6/8 ring and 4 corners; base, ghosts, all")
    ap.add_argument("--frames", type=int, default=None, help="frames per take (default 8)")
    ap.add_argument("--sequences", nargs="+", default=list(SEQUENCES))
    ap.add_argument("--variants", nargs="+", default=None, choices=list(VARIANTS))
    ap.add_argument("--rigs", nargs="+", default=None, metavar="N:LAYOUT",
                    help="rigs to run, e.g. 4:ring 4:corners (default: all, or the quick ones)")
    ap.add_argument("--no-pose", action="store_true",
                    help="pose=none projection=none: hull and segmentation metrics only")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    ap.add_argument("--tag", default="")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--from-csv", nargs="+", type=Path, default=None, metavar="CSV",
                    help="write the md/png of these runs' CSVs (merged) instead of running")
    args = ap.parse_args(argv)
    if args.from_csv:
        rows = [_typed(r) for path in args.from_csv for r in csv.DictReader(open(path))]
        write_outputs(rows, args.out, args.tag, "merged from " + " ".join(
            p.name for p in args.from_csv) + "; each made by its own command (see README)")
        return 0
    frames = args.frames or (4 if args.quick else 8)
    rigs = QUICK_RIGS if args.quick else RIGS
    if args.rigs:
        rigs = tuple((int(r.split(":")[0]), r.split(":")[1] if ":" in r else "ring")
                     for r in args.rigs)
    variants = args.variants or (QUICK_VARIANTS if args.quick else tuple(VARIANTS))
    command = "python experiments/few_cameras.py " + " ".join(argv if argv is not None
                                                               else sys.argv[1:])
    rows = []
    for seq in args.sequences:
        for cams, lay in rigs:
            for var, seed in itertools.product(variants, args.seeds):
                r = run_one(seq, cams, lay, var, frames, not args.no_pose, seed)
                rows.append(r)
                print(f"{r['sequence']:15s} {cams:2d} {lay:7s} {var:6s} seed {seed} excess "
                      f"{r['excess']:.3f} acc {r['voxel_acc']:.4f} mpjpe {r['mpjpe_mm']:.1f} "
                      f"reinit {r['reinit']} refine/hull {r['refine_ratio']:.2f} "
                      f"({r['wall_s']:.0f} s) {r['error']}", flush=True)
                write_outputs(rows, args.out, args.tag, command.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
