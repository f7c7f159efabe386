"""Fig. 4-6 analogues: segmentation and posture before / just touching / after touching.

For each of the paper's three sequences (synthetic studio: handshake, shoulder touch,
kick) the whole pipeline runs (``silhouette: given``, ``reconstruction: visual_hull``,
``blobs: skin_color``, ``segmentation: graph_cut``, ``pose: particle_filter`` — the
defaults of conf/config.yaml) from frame 0 to the "after" frame, because blob identities
and the particle filter track from frame to frame. Three frames are shown, picked from the
ground-truth contact flags: *before* (3 frames before the first contact), *just touching*
(the middle contact frame) and *after* (3 frames after the last contact). Each row: the
input image of one camera (the one that sees the two people side by side), the
segmentation (each person's voxels projected and coloured over the image: red A, blue B,
grey unassigned), the estimated posture (skeletons over the image; the ground truth thin
and white) and a 3D view of the labelled voxels with the estimated skeletons.

    python experiments/paper/figures.py                       # the three sequences
    python experiments/paper/figures.py --sequence synthetic_kick --camera 2
    python experiments/paper/figures.py --stride 2            # every other frame (faster)

Writes experiments/results/fig_<sequence>.png and prints the per-frame numbers shown.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from framework.cli import compose
from framework.pipeline import run_pipeline
from framework.registry import default_registry
from framework.stages import FrameResult
from plugins.visualisation.overlay import (
    BONES,
    draw_skeleton,
    person_rgb,
    splat_voxels,
    voxel_colors,
)

SEQUENCES = ["synthetic_handshake", "synthetic_shoulder_touch", "synthetic_kick"]
RESULTS = Path(__file__).resolve().parents[1] / "results"


def phase_frames(dataset, gap: int = 3) -> dict[str, int]:
    """{"before", "just touching", "after"} -> frame position, from the contact flags."""
    touching = [i for i in range(len(dataset)) if dataset.touching(i)]
    if not touching:
        raise SystemExit(f"{dataset.name}: no frame with contact; cannot pick the phases")
    first, last = touching[0], touching[-1]
    return {"before": max(0, first - gap), "just touching": touching[len(touching) // 2],
            "after": min(len(dataset) - 1, last + gap)}


def side_view(dataset, frame: int) -> int:
    """The camera in which the two people overlap least (widest horizontal gap).

    The gap is between the horizontal pixel ranges of the two people's projected joints
    (negative when they overlap); the widest one shows the contact side-on.
    """
    joints = dataset.eval_joints(frame)[:2]
    gaps = []
    for cam in dataset.rig:
        ua, ub = (cam.project(j)[:, 0] for j in joints)
        gaps.append(max(ub.min() - ua.max(), ua.min() - ub.max()) / cam.width)
    return int(np.argmax(gaps))


def crop_box(masks: list[np.ndarray], margin: int = 20) -> tuple[slice, slice]:
    """Rows/columns slices holding every mask's foreground plus a margin (pixels)."""
    m = np.any(np.stack(masks), axis=0)
    ys, xs = np.nonzero(m)
    h, w = m.shape
    return (slice(max(0, ys.min() - margin), min(h, ys.max() + margin)),
            slice(max(0, xs.min() - margin), min(w, xs.max() + margin)))


def panels(result: FrameResult, rig, cam: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(input, segmentation overlay, pose overlay) images of one view, RGB uint8."""
    image = result.frame.images[cam]
    vol, seg = result.volume, result.segmentation
    seg_img = image
    if vol is not None and seg is not None:
        seg_img = splat_voxels(image, rig[cam], vol.centers,
                               voxel_colors(seg.labels, seg.secondary), vol.voxel_size, 0.6)
    pose_img = image.copy()
    gt = result.frame.gt
    if gt is not None and gt.joints is not None:
        for j in gt.joints:
            draw_skeleton(pose_img, rig[cam], j, (255, 255, 255), thickness=1, outline=False)
    for p in result.poses or []:
        draw_skeleton(pose_img, rig[cam], p.joints, person_rgb([p.person])[0])
    return image, seg_img, pose_img


def scatter3d(ax, result: FrameResult, max_points: int = 6000) -> None:
    """Labelled voxels (subsampled) and estimated skeletons on a matplotlib 3D axis."""
    vol, seg = result.volume, result.segmentation
    pts = vol.centers
    col = voxel_colors(seg.labels, seg.secondary)
    step = max(1, len(pts) // max_points)
    ax.scatter(pts[::step, 0], pts[::step, 1], pts[::step, 2], c=col[::step], s=2,
               depthshade=False, linewidths=0)
    for p in result.poses or []:
        for a, b in BONES:
            seg3 = p.joints[[a, b]]
            ax.plot(seg3[:, 0], seg3[:, 1], seg3[:, 2], color="k", lw=1.5)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(0, 2 * half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=18, azim=-60)
    ax.tick_params(labelsize=5, pad=0)


def figure(sequence: str, camera: int | None, stride: int, out: Path) -> list[dict]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    registry = default_registry()
    cfg = compose([f"dataset={sequence}", "output.progress=false"])
    dataset = registry.build("dataset", cfg.dataset, seed=int(cfg.seed))
    phases = phase_frames(dataset)
    stop = max(phases.values()) + 1
    cam = side_view(dataset, phases["just touching"]) if camera is None else camera
    rows_out = []
    # frames 0..stop-1 (every `stride`-th): identities and poses are tracked frame to frame
    cfg_run = compose([f"dataset={sequence}", "output.progress=false",
                       f"frames.stop={stop}", f"frames.step={stride}"])
    summary = run_pipeline(cfg_run, None, progress=True, keep_results=True)
    results = {r.frame.index: r for r in summary.results}
    for name, pos in phases.items():  # with a stride: the nearest processed frame
        phases[name] = min(results, key=lambda i, p=pos: abs(i - p))
    shown = [results[phases[n]] for n in phases]
    rig = dataset.rig
    ys, xs = crop_box([r.frame.silhouettes[cam] for r in shown])
    fig = plt.figure(figsize=(12, 3.2 * len(shown)), dpi=110)
    pose_name = cfg.pose.name
    titles = ["input image", f"segmentation ({cfg.segmentation.name})",
              f"posture ({pose_name}; white: ground truth)", "labelled voxels (3D)"]
    for row, (phase, res) in enumerate(zip(phases, shown, strict=True)):
        imgs = panels(res, rig, cam)
        m = res.metrics
        acc = m.get("segmentation.voxel_accuracy", np.nan)
        mpjpe = m.get("pose.mpjpe_mm", np.nan)
        for col, img in enumerate(imgs):
            ax = fig.add_subplot(len(shown), 4, row * 4 + col + 1)
            ax.imshow(img[ys, xs])
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(titles[col], fontsize=9)
            if col == 0:
                ax.set_ylabel(f"{phase}\nframe {res.frame.index}", fontsize=9)
            if col == 1:
                ax.set_xlabel(f"voxel accuracy {acc:.4f}", fontsize=8)
            if col == 2:
                ax.set_xlabel(f"MPJPE {mpjpe:.0f} mm", fontsize=8)
        ax3 = fig.add_subplot(len(shown), 4, row * 4 + 4, projection="3d")
        scatter3d(ax3, res)
        if row == 0:
            ax3.set_title(titles[3], fontsize=9)
        rows_out.append({"sequence": sequence, "phase": phase, "frame": res.frame.index,
                         "touching": bool(res.frame.gt.touching), "camera": cam,
                         "voxel_accuracy": acc, "mpjpe_mm": mpjpe})
    fig.suptitle(f"{sequence}: camera {rig.names[cam]}; whole pipeline "
                 f"(given silhouettes, {cfg.reconstruction.name} "
                 f"{cfg.reconstruction.resolution}^3, {cfg.blobs.name}, "
                 f"{cfg.segmentation.name}, {pose_name})", fontsize=10)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"fig_{sequence}.png"
    fig.savefig(path)
    _shrink_png(path)
    plt.close(fig)
    print(f"wrote {path}")
    for r in rows_out:
        print(f"  {r['phase']:14s} frame {r['frame']:3d} touching={r['touching']!s:5s} "
              f"voxel_accuracy={r['voxel_accuracy']:.4f} mpjpe_mm={r['mpjpe_mm']:.1f}")
    return rows_out



def _shrink_png(path: Path) -> None:
    """Re-save with a 192-colour palette: a third of the size, no visible change."""
    from PIL import Image

    Image.open(path).convert("RGB").quantize(colors=192).save(path, optimize=True)

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", action="append", choices=SEQUENCES + [
        "synthetic_cmu_handshake", "synthetic_three"], help="default: the paper's three")
    ap.add_argument("--camera", type=int, default=None,
                    help="view index (default: the most side-on view at contact)")
    ap.add_argument("--stride", type=int, default=1,
                    help="process every n-th frame up to the last shown one (default 1)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    for seq in a.sequence or SEQUENCES:
        figure(seq, a.camera, max(1, a.stride), a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
