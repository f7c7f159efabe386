"""Analytic inverse kinematics of one limb (:func:`limb_ik`): the hand or foot on a target.

The particle filter draws limb proposals with it (the hand or foot on its observed blob).
The rotation helpers are plain numpy on purpose: scipy's ``Rotation`` goes through
quaternions and rounds differently, which would change the proposals and so the poses.
"""

from __future__ import annotations

import math

import numpy as np

from framework.data import PARTS
from framework.skeleton import JOINT_DOFS, JOINT_PARENTS
from plugins.pose.body_model import LIMB_PART
from plugins.pose.kinematics import Skeleton, axis_rotation, frame_points

# per limb: (root joint, middle joint, end joint); the limb's part point hangs below the end
LIMB_JOINTS = {
    "right_arm": ("right_shoulder", "right_elbow", "right_wrist"),
    "left_arm": ("left_shoulder", "left_elbow", "left_wrist"),
    "right_leg": ("right_hip", "right_knee", "right_ankle"),
    "left_leg": ("left_hip", "left_knee", "left_ankle"),
}


_LIMB_INDEX = {limb: tuple(Skeleton.joint_index(j) for j in js) for limb, js in LIMB_JOINTS.items()}
_PART_INDEX = {limb: PARTS.index(LIMB_PART[limb]) for limb in LIMB_JOINTS}
_EYE3 = np.eye(3)


def limb_ik(sk: Skeleton, base: np.ndarray, limb: str, target: np.ndarray,
            swivel: np.ndarray, frames: tuple[np.ndarray, np.ndarray] | None = None
            ) -> np.ndarray:
    """Poses [K,33] that put the limb's part point (hand or shoe blob point) on ``target``.

    Everything but the limb's root (shoulder / hip, 3 DOFs) and middle (elbow / knee)
    joint is kept from ``base`` [33], including the wrist / ankle flexion. The middle
    joint's flexion follows from the root-target distance (law of cosines; a target out of
    reach straightens or folds the limb); the remaining freedom, the rotation of the limb
    plane about the root-target line (the elbow or knee swivel), is ``swivel`` [K] rad
    (0 = the plane of the minimal rotation from the current limb). Angles are clamped to
    the joint limits, so an unreachable target gives the nearest reachable pose.
    ``frames``: ``sk.forward_frames(base)`` if already at hand (one per level).
    """
    root, mid, _ = _LIMB_INDEX[limb]
    rot, pos = frames if frames is not None else sk.forward_frames(base)
    # the limb's blob point alone (``sk.blob_points``' arithmetic for one point)
    k_part = _PART_INDEX[limb]
    f = sk.blob_frames[k_part]
    part = frame_points(rot[f], pos[f], sk.blob_local[k_part])
    # the link vectors: root -> mid in the root's (rotated) frame, mid -> part point in
    # the mid joint's (rotated) frame; both fixed while the end joint's DOFs are
    a = sk.offsets[mid]
    q = rot[mid].T @ (part - pos[mid])
    (m_idx, m_axis, m_sign), = JOINT_DOFS[mid]
    # |a + R_axis(theta) q| = d: a . (R q) is linear in (cos theta, sin theta)
    t_loc = rot[JOINT_PARENTS[root]].T @ (np.asarray(target, dtype=float) - pos[root])
    d = _norm(t_loc)
    i, j = (m_axis + 1) % 3, (m_axis + 2) % 3
    # R q: q_i' = c q_i - s q_j ; q_j' = s q_i + c q_j (rotation about m_axis)
    # a . R q = cos * (a_i q_i + a_j q_j) + sin * (a_j q_i - a_i q_j) + a_ax q_ax
    cc = a[i] * q[i] + a[j] * q[j]
    ss = a[j] * q[i] - a[i] * q[j]
    k = 0.5 * (d * d - a @ a - q @ q) - a[m_axis] * q[m_axis]
    rho = float(np.hypot(cc, ss))
    psi = float(np.arctan2(ss, cc))
    ac = float(np.arccos(_clip(k / rho, -1.0, 1.0))) if rho > 1e-9 else 0.0
    lo, hi = sk.lower[m_idx], sk.upper[m_idx]
    # two flexions reach the distance; keep the one inside the joint's range
    cands = [(psi + ac) / m_sign, (psi - ac) / m_sign]
    cands = [((c + np.pi) % (2 * np.pi)) - np.pi for c in cands]
    # np.clip of a float, in Python (the same value up to the sign of a zero, which abs drops)
    flex = min(cands, key=lambda c: abs(min(max(c, lo), hi) - c))
    flex = _clip(flex, lo, hi)
    w = a + axis_rotation(m_axis, m_sign * flex) @ q  # root -> part point
    # the minimal rotation taking w onto the target direction, then the swivel about it
    u, v = w / _norm(w), t_loc / max(d, 1e-9)
    axis = _cross(u, v)
    sn, cs = _norm(axis), float(u @ v)
    if sn < 1e-9:
        R0 = np.eye(3) if cs > 0 else _rodrigues(_perpendicular(u), np.pi)
    else:
        R0 = _rodrigues(axis / sn, float(np.arctan2(sn, cs)))
    swivel = np.asarray(swivel, dtype=float).ravel()
    S = _rodrigues_batch(v, swivel)  # [K,3,3]
    M = S @ R0  # [K,3,3] the root joint's local rotation
    out = np.repeat(np.asarray(base, dtype=float)[None], len(swivel), axis=0)
    out[:, _root_dofs(root)] = _euler(M, JOINT_DOFS[root])
    out[:, m_idx] = flex
    np.clip(out, sk.lower, sk.upper, out=out)
    return out


def _norm(x: np.ndarray) -> float:
    """``np.linalg.norm`` of a 1-D float vector: its ``sqrt(x.dot(x))`` (the same BLAS dot
    and a correctly rounded square root) without the wrapper's checks."""
    return math.sqrt(x.dot(x))


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one float by numbers ``lo``, ``hi`` (not NaN), numpy's rule: NaN
    passes, else ``x >= lo ? x : lo``, then ``x <= hi ? x : hi`` (so the sign of a zero is
    numpy's too; tests/test_pose.py checks every sign of zero and infinity)."""
    if x == x:
        x = x if x >= lo else lo
        x = x if x <= hi else hi
    return float(x)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors (its products and differences, in Python floats:
    the same bits without its ~20 us of array handling)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _perpendicular(u: np.ndarray) -> np.ndarray:
    """A unit vector [3] perpendicular to the unit vector ``u`` [3]."""
    p = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    return p / np.linalg.norm(p)


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    """[3,3] rotation by ``angle`` (radians) about the unit ``axis`` [3]."""
    return _rodrigues_batch(axis, np.array([angle]))[0]


def _rodrigues_batch(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """[K,3,3] rotations by ``angle`` [K] about the unit ``axis`` [3]."""
    x, y, z = axis.tolist()
    Kx = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return _EYE3 + s * Kx + (1.0 - c) * (Kx @ Kx)


def _root_dofs(joint: int) -> list[int]:
    """DOF indices of a joint, in its rotation order."""
    return [idx for idx, _, _ in JOINT_DOFS[joint]]


def _euler(M: np.ndarray, dofs: tuple[tuple[int, int, int], ...]) -> np.ndarray:
    """DOF values [K,3] of a joint whose local rotation is R_a(s0 q0) R_b(s1 q1) R_c(s2 q2)
    for rotations M [K,3,3] (the principal solution, middle angle within +-90 deg)."""
    (_, a, s0), (_, b, s1), (_, c, s2) = dofs
    if len({a, b, c}) != 3:  # pragma: no cover - every limb root has three distinct axes
        raise ValueError("limb_ik needs a limb root with three distinct rotation axes")
    # R_a R_b R_c with (a, b, c) a permutation: e = +1 for a cyclic order, -1 otherwise
    e = 1.0 if (b - a) % 3 == 1 else -1.0
    out = np.empty((M.shape[0], 3))
    th1 = np.arcsin(np.clip(e * M[:, a, c], -1.0, 1.0))
    np.divide(np.arctan2(-e * M[:, b, c], M[:, c, c]), s0, out=out[:, 0])
    np.divide(th1, s1, out=out[:, 1])
    np.divide(np.arctan2(-e * M[:, a, b], M[:, a, a]), s2, out=out[:, 2])
    return out

