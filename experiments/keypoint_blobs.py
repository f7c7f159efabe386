"""Keypoint blobs against colour blobs: the studio sequences, error sweeps, varied takes.

Three parts (issue 17), each on the first ``--frames`` frames, the whole pipeline (given
silhouettes on the studio sequences, graph-cut segmentation, particle-filter pose):

1. *compare*: the four studio sequences with the default synthetic keypoint errors
   (``dataset.keypoints.format=halpe26``, plugins/dataset/keypoint_synth.py): the colour
   plugin (``blobs=skin_color``) against ``blobs=keypoints`` with and without the
   per-view person grouping (``blobs.group_fusion``): blob error, identity accuracy,
   blob recall, voxel accuracy, MPJPE, and the blob stage's median ms per frame.
2. *sweep*: on one sequence, keypoint noise (0-10 px), dropout (0-40 %) and swap rate
   (0-10 %), one at a time (the others at their defaults): MPJPE and voxel accuracy
   -> ``keypoint_sweep.png``.
3. *varied*: takes of the real-recordings issue where colour fails (bare torso,
   skin-coloured top, dark skin under coloured light; ``dataset=synthetic_varied``,
   at most 8 cameras and 640 px wide like ``generalisation.py --quick``, background
   subtraction without a plate): the colour benchmark pipeline (``blobs=example_based
   blobs.model=auto``) and ``blobs=keypoints``: blob recall, voxel accuracy, MPJPE.

4. *speed*: a studio take written with keypoint files (``mvmocap generate``), run from
   disk (``dataset=folder``): per frame the ms of reading the keypoint files of every
   view (``KeypointFolder.read``) and of the keypoint blob stage's steps (2D parts,
   fusion, identity), against the colour plugin's steps on the same frames in the same
   process.

Writes ``keypoint_blobs.md`` and ``keypoint_blobs.csv`` (all rows) and
``keypoint_sweep.png`` into ``experiments/results/`` (or ``--out``); ``--parts speed``
alone writes ``keypoint_speed.md``.

    python experiments/keypoint_blobs.py                     # everything, 8 frames
    python experiments/keypoint_blobs.py --parts compare --frames 6 --seeds 0 1 2
    python experiments/keypoint_blobs.py --parts sweep --sweep-sequence synthetic_kick
    python experiments/keypoint_blobs.py --parts speed
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from framework.cli import compose  # noqa: E402
from framework.experiment_tools import machine  # noqa: E402
from framework.pipeline import run_pipeline  # noqa: E402

SEQUENCES = ("synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick",
             "synthetic_cmu_handshake")
KEYPOINTS = ["dataset.keypoints.format=halpe26"]
PLUGINS = {  # label -> overrides (the take has keypoints where KEYPOINTS is given)
    "colour": ["blobs=skin_color"],  # no keypoints anywhere: the colour pipeline as is
    "colour + keypoint term": [*KEYPOINTS, "blobs=skin_color"],
    "keypoints, no term": [*KEYPOINTS, "blobs=keypoints", "pose.keypoint_weight=0"],
    "keypoints": [*KEYPOINTS, "blobs=keypoints"],
    "keypoints, no grouping": [*KEYPOINTS, "blobs=keypoints", "blobs.group_fusion=false"],
    "keypoints, no group identity": [*KEYPOINTS, "blobs=keypoints",
                                     "blobs.group_identity=false"],
    # hand points give the palm (HALPE-26 has only wrist and elbow: no wrist flexion)
    "keypoints, WholeBody-133": ["dataset.keypoints.format=wholebody133", "blobs=keypoints"],
}
SWEEPS = {  # each holds its default (noise 3 px, dropout 5 %, swaps 2 %): one shared run
    "noise_px": (0.0, 1.0, 3.0, 5.0, 10.0),
    "dropout": (0.0, 0.05, 0.2, 0.4),
    "swap_rate": (0.0, 0.02, 0.05, 0.1),
}
SWEEP_DEFAULT = {"noise_px": 3.0, "dropout": 0.05, "swap_rate": 0.02}
SWEEP_LABEL = {"noise_px": "pixel noise std (px)", "dropout": "dropout (share of points)",
               "swap_rate": "left/right swap rate"}
# the varied takes where colour fails (issue 16 / NOTES item 4), --quick style caps
VARIED = {
    "bare torso (variation 8)": ["dataset.variation=8"],
    "skin-coloured top (variation 9)": [
        "dataset.variation=9",
        "dataset.appearance=[{shirt:[215,160,125],bare_arms:true},"
        "{shirt:[200,150,115],bare_arms:true}]"],
    "dark skin, coloured light (variation 9)": [
        "dataset.variation=9", "dataset.skin_tone=0.95", "dataset.light_cast=[1.25,0.95,0.7]",
        "dataset.light_gain=0.7"],
}
VARIED_PLUGINS = {
    "colour (example_based, learned)": ["blobs=example_based", "blobs.model=auto"],
    "keypoints": ["blobs=keypoints"],
}
METRICS = (("blobs.error_mm", "blob err mm"), ("blobs.identity_accuracy", "identity"),
           ("blobs.recall", "recall"), ("segmentation.voxel_accuracy", "voxel acc"),
           ("pose.mpjpe_mm", "MPJPE mm"), ("blobs_ms", "blobs ms"))


def run(overrides: list[str], frames: int, seed: int) -> dict[str, float]:
    """Metrics of one run (the means over its frames) and the blob stage's median ms."""
    over = overrides + ([f"frames.stop={frames}"] if frames > 0 else []) + [
        f"seed={seed}", "output.progress=false", "output.artefacts=false"]
    s = run_pipeline(dict(compose(over)), progress=False, keep_results=True)
    m = {k: float(v) for k, v in s.metrics.items() if isinstance(v, (int, float))}
    m["blobs_ms"] = float(np.median([r.times_ms.get("blobs", np.nan) for r in s.results]))
    return m


def mean_runs(overrides: list[str], frames: int, seeds: list[int]) -> dict[str, float]:
    rows = [run(overrides, frames, s) for s in seeds]
    return {k: float(np.nanmean([r.get(k, np.nan) for r in rows])) for k, _ in METRICS}


def speed(out: Path, command: str, warmup: int = 2) -> list[str]:
    """The ``speed`` part (module doc): markdown lines; prints them too."""
    import subprocess
    import tempfile

    from framework.keypoints import KeypointFolder

    take = Path(tempfile.mkdtemp(prefix="kp_speed_")) / "take"
    subprocess.run([sys.executable, "-m", "framework.cli", "generate",
                    "dataset=synthetic_handshake", *KEYPOINTS, f"out={take}"], check=True,
                   capture_output=True)
    over = ["dataset=folder", f"dataset.path={take}", "pose=none", "output.progress=false",
            "output.artefacts=false"]
    peers = {"keypoints": ["blobs=keypoints"], "colour (skin_color)": ["blobs=skin_color"]}
    steps = ("detect", "fuse", "identity")
    med: dict[str, dict[str, float]] = {}
    for label, extra in peers.items():
        s = run_pipeline(dict(compose(over + extra)), progress=False, keep_results=True)
        rs = s.results[warmup:]
        med[label] = {k: float(np.median([r.times_ms.get(f"blobs.{k}", np.nan) for r in rs]))
                      for k in steps}
        med[label]["stage"] = float(np.median([r.times_ms["blobs"] for r in rs]))
        frames = len(rs)
    # reading: the files of every view per frame, as the folder dataset does
    folder = KeypointFolder(take / "keypoints", [f"cam{v}" for v in range(8)])
    names = sorted(p.stem.removesuffix("_keypoints")
                   for p in (take / "keypoints" / "cam0").glob("*.json"))
    read_ms = []
    for stem in names:
        t0 = time.perf_counter()
        kp = folder.read([stem] * 8, [int(stem)] * 8)
        read_ms.append((time.perf_counter() - t0) * 1e3)
    people = sum(len(v) for v in kp.views) / 8
    read = float(np.median(read_ms[warmup:]))
    kpm = med["keypoints"]
    added = read + kpm["detect"] + kpm["fuse"]
    md = ["# Keypoint blobs: reading and fusing cost per frame", "",
          f"`{command}` ({machine()}). synthetic_handshake written with HALPE-26 keypoint "
          f"files (default synthetic errors: about {people:.1f} detected people per view, "
          f"false positives included), 8 cameras 640x480, 2 people, run from disk "
          f"(`dataset=folder`, pose off); medians over {frames} frames after {warmup} "
          f"warm-up frames. Both plugins in the same process.", "",
          "| step | keypoints ms | colour (skin_color) ms |", "|---|---:|---:|",
          f"| read the keypoint files (8 views) | {read:.2f} | - |"]
    for k, lab in (("detect", "2D blobs (parts / colour detection)"),
                   ("fuse", "multi-view fusion"), ("identity", "identity tracking")):
        md.append(f"| {lab} | {kpm[k]:.2f} | {med['colour (skin_color)'][k]:.2f} |")
    md += [f"| blob stage (as timed by the runner) | {kpm['stage']:.2f} | "
           f"{med['colour (skin_color)']['stage']:.2f} |", "",
           f"Reading + 2D parts + fusion: **{added:.2f} ms per frame** (target <= 3 ms); "
           f"identity tracking is the colour plugins' own component "
           f"(`plugins/blobs/identity.py`) and costs the same order with either source.", ""]
    print("\n".join(md), flush=True)
    return md


def span(frames: int) -> str:
    """'whole takes' or 'first N frames'."""
    return "whole takes" if frames <= 0 else f"first {frames} frames"


def fmt(v: float, key: str) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if key in ("blobs.identity_accuracy", "blobs.recall", "segmentation.voxel_accuracy"):
        return f"{v:.4f}"
    return f"{v:.1f}"


def table(rows: list[dict], first: list[str]) -> list[str]:
    head = "| " + " | ".join(first + [lab for _, lab in METRICS]) + " |"
    lines = [head, "|" + "---|" * len(first) + "---:|" * len(METRICS)]
    for r in rows:
        lines.append("| " + " | ".join(str(r[k]) for k in first) + " | "
                     + " | ".join(fmt(r.get(k, math.nan), k) for k, _ in METRICS) + " |")
    return lines


def plot_sweep(rows: list[dict], path: Path, seq: str, frames: int, note: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SWEEPS), figsize=(4.6 * len(SWEEPS), 3.8))
    for ax, name in zip(axes, SWEEPS, strict=True):
        rs = [r for r in rows if r["parameter"] == name]
        x = [r["value"] for r in rs]
        mpjpe = [r["pose.mpjpe_mm"] for r in rs]
        if any(math.isfinite(v) for v in mpjpe):  # pose on
            ax.plot(x, mpjpe, "o-", color="tab:blue", label="MPJPE")
        ax.plot(x, [r["blobs.error_mm"] for r in rs], "s--", color="tab:green",
                label="blob error")
        ax.set_xlabel(SWEEP_LABEL[name])
        ax.set_ylabel("mm")
        ax.set_ylim(bottom=0)
        ax2 = ax.twinx()
        ax2.plot(x, [r["segmentation.voxel_accuracy"] for r in rs], "^:", color="tab:red",
                 label="voxel accuracy")
        ax2.set_ylim(0.9, 1.0)
        ax2.set_ylabel("voxel accuracy", color="tab:red")
        if name == "noise_px":
            h1, l1 = ax.get_legend_handles_labels()
            h2, l2 = ax2.get_legend_handles_labels()
            ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    fig.suptitle(f"blobs=keypoints on {seq}, {span(frames)}: one error at a time "
                 f"(others at their defaults){note}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", nargs="*", default=["compare", "sweep", "varied"],
                    choices=["compare", "sweep", "varied", "speed"])
    ap.add_argument("--frames", type=int, default=8, help="first frames of each take "
                    "(0: the whole take)")
    ap.add_argument("--varied-frames", type=int, default=4)
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--sequences", nargs="*", default=list(SEQUENCES))
    ap.add_argument("--plugins", nargs="*", default=["colour", "keypoints"],
                    choices=list(PLUGINS))
    ap.add_argument("--sweep-sequence", default="synthetic_handshake")
    ap.add_argument("--varied-plugins", nargs="*", default=list(VARIED_PLUGINS),
                    choices=list(VARIED_PLUGINS))
    ap.add_argument("--varied-silhouette", default="given",
                    help="silhouette plugin of the varied takes (given: the blob cue alone; "
                         "background: also the plate-less silhouettes of issue 16)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    ap.add_argument("--set", dest="extra", nargs="*", default=[],
                    help="overrides added to every run (e.g. pose=none)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python experiments/keypoint_blobs.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    print(machine(), flush=True)
    if "speed" in args.parts:
        (args.out / "keypoint_speed.md").write_text(
            "\n".join(speed(args.out, command.strip())) + "\n")
        print(f"wrote {args.out / 'keypoint_speed.md'}", flush=True)
        if args.parts == ["speed"]:
            return 0
    rows: list[dict] = []
    md = ["# Keypoint blobs vs colour blobs", "",
          f"Measured {date.today().isoformat()} with `{command.strip()}` ({machine()}); "
          f"seeds {args.seeds}; means over the frames of each run (and over the seeds). "
          f"Timings are from a loaded shared machine: no speed claim.", ""]
    t0 = time.time()
    if "compare" in args.parts:
        comp = []
        for seq in args.sequences:
            for label in args.plugins:
                over = PLUGINS[label]
                m = mean_runs([f"dataset={seq}", *over, *args.extra],
                              args.frames, args.seeds)
                r = {"part": "compare", "take": seq, "plugin": label, **m}
                comp.append(r)
                print(f"{seq} {label}: " + ", ".join(
                    f"{lab} {fmt(m[k], k)}" for k, lab in METRICS), flush=True)
        rows += comp
        means = [{"part": "compare", "take": "mean", "plugin": label,
                  **{k: float(np.nanmean([r.get(k, np.nan) for r in comp
                                          if r["plugin"] == label])) for k, _ in METRICS}}
                 for label in args.plugins]
        md += [f"## The studio sequences, default synthetic keypoint errors "
               f"({span(args.frames)})", "",
               "Keypoints: HALPE-26 from `plugins/dataset/keypoint_synth.py` with its "
               "defaults (3 px noise, 5 % dropout, 1 % missed people, 2 % left/right "
               "swaps, 10 % wrong-person limbs in contact frames, 5 % false-positive "
               "people per view, occluded points half missing). Rows: `colour` = "
               "`blobs=skin_color` on the take without keypoints; `colour + keypoint term` = "
               "the same with keypoints, so the pose's keypoint term is on "
               "(`pose.keypoint_weight: auto`); `keypoints` = `blobs=keypoints` (term on); "
               "`keypoints, no term` = `pose.keypoint_weight=0`; `keypoints, no grouping` "
               "= `blobs.group_fusion=false`; `keypoints, no group identity` = "
               "`blobs.group_identity=false`; `keypoints, WholeBody-133` = the same errors "
               "on COCO-WholeBody-133 keypoints (hand points: the palm is measured, not "
               "extrapolated from the forearm). The `mean` rows average the sequences.",
               "", *table(comp + means, ["take", "plugin"]), "",
               "Targets (issue 17): blob error <= 25 mm, identity >= 0.99, voxel accuracy "
               "within 0.002 of colour, MPJPE no worse than colour.", ""]
    if "sweep" in args.parts:
        sw = []
        default = None
        for name, values in SWEEPS.items():
            for v in values:
                if v == SWEEP_DEFAULT[name] and default is not None:
                    m = default
                else:
                    m = mean_runs([f"dataset={args.sweep_sequence}", *KEYPOINTS,
                                   f"dataset.keypoints.{name}={v}", "blobs=keypoints",
                                   *args.extra], args.frames, args.seeds)
                    if v == SWEEP_DEFAULT[name]:
                        default = m
                r = {"part": "sweep", "take": args.sweep_sequence, "plugin": "keypoints",
                     "parameter": name, "value": v, **m}
                sw.append(r)
                print(f"sweep {name}={v}: " + ", ".join(
                    f"{lab} {fmt(m[k], k)}" for k, lab in METRICS), flush=True)
        rows += sw
        plot_sweep(sw, args.out / "keypoint_sweep.png", args.sweep_sequence, args.frames)
        md += [f"## Error sweeps on {args.sweep_sequence} ({span(args.frames)})", "",
               "One parameter at a time, the others at their defaults; figure "
               "`keypoint_sweep.png`.", "", *table(sw, ["parameter", "value"]), ""]
    if "varied" in args.parts:
        from generalisation import dataset_overrides

        va = []
        for label, over in VARIED.items():
            v = int(next(o for o in over if o.startswith("dataset.variation=")).split("=")[1])
            base = [o for o in dataset_overrides(v, quick=True)] + [
                o for o in over if not o.startswith("dataset.variation=")]
            for plabel in args.varied_plugins:
                pover = VARIED_PLUGINS[plabel]
                try:
                    m = mean_runs(base + KEYPOINTS + [f"silhouette={args.varied_silhouette}",
                                                      *pover,
                                                      *args.extra],
                                  args.varied_frames, args.seeds)
                    err = ""
                except Exception as exc:  # noqa: BLE001 - a failing take is a result
                    m, err = {}, f"{type(exc).__name__}: {exc}".splitlines()[0][:160]
                r = {"part": "varied", "take": label, "plugin": plabel, **m, "error": err}
                va.append(r)
                print(f"{label} {plabel}: " + (err or ", ".join(
                    f"{lab} {fmt(m.get(k, math.nan), k)}" for k, lab in METRICS)), flush=True)
        rows += va
        md += [f"## Varied takes where colour fails (first {args.varied_frames} frames, "
               f"at most 8 cameras, 640 px wide, silhouette={args.varied_silhouette})", "",
               *table(va, ["take", "plugin"]), "",
               "Targets (issue 17): blob recall >= 0.95 and MPJPE <= 40 mm with keypoints.",
               ""]
        for r in va:
            if r.get("error"):
                md.append(f"- {r['take']}, {r['plugin']}: failed: {r['error']}")
    md.append(f"Total {time.time() - t0:.0f} s.")
    keys = ["part", "take", "plugin", "parameter", "value", *[k for k, _ in METRICS], "error"]
    with open(args.out / "keypoint_blobs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    (args.out / "keypoint_blobs.md").write_text("\n".join(md) + "\n")
    print(f"wrote {args.out / 'keypoint_blobs.md'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
