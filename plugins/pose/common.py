"""Shared pieces of the pose estimators (no hooks): cues, fast body points, initialisation,
export, and a capsule voxeliser for test scenes.

Cues of one person (:class:`PersonCues`):
    * a signed distance field of the person's own voxels (:class:`DistanceField`, an exact
      EDT on their bounding box + margin (:func:`exact_edt`, equal to
      ``scipy.ndimage.distance_transform_edt``); negative inside, metres, trilinear lookup);
    * per view, the distance transform of the person's mask on the mask's bounding box,
      normalised by its maximum (:class:`SilhouetteField`, the paper's cue);
    * the person's observed 3D blobs by part (a merged blob, carrying two ids, counts for
      both people: both hands really are there).

Body points (:class:`BodyModel`): capsule end points and blob points of a
:class:`~framework.skeleton.Skeleton` are rigidly attached to joint frames; the frames and
local offsets are recovered once from the public ``capsules``/``blob_points`` API, so that a
batch of poses needs one forward-kinematics pass and a few gathers (the same points as
``Skeleton.sample_bone_points``, cheaper when several levels need different subsets).

Speed (the particle filter's hot path, bound by numpy's per-call overhead on ~100
particles, so fewer calls is what counts): :meth:`BodyModel.frames` is
``Skeleton.forward_frames``' arithmetic restricted to the frames a level needs, reusing the
frames a level does not move from its previous round; :meth:`BodyModel.collisions` tests
the pairs of several limbs in one call; :meth:`DistanceField.__call__` gathers the 8 cell
corners at once; the ``systematic`` resampler is filterpy's algorithm vectorised. Each of
these gives bit-identical results to the straightforward version (tests/test_pose.py).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from framework.bvh import axis_rotation, write_bvh
from framework.data import PARTS, Blob3D, Segmentation, VoxelVolume, index_box
from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.skeleton import (
    CAPSULE_NAMES,
    JOINT_DOFS,
    JOINT_PARENTS,
    Skeleton,
    capsule_distance,
    frame_points,
    rotate_joint,
)
from framework.stages import PoseStage

# --------------------------------------------------------------------------- body groups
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
_CI = {n: i for i, n in enumerate(CAPSULE_NAMES)}


def _attachment(sk: Skeleton, points_fn) -> tuple[np.ndarray, np.ndarray]:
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


FACE_TARGETS = ("face", "head")


class PersonPoseStage(PoseStage):
    """Base of the pose plugins: the cue parameters every estimator takes (declared once;
    a plugin forwards them with ``**cues``).

    Args:
        heights: [P] statures in metres; None (or None entries) = estimate from the voxels.
        field_margin: empty voxels around a person's box in the distance field.
        face_target: what the face blob marks: "head" (the head centre) or "face".
        head_refine: refine the head centre by a Hough-circle search around the face blob.
        calibrate: fit the person's segment proportions to their voxels on their first
            frame (``plugins.pose.body_calibration``); False = textbook proportions.
        calibrate_prior: std of the log-scale prior of that fit (small = stay textbook).
        seed: run seed (injected); ``reset()`` reseeds.
    """

    def __init__(self, *, heights: list | None = None, field_margin: int = 3,
                 face_target: str = "head", head_refine: bool = True, calibrate: bool = True,
                 calibrate_prior: float = 0.1, seed: int = 0) -> None:
        super().__init__()
        if face_target not in FACE_TARGETS:
            raise ConfigError(f"pose.face_target must be one of {FACE_TARGETS}, "
                              f"got {face_target!r}")
        self.heights = None if heights is None else list(heights)
        self.field_margin = int(field_margin)
        self.face_target = face_target
        self.head_refine = bool(head_refine)
        self.calibrate = bool(calibrate)
        self.calibrate_prior = float(calibrate_prior)
        if self.calibrate_prior <= 0:
            raise ConfigError(f"pose.calibrate_prior must be > 0, got {calibrate_prior}")
        self.seed = int(seed)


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
    return np.array([_CI[n] for n in names])


# --------------------------------------------------------------------------- cues
def surface_voxels(occ: np.ndarray) -> np.ndarray:
    """bool [X,Y,Z]: occupied cells with an empty (or out-of-box) 6-neighbour.

    The same set as ``occ & ~ndimage.binary_erosion(occ, border_value=0)``, by six shifted
    ANDs (a quarter of the erosion's time).
    """
    inner = occ.copy()
    for ax in range(3):
        a = np.moveaxis(inner, ax, 0)  # a view: the ANDs write into ``inner``
        o = np.moveaxis(occ, ax, 0)
        a[1:] &= o[:-1]
        a[:-1] &= o[1:]
        a[0] = a[-1] = False
    return occ & ~inner


def exact_edt(features: np.ndarray) -> np.ndarray:
    """Euclidean distance [X,Y,Z] float64 (cells) of every cell to the nearest True cell.

    Equal, bit for bit, to ``ndimage.distance_transform_edt(~features)`` (tests/test_pose.py)
    at about half its time: OpenCV's exact 2D transform (``DIST_MASK_PRECISE``) per slice
    across the shortest axis, whose squared distances (integers, recovered exactly by
    rounding the float32 result squared) are then minimised along that axis,
    ``D(i) = min_k g(i +- k) + k^2``, one shift per step (the axis is short: ~20 cells).
    The square root of the exact integer is taken in float64, as scipy does.
    ``features`` must hold at least one True cell.
    """
    ax = int(np.argmin(features.shape))
    f = np.moveaxis(features, ax, 0)
    src = np.ascontiguousarray(~f).view(np.uint8)  # nonzero = not a feature
    n = f.shape[0]
    g = np.full(f.shape, np.inf, dtype=np.float32)
    for i in np.flatnonzero(f.reshape(n, -1).any(axis=1)).tolist():
        d = cv2.distanceTransform(src[i], cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        np.rint(d * d, out=g[i])  # exact while d^2 < ~1e6 (person boxes: < 1e4)
    out = g.copy()
    tmp = np.empty_like(g)
    for k in range(1, n):
        k2 = np.float32(k * k)
        t = np.add(g[:-k], k2, out=tmp[k:])
        np.minimum(out[k:], t, out=out[k:])
        t = np.add(g[k:], k2, out=tmp[:-k])
        np.minimum(out[:-k], t, out=out[:-k])
    # the root in float64 (as scipy); C order, what DistanceField's flat gather expects
    return np.ascontiguousarray(np.moveaxis(np.sqrt(out, dtype=np.float64), 0, ax))


@dataclass
class DistanceField:
    """Signed distance to a voxel set on a box around it, metres (negative inside).

    Attributes:
        origin: [3] world position of the centre of grid cell (0, 0, 0).
        voxel_size: metres.
        sdf: [X,Y,Z] float32 at the cell centres.
    """

    origin: np.ndarray
    voxel_size: float
    sdf: np.ndarray

    def __post_init__(self) -> None:
        # look-up tables of __call__, once per field instead of once per call
        shape = np.array(self.sdf.shape)
        sx, sy = int(shape[1] * shape[2]), int(shape[2])
        self._hi = shape - 1.000001
        self._strides = np.array([sx, sy, 1], dtype=np.int64)
        # the 8 corner values of every cell side by side ([cells, 8], by shifted copies of
        # the flat field, in (x, y, z) = 000, 001, 010, ... order): a look-up gathers one
        # contiguous row per point instead of 8 scattered values
        flat = self.sdf.ravel()
        n = flat.size
        self._stack = np.zeros((n, 8), dtype=flat.dtype)
        for k, c in enumerate((0, 1, sy, sy + 1, sx, sx + 1, sx + sy, sx + sy + 1)):
            self._stack[: n - c, k] = flat[c:]

    @classmethod
    def from_indices(cls, indices: np.ndarray, volume: VoxelVolume,
                     margin: int = 3) -> DistanceField:
        """Field of the voxels ``indices`` [M,3] of ``volume``; ``margin`` empty cells around."""
        lo, hi = index_box(indices)
        lo, hi = lo - margin, hi + margin
        occ = np.zeros(tuple(hi - lo), dtype=bool)
        occ[tuple((indices - lo).T)] = True
        # One EDT to the surface voxels (occupied with an empty 6-neighbour) instead of two
        # (outside and inside): outside, the nearest occupied voxel is a surface voxel;
        # inside, the nearest empty cell lies one step beyond the nearest surface voxel.
        # The surface between an occupied and an empty centre is at half a voxel.
        d = exact_edt(surface_voxels(occ))
        # in place, the same values as np.where(occ, -d - 0.5, d - 0.5) * voxel_size
        # (-d - 0.5 == -(d + 0.5) exactly) without its temporaries
        np.add(d, 0.5, out=d, where=occ)
        np.subtract(d, 0.5, out=d, where=~occ)
        np.negative(d, out=d, where=occ)
        d *= volume.voxel_size
        origin = volume.origin + (lo + 0.5) * volume.voxel_size
        return cls(origin, float(volume.voxel_size), d.astype(np.float32))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Trilinear SDF at points [...,3] (outside the box: + distance to the box)."""
        g = (points - self.origin) / self.voxel_size
        gc = np.clip(g, 0.0, self._hi)
        out = g - gc  # 0 inside the box
        # the same sum as np.linalg.norm's add.reduce over the axis of 3, without its slow
        # short inner loop: left to right, so the same bits
        ox, oy, oz = out[..., 0], out[..., 1], out[..., 2]
        beyond = np.sqrt(ox * ox + oy * oy + oz * oz) * self.voxel_size
        i0 = np.floor(gc).astype(np.int64)
        f = (gc - i0).astype(np.float32)
        base = i0 @ self._strides  # exact in int64, the same as the per-axis products
        v = np.take(self._stack, base, axis=0)  # [..., 8] the cell's corners
        fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
        c00 = v[..., 0] * (1 - fz) + v[..., 1] * fz
        c01 = v[..., 2] * (1 - fz) + v[..., 3] * fz
        c10 = v[..., 4] * (1 - fz) + v[..., 5] * fz
        c11 = v[..., 6] * (1 - fz) + v[..., 7] * fz
        c0 = c00 * (1 - fy) + c01 * fy
        c1 = c10 * (1 - fy) + c11 * fy
        return c0 * (1 - fx) + c1 * fx + beyond


@dataclass
class SilhouetteField:
    """Normalised distance transform of one person's mask in every view.

    Attributes:
        boxes: per view (x0, y0) of the crop, or None for an empty mask.
        dts: per view float32 [h,w] distance transform / its max (0 outside the mask).
    """

    boxes: list[tuple[int, int] | None]
    dts: list[np.ndarray | None]

    @classmethod
    def from_masks(cls, masks: np.ndarray) -> SilhouetteField:
        """``masks`` [N,H,W] bool -> field (the DT is computed on each mask's bbox only)."""
        boxes: list[tuple[int, int] | None] = []
        dts: list[np.ndarray | None] = []
        for m in masks:
            rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
            if rows.size == 0:
                boxes.append(None)
                dts.append(None)
                continue
            y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            crop = np.pad(m[y0:y1, x0:x1], 1).astype(np.uint8)  # pad: border = outside
            dt = cv2.distanceTransform(crop, cv2.DIST_L2, 5)[1:-1, 1:-1]
            dts.append((dt / max(float(dt.max()), 1e-6)).astype(np.float32))
            boxes.append((int(x0), int(y0)))
        return cls(boxes, dts)

    def score(self, rig: CameraRig, points: np.ndarray, outside_penalty: float) -> np.ndarray:
        """Mean over views of the per-point reward, [...] for points [...,3].

        Reward: the normalised DT inside the mask, ``-outside_penalty`` outside it, 0 where
        the point leaves the image (that view cannot judge). Views with an empty mask are
        skipped.
        """
        flat = points.reshape(-1, 3)
        total = np.zeros(len(flat), dtype=np.float32)
        used = 0
        for cam, box, dt in zip(rig, self.boxes, self.dts, strict=False):
            if box is None:
                continue
            used += 1
            if cam.has_distortion:
                uv = cam.project(flat)
            else:  # pinhole: one 3x4 product (same pixels as Camera.project)
                h = flat @ cam.projection_matrix()[:, :3].T + cam.projection_matrix()[:, 3]
                with np.errstate(divide="ignore", invalid="ignore"):
                    uv = h[:, :2] / h[:, 2:3]
                uv[cam.to_camera(flat)[:, 2] <= 1e-9] = np.nan
            with np.errstate(invalid="ignore"):
                u = np.rint(uv[:, 0]) - box[0]
                v = np.rint(uv[:, 1]) - box[1]
                inside_img = cam.in_image(uv)
                in_box = (u >= 0) & (u < dt.shape[1]) & (v >= 0) & (v < dt.shape[0])
            val = np.full(len(flat), -outside_penalty, dtype=np.float32)
            ui = np.where(in_box, u, 0).astype(np.int64)
            vi = np.where(in_box, v, 0).astype(np.int64)
            inside = in_box & (dt[vi, ui] > 0)
            val[inside] = dt[vi[inside], ui[inside]]
            val[~inside_img] = 0.0
            total += val
        return (total / max(used, 1)).reshape(points.shape[:-1])


@dataclass
class PersonCues:
    """What one person's pose search looks at in one frame.

    Attributes:
        person: id.
        centers: [M,3] the person's voxel centres, metres.
        field: signed distance field of those voxels (None without voxels).
        silhouette: normalised mask distance transforms (None when not needed).
        blobs: {part: [3] position} of the person's observed blobs (merged ones included);
            the key ``head`` holds the Hough-refined head centre when there is one.
        top: highest point of the person's voxels (z of the top face), metres.
    """

    person: int
    centers: np.ndarray
    field: DistanceField | None
    silhouette: SilhouetteField | None = None
    blobs: dict[str, np.ndarray] = field(default_factory=dict)
    top: float = float("nan")

    @property
    def empty(self) -> bool:
        return len(self.centers) == 0


def person_blobs(blobs3d: list[Blob3D] | None, person: int) -> dict[str, np.ndarray]:
    """{part: position} of the observed blobs of ``person``; a part seen twice keeps the
    single-person blob over a merged one."""
    out: dict[str, np.ndarray] = {}
    merged: dict[str, bool] = {}
    for b in blobs3d or []:
        if person not in b.persons or not b.observed or b.part not in PARTS:
            continue
        pos = np.asarray(b.position, dtype=float)
        if not np.all(np.isfinite(pos)):
            continue
        if b.part not in out or (merged[b.part] and not b.merged):
            out[b.part] = pos
            merged[b.part] = b.merged
    return out


def person_cues(result, person: int, need_field: bool, need_silhouette: bool,
                margin: int = 3) -> PersonCues:
    """Build the cues of ``person`` from a FrameResult (volume, segmentation, masks, blobs)."""
    vol, seg = result.volume, result.segmentation
    if vol is None or seg is None:
        raise ConfigError("the pose stage needs reconstruction and segmentation stages "
                          "before it; configure both (e.g. reconstruction=visual_hull "
                          "segmentation=graph_cut)")
    sel = seg.members(person)
    if len(sel) != len(vol):
        raise ConfigError(f"segmentation has {len(sel)} labels for {len(vol)} voxels")
    idx = vol.indices[sel]
    centers = vol.origin + (idx + 0.5) * vol.voxel_size
    fld = DistanceField.from_indices(idx, vol, margin) if (need_field and len(idx)) else None
    sil = None
    if need_silhouette:
        masks = (result.masks or {}).get(person)
        if masks is None:
            raise ConfigError(f"no per-person masks for person {person}: the silhouette "
                              "likelihood needs result.masks (segmentation stage + projection)")
        sil = SilhouetteField.from_masks(masks)
    blobs = person_blobs(result.blobs.blobs3d if result.blobs is not None else None, person)
    top = float(centers[:, 2].max() + 0.5 * vol.voxel_size) if len(idx) else float("nan")
    return PersonCues(person, centers, fld, sil, blobs, top)


def resolve_sides(blobs: dict[str, np.ndarray], predicted: np.ndarray) -> dict[str, np.ndarray]:
    """Swap a right/left hand (foot) blob pair when the swapped labels fit the predicted
    limb ends [5,3] (``PARTS`` order) better: blob trackers swap sides during contact and
    crossings, and a swapped foot pair would cross the legs."""
    out = dict(blobs)
    for r, left in (("right_hand", "left_hand"), ("right_foot", "left_foot")):
        if r in out and left in out:
            pr, pl = predicted[PARTS.index(r)], predicted[PARTS.index(left)]
            straight = np.linalg.norm(pr - out[r]) + np.linalg.norm(pl - out[left])
            swapped = np.linalg.norm(pr - out[left]) + np.linalg.norm(pl - out[r])
            if swapped < straight:
                out[r], out[left] = out[left], out[r]
    return out


HEAD = 5
"""Index of the head-centre point among ``BodyModel.evaluate``'s blob points."""


def refine_head(rig: CameraRig, masks: np.ndarray, guess: np.ndarray, radius: float,
                min_views: int = 2) -> np.ndarray | None:
    """Head centre [3] from circles in the person's masks around a guess (the face blob).

    Per view: project the guess, crop a window of 2.5 projected head radii from the mask,
    find circles of 0.7-1.4 projected radii with ``cv2.HoughCircles`` (gradient method)
    and keep the one nearest the projected guess (within one radius); the kept circle
    centres' rays are intersected in least squares. None when fewer than ``min_views``
    views found a circle. ``masks`` [N,H,W] bool, ``radius`` the head radius in metres.
    """
    guess = np.asarray(guess, dtype=float)
    origins, dirs = [], []
    uvs, depths = rig.project_with_depth(guess[None])  # every view in one batch
    for cam, mask, (u, v), depth in zip(rig, masks, uvs[:, 0].tolist(), depths[:, 0].tolist(),
                                        strict=True):
        if not (depth > 0 and math.isfinite(u) and math.isfinite(v)):
            continue
        r = 0.5 * (cam.K[0, 0] + cam.K[1, 1]) * radius / depth
        w = int(np.ceil(2.5 * r))
        x0, y0 = int(round(u)) - w, int(round(v)) - w
        xc, yc = max(x0, 0), max(y0, 0)
        crop = mask[yc:y0 + 2 * w + 1, xc:x0 + 2 * w + 1]
        if crop.size == 0 or not crop.any():
            continue
        img = cv2.GaussianBlur(crop.astype(np.uint8) * 255, (5, 5), 1.5)
        circles = cv2.HoughCircles(img, cv2.HOUGH_GRADIENT, dp=1, minDist=max(r, 1.0),
                                   param1=100, param2=max(4, int(0.5 * r)),
                                   minRadius=int(0.7 * r), maxRadius=int(np.ceil(1.4 * r)))
        if circles is None:
            continue
        c = (circles[0, :, :2] + np.array([xc, yc])).tolist()
        gap, k = min((math.hypot(cu - u, cv - v), i) for i, (cu, cv) in enumerate(c))
        if gap > r:
            continue
        o, d = cam.ray(np.array(c[k])[None])
        origins.append(o)
        dirs.append(d[0])
    if len(dirs) < min_views:
        return None
    # least-squares intersection of the rays: sum_i (I - d d^T)(x - o_i) = 0
    proj = np.eye(3)[None] - np.einsum("ni,nj->nij", np.array(dirs), np.array(dirs))
    return np.linalg.solve(proj.sum(axis=0), np.einsum("nij,nj->i", proj, np.array(origins)))


def add_refined_head(cues: PersonCues, rig: CameraRig, result, sk: Skeleton) -> None:
    """Put the Hough-refined head centre into ``cues.blobs["head"]`` when it is found
    (needs the face blob and ``result.masks``)."""
    masks = (result.masks or {}).get(cues.person)
    if "face" not in cues.blobs or masks is None:
        return
    radius = float(sk.radii[_CI["head"]])
    head = refine_head(rig, masks, cues.blobs["face"], radius)
    if head is not None and np.linalg.norm(head - cues.blobs["face"]) < 3 * radius:
        cues.blobs["head"] = head


# --------------------------------------------------------------------------- initialisation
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


def _yaw_of_left(v: np.ndarray) -> float:
    """Yaw of a person whose left side points along the horizontal vector v."""
    return float(np.arctan2(-v[0], v[1]))  # forward = left rotated by -90 degrees


def initial_params(sk: Skeleton, cues: PersonCues, use_face: bool = True) -> np.ndarray:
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


# --------------------------------------------------------------------------- limb IK
# per limb: (root joint, middle joint, end joint); the limb's part point hangs below the end
LIMB_JOINTS = {
    "right_arm": ("right_shoulder", "right_elbow", "right_wrist"),
    "left_arm": ("left_shoulder", "left_elbow", "left_wrist"),
    "right_leg": ("right_hip", "right_knee", "right_ankle"),
    "left_leg": ("left_hip", "left_knee", "left_ankle"),
}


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
    root, mid, _ = (Skeleton.joint_index(j) for j in LIMB_JOINTS[limb])
    rot, pos = frames if frames is not None else sk.forward_frames(base)
    part = sk.blob_points(base, (rot, pos))[PARTS.index(LIMB_PART[limb])]
    # the link vectors: root -> mid in the root's (rotated) frame, mid -> part point in
    # the mid joint's (rotated) frame; both fixed while the end joint's DOFs are
    a = sk.offsets[mid]
    q = rot[mid].T @ (part - pos[mid])
    (m_idx, m_axis, m_sign), = JOINT_DOFS[mid]
    # |a + R_axis(theta) q| = d: a . (R q) is linear in (cos theta, sin theta)
    t_loc = rot[JOINT_PARENTS[root]].T @ (np.asarray(target, dtype=float) - pos[root])
    d = float(np.linalg.norm(t_loc))
    i, j = (m_axis + 1) % 3, (m_axis + 2) % 3
    # R q: q_i' = c q_i - s q_j ; q_j' = s q_i + c q_j (rotation about m_axis)
    # a . R q = cos * (a_i q_i + a_j q_j) + sin * (a_j q_i - a_i q_j) + a_ax q_ax
    cc = a[i] * q[i] + a[j] * q[j]
    ss = a[j] * q[i] - a[i] * q[j]
    k = 0.5 * (d * d - a @ a - q @ q) - a[m_axis] * q[m_axis]
    rho = float(np.hypot(cc, ss))
    psi = float(np.arctan2(ss, cc))
    ac = float(np.arccos(np.clip(k / rho, -1.0, 1.0))) if rho > 1e-9 else 0.0
    lo, hi = sk.lower[m_idx], sk.upper[m_idx]
    # two flexions reach the distance; keep the one inside the joint's range
    cands = [(psi + ac) / m_sign, (psi - ac) / m_sign]
    cands = [((c + np.pi) % (2 * np.pi)) - np.pi for c in cands]
    flex = min(cands, key=lambda c: abs(np.clip(c, lo, hi) - c))
    flex = float(np.clip(flex, lo, hi))
    w = a + axis_rotation(m_axis, m_sign * flex) @ q  # root -> part point
    # the minimal rotation taking w onto the target direction, then the swivel about it
    u, v = w / np.linalg.norm(w), t_loc / max(d, 1e-9)
    axis = np.cross(u, v)
    sn, cs = float(np.linalg.norm(axis)), float(u @ v)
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


def _perpendicular(u: np.ndarray) -> np.ndarray:
    p = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    return p / np.linalg.norm(p)


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    return _rodrigues_batch(axis, np.array([angle]))[0]


def _rodrigues_batch(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """[K,3,3] rotations by ``angle`` [K] about the unit ``axis`` [3]."""
    Kx = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                   [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * Kx[None] + (1.0 - c) * (Kx @ Kx)[None]


def _root_dofs(joint: int) -> list[int]:
    return [idx for idx, _, _ in JOINT_DOFS[joint]]


def _euler(M: np.ndarray, dofs: tuple[tuple[int, int, int], ...]) -> np.ndarray:
    """DOF values [K,3] of a joint whose local rotation is R_a(s0 q0) R_b(s1 q1) R_c(s2 q2)
    for rotations M [K,3,3] (the principal solution, middle angle within +-90 deg)."""
    (_, a, s0), (_, b, s1), (_, c, s2) = dofs
    if len({a, b, c}) != 3:  # pragma: no cover - every limb root has three distinct axes
        raise ValueError("limb_ik needs a limb root with three distinct rotation axes")
    # R_a R_b R_c with (a, b, c) a permutation: e = +1 for a cyclic order, -1 otherwise
    e = 1.0 if (b - a) % 3 == 1 else -1.0
    th1 = np.arcsin(np.clip(e * M[:, a, c], -1.0, 1.0))
    th0 = np.arctan2(-e * M[:, b, c], M[:, c, c])
    th2 = np.arctan2(-e * M[:, a, b], M[:, a, a])
    return np.stack([th0 / s0, th1 / s1, th2 / s2], axis=1)


# --------------------------------------------------------------------------- resampling
def resample(weights: np.ndarray, method: str, rng: np.random.Generator) -> np.ndarray:
    """Indices [N] drawn by filterpy's resamplers, seeded from ``rng``.

    filterpy draws from numpy's global RandomState; it is seeded from ``rng`` for the call
    and restored afterwards, so runs are deterministic and nobody else's stream changes.
    ``systematic_np`` is a vectorised systematic resampler (same algorithm, no Python loop).
    """
    from filterpy import monte_carlo

    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    n = len(w)
    if method == "systematic_np":
        pos = (rng.random() + np.arange(n)) / n
        return np.minimum(np.searchsorted(np.cumsum(w), pos, side="right"), n - 1)
    if method == "systematic":
        # filterpy's systematic_resample, vectorised: the same offset (the first double of
        # a legacy RandomState seeded like np.random.seed) and the same rule ("first j
        # with position < cumsum[j]" = searchsorted right), so the same indices, without
        # the Python loop and the get/set of the global state (most of the call's time)
        _LEGACY.seed(int(rng.integers(2**32 - 1)))
        pos = (_LEGACY.random_sample() + np.arange(n)) / n
        return np.minimum(np.searchsorted(np.cumsum(w), pos, side="right"), n - 1)
    fn = RESAMPLERS[method]
    state = np.random.get_state()
    np.random.seed(int(rng.integers(2**32 - 1)))
    try:
        idx = getattr(monte_carlo, fn)(w)
    finally:
        np.random.set_state(state)
    return np.minimum(np.asarray(idx, dtype=np.int64), n - 1)


_LEGACY = np.random.RandomState(0)  # private stream for the systematic offset
RESAMPLERS = {"systematic": "systematic_resample", "stratified": "stratified_resample",
              "residual": "residual_resample", "multinomial": "multinomial_resample"}


def huber(x: np.ndarray, k: float) -> np.ndarray:
    """x^2 for |x| <= k, else k^2 + 2k(|x| - k) (continuous slope): robust squared error."""
    a = np.abs(x)
    return np.where(a <= k, a * a, k * k + 2.0 * k * (a - k))


_BETAS = np.logspace(-3, 3, 61)


def annealing_weights(cost: np.ndarray, survival: float) -> np.ndarray:
    """Weights exp(-beta * cost) with beta chosen so that ESS / N_valid ~= ``survival``.

    The adaptive exponent (Deutscher's annealed particle filter) makes the filter
    independent of the cost's scale. Infinite cost (a broken constraint) -> weight 0.
    """
    ok = np.isfinite(cost)
    w = np.zeros(len(cost))
    if not ok.any():
        return np.full(len(cost), 1.0 / len(cost))
    c = cost[ok] - cost[ok].min()
    s = c / max(float(c.std()), 1e-12)
    n_ok = ok.sum()
    # all candidate exponents at once (log grid on the standardised cost), no bisection loop
    betas = _BETAS[:, None]
    e = np.exp(-betas * s[None])
    ess = e.sum(axis=1) ** 2 / np.maximum((e * e).sum(axis=1), 1e-300)
    good = np.flatnonzero(ess / n_ok >= survival)
    beta = float(_BETAS[good[-1]]) if good.size else float(_BETAS[0])
    w[ok] = np.exp(-beta * s)
    return w / w.sum()


# --------------------------------------------------------------------------- export
def write_sequence(out_dir: Path, skeletons: dict[int, Skeleton],
                   history: dict[int, list[np.ndarray]], frames: list[int], fps: float,
                   estimator: str) -> None:
    """``pose_person<p>.bvh`` per person (ZYX Euler, metres, Z up) and ``poses.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc: dict = {"estimator": estimator, "fps": fps, "dof_names": list(_dof_names()),
                 "heights": {str(p): skeletons[p].height for p in skeletons},
                 "segment_scale": {str(p): dict(skeletons[p].segment_scale) for p in skeletons},
                 "frames": []}
    for p, hist in history.items():
        if not hist:
            continue
        params = np.stack(hist)
        good = np.all(np.isfinite(params), axis=1)
        if good.any():  # frames without an estimate repeat the nearest earlier one
            params = params.copy()
            last = params[np.argmax(good)]
            for i in range(len(params)):
                if good[i]:
                    last = params[i]
                else:
                    params[i] = last
            write_bvh(out_dir / f"pose_person{p}.bvh", skeletons[p], params, 1.0 / fps)
    for k, fi in enumerate(frames):
        persons = {}
        for p, hist in history.items():
            par = hist[k]
            joints = skeletons[p].eval_joints(par) if np.all(np.isfinite(par)) else \
                np.full((15, 3), np.nan)
            persons[str(p)] = {"params": _listify(par), "joints": _listify(joints)}
        doc["frames"].append({"frame": int(fi), "persons": persons})
    (out_dir / "poses.json").write_text(json.dumps(doc))


def _listify(a: np.ndarray) -> list:
    return [None if not np.isfinite(x) else round(float(x), 6) for x in np.ravel(a)] \
        if np.ndim(a) == 1 else [_listify(r) for r in a]


def _dof_names() -> tuple[str, ...]:
    from framework.skeleton import DOF_NAMES

    return DOF_NAMES


# --------------------------------------------------------------------------- test scenes
def point_segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance [..., M, B] from points q [M,3] to segments a, b [..., B,3] (metres)."""
    ab = b - a  # [..., B, 3]
    den = np.maximum((ab * ab).sum(-1), 1e-12)  # [..., B]
    aq = q[:, None, :] - a[..., None, :, :]  # [..., M, B, 3]
    t = np.clip((aq * ab[..., None, :, :]).sum(-1) / den[..., None, :], 0.0, 1.0)
    return np.linalg.norm(aq - t[..., None] * ab[..., None, :, :], axis=-1)


def voxelize_skeletons(skeletons: list[Skeleton], params: list[np.ndarray],
                       voxel_size: float, bounds: np.ndarray
                       ) -> tuple[VoxelVolume, Segmentation]:
    """Voxelise the capsule bodies of several people (person id = list position + 1).

    A voxel is occupied when its centre lies inside a capsule (vectorised point-to-segment
    distance over the voxels of each person's bounding box). Overlapping voxels go to the
    person whose capsule surface is deepest. ``bounds`` [2,3] grid corners, metres.
    """
    bounds = np.asarray(bounds, dtype=float)
    shape = np.ceil((bounds[1] - bounds[0]) / voxel_size).astype(int)
    best = np.full(tuple(shape), np.inf, dtype=np.float32)
    label = np.zeros(tuple(shape), dtype=np.int16)
    for pid, (sk, par) in enumerate(zip(skeletons, params, strict=True), start=1):
        a, b, r, _ = sk.capsules(np.asarray(par, dtype=float))
        lo = np.floor((np.minimum(a, b).min(0) - r.max() - bounds[0]) / voxel_size).astype(int)
        hi = np.ceil((np.maximum(a, b).max(0) + r.max() - bounds[0]) / voxel_size).astype(int)
        lo, hi = np.clip(lo, 0, shape), np.clip(hi, 0, shape)
        ix = np.stack(np.meshgrid(*[np.arange(lo[k], hi[k]) for k in range(3)],
                                  indexing="ij"), -1).reshape(-1, 3)
        pts = bounds[0] + (ix + 0.5) * voxel_size
        d = point_segment_distance(pts, a, b) - r  # [M,B]
        depth = d.min(axis=1)
        cur = best[tuple(ix.T)]
        take = (depth <= 0) & (depth < cur)
        best[tuple(ix[take].T)] = depth[take]
        label[tuple(ix[take].T)] = pid
    occ = label > 0
    vol = VoxelVolume.from_dense(occ, bounds[0], voxel_size)
    seg = Segmentation(label[occ], tuple(range(1, len(skeletons) + 1)))
    return vol, seg


def skeleton_blobs(skeletons: list[Skeleton], params: list[np.ndarray]) -> list[Blob3D]:
    """Ground-truth 3D blobs (one per part and person) from ``Skeleton.blob_points``."""
    out = []
    for pid, (sk, par) in enumerate(zip(skeletons, params, strict=True), start=1):
        pts = sk.blob_points(np.asarray(par, dtype=float))
        for k, part in enumerate(PARTS):
            kind = "shoe" if part.endswith("foot") else "skin"
            out.append(Blob3D(position=pts[k], part=part, persons={pid}, kind=kind))
    return out
