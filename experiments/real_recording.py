"""The real recording: the Pose2Sim demo (one man, four cameras, a cluttered lab, no clean
plate) through the whole pipeline, with a contact sheet to look at and the numbers a user
can check without ground truth.

Run: python experiments/real_recording.py [--take DIR] [--frames N] [--set KEY=VALUE ...]
Writes ``experiments/results/real_recording.{md,png}`` (or into --out): per frame the
silhouette area per view, the hull's voxels and volume, blobs by part, and the share of
the skeleton's body points that project inside each view's silhouette; the sheet shows
all four views on several frames: silhouette outline (yellow), voxels, blobs by part
(rings: face white, right/left hand yellow/orange, right/left foot cyan/blue) and the
skeleton (green). The take is read from ``../shared/data/pose2sim_single`` beside the repository
unless --take says otherwise.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from datetime import date
from pathlib import Path

import cv2
import numpy as np

from framework.cli import compose
from framework.data import PARTS
from framework.experiment_tools import machine
from framework.pipeline import frame_artefacts, run_pipeline
from plugins.visualisation.overlay import draw_blobs, draw_skeleton, overlay

ROOT = Path(__file__).resolve().parents[1]
TAKE = ROOT.parent / "shared" / "data" / "pose2sim_single"
PIPELINE = ("dataset=folder", "dataset.num_persons=1", "silhouette=background",
            "blobs=example_based", "blobs.model=auto", "projection=visible",
            "pose=particle_filter")


def body_points(joints: np.ndarray, per_bone: int = 5) -> np.ndarray:
    """[15 + 14*per_bone, 3] the 15 joints and points along the skeleton's bones."""
    from plugins.visualisation.overlay import BONES

    t = (np.arange(per_bone) + 1.0) / (per_bone + 1)
    a, b = joints[BONES[:, 0]], joints[BONES[:, 1]]
    along = a[:, None] + t[None, :, None] * (b - a)[:, None]
    return np.concatenate([joints, along.reshape(-1, 3)])


def inside_share(cam, silhouette: np.ndarray, points: np.ndarray) -> float:
    """Share of points [K,3] that project inside silhouette [H,W] (out of image: outside)."""
    uv = cam.project(points)
    ok = cam.in_image(uv)
    x = np.where(ok, np.rint(uv[:, 0]), 0).astype(int)
    y = np.where(ok, np.rint(uv[:, 1]), 0).astype(int)
    return float(np.mean(ok & silhouette[y, x]))


def tile(result, rig_cam, view: int, width: int) -> np.ndarray:
    """One view of one frame with every overlay, scaled to ``width`` pixels."""
    art = frame_artefacts(result)
    img = overlay(result.frame.images[view], rig_cam, art, alpha=0.3, skeleton=False)
    if result.silhouettes is not None:
        cont, _ = cv2.findContours(result.silhouettes[view].astype(np.uint8),
                                   cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cont, -1, (255, 230, 0), 3, cv2.LINE_AA)
    if "blob_positions" in art:
        draw_blobs(img, rig_cam, art["blob_positions"], art["blob_parts"], radius=14)
    for joints in art.get("pose_joints", ()):
        draw_skeleton(img, rig_cam, joints, (0, 255, 90), thickness=6)
    scale = width / img.shape[1]
    small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    cv2.putText(small, f"{rig_cam.name} frame {result.frame.index}", (6, 18),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return small


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--take", type=Path, default=TAKE)
    ap.add_argument("--frames", type=int, default=None, help="first N frames (default all)")
    ap.add_argument("--sheet", type=int, default=5, help="frames on the contact sheet")
    ap.add_argument("--width", type=int, default=162, help="tile width, pixels")
    ap.add_argument("--pipeline", nargs="*", default=list(PIPELINE),
                    help=f"the stage choices (default: {' '.join(PIPELINE)})")
    ap.add_argument("--set", nargs="*", default=[], help="more config overrides")
    ap.add_argument("--out", type=Path, default=ROOT / "experiments" / "results")
    a = ap.parse_args(argv)
    if not a.take.is_dir():
        print(f"error: the real recording is not at {a.take}; pass --take DIR "
              "(videos/camNN.mp4 + calibration/Calib.qca.txt)", file=sys.stderr)
        return 2
    over = list(a.pipeline) + [f"dataset.path={a.take}", "output.progress=true"] + a.set
    if a.frames is not None:
        over.append(f"frames.stop={a.frames}")
    cfg = dict(compose(over))
    from framework.registry import default_registry

    ds = default_registry().build("dataset", cfg["dataset"], seed=int(cfg.get("seed", 0)))
    n = len(ds) if a.frames is None else min(a.frames, len(ds))
    want = set(np.linspace(0, n - 1, a.sheet).round().astype(int).tolist())
    tiles: dict[int, list[np.ndarray]] = {}
    rows = []

    def look(result) -> None:
        k = len(rows)
        sil = result.silhouettes
        vol = result.volume
        parts = Counter(b.part for b in result.blobs.blobs3d) if result.blobs else Counter()
        inside = [float("nan")] * len(ds.rig)
        head = ankle = float("nan")
        if result.poses and sil is not None:
            joints = np.asarray(result.poses[0].joints, float)
            pts = body_points(joints)
            if np.all(np.isfinite(pts)):
                inside = [inside_share(c, sil[v], pts) for v, c in enumerate(ds.rig)]
                head, ankle = float(joints[0, 2]), float(joints[[11, 14], 2].min())
        z = (vol.origin[2] + (vol.indices[:, 2] + 0.5) * vol.voxel_size) \
            if vol is not None and len(vol) else np.array([np.nan])
        rows.append({
            "frame": result.frame.index,
            "sil_pct": [float(sil[v].mean() * 100) for v in range(len(ds.rig))]
            if sil is not None else [],
            "voxels": 0 if vol is None else len(vol),
            "volume_m3": 0.0 if vol is None else len(vol) * float(vol.voxel_size) ** 3,
            "parts": parts,
            "inside": inside,
            "head_z": head, "ankle_z": ankle,  # skeleton head centre, lower ankle
            "top_z": float(z.max() + 0.5 * vol.voxel_size) if vol is not None else np.nan,
            "bottom_z": float(z.min() - 0.5 * vol.voxel_size) if vol is not None else np.nan,
        })
        if k in want:
            tiles[k] = [tile(result, c, v, a.width) for v, c in enumerate(ds.rig)]

    summary = run_pipeline(cfg, progress=True, on_frame=look)
    a.out.mkdir(parents=True, exist_ok=True)
    sheet = np.concatenate([np.concatenate(tiles[k], axis=1) for k in sorted(tiles)], axis=0)
    png = a.out / "real_recording.png"
    cv2.imwrite(str(png), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    write_report(a, over, rows, summary, png, ds)
    return 0


def _mean(rows: list[dict], key: str) -> float:
    return float(np.nanmean([r[key] for r in rows]))


def _low(rows: list[dict], key: str) -> float:
    return float(np.nanmin([r[key] for r in rows]))


def _high(rows: list[dict], key: str) -> float:
    return float(np.nanmax([r[key] for r in rows]))


def write_report(a, over, rows, summary, png: Path, ds) -> None:
    names = ds.rig.names
    sil = np.array([r["sil_pct"] for r in rows])
    vox = np.array([r["voxels"] for r in rows])
    vol = np.array([r["volume_m3"] for r in rows])
    inside = np.array([r["inside"] for r in rows], dtype=float)
    five = np.mean([all(r["parts"].get(p, 0) == 1 for p in PARTS) for r in rows])
    per_part = {p: np.mean([r["parts"].get(p, 0) for r in rows]) for p in PARTS}
    cmd = "python experiments/real_recording.py" + (f" --frames {a.frames}" if a.frames else "")
    lines = [
        f"Measured {date.today().isoformat()} with `{cmd}` ({machine()}).", "",
        f"Take: {a.take.name}, {len(rows)} frames, cameras {', '.join(names)}; "
        f"pipeline `{' '.join(o for o in over if not o.startswith('dataset.path'))}`.", "",
        "| per view | " + " | ".join(names) + " |",
        "|---|" + "---:|" * len(names),
        "| silhouette area, % of image (mean) | "
        + " | ".join(f"{x:.1f}" for x in sil.mean(axis=0)) + " |",
        "| silhouette area, % (min - max) | "
        + " | ".join(f"{lo:.1f} - {hi:.1f}" for lo, hi in zip(sil.min(0), sil.max(0),
                                                              strict=True)) + " |",
        "| skeleton points inside the silhouette (mean) | "
        + " | ".join(f"{x:.3f}" for x in np.nanmean(inside, axis=0)) + " |",
        "| skeleton points inside the silhouette (worst frame) | "
        + " | ".join(f"{x:.3f}" for x in np.nanmin(inside, axis=0)) + " |",
        "",
        f"- Hull: {vox.mean():.0f} voxels per frame ({vox.min()} - {vox.max()}), "
        f"{vol.mean():.3f} m³ ({vol.min():.3f} - {vol.max():.3f}); its top "
        f"{_mean(rows, 'top_z'):.2f} m, its bottom {_mean(rows, 'bottom_z'):.2f} m (z, mean).",
        f"- Skeleton: head centre {_mean(rows, 'head_z'):.2f} m "
        f"({_low(rows, 'head_z'):.2f} - {_high(rows, 'head_z'):.2f}), the lower ankle "
        f"{_mean(rows, 'ankle_z'):.2f} m ({_low(rows, 'ankle_z'):.2f} - "
        f"{_high(rows, 'ankle_z'):.2f}) (z per frame: mean, min - max).",
        "- Blobs per frame by part (mean): "
        + ", ".join(f"{p} {per_part[p]:.2f}" for p in PARTS) + "; "
        f"frames with exactly one blob of each of the five parts: {five:.0%}.",
        f"- Run: {len(summary.rows)} of {summary.frames_total} frames; warnings: "
        + (", ".join(f"{k} ({v.get('count')}x)" for k, v in summary.warnings.items())
           or "none") + ".",
        "", f"Contact sheet: `{png.name}` (rows: frames spread over the take; columns: views).",
    ]
    (a.out / "real_recording.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
