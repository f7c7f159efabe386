"""The pose stage's keypoint reprojection term on and off (issue 17 item 5, issue 18).

For each studio sequence, blob plugin (``blobs=skin_color``, ``blobs=keypoints``), camera
count (the default 8-camera ring and ``dataset.num_cameras=4``) and seed, the whole
pipeline with ``dataset.keypoints.format=halpe26`` (the synthetic detector's default
errors, plugins/dataset/keypoint_synth.py) runs with ``pose.keypoint_weight=0`` (off:
today's pose costs exactly) and with the term on (``--weights``). Rows are appended to
``keypoint_term.csv`` as they finish and a finished (config, seed) is not run again, so
the script can be stopped and resumed, or run as several processes on disjoint
``--sequences`` / ``--cameras`` (each with its own ``--csv keypoint_term_<x>.csv``: the
table reads every ``keypoint_term*.csv`` beside ``--csv``); ``--table`` only rewrites
``keypoint_term.md`` from the CSV (means over the seeds, NOTES item 2).

    python experiments/keypoint_term.py --seeds 0 1 2                  # everything
    python experiments/keypoint_term.py --cameras 4 --blobs keypoints --weights 0 1
    python experiments/keypoint_term.py --table
    python experiments/keypoint_term.py --offsets 8      # detector points vs joints
"""

from __future__ import annotations

import argparse
import csv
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
KEYPOINTS = ["dataset.keypoints.format=halpe26"]
BLOBS = ("skin_color", "keypoints")
METRICS = ("pose.mpjpe_mm", "pose.mpjpe_mm_touching", "pose.reinit", "blobs.error_mm",
           "pose_ms")
FIELDS = ("sequence", "blobs", "cameras", "weight", "seed", "frames", *METRICS, "seconds")
RESULTS = Path(__file__).parent / "results"


def run(seq: str, blobs: str, cameras: int, weight: str, seed: int, extra: list[str]
        ) -> dict:
    """One whole-sequence run: its metrics (means over frames) and the pose stage's median
    ms per frame (a loaded machine: a guide only)."""
    over = [f"dataset={seq}", *KEYPOINTS, f"blobs={blobs}", f"pose.keypoint_weight={weight}",
            f"seed={seed}", "output.progress=false", "output.artefacts=false", *extra]
    if cameras != 8:
        over.append(f"dataset.num_cameras={cameras}")
    t0 = time.time()
    s = run_pipeline(dict(compose(over)), progress=False, keep_results=True)
    if not s.complete:  # stopped (a signal): not a result
        raise SystemExit(f"stopped after {len(s.results)} frames: {over}")
    m = {k: float(v) for k, v in s.metrics.items() if isinstance(v, (int, float))}
    row = {"sequence": seq, "blobs": blobs, "cameras": cameras, "weight": weight,
           "seed": seed, "frames": len(s.results)}
    for k in METRICS[:-1]:
        row[k] = m.get(k, math.nan)
    row["pose_ms"] = float(np.median([r.times_ms.get("pose", np.nan) for r in s.results]))
    row["seconds"] = time.time() - t0
    return row


def load(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def key(r: dict) -> tuple:
    return (r["sequence"], r["blobs"], int(r["cameras"]), str(r["weight"]), int(r["seed"]))


def table(rows: list[dict], command: str) -> list[str]:
    """Markdown: MPJPE per sequence, off vs on, means over the seeds present."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((int(r["cameras"]), r["blobs"], r["sequence"], r["weight"]),
                          []).append(r)
    weights = sorted({r["weight"] for r in rows}, key=lambda w: (w != "0", w))
    out = ["| cameras | blobs | sequence | "
           + " | ".join(f"MPJPE w={w}" for w in weights)
           + " | " + " | ".join(f"touching w={w}" for w in weights)
           + " | " + " | ".join(f"reinit w={w}" for w in weights) + " | seeds |",
           "|---:|---|---|" + "---:|" * (3 * len(weights)) + "---|"]
    for cams in sorted({g[0] for g in groups}, reverse=True):
        for blobs in BLOBS:
            means: dict[str, list[float]] = {w: [] for w in weights}
            for seq in SEQUENCES:
                cells, touch, reinit = [], [], []
                # the seeds every weight has: paired means
                common = set.intersection(*[{r["seed"] for r in groups.get(
                    (cams, blobs, seq, w), [])} for w in weights])
                seeds = [",".join(sorted(common))]
                for w in weights:
                    rs = [r for r in groups.get((cams, blobs, seq, w), [])
                          if r["seed"] in common]
                    v = [float(r["pose.mpjpe_mm"]) for r in rs]
                    t = [float(r["pose.mpjpe_mm_touching"]) for r in rs]
                    ri = [float(r["pose.reinit"]) * int(r["frames"]) for r in rs]
                    cells.append(f"{np.mean(v):.1f}" if v else "")
                    touch.append(f"{np.nanmean(t):.1f}" if t and np.isfinite(t).any() else "")
                    reinit.append(f"{np.mean(ri):.1f}" if ri else "")
                    if v:
                        means[w].append(float(np.mean(v)))
                if any(cells):
                    out.append(f"| {cams} | {blobs} | {seq} | " + " | ".join(cells) + " | "
                               + " | ".join(touch) + " | " + " | ".join(reinit) + " | "
                               + seeds[0] + " |")
            if all(len(m) == len(SEQUENCES) for m in means.values()):
                out.append(f"| {cams} | {blobs} | **mean of 4** | " + " | ".join(
                    f"**{np.mean(means[w]):.1f}**" for w in weights) + " |"
                    + " |" * (2 * len(weights)) + " |")
    out += ["", f"Command: `{command}`", ""]
    return out


def offsets(frames: int) -> list[str]:
    """Detector points vs skeleton joints on the studio: the synthetic HALPE-26 keypoints
    with every error off (no noise, dropout, swaps, ...; all points visible) triangulated
    (DLT, undistorted) from every view, minus the ground-truth joint, in the joint's own
    frame (x forward, y left, z up at rest), mm: per joint the mean over people and the
    first ``frames`` frames of each sequence, and the largest distance."""
    import cv2

    from framework.keypoints import format_index
    from framework.registry import default_registry
    from plugins.blobs.reference import triangulate_dlt
    from plugins.pose.keypoint_term import DEFAULT_JOINTS

    idx = format_index("halpe26")
    off = {"noise_px": 0.0, "dropout": 0.0, "person_dropout": 0.0, "swap_rate": 0.0,
           "wrong_limb_rate": 0.0, "false_positive_rate": 0.0, "occluded_drop": 0.0}
    res: dict[str, list[np.ndarray]] = {n: [] for n in DEFAULT_JOINTS}
    for seq in SEQUENCES:
        cfg = dict(compose([f"dataset={seq}", *KEYPOINTS]
                           + [f"dataset.keypoints.{k}={v}" for k, v in off.items()]))
        ds = default_registry().build("dataset", cfg["dataset"], seed=0)
        rig = ds.rig
        Rt = np.stack([np.hstack([c.R, c.t[:, None]]) for c in rig])
        for i in range(min(frames, len(ds))):
            kp = ds.keypoint_synth.frame(ds.skeletons, ds.params[i], rig, None, i)
            for sk, par in zip(ds.skeletons, ds.params[i], strict=True):
                rot, pos = sk.forward_frames(par[None])
                for n in DEFAULT_JOINTS:
                    j = sk.joint_index(n)
                    xn, views = [], []
                    for v, people in enumerate(kp.views):
                        uv = rig[v].project(pos[0, j][None])[0]
                        if not people or not np.all(np.isfinite(uv)):
                            continue
                        d = min(people, key=lambda q, uv=uv: float(
                            np.linalg.norm(q[idx[n], :2] - uv)))  # this person's point
                        if d[idx[n], 2] <= 0:
                            continue
                        xn.append(cv2.undistortPoints(d[idx[n], :2].reshape(1, 1, 2),
                                                      rig[v].K, rig[v].dist).reshape(2))
                        views.append(v)
                    if len(views) >= 2:
                        X = triangulate_dlt(np.array(xn), Rt[views])
                        res[n].append(rot[0, j].T @ (X - pos[0, j]) * 1e3)
    lines = ["| joint | mean offset (x fwd, y left, z up) mm | max distance mm | samples |",
             "|---|---|---:|---:|"]
    for n, v in res.items():
        v = np.array(v)
        lines.append(f"| {n} | {', '.join(f'{x:+.2f}' for x in v.mean(0))} | "
                     f"{np.linalg.norm(v, axis=1).max():.2f} | {len(v)} |")
    return lines


def timing(frames: int, repeats: int, weight: str = "1") -> list[str]:
    """Pose stage ms per frame with the term off and on, runs interleaved in this process
    (handshake, 8 cameras, blobs=keypoints, the first ``frames`` frames): per setting the
    min over repeats of the median over frames, and their ratio."""
    out: dict[str, list[float]] = {"0": [], weight: []}
    for _ in range(repeats):
        for w in out:
            over = ["dataset=synthetic_handshake", *KEYPOINTS, "blobs=keypoints",
                    f"pose.keypoint_weight={w}", f"frames.stop={frames}",
                    "output.progress=false", "output.artefacts=false"]
            s = run_pipeline(dict(compose(over)), progress=False, keep_results=True)
            out[w].append(float(np.median([r.times_ms["pose"] for r in s.results])))
    off, on = min(out["0"]), min(out[weight])
    return [f"pose ms/frame (min of {repeats} medians over {frames} frames): off {off:.0f}, "
            f"on {on:.0f}, ratio on/off {on / off:.2f}; all: {out}"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", nargs="*", default=list(SEQUENCES))
    ap.add_argument("--blobs", nargs="*", default=list(BLOBS))
    ap.add_argument("--cameras", nargs="*", type=int, default=[8, 4])
    ap.add_argument("--weights", nargs="*", default=["0", "1"])
    ap.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    ap.add_argument("--set", dest="extra", nargs="*", default=[],
                    help="overrides added to every run")
    ap.add_argument("--csv", type=Path, default=RESULTS / "keypoint_term.csv")
    ap.add_argument("--table", action="store_true", help="only rewrite the table")
    ap.add_argument("--offsets", type=int, default=0, metavar="FRAMES",
                    help="only measure detector point - joint offsets on FRAMES frames")
    ap.add_argument("--timing", type=int, default=0, metavar="FRAMES",
                    help="only time the pose stage off/on (interleaved) on FRAMES frames")
    args = ap.parse_args(argv)
    if args.timing:
        print("\n".join(timing(args.timing, 2)))
        return 0
    if args.offsets:
        print("\n".join(offsets(args.offsets)))
        return 0
    command = "python experiments/keypoint_term.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    if not args.table:
        print(machine(), flush=True)
        done = {key(r) for f in args.csv.parent.glob("keypoint_term*.csv") for r in load(f)}
        # seed-major, the weights of one (sequence, plugin) adjacent: a stopped run leaves
        # paired rows of the first seeds, not one plugin's all-seed rows
        todo = [(seq, blobs, cams, str(w), seed) for seed in args.seeds
                for cams in args.cameras for blobs in args.blobs for seq in args.sequences
                for w in args.weights]
        for seq, blobs, cams, w, seed in todo:
            if (seq, blobs, cams, w, seed) not in done:
                row = run(seq, blobs, cams, w, seed, args.extra)
                new = not args.csv.exists()
                with open(args.csv, "a", newline="") as fh:
                    wr = csv.DictWriter(fh, fieldnames=FIELDS)
                    if new:
                        wr.writeheader()
                    wr.writerow(row)
                print(", ".join(f"{k}={row[k]:.1f}" if isinstance(row[k], float)
                                else f"{k}={row[k]}" for k in FIELDS), flush=True)
    # every keypoint_term*.csv beside --csv (parallel processes write their own)
    rows = [r for f in sorted(args.csv.parent.glob("keypoint_term*.csv")) for r in load(f)]
    md = ["# Keypoint reprojection term in the pose likelihood (issue 17 item 5)", "",
          f"({machine()}) Whole sequences, `dataset.keypoints.format=halpe26` with the "
          "synthetic detector's default errors; MPJPE means over frames, then over the "
          "seeds listed (NOTES item 2). `w=0` is the pose stage without the term "
          "(bit-identical costs).", "", *table(rows, command.strip())]
    out = args.csv.with_suffix(".md")
    if out.exists() and "<!-- table -->" in out.read_text():
        head, _, tail = out.read_text().partition("<!-- table -->")
        tail = tail.partition("<!-- /table -->")[2]
        out.write_text(head + "<!-- table -->\n" + "\n".join(md[4:]) + "\n<!-- /table -->"
                       + tail)
    else:
        out.write_text("\n".join(md) + "\n")
    print(f"wrote {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
