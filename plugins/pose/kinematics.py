"""Forward kinematics and self-collision tests of the 33-DOF skeleton (:class:`Skeleton`).

:class:`Skeleton` is :class:`framework.skeleton.SkeletonShape` (the proportions, limits and
capsule tables of the contract) plus what a pose does with them: joint frames, joint
positions, capsules, blob points and self-collisions. Conventions (axes, DOF order,
intrinsic rotation order) are the ones documented in :mod:`framework.skeleton`.

Speed: :meth:`Skeleton.forward` is vectorised over poses (Python loops only over the 22
joints); 500 poses take about 1 ms on one desktop core, about a quarter of it in
``np.sin``/``np.cos`` (``python -m plugins.pose.kinematics`` prints a timing).
"""

from __future__ import annotations

import numpy as np

from framework.skeleton import (
    CAPSULE_NAMES,
    COLLISION_PAIRS,
    EVAL_INDEX,
    JOINT_DOFS,
    JOINT_NAMES,
    JOINT_PARENTS,
    N_DOF,
    SkeletonShape,
)

__all__ = [
    "Skeleton",
    "axis_rotation",
    "capsule_distance",
    "frame_points",
    "point_segment_distance",
    "rotate_joint",
]

_CI = {n: i for i, n in enumerate(CAPSULE_NAMES)}


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] about coordinate axis 0/1/2 by ``angle`` [...] radians.

    Entries are ``cos`` / ``sin`` of the angle as numpy rounds them; scipy's ``Rotation``
    (through quaternions) agrees only to rounding, which would change the IK proposals.
    """
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def frame_points(rot: np.ndarray, pos: np.ndarray, local: np.ndarray) -> np.ndarray:
    """World points ``pos + rot @ local`` of local offsets attached to joint frames.

    ``rot`` [..., 3, 3], ``pos`` [..., 3], ``local`` [..., 3] (broadcast), metres. Written
    out per column instead of an einsum (whose tiny inner loops are 3-4 times slower);
    ``Skeleton`` and ``plugins.pose.body_model.BodyModel`` share it, so both give the same
    bits.
    """
    return pos + (rot[..., 0] * local[..., 0, None] + rot[..., 1] * local[..., 1, None]
                  + rot[..., 2] * local[..., 2, None])


def rotate_joint(rot: np.ndarray, dofs: tuple[tuple[int, int, int], ...], cos: np.ndarray,
                 sin: np.ndarray, tmp: np.ndarray, tmp2: np.ndarray) -> None:
    """Apply a joint's elementary rotations in place: ``R <- R @ R_axis(t)`` per DOF.

    ``rot`` [3,3,P] (batch axis last), ``dofs`` the joint's ``JOINT_DOFS`` entry, ``cos``
    and ``sin`` [30,P] of the rotation DOFs (``sin`` already times the DOF sign), ``tmp``
    and ``tmp2`` [3,P] scratch. Only columns a, b of R change, without temporaries; the
    forward kinematics of ``Skeleton`` and of ``plugins.pose.body_model.BodyModel`` share it,
    so both give the same bits.
    """
    for idx, axis, _ in dofs:
        c, s = cos[idx - 3], sin[idx - 3]
        col_a, col_b = rot[:, (axis + 1) % 3], rot[:, (axis + 2) % 3]
        np.multiply(col_a, s, out=tmp)
        col_a *= c
        np.multiply(col_b, s, out=tmp2)
        col_a += tmp2
        col_b *= c
        col_b -= tmp


def capsule_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray,
                     b1: np.ndarray) -> np.ndarray:
    """Closest distance between segments [a0, a1] and [b0, b1] (arrays [..., 3], broadcast).

    Vectorised closest-point computation (clamped line parameters, degenerate segments
    handled). Returns [...] in the input units. Two capsules intersect iff this distance
    is below the sum of their radii.
    """
    a0, a1, b0, b1 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (a0, a1, b0, b1)))
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    f = np.einsum("...i,...i", d2, r)
    c = np.einsum("...i,...i", d1, r)
    b = np.einsum("...i,...i", d1, d2)
    eps = 1e-12
    denom = a * e - b * b
    # s on segment a from the infinite-line solution (0 when parallel or a is a point)
    s = np.where(denom > eps * np.maximum(a * e, eps), (b * f - c * e) / np.where(
        denom > 0, denom, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    t = np.where(e > eps, (b * s + f) / np.where(e > eps, e, 1.0), 0.0)
    # t outside [0, 1]: clamp it and recompute s for the clamped t
    safe_a = np.where(a > eps, a, 1.0)
    s = np.where(t < 0.0, np.clip(-c / safe_a, 0.0, 1.0), s)
    s = np.where(t > 1.0, np.clip((b - c) / safe_a, 0.0, 1.0), s)
    s = np.where(a > eps, s, 0.0)
    t = np.clip(t, 0.0, 1.0)
    diff = (a0 + d1 * s[..., None]) - (b0 + d2 * t[..., None])
    return np.sqrt(np.einsum("...i,...i", diff, diff))


def point_segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance [..., M, B] from points q [M,3] to segments a, b [..., B,3] (metres)."""
    ab = b - a  # [..., B, 3]
    den = np.maximum((ab * ab).sum(-1), 1e-12)  # [..., B]
    aq = q[:, None, :] - a[..., None, :, :]  # [..., M, B, 3]
    t = np.clip((aq * ab[..., None, :, :]).sum(-1) / den[..., None, :], 0.0, 1.0)
    return np.linalg.norm(aq - t[..., None] * ab[..., None, :, :], axis=-1)


class Skeleton(SkeletonShape):
    """One person's posable body model: :class:`~framework.skeleton.SkeletonShape` plus
    forward kinematics, capsules and blob points of poses, and self-collision tests.

    Constructed like the shape: ``Skeleton(height=1.70, girth=1.0, segment_scale={})``.
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        self._offset_axes = [np.flatnonzero(o) for o in self.offsets]
        # Sign of each rotation DOF about its joint axis (mirrored left/right limbs).
        self._dof_sign = np.zeros(N_DOF - 3)
        for dofs in JOINT_DOFS:
            for idx, _, sign in dofs:
                self._dof_sign[idx - 3] = sign
        self._col_a = np.array([_CI[a] for a, _, _ in COLLISION_PAIRS])
        self._col_skip = np.array([f for _, f, _ in COLLISION_PAIRS])
        self._col_b = np.array([_CI[b] for _, _, b in COLLISION_PAIRS])

    def _fk(self, params: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """Core FK on params [P, 33]: rotations (list of J arrays [3, 3, P]) and pos [J, 3, P].

        The batch axis is last so that every update is a contiguous vector operation, and
        each elementary rotation about a coordinate axis is applied as a rotation of two
        columns of the parent matrix (``R @ R_axis(t)``) instead of a 3x3 matmul.
        """
        n = params.shape[0]
        ang = params[:, 3:].T  # [30, P]
        cos = np.cos(ang)
        sin = np.sin(ang) * self._dof_sign[:, None]
        pos = np.empty((len(JOINT_NAMES), 3, n))
        rots: list[np.ndarray] = []
        tmp, tmp2 = np.empty((3, n)), np.empty((3, n))
        for j, (par, dofs) in enumerate(zip(JOINT_PARENTS, JOINT_DOFS, strict=True)):
            if par < 0:
                rot = np.zeros((3, 3, n))
                rot[0, 0] = rot[1, 1] = rot[2, 2] = 1.0
                pos[j] = params[:, :3].T
            else:
                parent_rot = rots[par]
                pj = pos[j]
                pj[...] = pos[par]
                for k in self._offset_axes[j]:  # p_j = p_parent + R_parent @ offset_j
                    np.multiply(parent_rot[:, k], self.offsets[j, k], out=tmp)
                    pj += tmp
                rot = parent_rot.copy() if dofs else parent_rot  # shared, never mutated
            rotate_joint(rot, dofs, cos, sin, tmp, tmp2)
            rots.append(rot)
        return rots, pos

    def forward_frames(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations [P, J, 3, 3] and positions [P, J, 3] of every joint frame.

        ``params`` is [P, 33] or [33] (then the leading P axis is dropped). The rotation of
        joint j maps its local frame (x forward, y left, z up at rest) to the world.
        """
        params = np.asarray(params, dtype=float)
        rots, pos = self._fk(np.atleast_2d(params))
        rot = np.ascontiguousarray(np.stack(rots).transpose(3, 0, 1, 2))
        pos_out = np.ascontiguousarray(pos.transpose(2, 0, 1))
        if params.ndim == 1:
            return rot[0], pos_out[0]
        return rot, pos_out

    def forward(self, params: np.ndarray) -> np.ndarray:
        """Joint positions [P, J, 3] (or [J, 3] for params [33]), metres, JOINT_NAMES order."""
        params = np.asarray(params, dtype=float)
        pos = self._fk(np.atleast_2d(params))[1].transpose(2, 0, 1)
        return np.ascontiguousarray(pos[0] if params.ndim == 1 else pos)

    def eval_joints(self, params: np.ndarray) -> np.ndarray:
        """Evaluation joints [P, 15, 3] (or [15, 3]) in ``EVAL_JOINTS`` order, metres."""
        return self.forward(params)[..., EVAL_INDEX, :]

    def _points(self, rot: np.ndarray, pos: np.ndarray, frames: np.ndarray,
                local: np.ndarray) -> np.ndarray:
        """World points [P, K, 3] of local offsets [K, 3] attached to joint frames [K]."""
        return frame_points(rot[:, frames], pos[:, frames], local)

    def blob_points(self, params: np.ndarray,
                    frames: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Colour-blob centres [P, 5, 3] (or [5, 3]) in ``PARTS`` order, metres.

        Face: in front of the head centre (face surface); hands: palm centre beyond the
        wrist; feet: centre of the shoe (foot capsule midpoint). ``frames``: the
        ``forward_frames(params)`` of [P, 33] params if already at hand.
        """
        params = np.asarray(params, dtype=float)
        rot, pos = frames if frames is not None else self.forward_frames(np.atleast_2d(params))
        if rot.ndim == 3:  # forward_frames of a single [33] pose
            rot, pos = rot[None], pos[None]
        out = self._points(rot, pos, self.blob_frames, self.blob_local)
        return out[0] if params.ndim == 1 else out

    def capsules(self, params: np.ndarray,
                 frames: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """The body as capsules: ends a [P, B, 3], b [P, B, 3], radii [B] (metres), names [B].

        Torso (pelvis to upper chest), pelvis and shoulder girdles, neck, head, upper arms,
        forearms, hands, thighs, shins, feet (``CAPSULE_NAMES`` order). For params [33]
        the P axis is dropped. ``frames``: the ``forward_frames`` of [P, 33] params if
        already at hand.
        """
        params = np.asarray(params, dtype=float)
        rot, pos = frames if frames is not None else self.forward_frames(np.atleast_2d(params))
        a = self._points(rot, pos, self.capsule_frames_a, self.capsule_local_a)
        b = self._points(rot, pos, self.capsule_frames_b, self.capsule_local_b)
        if params.ndim == 1:
            a, b = a[0], b[0]
        return a, b, self.radii.copy(), list(CAPSULE_NAMES)

    def self_collisions(self, params: np.ndarray, tolerance: float = 0.02) -> np.ndarray:
        """True where the body intersects itself: bool [P] (or a bool for params [33]).

        Tests the forearms, hands, shins, feet and the distal part of the upper arms and
        thighs against the torso capsule, and the left leg against the right leg.
        ``tolerance`` (metres, scaled by height/1.70) is the penetration allowed for soft
        tissue and for the round capsule torso: capsules collide when their distance
        < r_a + r_b - tolerance. (With 2 cm, none of the CMU handshake frames fitted by
        ``plugins.dataset.cmu_motion`` collides; with 1 cm a forearm resting against the
        belly would.)
        """
        params = np.asarray(params, dtype=float)
        a, b, r, _ = self.capsules(np.atleast_2d(params))
        skip = self._col_skip[None, :, None]
        a0 = a[:, self._col_a] + skip * (b[:, self._col_a] - a[:, self._col_a])
        dist = capsule_distance(a0, b[:, self._col_a], a[:, self._col_b], b[:, self._col_b])
        limit = r[self._col_a] + r[self._col_b] - tolerance * self.height / 1.70
        hit = np.any(dist < limit, axis=-1)
        return hit[0] if params.ndim == 1 else hit

    def sample_bone_points(self, params: np.ndarray, n_per_bone: int) -> np.ndarray:
        """Points [P, B * n, 3] on the capsule centre lines (``CAPSULE_NAMES`` order).

        Bone b contributes points at fractions (k + 0.5) / n, k = 0..n-1, of its segment
        (so shared joints are not counted twice). Metres.
        """
        params = np.asarray(params, dtype=float)
        a, b, _, _ = self.capsules(np.atleast_2d(params))
        t = (np.arange(n_per_bone) + 0.5) / n_per_bone
        pts = a[:, :, None] + t[None, None, :, None] * (b - a)[:, :, None]
        pts = pts.reshape(a.shape[0], -1, 3)
        return pts[0] if params.ndim == 1 else pts


if __name__ == "__main__":  # quick timing: python -m plugins.pose.kinematics
    import time

    sk = Skeleton()
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(sk.lower), sk.lower, -1.0)
    hi = np.where(np.isfinite(sk.upper), sk.upper, 1.0)
    batch = rng.uniform(lo, hi, size=(500, N_DOF))
    sk.forward(batch)
    reps = 200
    t0 = time.perf_counter()
    for _ in range(reps):
        sk.forward(batch)
    print(f"forward, 500 poses: {(time.perf_counter() - t0) / reps * 1e3:.3f} ms")
