"""First-frame pose of a person: stature, trunk centroid and an upright start pose.

Also used every frame for the prediction: the trunk centroid's horizontal motion moves the
previous estimate's root.
"""

from __future__ import annotations

import numpy as np

from framework.skeleton import SkeletonShape
from plugins.pose.cues import PersonCues

CHEST_BAND = (0.6, 0.78)  # the chest slice of ``torso_axis``, shares of the person's height
CHEST_RADIUS = 0.3  # horizontal reach of the trunk around the slice's median, metres
TORSO_ELONGATION = 1.25  # least ratio of the chest slice's principal spreads (std)
TRUNK_YAW_MIN = np.radians(10.0)  # a trunk yaw nearer the start's than this adds nothing


def estimate_height(cues: PersonCues, default: float = 1.70) -> float:
    """Stature from the top of the person's voxels (clipped to 1.2-2.1 m)."""
    if not np.isfinite(cues.top):
        return default
    return float(np.clip(cues.top, 1.2, 2.1))


def torso_centroid(cues: PersonCues, height: float) -> np.ndarray:
    """[2] horizontal centroid of the person's voxels between 45 % and 80 % of the height
    (the trunk: little affected by the arms and legs), metres."""
    c = cues.centers
    torso = c[(c[:, 2] > 0.45 * height) & (c[:, 2] < 0.8 * height)]
    return (torso if len(torso) else c)[:, :2].mean(axis=0)


def initial_params(sk: SkeletonShape, cues: PersonCues, use_face: bool = True
                   ) -> np.ndarray:
    """Upright rest pose [33] at the person's torso centroid, feet on the floor, facing the
    direction given by the face blob relative to the head voxels (``use_face``; pointless
    when the blob marks the head centre) and the left-right offsets of the hand and foot
    blobs."""
    h = sk.height
    c = cues.centers
    xy = torso_centroid(cues, h)
    fwd = np.zeros(2)
    head = c[c[:, 2] > 0.87 * h]
    if use_face and "face" in cues.blobs and len(head):
        d = cues.blobs["face"][:2] - head[:, :2].mean(axis=0)
        if np.linalg.norm(d) > 1e-6:
            fwd += 2.0 * d / np.linalg.norm(d)
    for r, l in (("right_hand", "left_hand"), ("right_foot", "left_foot")):
        if r in cues.blobs and l in cues.blobs:
            left = cues.blobs[l][:2] - cues.blobs[r][:2]
            if np.linalg.norm(left) > 1e-6:
                left = left / np.linalg.norm(left)
                fwd += np.array([left[1], -left[0]])
    yaw = float(np.arctan2(fwd[1], fwd[0])) if np.linalg.norm(fwd) > 1e-6 else 0.0
    return sk.rest_params((float(xy[0]), float(xy[1])), yaw)


def torso_axis(points: np.ndarray) -> np.ndarray | None:
    """[2] unit horizontal front-back axis (sign undetermined) of one person's voxel
    centres [M,3] (m): the minor principal axis of the chest slice (``CHEST_BAND`` of his
    height), within ``CHEST_RADIUS`` of its median; None when the slice is not elongated
    by ``TORSO_ELONGATION`` (a fat hull, a round cross-section) or has too few points."""
    if len(points) < 3:
        return None
    z0, z1 = float(points[:, 2].min()), float(points[:, 2].max())
    lo, hi = (z0 + f * (z1 - z0) for f in CHEST_BAND)
    xy = points[(points[:, 2] >= lo) & (points[:, 2] <= hi), :2]
    if len(xy) < 3:
        return None
    # arms reaching forward or out stick out of the trunk: keep the trunk
    xy = xy[np.linalg.norm(xy - np.median(xy, axis=0), axis=1) < CHEST_RADIUS]
    if len(xy) < 3:
        return None
    val, vec = np.linalg.eigh(np.cov(xy.T))
    if val[0] <= 0 or val[1] < TORSO_ELONGATION ** 2 * val[0]:
        return None
    return vec[:, 0]


def trunk_yaw(cues: PersonCues, yaw: float) -> float | None:
    """Yaw (rad) of the person's trunk axis (``torso_axis`` of his voxels) on the side of
    ``yaw``, the start's facing from the face and limb blobs; None when the trunk shows
    no axis or it lies within ``TRUNK_YAW_MIN`` of ``yaw``.

    The face offset is a few centimetres, so a face blob a few centimetres off turns the
    start by tens of degrees, and in a stride the feet's perpendicular is 90 degrees off."""
    axis = torso_axis(cues.centers)
    if axis is None:
        return None
    f = np.array([np.cos(yaw), np.sin(yaw)])
    if abs(float(axis @ f)) < 1e-6:
        return None
    axis = axis * np.sign(axis @ f)
    if np.arccos(np.clip(axis @ f, -1.0, 1.0)) < TRUNK_YAW_MIN:
        return None
    return float(np.arctan2(axis[1], axis[0]))
