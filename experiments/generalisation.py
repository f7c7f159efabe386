"""Generalisation benchmark: the whole pipeline on a fixed list of varied studio takes.

Each variation is ``dataset=synthetic_varied dataset.variation=N`` (plugins/dataset/
variations.py): skin tones from very light to very dark, shoe and clothing colours and
patterns, bare arms / torsos, lighting gain, cast, per-camera exposure and white balance,
slow flicker, a textured room or backdrop with skin-coloured clutter and a person-like
distractor, 6-16 cameras at mixed heights and distances, 640x480 to 1920x1080, lens
distortion, the three scripted motions and the CMU handshake. None has a clean plate and
in all the people are in view from the first frame.

Per variation: silhouette IoU, blob recall, blob part accuracy, segmentation voxel
accuracy, mask IoU and MPJPE (means over the frames processed), then the median and the
worst over the list, against the targets of the real-recordings issue.

    python experiments/generalisation.py                       # the benchmark config
    python experiments/generalisation.py --pipeline silhouette=given blobs=skin_color
    python experiments/generalisation.py --quick --variations 0 1 2 --out /tmp/gen

``--pipeline`` replaces the benchmark's stage overrides (default ``BENCHMARK``:
silhouette=background, blobs=example_based blobs.model=auto); ``--set`` adds overrides
to every run (e.g. ``--set pose=none``); ``--tag T`` writes ``generalisation_T.*`` instead (two
blob plugins side by side). ``--frames N`` processes the first N frames of
each take (default 12); ``--quick`` caps each variation at 8 cameras and 640 pixels wide
(same fields of view) and 3 frames. Writes ``generalisation.csv``, ``generalisation.md``,
``generalisation.png`` (metrics per variation with the targets) and
``generalisation_variations.png`` (one view of frame 0 of every variation) into
``experiments/results/`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from datetime import date
from pathlib import Path

import numpy as np
from hydra.errors import HydraException

from framework.cli import compose
from framework.errors import ConfigError
from framework.experiment_tools import machine
from framework.pipeline import run_pipeline
from framework.registry import default_registry
from framework.stages import STAGE_TABLE
from plugins.dataset.variations import describe, draw

VARIATIONS: tuple[int, ...] = tuple(range(20))
"""The fixed list (every draw has >= 6 cameras, no plate, people in view at frame 0)."""
BENCHMARK = ["silhouette=background", "blobs=example_based", "blobs.model=auto"]
"""The benchmark's pipeline: plates and colour models learned from the take."""
METRICS = (  # (key, label, target, higher is better)
    ("silhouette.iou", "silhouette IoU", 0.95, True),
    ("blobs.recall", "blob recall", 0.95, True),
    ("blobs.part_accuracy", "blob part acc.", 0.98, True),
    ("segmentation.voxel_accuracy", "voxel acc.", 0.99, True),
    ("segmentation.mask_iou", "mask IoU", 0.95, True),
    ("pose.mpjpe_mm", "MPJPE mm", 40.0, False),
)
MPJPE_WORST_TARGET = 60.0
QUICK_CAMERAS, QUICK_WIDTH, QUICK_FRAMES = 8, 640, 3


def dataset_overrides(variation: int, quick: bool, small_images: bool = False) -> list[str]:
    """Config overrides selecting ``variation``; ``quick`` caps cameras and image width,
    ``small_images`` the image width only (the same fields of view: focal is fitted)."""
    out = ["dataset=synthetic_varied", f"dataset.variation={variation}"]
    p = draw(variation)
    if quick:
        out.append(f"dataset.num_cameras={min(p['num_cameras'], QUICK_CAMERAS)}")
    if (quick or small_images) and p["width"] > QUICK_WIDTH:
        out += [f"dataset.width={QUICK_WIDTH}",
                f"dataset.height={round(p['height'] * QUICK_WIDTH / p['width'])}"]
    return out


def thumbnail(image: np.ndarray, label: str, width: int = 360) -> np.ndarray:
    """[h,width,3] uint8 RGB thumbnail of ``image`` with ``label`` written on top."""
    import cv2

    h = round(image.shape[0] * width / image.shape[1])
    t = cv2.resize(image, (width, h), interpolation=cv2.INTER_AREA)
    t = np.pad(t, ((0, max(0, 270 - h)), (0, 0), (0, 0)))[:270]
    cv2.rectangle(t, (0, 0), (width, 16), (0, 0, 0), -1)
    cv2.putText(t, label, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (255, 255, 255), 1,
                cv2.LINE_AA)
    return t


def contact_sheet(thumbs: list[np.ndarray], path: Path, columns: int = 5) -> None:
    import cv2

    blank = np.zeros_like(thumbs[0])
    rows = [np.concatenate((thumbs[i:i + columns] + [blank] * columns)[:columns], axis=1)
            for i in range(0, len(thumbs), columns)]
    sheet = np.concatenate(rows, axis=0)
    if sheet.shape[1] > 1400:  # keep the file small: the sensor noise compresses badly
        h = round(sheet.shape[0] * 1400 / sheet.shape[1])
        sheet = cv2.resize(sheet, (1400, h), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])


def first_view(variation: int, quick: bool) -> tuple[np.ndarray, str]:
    """Frame 0 of the variation's view with the most person pixels (rendered at most
    640 pixels wide: it becomes a thumbnail), and its label."""
    reg = default_registry()
    cfg = compose(dataset_overrides(variation, quick, small_images=True))
    ds = reg.build("dataset", cfg.dataset, seed=0)
    frame = ds[0]
    k = int(np.argmax((frame.gt.label_maps > 0).sum(axis=(1, 2))))
    p = draw(variation)
    return frame.images[k], (f"{variation}: {p['motion']} {len(ds.rig)} cams "
                             f"{p['width']}x{p['height']} {p['backdrop']} cam{k}")


def summary_rows(rows: list[dict]) -> list[dict]:
    """The median and the worst row over ``rows`` (worst: lowest accuracy, highest MPJPE)."""
    med = {"variation": "median", "description": ""}
    worst = {"variation": "worst", "description": ""}
    for key, _, _, higher in METRICS:
        vals = np.array([r[key] for r in rows], float)
        ok = vals[np.isfinite(vals)]
        med[key] = float(np.median(ok)) if ok.size else math.nan
        worst[key] = (float(ok.min() if higher else ok.max()) if ok.size else math.nan)
        if ok.size < len(vals):  # a run without the metric is the worst case
            worst[key] = math.nan
    return [med, worst]


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    labels = [str(r["variation"]) for r in rows]
    for ax, (key, label, target, higher) in zip(axes.ravel(), METRICS, strict=True):
        vals = np.array([r[key] for r in rows], float)
        ok = np.isfinite(vals)
        bad = ok & ((vals < target) if higher else (vals > target))
        colors = np.where(bad, "tab:red", "tab:blue")
        ax.bar(np.arange(len(vals))[ok], vals[ok], color=colors[ok])
        if not ok.all():
            ax.scatter(np.arange(len(vals))[~ok], np.zeros((~ok).sum()), marker="x",
                       color="k", label="no value")
        ax.axhline(target, color="k", ls="--", lw=1, label=f"target {target:g}")
        if key == "pose.mpjpe_mm":
            ax.axhline(MPJPE_WORST_TARGET, color="gray", ls=":", lw=1,
                       label=f"worst target {MPJPE_WORST_TARGET:g}")
        elif ok.any():
            ax.set_ylim(max(0.0, min(vals[ok].min(), target) - 0.05), 1.005)
        ax.set_xticks(range(len(labels)), labels, fontsize=7)
        ax.set_title(label)
        ax.set_xlabel("variation")
        ax.legend(fontsize=7, loc="best", framealpha=0.6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fmt(v) -> str:
    return "n/a" if not isinstance(v, (int, float)) or not math.isfinite(v) else (
        f"{v:.1f}" if abs(v) >= 2 else f"{v:.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variations", type=int, nargs="+", default=list(VARIATIONS))
    ap.add_argument("--pipeline", nargs="*", default=None,
                    help=f"stage overrides replacing the benchmark's ({' '.join(BENCHMARK)})")
    ap.add_argument("--set", nargs="*", default=[], dest="extra",
                    help="further overrides for every run (e.g. pose=none)")
    ap.add_argument("--frames", type=int, default=None, help="first N frames (default 12)")
    ap.add_argument("--quick", action="store_true",
                    help=f"<= {QUICK_CAMERAS} cameras, <= {QUICK_WIDTH} px wide, "
                         f"{QUICK_FRAMES} frames")
    ap.add_argument("--no-sheet", action="store_true", help="skip the contact sheet")
    ap.add_argument("--sheet-only", action="store_true",
                    help="only the contact sheet of the variations (no pipeline runs)")
    ap.add_argument("--tag", default="",
                    help="suffix of the result files (generalisation_TAG.*), e.g. to keep "
                         "the runs of two blob plugins side by side")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = ap.parse_args(argv)
    stem = "generalisation" + (f"_{args.tag}" if args.tag else "")
    pipeline = BENCHMARK if args.pipeline is None else list(args.pipeline)
    if args.sheet_only:
        args.out.mkdir(parents=True, exist_ok=True)
        thumbs = []
        for v in args.variations:
            print(f"variation {v}: {describe(draw(v))}", flush=True)
            thumbs.append(thumbnail(*first_view(v, args.quick)))
        contact_sheet(thumbs, args.out / "generalisation_variations.png")
        return 0
    frames = args.frames or (QUICK_FRAMES if args.quick else 12)
    common = pipeline + list(args.extra) + [f"frames.stop={frames}", "output.progress=false",
                                            "output.artefacts=false"]
    try:  # a stage or parameter that does not exist (yet) stops here, before any run
        cfg = compose(dataset_overrides(args.variations[0], args.quick) + common)
        reg = default_registry()
        for spec in STAGE_TABLE:
            scfg = cfg.get(spec.name)
            if scfg is not None and scfg.get("name", "none") != "none":
                reg.check(spec.name, scfg)
    except (ConfigError, HydraException) as exc:
        msg = str(exc).splitlines()[0]
        print(f"generalisation.py: {msg}\n(choose the pipeline with --pipeline OVERRIDE ...)",
              file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python experiments/generalisation.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    print(machine())
    rows, thumbs = [], []
    for v in args.variations:
        over = dataset_overrides(v, args.quick) + common
        desc = describe(draw(v))
        print(f"variation {v}: {desc}", flush=True)
        try:
            m = run_pipeline(dict(compose(over)), progress=False).metrics
            err = ""
        except Exception as exc:  # noqa: BLE001 - a failing variation is a result
            m, err = {}, f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
            print(f"  failed: {err}", flush=True)
        row = {"variation": v, "description": desc,
               **{k: float(m.get(k, math.nan)) for k, *_ in METRICS}, "error": err}
        rows.append(row)
        print("  " + ", ".join(f"{lab} {fmt(row[k])}" for k, lab, *_ in METRICS), flush=True)
        if not args.no_sheet:
            img, label = first_view(v, args.quick)
            thumbs.append(thumbnail(img, label))
    summ = summary_rows(rows)
    keys = ["variation", "description", *[k for k, *_ in METRICS], "error"]
    with open(args.out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows + summ)
    cfg_line = " ".join(pipeline + list(args.extra))
    title = (f"generalisation over {len(rows)} varied studio takes, first {frames} frames; "
             f"pipeline: {cfg_line or 'defaults'}" + (" (--quick)" if args.quick else ""))
    plot(rows, args.out / f"{stem}.png", title)
    if thumbs:
        contact_sheet(thumbs, args.out / f"{stem}_variations.png")
    lines = [f"Measured {date.today().isoformat()} with `{command.strip()}` ({machine()}).", "",
             f"Pipeline overrides: `{cfg_line or '(defaults)'}`; first {frames} frames of each "
             f"take{'; --quick: at most 8 cameras, 640 px wide' if args.quick else ''}. "
             "Means over the frames of each take; median and worst over the list (worst: "
             "lowest accuracy, highest MPJPE; n/a when some take has no value).", "",
             "| variation | " + " | ".join(lab for _, lab, *_ in METRICS) + " | take |",
             "|---|" + "---:|" * len(METRICS) + "---|"]
    for r in rows + summ:
        note = r.get("description", "") + (f" **failed: {r['error']}**" if r.get("error") else "")
        lines.append(f"| {r['variation']} | " + " | ".join(fmt(r[k]) for k, *_ in METRICS)
                     + f" | {note} |")
    lines += ["", "Targets (issue 16): silhouette IoU >= 0.95, blob recall >= 0.95, part "
              "accuracy >= 0.98, voxel accuracy >= 0.99, mask IoU >= 0.95 over the list; "
              "MPJPE <= 40 mm on the median take and <= 60 mm on the worst.", ""]
    met = []
    med, worst = summ
    for key, lab, target, higher in METRICS:
        ref = med[key] if key == "pose.mpjpe_mm" else worst[key]
        ok = math.isfinite(ref) and (ref >= target if higher else ref <= target)
        which = "median" if key == "pose.mpjpe_mm" else "worst"
        met.append(f"{lab}: {'met' if ok else 'not met'} ({which} {fmt(ref)})")
    ok = math.isfinite(worst["pose.mpjpe_mm"]) and worst["pose.mpjpe_mm"] <= MPJPE_WORST_TARGET
    met.append(f"MPJPE worst: {'met' if ok else 'not met'} ({fmt(worst['pose.mpjpe_mm'])})")
    lines += ["- " + m for m in met]
    text = "\n".join(lines) + "\n"
    (args.out / f"{stem}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
