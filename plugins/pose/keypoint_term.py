"""Keypoint reprojection term of the particle filter's likelihood (issue 17, item 5).

Where the frame has 2D detector keypoints (``MultiViewFrame.keypoints``: the take's
OpenPose / RTMPose files, or the studio's synthetic detector), each person's cost of a
level adds, for the joints of that level which the keypoints name (torso level:
shoulders and hips; an arm: elbow and wrist; a leg: knee and ankle)::

    weight * sum_{v,j} c_vj rho(|pi_v(X_j + R_j o_j) - x_vj| / sigma_px) / sum_{v,j} c_vj

over the views v where a detected 2D person was assigned to the person and the joints j
found there with confidence c_vj >= ``min_confidence``: ``pi_v`` is view v's projection
(with distortion), ``X_j``, ``R_j`` the skeleton joint's position and frame, ``o_j`` the
detector point's offset from the skeleton joint in that frame, and
``rho(r) = huber(min(r, TRUNCATE), HUBER_K)`` (quadratic up to ``HUBER_K`` sigmas,
linear beyond, constant from ``TRUNCATE`` sigmas: a wrong person's limb or a left/right
inversion in one view pulls with a bounded force, and not at all once far off). No
keypoints, or no assigned detection: the term is 0 (absent), so the costs are today's.

*Which detection is whose.* The detector's person indices mean nothing across views or
frames. Per view, the frame's detected 2D persons are assigned to the 3D persons by the
Hungarian method (scipy ``linear_sum_assignment``) on the mean pixel distance between the
detection's points and the projection of the person's *anchors*: the person's previous
pose estimate (its joints, per detector name) when they are tracked, else their 3D blobs
of this frame (face -> nose / eyes / ears, hands -> wrists, feet -> ankles, matched to
either side: the blob stage's sides come from geometry). A pair farther than
``gate_px`` (or with fewer than two common points) is not made: a false-positive person,
a bystander or another person's detection is not used.

*Detector points vs skeleton joints* (``OFFSETS``, overridable by ``offsets``). A
detector's hip is where the annotators of its training set put the hip (for COCO, on the
outside of the hip as seen in the image), not necessarily the skeleton's hip joint (a
functional hip centre); shoulders likewise. On the studio, the synthetic detector
(``plugins.dataset.keypoint_synth.ANATOMY``) projects the skeleton's own joint centres
for all twelve points (offset (0, 0, 0): it models no anatomical offset), and measured
that way (noise-free synthetic keypoints triangulated from the 8 views against the
ground-truth joints, ``experiments/keypoint_term.py --offsets 8``: 64 samples per joint
over the four sequences) every offset is 0.00 mm (largest distance < 0.005 mm). So
``OFFSETS`` is zero for all twelve joints, and on the studio the term scores the joint
centres themselves. For a real detector give ``offsets`` (metres, in the skeleton
joint's frame: x forward, y left, z up at rest) from your own calibration, e.g. the mean
of triangulated keypoints minus marker-based joint centres in those frames.

*Weight* (``pose.keypoint_weight``): ``auto`` (the default) is ``AUTO_WEIGHT`` = 1, which
only acts where the frame has keypoints; without keypoints the costs are bit for bit
those without the term. Measured on the four studio sequences with the synthetic
detector's default errors (``experiments/results/keypoint_term.md``): with weight 1 and
``sigma_px`` 6 the MPJPE drops on every sequence, plugin and camera count run (mean of
the four sequences, 8 cameras: keypoint blobs 32.5 -> 21.5 mm, colour blobs 29.1 ->
21.6 mm; 4 cameras: 79.4 -> 36.1 mm and 144.3 -> 35.3 mm), so ``auto`` turns it on.

Vectorised over particles, joints and views (one projection batch over the views, no
Python loop over particles).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from framework.errors import ConfigError
from framework.geometry import CameraRig, camera_pixels
from framework.keypoints import format_index
from framework.skeleton import JOINT_NAMES, JOINT_PARENTS
from plugins.pose.terms import weight_number

DEFAULT_JOINTS: tuple[str, ...] = tuple(
    f"{s}_{j}" for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
    for s in ("left", "right"))
"""The detector points the term may use (COCO-17 / HALPE-26 / BODY_25 names, which are
also the skeleton's joint names)."""

GROUP_JOINTS: dict[str, tuple[str, ...]] = {
    "torso": ("left_shoulder", "right_shoulder", "left_hip", "right_hip"),
    "right_arm": ("right_elbow", "right_wrist"),
    "left_arm": ("left_elbow", "left_wrist"),
    "right_leg": ("right_knee", "right_ankle"),
    "left_leg": ("left_knee", "left_ankle"),
}
"""The joints each particle-filter group moves (the shoulders and hips hang from the
torso DOFs; the limb levels start from them)."""

OFFSETS: dict[str, tuple[float, float, float]] = {n: (0.0, 0.0, 0.0) for n in DEFAULT_JOINTS}
"""Detector point minus skeleton joint, metres in the joint's frame; measured on the
studio (module doc): zero."""

HUBER_K = 3.0  # sigmas: quadratic below, linear above (like the blob term's blob_cap)
TRUNCATE = 10.0  # sigmas: the cost is constant beyond (a wrong limb pulls no more)
AUTO_WEIGHT = 1.0  # ``weight: auto``: on where there are keypoints (measured: module doc)

_CHEST = JOINT_NAMES.index("chest")

# blob part -> the detector points it anchors (either side; ``assign``)
_BLOB_ANCHORS = {"face": ("nose", "left_eye", "right_eye", "left_ear", "right_ear"),
                 "right_hand": ("right_wrist", "left_wrist"),
                 "left_hand": ("right_wrist", "left_wrist"),
                 "right_foot": ("right_ankle", "left_ankle"),
                 "left_foot": ("right_ankle", "left_ankle")}


@dataclass
class PersonKeypoints:
    """The detections assigned to one person in one frame.

    Attributes:
        views: [V] camera indices with an assigned detection.
        xy: [V,J,2] pixels of the term's joints (``KeypointTerm.joints`` order).
        conf: [V,J] confidence; 0 where the point is missing or below min_confidence.
        detection: [V] the detector's person index in each of those views.
    """

    views: np.ndarray
    xy: np.ndarray
    conf: np.ndarray
    detection: np.ndarray


def keypoint_weight(value: str | float | None) -> float:
    """The term's weight from the config value (``auto`` or a number >= 0)."""
    if value is None:
        return 0.0
    if value == "auto":
        return AUTO_WEIGHT
    return weight_number(value, "keypoint_weight")


class KeypointTerm:
    """The keypoint reprojection cost of the particle filter's groups (module doc).

    Args:
        weight: ``auto`` (``AUTO_WEIGHT``) or a number >= 0 (0: off; the costs are
            exactly those without the term).
        sigma_px: pixel scale of the residual.
        joints: the detector points used (a subset of ``DEFAULT_JOINTS``; None = all).
        offsets: {joint: [3] metres} detector point minus skeleton joint in the joint's
            frame (missing joints: ``OFFSETS``).
        gate_px: a detection farther than this (mean pixel distance to the person's
            projected anchors) is not assigned to the person.
        min_confidence: keypoints below this confidence are ignored.
    """

    def __init__(self, weight: str | float = "auto", sigma_px: float = 6.0,
                 joints: Sequence[str] | None = None,
                 offsets: Mapping[str, Sequence[float]] | None = None,
                 gate_px: float = 60.0, min_confidence: float = 0.3) -> None:
        self.weight = keypoint_weight(weight)
        self.sigma_px = float(sigma_px)
        if not self.sigma_px > 0:
            raise ConfigError(f"pose.keypoint_sigma_px must be > 0, got {sigma_px}")
        self.joints = tuple(DEFAULT_JOINTS if joints is None else joints)
        bad = [j for j in self.joints if j not in DEFAULT_JOINTS]
        if bad:
            raise ConfigError(f"pose.keypoint_joints: unknown {bad}; use some of "
                              f"{', '.join(DEFAULT_JOINTS)}")
        off = dict(OFFSETS)
        for k, v in dict(offsets or {}).items():
            if k not in DEFAULT_JOINTS or len(v) != 3:
                raise ConfigError(f"pose.keypoint_offsets: {k!r} must be one of "
                                  f"{', '.join(DEFAULT_JOINTS)} with 3 numbers (metres)")
            off[k] = tuple(float(x) for x in v)
        self.offsets = np.array([off[j] for j in self.joints], dtype=np.float64)  # [J,3]
        self.gate_px = float(gate_px)
        self.min_confidence = float(min_confidence)
        self._skel = np.array([JOINT_NAMES.index(j) for j in self.joints])
        self._group = {g: np.array([i for i, j in enumerate(self.joints) if j in names],
                                   dtype=np.intp)
                       for g, names in GROUP_JOINTS.items()}
        self.obs: dict[int, PersonKeypoints] = {}
        self._cache: dict[tuple[int, str], tuple | None] = {}
        self.rig: CameraRig | None = None

    @property
    def active(self) -> bool:
        return self.weight > 0

    # ------------------------------------------------------------------ assignment
    def assign(self, result: Any, states: Mapping[int, Any], rig: CameraRig,
               persons: Sequence[int]) -> None:
        """Per view, the frame's detected 2D persons assigned to ``persons`` (module doc);
        stored in ``obs``. ``result``: the ``FrameResult`` (its keypoints and 3D blobs);
        ``states``: {person: state with ``sk``, ``params``, ``away``} (the particle
        filter's); a person with no usable state is anchored on their blobs."""
        self.obs = {}
        self._cache = {}
        self.rig = rig
        kp = getattr(result.frame, "keypoints", None)
        if not self.active or kp is None or not len(kp.views):
            return
        from scipy.optimize import linear_sum_assignment

        idx = format_index(kp.format)
        blobs3d = result.blobs.blobs3d if getattr(result, "blobs", None) is not None else None
        anchors = {p: self._anchors(p, states.get(p), blobs3d, idx) for p in persons}
        anchors = {p: a for p, a in anchors.items() if a is not None}
        if not anchors:
            return
        ids = list(anchors)
        col = np.array([idx.get(j, -1) for j in self.joints])
        got: dict[int, list[tuple[int, np.ndarray, np.ndarray, int]]] = {p: [] for p in ids}
        valid = getattr(result.frame, "valid_views", None)
        for v, people in enumerate(kp.views):
            if not people or (valid is not None and not valid[v]):
                continue
            dets = np.stack([np.asarray(d, dtype=np.float64) for d in people])  # [D,K,3]
            cost = np.stack([self._distance(rig[v], anchors[p], dets) for p in ids])  # [P,D]
            big = np.where(np.isfinite(cost), cost, 1e9)
            rows, cols = linear_sum_assignment(big)
            for r, c in zip(rows, cols, strict=True):
                if not cost[r, c] <= self.gate_px:
                    continue
                d = dets[c]
                ok = col >= 0
                xy = np.zeros((len(self.joints), 2))
                cf = np.zeros(len(self.joints))
                xy[ok] = d[col[ok], :2]
                cf[ok] = d[col[ok], 2]
                cf[cf < self.min_confidence] = 0.0
                if cf.any():
                    got[ids[r]].append((v, xy, cf, int(c)))
        for p, rows_ in got.items():
            if rows_:
                self.obs[p] = PersonKeypoints(
                    np.array([r[0] for r in rows_]), np.stack([r[1] for r in rows_]),
                    np.stack([r[2] for r in rows_]), np.array([r[3] for r in rows_]))

    def _anchors(self, p: int, st: Any, blobs3d: Any, idx: Mapping[str, int]
                 ) -> tuple[np.ndarray, np.ndarray] | None:
        """Person p's anchors: 3D points [A,3] and the detector point indices [A,C] each
        may match (-1: padding)."""
        params = getattr(st, "params", None)
        if st is not None and params is not None and not getattr(st, "away", False) \
                and np.all(np.isfinite(params)):
            X = self.joint_positions(st.sk, params[None])[0]  # [J,3]
            have = [i for i, j in enumerate(self.joints) if j in idx]
            if not have:
                return None
            return X[have], np.array([[idx[self.joints[i]]] for i in have])
        from plugins.pose.cues import person_blobs

        pts, cands = [], []
        for part, pos in person_blobs(blobs3d, p).items():
            cand = [idx[n] for n in _BLOB_ANCHORS.get(part, ()) if n in idx]
            if cand:
                pts.append(np.asarray(pos, dtype=np.float64))
                cands.append(cand)
        if not pts:
            return None
        width = max(len(c) for c in cands)
        return np.stack(pts), np.array([c + [-1] * (width - len(c)) for c in cands])

    def _distance(self, cam: Any, anchors: tuple[np.ndarray, np.ndarray], dets: np.ndarray
                  ) -> np.ndarray:
        """[D] mean pixel distance of detections [D,K,3] to the projected anchors (the
        nearest of each anchor's candidate points; inf: fewer than two common points,
        or one anchor only and not found)."""
        X, cand = anchors
        uv = cam.project(X)  # [A,2]
        pts = dets[:, np.maximum(cand, 0)]  # [D,A,C,3]
        d = np.linalg.norm(pts[..., :2] - uv[None, :, None], axis=-1)  # [D,A,C]
        d[(pts[..., 2] < max(self.min_confidence, 1e-9)) | (cand < 0)[None]] = np.inf
        best = d.min(axis=2)  # [D,A]; NaN where the anchor is behind the camera
        dist = np.where(np.isfinite(best), best, np.nan)
        n = np.sum(np.isfinite(dist), axis=1)
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(np.where(n[:, None] > 0, dist, 0.0), axis=1)
        need = min(2, len(X))
        return np.where(n >= need, mean, np.inf)

    # ------------------------------------------------------------------ cost
    def joint_positions(self, sk: Any, params: np.ndarray, body: Any = None,
                        joints: np.ndarray | None = None) -> np.ndarray:
        """[n,len(joints),3] world positions (m) of the detector points ``joints``
        (indices into ``self.joints``; None = all) for params [n,33]: the skeleton
        joints plus ``offsets`` in their frames. ``body`` (a ``BodyModel``): its
        restricted forward kinematics (cheaper), else ``sk.forward_frames``."""
        sel = np.arange(len(self.joints)) if joints is None else np.asarray(joints)
        sj = self._skel[sel]
        off = self.offsets[sel]
        if body is not None and hasattr(body, "frames"):
            rots, poss = body.frames(params, sj)
            pos = np.stack([poss[j] for j in sj]).transpose(2, 0, 1)  # [n,J,3]
            if not off.any():
                return pos
            rot = np.stack([rots[j] for j in sj]).transpose(3, 0, 1, 2)  # [n,J,3,3]
        else:
            R, T = sk.forward_frames(params)
            pos, rot = T[:, sj], R[:, sj]
            if not off.any():
                return pos
        return pos + np.einsum("njab,jb->nja", rot, off)

    def _group_positions(self, body: Any, params: np.ndarray, group: str, sel: np.ndarray
                         ) -> np.ndarray:
        """[n,J,3] the group's detector points; where the offsets are zero, the cheap way
        with ``BodyModel.frames`` (the same bits as ``joint_positions``): the shoulders and
        hips hang at fixed offsets from the chest / pelvis frames, so only those frames
        are computed (with ``BodyModel.frames``' arithmetic); a limb's frames are asked
        together with the chest's, so that the frames the level does not move are the
        ones ``BodyModel.evaluate`` keeps from the previous round (no recomputation)."""
        if self.offsets[sel].any() or not hasattr(body, "frames"):
            return self.joint_positions(body.sk, params, body, sel)
        sj = self._skel[sel]
        if group != "torso":
            rots, poss = body.frames(params, np.append(sj, _CHEST))
            return np.stack([poss[j] for j in sj]).transpose(2, 0, 1)
        parents = np.array([JOINT_PARENTS[j] for j in sj])
        rots, poss = body.frames(params, parents)
        out = []
        offsets = body.sk.offsets
        for j, par in zip(sj.tolist(), parents.tolist(), strict=True):
            pj = poss[par].copy()  # p_j = p_parent + R_parent @ offset_j, as BodyModel.frames
            tmp = np.empty_like(pj)
            for k in np.flatnonzero(offsets[j]).tolist():
                np.multiply(rots[par][:, k], offsets[j, k], out=tmp)
                pj += tmp
            out.append(pj)
        return np.stack(out).transpose(2, 0, 1)

    def _views(self, person: int, group: str) -> tuple | None:
        """The group's observations of ``person`` this frame, cached: (R [V,3,3],
        t [V,3], K [V,3,3], dist [V,5], xy [V,J,2], weights [V,J], joints [J])."""
        k = (person, group)
        if k not in self._cache:
            obs, sel = self.obs.get(person), self._group.get(group)
            self._cache[k] = None
            if obs is not None and sel is not None and len(sel) and self.rig is not None:
                conf = obs.conf[:, sel]
                keep = conf.any(axis=1)
                if keep.any():
                    cams = [self.rig[int(v)] for v in obs.views[keep]]
                    conf = conf[keep]
                    self._cache[k] = (np.stack([c.R for c in cams]),
                                      np.stack([c.t for c in cams])[:, None],
                                      np.stack([c.K for c in cams]),
                                      np.stack([c.dist for c in cams]),
                                      obs.xy[keep][:, sel][:, None], conf / conf.sum(), sel)
        return self._cache[k]

    def cost(self, person: int, body: Any, params: np.ndarray, group: str
             ) -> np.ndarray | None:
        """[n] term of ``group``'s joints for particles params [n,33]; None when the term
        does not apply (no keypoints assigned, or no joint of the group seen)."""
        obs = self._views(person, group)
        if obs is None:
            return None
        R, t, K, dist, xy, w, sel = obs
        X = self._group_positions(body, params, group, sel)  # [n,J,3]
        n, J = X.shape[:2]
        pc = X.reshape(1, n * J, 3) @ R.transpose(0, 2, 1) + t  # [V,nJ,3]
        uv, _ = camera_pixels(pc, K, dist)
        r = np.linalg.norm(uv.reshape(len(R), n, J, 2) - xy, axis=-1)  # [V,n,J]
        r = np.fmin(r / self.sigma_px, TRUNCATE)  # NaN (behind a camera) -> TRUNCATE
        rho = np.where(r <= HUBER_K, r * r, HUBER_K * HUBER_K + 2.0 * HUBER_K * (r - HUBER_K))
        return self.weight * np.einsum("vnj,vj->n", rho, w)

    def applies(self, person: int, group: str) -> bool:
        """Whether :meth:`add` changes ``group``'s costs of ``person`` this frame."""
        return self.active and self._views(person, group) is not None

    def add(self, cost: np.ndarray, person: int, body: Any, params: np.ndarray,
            group: str) -> np.ndarray:
        """``cost`` [n] plus the term (the same array, untouched, when it does not apply)."""
        if not self.active:
            return cost
        c = self.cost(person, body, params, group)
        return cost if c is None else cost + c

