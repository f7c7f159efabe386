"""Drawing of a frame's results: voxel splats and skeletons on images, and as Open3D geometry.

Person ids index ``PERSON_RGB`` (0 = unassigned, grey); a voxel shared by two people
(a secondary label) is drawn in the mean of their colours. Skeletons are the 15
``EVAL_JOINTS`` joined by ``BONES``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from framework.errors import DataError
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


PART_RGB: dict[str, tuple[int, int, int]] = {
    "face": (255, 255, 255), "right_hand": (255, 220, 0), "left_hand": (255, 120, 0),
    "right_foot": (0, 230, 230), "left_foot": (0, 120, 255),
}
"""Marker colour of each blob part (``framework.data.PARTS``); other parts are magenta."""


def draw_blobs(image: np.ndarray, camera: Camera, positions: np.ndarray,
               parts: Sequence[str], radius: int = 6) -> np.ndarray:
    """Draw 3D blobs positions [B,3] (metres) as rings coloured by part, in place."""
    if len(positions) == 0:
        return image
    uv = camera.project(np.asarray(positions, dtype=np.float64).reshape(-1, 3))
    for (u, v), part in zip(uv, parts, strict=True):
        if not (np.isfinite(u) and np.isfinite(v)) or abs(u) > 1e5 or abs(v) > 1e5:
            continue
        c = (int(round(u)), int(round(v)))
        cv2.circle(image, c, radius + 2, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.circle(image, c, radius, PART_RGB.get(str(part), (255, 0, 255)), 2, cv2.LINE_AA)
    return image


def artefact_centers(art: dict[str, np.ndarray]) -> np.ndarray:
    """[M,3] voxel centres, metres, of a frame's artefacts (see ``load_frame_artefacts``)."""
    return art["voxel_origin"] + (art["voxel_indices"] + 0.5) * float(art["voxel_size"])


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
        centers = artefact_centers(art)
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


def voxel_cloud(centers: np.ndarray, labels: np.ndarray, secondary: np.ndarray | None = None):
    """Open3D ``PointCloud`` of voxel centres [M,3] (metres) coloured by label [M] (and
    secondary label [M]), as ``voxel_colors``."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centers))
    pcd.colors = o3d.utility.Vector3dVector(voxel_colors(labels, secondary))
    return pcd


def skeleton_lines(joints: np.ndarray, persons: np.ndarray | Sequence[int]):
    """Open3D ``LineSet`` of skeletons: joints [P,15,3] ``EVAL_JOINTS`` (metres), ``BONES``
    as lines, each person's bones in its colour (persons [P] ids)."""
    import open3d as o3d

    pts = np.asarray(joints, dtype=np.float64).reshape(-1, 3)
    n = joints.shape[1]
    lines = np.concatenate([BONES + p * n for p in range(len(joints))])
    cols = np.repeat(person_rgb(persons) / 255.0, len(BONES), axis=0)
    ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(pts),
                              o3d.utility.Vector2iVector(lines))
    ls.colors = o3d.utility.Vector3dVector(cols)
    return ls
