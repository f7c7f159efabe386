"""First-frame pose of a person: stature, trunk centroid and an upright start pose.

Also used every frame for the prediction: the trunk centroid's horizontal motion moves the
previous estimate's root.
"""

from __future__ import annotations

import numpy as np

from framework.skeleton import SkeletonShape
from plugins.pose.cues import PersonCues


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
