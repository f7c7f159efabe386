"""Fast body points of one skeleton for batches of poses (:class:`BodyModel`), and the
capsule groups (torso, limbs) that the pose estimators score level by level.

Capsule end points and blob points of a :class:`~plugins.pose.kinematics.Skeleton` are
rigidly attached to joint frames; the frames and local offsets are recovered once from the
public ``capsules``/``blob_points`` API, so that a batch of poses needs one
forward-kinematics pass and a few gathers (the same points as
``Skeleton.sample_bone_points``, cheaper when several levels need different subsets).

Speed (the particle filter's hot path, bound by numpy's per-call overhead on ~100
particles, so fewer calls is what counts): :meth:`BodyModel.frames` is
``Skeleton.forward_frames``' arithmetic restricted to the frames a level needs, reusing the
frames a level does not move from its previous round; :meth:`BodyModel.collisions` tests
the pairs of several limbs in one call. Both give bit-identical results to the
straightforward version (tests/test_pose.py).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from framework.errors import ConfigError
from framework.skeleton import CAPSULE_NAMES, JOINT_DOFS, JOINT_PARENTS
from plugins.pose.kinematics import Skeleton, capsule_distance, frame_points, rotate_joint

_CI = {n: i for i, n in enumerate(CAPSULE_NAMES)}

# The capsules scored at the torso level and at each limb's level; the blob at a limb's end.
TORSO_CAPSULES = ("torso", "pelvis_girdle", "shoulder_girdle", "neck", "head")
LIMB_CAPSULES = {
    "right_arm": ("right_upper_arm", "right_forearm", "right_hand"),
    "left_arm": ("left_upper_arm", "left_forearm", "left_hand"),
    "right_leg": ("right_thigh", "right_shin", "right_foot"),
    "left_leg": ("left_thigh", "left_shin", "left_foot"),
}
LIMB_PART = {"right_arm": "right_hand", "left_arm": "left_hand",
             "right_leg": "right_foot", "left_leg": "left_foot"}
# Collision pairs per limb (capsule, skipped proximal fraction, other capsule); the same
# pairs as Skeleton.self_collisions, split by limb so that each limb of a batch gets its own
# verdict. A leg-leg pair counts against both legs.
_LEG_PAIRS = (("right_thigh", 0.0, "left_thigh"), ("right_shin", 0.0, "left_shin"),
              ("right_thigh", 0.0, "left_shin"), ("right_shin", 0.0, "left_thigh"),
              ("right_foot", 0.0, "left_foot"), ("right_foot", 0.0, "left_shin"),
              ("right_shin", 0.0, "left_foot"))
LIMB_COLLISIONS = {
    f"{s}_arm": ((f"{s}_upper_arm", 0.4, "torso"), (f"{s}_forearm", 0.0, "torso"),
                 (f"{s}_hand", 0.0, "torso"))
    for s in ("right", "left")
} | {
    f"{s}_leg": ((f"{s}_thigh", 0.5, "torso"), (f"{s}_shin", 0.0, "torso"),
                 (f"{s}_foot", 0.0, "torso")) + _LEG_PAIRS
    for s in ("right", "left")
}

#: What the face blob marks (``BodyModel``'s and the pose stages' ``face_target``).
FACE_TARGETS = ("face", "head")

HEAD = 5
"""Index of the head-centre point among ``BodyModel.evaluate``'s blob points."""


def _attachment(sk: Skeleton, points_fn: Callable[[np.ndarray], np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray]:
    """Joint frame [K] and local offset [K,3] of points rigidly attached to the skeleton.

    ``points_fn(params [P,33]) -> [P,K,3]``. Two random poses: a point belongs to joint j
    when its offset in j's frame is the same in both.
    """
    rng = np.random.default_rng(12345)
    lo = np.where(np.isfinite(sk.lower), sk.lower, -1.0)
    hi = np.where(np.isfinite(sk.upper), sk.upper, 1.0)
    params = rng.uniform(lo, hi, size=(2, len(lo)))
    rot, pos = sk.forward_frames(params)  # [2,J,3,3], [2,J,3]
    pts = points_fn(params)  # [2,K,3]
    loc = np.einsum("pjba,pkjb->pkja", rot, pts[:, :, None] - pos[:, None])  # [2,K,J,3]
    dev = np.linalg.norm(loc[0] - loc[1], axis=-1)  # [K,J]
    ok = dev < 1e-7
    if not ok.any(axis=1).all():
        raise RuntimeError("skeleton points are not rigidly attached to a joint frame")
    frames = np.array([np.flatnonzero(row)[-1] for row in ok])
    return frames, loc[0, np.arange(len(frames)), frames]


class BodyModel:
    """Fast capsule/blob points of one skeleton for batches of poses.

    Attributes:
        sk: the skeleton.
        radii: [B] capsule radii, metres (``CAPSULE_NAMES`` order).
        n_per_bone: sample points per capsule.
        face_target: what the face blob marks: ``face`` (the skeleton's face point in front
            of the head, a real face) or ``head`` (the head centre: the synthetic studio
            paints the whole head skin-coloured, so the fused blob sits at its centre).
    """

    def __init__(self, sk: Skeleton, n_per_bone: int = 4, face_target: str = "face") -> None:
        if face_target not in FACE_TARGETS:
            raise ConfigError(f"pose.face_target must be one of {FACE_TARGETS}, "
                              f"got {face_target!r}")
        self.sk = sk
        self.n_per_bone = int(n_per_bone)
        fa, la = _attachment(sk, lambda p: sk.capsules(p)[0])
        fb, lb = _attachment(sk, lambda p: sk.capsules(p)[1])
        fbl, lbl = _attachment(sk, sk.blob_points)
        nb = len(fa)
        if face_target == "head":  # the face blob is the whole head's skin: its centre
            fbl[0], lbl[0] = Skeleton.joint_index("head"), np.zeros(3)
        # point 5: the head centre, the target of the Hough-refined head position
        fbl = np.append(fbl, Skeleton.joint_index("head"))
        lbl = np.vstack([lbl, np.zeros(3)])
        self._frames = np.concatenate([fa, fb, fbl])
        self._locs = np.concatenate([la, lb, lbl])
        self._nb = nb
        self.radii = sk.radii.copy()
        self.t = (np.arange(self.n_per_bone) + 0.5) / self.n_per_bone
        self.tolerance = 0.01 * sk.height / 1.70
        # kinematic tables of the fast forward kinematics (:meth:`frames`)
        self._offset_axes = [np.flatnonzero(o) for o in sk.offsets]
        self._dof_sign = np.zeros(len(sk.lower) - 3)
        for dofs in JOINT_DOFS:
            for idx, _, sign in dofs:
                self._dof_sign[idx - 3] = sign
        self._closures: dict[bytes, tuple[int, ...]] = {}
        self._dof_rows: dict[tuple[int, ...], np.ndarray] = {}
        # chain DOFs per joint: [J,33] True for the root translation and every rotation
        # DOF of the joint and its ancestors (what its frame depends on)
        self._chain = np.zeros((len(JOINT_PARENTS), len(sk.lower)), dtype=bool)
        for j, par in enumerate(JOINT_PARENTS):
            self._chain[j] = self._chain[par] if par >= 0 else np.arange(len(sk.lower)) < 3
            self._chain[j, [idx for idx, _, _ in JOINT_DOFS[j]]] = True
        self._fixed_key: tuple | None = None
        self._fixed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._pair_cache: dict[tuple[str, ...], tuple] = {}

    def evaluate(self, params: np.ndarray, capsules: np.ndarray | None = None,
                 parts: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Capsule ends a, b [P,B,3] and blob points [P,6,3] for params [P,33], metres.

        Blob points: the 5 ``PARTS`` (face per ``face_target``) and, last, the head centre.

        With ``capsules`` / ``parts`` (index arrays) only those capsules and blob points are
        computed (the others are NaN): a level needs a few of them, and the gathers cost
        as much as the forward kinematics. Only the joint frames those points hang on (and
        their ancestors) are computed (:meth:`frames`): the torso level skips the limbs,
        the arm level the legs and the head, the leg level the arms and the head.
        """
        params = np.atleast_2d(np.asarray(params, dtype=float))
        nb, n = self._nb, params.shape[0]
        if capsules is None and parts is None:
            sel = np.arange(len(self._frames))
        else:
            caps = np.arange(nb) if capsules is None else np.asarray(capsules)
            prt = np.arange(6) if parts is None else np.asarray(parts)
            sel = np.concatenate([caps, nb + caps, 2 * nb + prt])
        fr = self._frames[sel]
        rots, poss = self.frames(params, fr)
        # batch axis last ([K,3,3,P], [K,3,P]): contiguous columns for frame_points, the
        # arithmetic of Skeleton._points (so bit-identical points)
        rot = np.stack([rots[j] for j in fr])
        pos = np.stack([poss[j] for j in fr])
        pts = frame_points(rot.transpose(3, 0, 1, 2), pos.transpose(2, 0, 1), self._locs[sel])
        out = np.full((n, len(self._frames), 3), np.nan)
        out[:, sel] = pts
        return out[:, :nb], out[:, nb:2 * nb], out[:, 2 * nb:]

    def frames(self, params: np.ndarray, joints: np.ndarray
               ) -> tuple[list[np.ndarray | None], list[np.ndarray | None]]:
        """Rotations (per joint [3,3,P]) and positions (per joint [3,P]) of the joint frames
        ``joints`` and their ancestors for params [P,33]; None for the frames not needed.

        The fast body-point path: ``Skeleton.forward_frames``' arithmetic (batch axis last,
        each elementary rotation applied to two columns in place, so the results are
        bit-identical) restricted to the frames a level needs; the forward kinematics is
        bound by the per-joint numpy call overhead, so skipping joints is what saves time.
        Frames whose chain DOFs (their own and their ancestors') are equal over the batch,
        e.g. the torso chain while the arms are sampled, are reused from the previous call
        when those DOFs and the batch size are unchanged (the rounds of a level).
        """
        n = params.shape[0]
        need = self._closure(joints)
        moving = np.any(params != params[:1], axis=0)  # [33] DOFs the batch varies
        still = (~np.any(self._chain & moving, axis=1)).tolist()  # [J] frame is shared
        fixed = [j for j in need if still[j]]
        mask = self._chain[fixed].any(axis=0)
        key = (n, tuple(fixed), np.where(mask, params[0], 0.0).tobytes())
        if key != self._fixed_key:
            self._fixed_key, self._fixed = key, {}
        # cos/sin of the DOFs of the frames to compute only (a limb level: a few of 30)
        todo = tuple(j for j in need if j not in self._fixed)
        if todo not in self._dof_rows:
            self._dof_rows[todo] = np.array(
                sorted(idx - 3 for j in todo for idx, _, _ in JOINT_DOFS[j]), dtype=np.intp)
        rows = self._dof_rows[todo]
        cos = np.empty((len(self._dof_sign), n))
        sin = np.empty((len(self._dof_sign), n))
        ang = params[:, 3 + rows].T  # [R, P]
        cos[rows] = np.cos(ang)
        sin[rows] = np.sin(ang) * self._dof_sign[rows, None]
        rots: list[np.ndarray | None] = [None] * len(JOINT_PARENTS)
        poss: list[np.ndarray | None] = [None] * len(JOINT_PARENTS)
        tmp, tmp2 = np.empty((3, n)), np.empty((3, n))
        for j in need:
            if j in self._fixed:
                rots[j], poss[j] = self._fixed[j]
                continue
            par, dofs = JOINT_PARENTS[j], JOINT_DOFS[j]
            if par < 0:
                rot = np.zeros((3, 3, n))
                rot[0, 0] = rot[1, 1] = rot[2, 2] = 1.0
                poss[j] = params[:, :3].T.copy()  # a copy: params change between calls
            else:
                parent_rot = rots[par]
                pj = poss[par].copy()
                for k in self._offset_axes[j]:  # p_j = p_parent + R_parent @ offset_j
                    np.multiply(parent_rot[:, k], self.sk.offsets[j, k], out=tmp)
                    pj += tmp
                poss[j] = pj
                rot = parent_rot.copy() if dofs else parent_rot  # shared, never mutated
            rotate_joint(rot, dofs, cos, sin, tmp, tmp2)
            rots[j] = rot
            if still[j]:
                self._fixed[j] = (rot, poss[j])
        return rots, poss

    def _closure(self, joints: np.ndarray) -> tuple[int, ...]:
        """The distinct ``joints`` and all their ancestors, parents first; cached."""
        key = np.asarray(joints).tobytes()
        if key not in self._closures:
            need: set[int] = set()
            for j in np.asarray(joints).tolist():
                while j >= 0 and j not in need:
                    need.add(j)
                    j = JOINT_PARENTS[j]
            self._closures[key] = tuple(sorted(need))  # parents have lower indices
        return self._closures[key]

    def bone_points(self, a: np.ndarray, b: np.ndarray, capsules: np.ndarray) -> np.ndarray:
        """Points [P, len(capsules)*n, 3] along the given capsules (sample_bone_points order)."""
        aa, bb = a[:, capsules], b[:, capsules]
        pts = aa[:, :, None] + self.t[None, None, :, None] * (bb - aa)[:, :, None]
        return pts.reshape(a.shape[0], -1, 3)

    def point_radii(self, capsules: np.ndarray) -> np.ndarray:
        """[len(capsules)*n] radius of the capsule each bone point lies on."""
        return np.repeat(self.radii[capsules], self.n_per_bone)

    def limb_penetration(self, a: np.ndarray, b: np.ndarray, limb: str) -> np.ndarray:
        """[P, pairs] how far (m) the limb's capsules intrude into the torso (or the other
        leg) beyond the soft-tissue tolerance; <= 0 where they are clear."""
        pairs = LIMB_COLLISIONS[limb]
        ia = np.array([_CI[x] for x, _, _ in pairs])
        ib = np.array([_CI[y] for _, _, y in pairs])
        skip = np.array([f for _, f, _ in pairs])[None, :, None]
        a0 = a[:, ia] + skip * (b[:, ia] - a[:, ia])
        dist = capsule_distance(a0, b[:, ia], a[:, ib], b[:, ib])
        return self.radii[ia] + self.radii[ib] - self.tolerance - dist

    def limb_collisions(self, a: np.ndarray, b: np.ndarray, limb: str) -> np.ndarray:
        """bool [P]: the limb's capsules intersect the torso (or the other leg)."""
        return np.any(self.limb_penetration(a, b, limb) > 0, axis=1)

    def collisions(self, a: np.ndarray, b: np.ndarray, limbs: tuple[str, ...]
                   ) -> list[np.ndarray]:
        """``limb_collisions`` of several limbs: bool [P] per limb.

        One ``capsule_distance`` call over the union of the limbs' pairs (the leg-leg
        pairs, shared by both legs, only once): the same per-pair values, fewer calls.
        """
        if limbs not in self._pair_cache:
            pairs = list(dict.fromkeys(pr for limb in limbs for pr in LIMB_COLLISIONS[limb]))
            ia = np.array([_CI[x] for x, _, _ in pairs])
            ib = np.array([_CI[y] for _, _, y in pairs])
            skip = np.array([f for _, f, _ in pairs])[None, :, None]
            clear = self.radii[ia] + self.radii[ib] - self.tolerance
            cols = [np.array([pairs.index(pr) for pr in LIMB_COLLISIONS[limb]])
                    for limb in limbs]
            self._pair_cache[limbs] = (ia, ib, skip, clear, cols)
        ia, ib, skip, clear, cols = self._pair_cache[limbs]
        a0 = a[:, ia] + skip * (b[:, ia] - a[:, ia])
        hit = clear - capsule_distance(a0, b[:, ia], a[:, ib], b[:, ib]) > 0  # [P, pairs]
        return [np.any(hit[:, c], axis=1) for c in cols]


def capsule_indices(names: tuple[str, ...]) -> np.ndarray:
    """Indices [len(names)] of capsules in ``CAPSULE_NAMES`` order."""
    return np.array([_CI[n] for n in names])
