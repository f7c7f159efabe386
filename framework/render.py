"""``mvmocap render RUN_DIR``: draw a finished run's voxels, labels and skeletons.

Reads ``RUN_DIR/config.yaml`` (rebuilds the dataset from it, so the input images are
re-rendered / re-read, not stored in the run) and ``RUN_DIR/frames/*.npz`` (written by the
runner when ``output.artefacts`` is true, see ``framework.pipeline.save_frame_artefacts``).
Writes under ``RUN_DIR/render/`` (or ``--out``):

    <camera>/<index:06d>.png   overlay per frame and camera: every occupied voxel projected
                               as a small semi-transparent splat coloured by its person
                               label (grey = unassigned, a mix of two colours = a voxel
                               shared by two people), and each estimated skeleton's 15
                               evaluation joints as coloured bones and points
    <camera>.mp4               the overlays as a video (``--video``, OpenCV mp4v)
    ply/voxels_<index>.ply     labelled voxel centres as a coloured point cloud (``--ply``)
    ply/skeleton_<index>.ply   skeleton bones as an Open3D LineSet (``--ply``)

Examples::

    mvmocap render outputs/2026-12-12/10-00-00                  # camera 0, PNGs
    mvmocap render outputs/2026-12-12/10-00-00 --camera all --video --ply --gt
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from framework.errors import ConfigError, DataError
from framework.geometry import Camera
from framework.skeleton import EVAL_JOINTS

PERSON_RGB = np.array([
    [150, 150, 150],  # 0: unassigned
    [230, 60, 50],    # 1: A, red
    [40, 120, 235],   # 2: B, blue
    [50, 190, 80],    # 3: C, green
    [240, 170, 20],   # 4: orange
    [170, 70, 200],   # 5: purple
], dtype=np.uint8)
"""RGB colour per person id (row 0 = unassigned); ids beyond the table wrap around."""

BONE_NAMES: tuple[tuple[str, str], ...] = (
    ("head", "neck"),
    ("neck", "right_shoulder"), ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("neck", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("neck", "pelvis"),
    ("pelvis", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
    ("pelvis", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
)
BONES = np.array([[EVAL_JOINTS.index(a), EVAL_JOINTS.index(b)] for a, b in BONE_NAMES])
"""[14,2] bones as index pairs into the 15 ``EVAL_JOINTS``."""


def person_rgb(ids: np.ndarray | Sequence[int]) -> np.ndarray:
    """Colour [K,3] uint8 of each person id (0 = grey)."""
    ids = np.asarray(ids, dtype=np.int64)
    wrapped = np.where(ids > 0, (ids - 1) % (len(PERSON_RGB) - 1) + 1, 0)
    return PERSON_RGB[wrapped]


def voxel_colors(labels: np.ndarray, secondary: np.ndarray | None = None) -> np.ndarray:
    """Colour [M,3] float 0..1 per voxel from its label [M] (and secondary label [M]).

    A voxel with a secondary person gets the mean of both people's colours.
    """
    col = person_rgb(labels).astype(np.float64)
    if secondary is not None and len(secondary) == len(labels):
        shared = np.asarray(secondary) > 0
        col[shared] = 0.5 * (col[shared] + person_rgb(np.asarray(secondary)[shared]))
    return col / 255.0


def splat_voxels(image: np.ndarray, camera: Camera, centers: np.ndarray, colors: np.ndarray,
                 voxel_size: float, alpha: float = 0.55) -> np.ndarray:
    """Blend voxels into an image as square splats, nearest voxel in front.

    Args:
        image: [H,W,3] uint8 RGB (not modified).
        camera: the view's camera.
        centers: [M,3] voxel centres, metres.
        colors: [M,3] float 0..1 RGB per voxel.
        voxel_size: voxel edge, metres (sets the splat size from the median depth).
        alpha: opacity of the splats.

    Returns:
        [H,W,3] uint8 RGB.
    """
    out = image.copy()
    if len(centers) == 0:
        return out
    h, w = image.shape[:2]
    uv = camera.project(centers)
    depth = camera.to_camera(centers)[:, 2]
    ok = np.isfinite(uv).all(axis=1) & (depth > 0)
    if not ok.any():
        return out
    uv, depth, colors = uv[ok], depth[ok], np.asarray(colors)[ok]
    # one splat size for the view: half a voxel's projected edge at the median depth
    r = int(np.clip(round(0.5 * voxel_size * camera.K[0, 0] / np.median(depth)), 1, 8))
    offs = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)
    px = np.rint(uv).astype(np.int64)[:, None, :] + offs[None]            # [M,S,2]
    vox = np.broadcast_to(np.arange(len(uv))[:, None], px.shape[:2]).ravel()
    px = px.reshape(-1, 2)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    px, vox = px[inside], vox[inside]
    if len(px) == 0:
        return out
    key = px[:, 1] * w + px[:, 0]
    # z-buffer: per pixel keep the nearest voxel (sort by pixel, then depth; first wins)
    order = np.lexsort((depth[vox], key))
    key, vox = key[order], vox[order]
    first = np.ones(len(key), dtype=bool)
    first[1:] = key[1:] != key[:-1]
    key, vox = key[first], vox[first]
    flat = out.reshape(-1, 3).astype(np.float64)
    flat[key] = (1 - alpha) * flat[key] + alpha * 255.0 * colors[vox]
    return np.clip(flat, 0, 255).astype(np.uint8).reshape(out.shape)


def draw_skeleton(image: np.ndarray, camera: Camera, joints: np.ndarray,
                  rgb: Sequence[int], thickness: int = 2, outline: bool = True) -> np.ndarray:
    """Draw one skeleton's bones and joints on an RGB image in place and return it.

    Args:
        image: [H,W,3] uint8 RGB (drawn in place).
        camera: the view's camera.
        joints: [15,3] ``EVAL_JOINTS`` positions, metres.
        rgb: line colour.
        thickness: line width, pixels.
        outline: draw a dark outline under the bones for contrast.
    """
    uv = camera.project(np.asarray(joints, dtype=np.float64).reshape(-1, 3))
    good = np.isfinite(uv).all(axis=1) & (np.abs(uv) < 1e5).all(axis=1)
    pts = np.where(good[:, None], uv, 0).round().astype(np.int32)
    colour = tuple(int(c) for c in rgb)
    for layer in ((0, 0, 0), colour) if outline else (colour,):
        extra = 2 if layer == (0, 0, 0) and outline else 0
        for a, b in BONES:
            if good[a] and good[b]:
                cv2.line(image, tuple(pts[a]), tuple(pts[b]), layer, thickness + extra,
                         cv2.LINE_AA)
        for j in np.flatnonzero(good):
            cv2.circle(image, tuple(pts[j]), thickness + 1 + extra, layer, -1, cv2.LINE_AA)
    return image


def overlay(image: np.ndarray, camera: Camera, art: dict[str, np.ndarray],
            gt_joints: np.ndarray | None = None, alpha: float = 0.55,
            voxels: bool = True, skeleton: bool = True) -> np.ndarray:
    """One view's overlay of a frame's artefacts (see ``load_frame_artefacts``).

    Args:
        image: [H,W,3] uint8 RGB input image.
        camera: its camera.
        art: the frame's artefact arrays.
        gt_joints: optional [P,15,3] ground-truth joints, drawn thin and white.
        alpha: voxel splat opacity.
        voxels, skeleton: what to draw.
    """
    out = image.copy()
    idx = art.get("voxel_indices")
    if voxels and idx is not None and len(idx):
        centers = art["voxel_origin"] + (idx + 0.5) * float(art["voxel_size"])
        labels = art.get("labels", np.zeros(len(idx), dtype=np.int16))
        if len(labels) != len(idx):
            raise DataError(f"frame {int(art['index'])}: {len(labels)} labels for "
                            f"{len(idx)} voxels; the artefact file is inconsistent")
        out = splat_voxels(out, camera, centers, voxel_colors(labels, art.get("secondary")),
                           float(art["voxel_size"]), alpha)
    if gt_joints is not None:
        for j in np.asarray(gt_joints):
            draw_skeleton(out, camera, j, (255, 255, 255), thickness=1, outline=False)
    if skeleton and "pose_joints" in art and len(art["pose_joints"]):
        persons = art.get("pose_persons", np.arange(1, len(art["pose_joints"]) + 1))
        for pid, j in zip(persons, art["pose_joints"], strict=True):
            draw_skeleton(out, camera, j, person_rgb([pid])[0])
    return out


def write_ply(folder: Path, art: dict[str, np.ndarray]) -> list[Path]:
    """Write a frame's labelled voxels (point cloud) and skeletons (LineSet) as PLY."""
    import open3d as o3d

    folder.mkdir(parents=True, exist_ok=True)
    index = int(art["index"])
    paths = []
    idx = art.get("voxel_indices")
    if idx is not None and len(idx):
        centers = art["voxel_origin"] + (idx + 0.5) * float(art["voxel_size"])
        labels = art.get("labels", np.zeros(len(idx), dtype=np.int16))
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centers))
        pcd.colors = o3d.utility.Vector3dVector(voxel_colors(labels, art.get("secondary")))
        path = folder / f"voxels_{index:06d}.ply"
        o3d.io.write_point_cloud(str(path), pcd)
        paths.append(path)
    joints = art.get("pose_joints")
    if joints is not None and len(joints):
        persons = art.get("pose_persons", np.arange(1, len(joints) + 1))
        pts = np.asarray(joints, dtype=np.float64).reshape(-1, 3)
        n = joints.shape[1]
        lines = np.concatenate([BONES + p * n for p in range(len(joints))])
        cols = np.repeat(person_rgb(persons) / 255.0, len(BONES), axis=0)
        ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(pts),
                                  o3d.utility.Vector2iVector(lines))
        ls.colors = o3d.utility.Vector3dVector(cols)
        path = folder / f"skeleton_{index:06d}.ply"
        o3d.io.write_line_set(str(path), ls)
        paths.append(path)
    return paths


def _camera_folder(rig, c: int) -> str:
    names = rig.names
    return names[c] if len(set(names)) == len(names) else f"cam{c:02d}"


def load_run(run_dir: Path):
    """(config dict, dataset, [(dataset position, artefact path)]) of a finished run."""
    from omegaconf import OmegaConf

    from framework.pipeline import frame_indices
    from framework.registry import _plain, default_registry

    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        raise DataError(f"{cfg_path} not found; pass the directory of a finished "
                        "`mvmocap run` (it holds config.yaml and frames/)")
    cfg = _plain(OmegaConf.load(cfg_path))
    files = sorted((run_dir / "frames").glob("*.npz"))
    if not files:
        raise DataError(f"no {run_dir}/frames/*.npz; rerun with output.artefacts=true")
    dataset = default_registry().build("dataset", cfg["dataset"], seed=int(cfg.get("seed", 0)))
    positions = list(frame_indices(len(dataset), cfg.get("frames")))
    # the runner writes frames in order, so an interrupted run holds a prefix of them
    if len(files) > len(positions):
        raise DataError(f"{run_dir}/frames holds {len(files)} files but the config selects "
                        f"{len(positions)} frames; is it the same run?")
    return cfg, dataset, list(zip(positions, files, strict=False))


def render_run(run_dir: str | Path, cameras: str | int = 0, video: bool = False,
               ply: bool = False, gt: bool = False, out: str | Path | None = None,
               alpha: float = 0.55, fps: float | None = None,
               progress: bool = True) -> Path:
    """Render a finished run (see the module docstring); returns the output folder."""
    from framework.pipeline import load_frame_artefacts

    run_dir = Path(run_dir)
    cfg, dataset, pairs = load_run(run_dir)
    out_dir = Path(out) if out is not None else run_dir / "render"
    rig = dataset.rig
    if cameras == "all":
        views = list(range(len(rig)))
    else:
        try:
            views = [int(cameras)]
        except ValueError:
            raise ConfigError(f"--camera must be a view index or 'all', got {cameras!r}") \
                from None
        if not 0 <= views[0] < len(rig):
            raise ConfigError(f"--camera {views[0]} out of range: the rig has "
                              f"{len(rig)} cameras (0..{len(rig) - 1})")
    writers: dict[int, cv2.VideoWriter] = {}
    if fps is None:
        fps = float(cfg["dataset"].get("fps") or 10.0)
    try:
        for pos, path in tqdm(pairs, desc="render", unit="frame", disable=not progress):
            art = load_frame_artefacts(path)
            frame = dataset[pos]
            if frame.index != int(art["index"]):
                raise DataError(f"{path.name}: dataset position {pos} is frame "
                                f"{frame.index}, the file is frame {int(art['index'])}")
            gt_joints = frame.gt.joints if gt and frame.gt is not None else None
            for c in views:
                img = overlay(frame.images[c], rig[c], art, gt_joints, alpha)
                cv2.putText(img, f"{_camera_folder(rig, c)}  frame {frame.index}", (8, 20),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
                folder = out_dir / _camera_folder(rig, c)
                folder.mkdir(parents=True, exist_ok=True)
                bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
                cv2.imwrite(str(folder / f"{frame.index:06d}.png"), bgr)
                if video:
                    if c not in writers:
                        h, w = bgr.shape[:2]
                        writers[c] = cv2.VideoWriter(
                            str(out_dir / f"{_camera_folder(rig, c)}.mp4"),
                            cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
                    writers[c].write(bgr)
            if ply:
                write_ply(out_dir / "ply", art)
    finally:
        for wr in writers.values():
            wr.release()
    return out_dir


def main(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="mvmocap render", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="directory of a finished `mvmocap run`")
    ap.add_argument("--camera", default="0", help="view index or 'all' (default 0)")
    ap.add_argument("--video", action="store_true", help="also write one MP4 per camera")
    ap.add_argument("--ply", action="store_true",
                    help="also write labelled voxels and skeletons as PLY per frame")
    ap.add_argument("--gt", action="store_true",
                    help="draw the ground-truth skeletons (thin, white) when known")
    ap.add_argument("--alpha", type=float, default=0.55, help="voxel splat opacity")
    ap.add_argument("--fps", type=float, default=None, help="video frame rate "
                    "(default: the dataset's fps, else 10)")
    ap.add_argument("--out", type=Path, default=None, help="default: RUN_DIR/render")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(list(argv))
    if not a.run_dir.is_dir():
        raise DataError(f"run directory {a.run_dir} does not exist")
    out = render_run(a.run_dir, a.camera, a.video, a.ply, a.gt, a.out, a.alpha, a.fps,
                     progress=not a.no_progress)
    print(f"wrote {out}")
    return 0
