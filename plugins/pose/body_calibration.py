"""Body calibration: a person's segment proportions fitted to their voxels (no hooks here).

The pose estimators start from a skeleton with the textbook proportions of the person's
stature. Real people differ (the CMU subjects of ``synthetic_cmu_handshake`` have a spine
0.84-0.87 and shins 1.08-1.15 times the textbook length), and a pose search with the wrong
bone lengths trades joint error between the segments: 15-20 cm at the shoulders there.

:func:`calibrate_skeleton` fits, on one frame, the pose (33 DOFs) and the log-scales of
``SEGMENTS`` (``Skeleton.segment_scale``) together by bounded least squares, from the pose
the estimator found with the textbook skeleton. Residuals:

* *inside*: every bone sample point inside the person's voxels, ``max(sdf + depth, 0) /
  voxel`` (``depth`` = half the capsule radius), as in ``voxel_fit``;
* *filled*: every voxel centre (a fixed subsample) explained by the body, ``max(d, 0) /
  voxel`` with ``d`` its distance to the nearest capsule surface, weighted so that both
  shape terms count alike. The inside term alone would be met by any small enough body;
  this one makes the body reach into every limb of the hull. It is robust (soft L1), since
  a visual hull is larger than the body it encloses;
* *blobs*: hands and feet on their observed blobs, the head centre on the refined head (or
  the face blob when it marks the head), ``(point - blob) / blob_sigma``;
* *prior*: ``log(scale) / prior_sigma`` (proportions stay near the textbook ones unless the
  data say otherwise).

Voxels and blobs farther than ``gate`` from the starting pose's body are left out: a hull
carved by few cameras holds ghosts beside the person, and a blob on a skin-coloured wall
a metre away is not a hand; either would stretch the segments to their bounds.

``stature`` (the particle filter passes the person's measured height): one more residual,
``(standing height - stature) / STATURE_SIGMA``, so that the fitted proportions
redistribute that standing height instead of changing it. The stature was measured from the
top of the person's voxels; the *filled* term on a hull much fatter than the body (four
cameras, a background leaking into the silhouettes) would otherwise stretch the spine
and legs toward their bounds, a skeleton taller than the person, whose legs must then
fold to stand in the hull.

:func:`calibrate_frames` fits the same residuals on several frames of the person at
once: the log-scales shared, one pose per frame. A standing frame cannot tell a short
spine on long legs from textbook proportions with the pelvis a few centimetres low (the
CMU subjects: the pelvis 5 cm low on every frame with one-frame proportions); frames where
the knees bend and the legs part can.

The Jacobian is a forward difference: the pose columns as one batch of poses through one
skeleton, the scale columns one rebuilt skeleton each; one forward kinematics serves every
residual of a batch, and with ``kernels="numba"`` the SDF look-ups and the voxel-to-capsule
distances are compiled kernels (``sdf_lookup``, ``capsule_gaps``: the same bits as the
numpy reference). On this project's 2-core machine the four-frame fit of the
``synthetic_handshake`` people (8 cameras, frame 9) takes 1.4 and 1.9 s (numpy reference
4.3 and 7.0 s), once each; about half of it is now the trust-region solver's dense SVDs
(20 of a 2727 x 138 Jacobian, about 28 ms each).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares

from framework.data import PARTS
from framework.skeleton import N_DOF
from plugins.pose import kernels as compiled
from plugins.pose.cues import PersonCues
from plugins.pose.kinematics import Skeleton, point_segment_distance

#: the proportions fitted (``Skeleton.segment_scale`` keys)
SEGMENTS: tuple[str, ...] = ("spine", "thigh", "shin", "upper_arm", "forearm",
                             "shoulder_width")
LIMB_PARTS = ("right_hand", "left_hand", "right_foot", "left_foot")
MAX_VOXELS = 600  # voxel centres in the "filled" term (a fixed stride subsample)
STATURE_SIGMA = 0.005  # metres per unit of the stature residual (nearly a constraint)


class _Problem:
    """Residuals of one person's calibration frame (module docstring)."""

    def __init__(self, sk: Skeleton, cues: PersonCues, face_target: str, n_per_bone: int,
                 blob_sigma: float, params: np.ndarray | None = None,
                 gate: float = np.inf, stature: float | None = None,
                 kernels: str = "numba") -> None:
        self.compiled = kernels == "numba"
        self.height, self.base_scale = sk.height, dict(sk.segment_scale)
        self.stature = None if stature is None else float(stature)
        self.cues = cues
        self.vs = float(cues.field.voxel_size)
        stride = max(1, int(np.ceil(len(cues.centers) / MAX_VOXELS)))
        self.voxels = cues.centers[::stride]
        self.t = (np.arange(n_per_bone) + 0.5) / n_per_bone
        self.w_fill = 0.0
        self.blob_sigma = float(blob_sigma)
        self.targets = [(PARTS.index(p), cues.blobs[p]) for p in LIMB_PARTS if p in cues.blobs]
        self.head = cues.blobs.get("head")
        self.face = None
        if self.head is None and "face" in cues.blobs:
            if face_target == "head":
                self.head = cues.blobs["face"]
            else:
                self.face = cues.blobs["face"]
        self.head_joint = Skeleton.joint_index("head")
        if params is not None and np.isfinite(gate):
            self._gate(sk, np.asarray(params, dtype=float)[None], float(gate))

    def _gate(self, sk: Skeleton, X: np.ndarray, gate: float) -> None:
        """Drop what the starting pose X [1,33] says is not this body: voxels farther
        than ``gate`` from its capsules (ghosts of a hull carved by few cameras, which
        would stretch every segment to its bound) and blobs farther than ``gate`` from
        the pose's own blob points (a hand blob on a skin-coloured wall a metre away
        pulls the arm to it). The pose search fitted that pose to the same cues, so on
        a clean hull nothing is dropped."""
        a, b, radii, _ = sk.capsules(X)
        d = (point_segment_distance(self.voxels, a, b) - radii[None, None]).min(-1)[0]
        if (d > gate).any() and (d <= gate).any():
            self.voxels = self.voxels[d <= gate]
        blobs = sk.blob_points(X)[0]
        self.targets = [(k, o) for k, o in self.targets
                        if np.linalg.norm(blobs[k] - o) <= gate]
        if self.face is not None and np.linalg.norm(blobs[0] - self.face) > gate:
            self.face = None
        if self.head is not None and np.linalg.norm(
                sk.forward(X)[0, self.head_joint] - self.head) > gate:
            self.head = None

    def skeleton(self, logs: np.ndarray) -> Skeleton:
        scale = dict(self.base_scale)
        for name, v in zip(SEGMENTS, logs, strict=True):
            scale[name] = float(np.exp(v))
        return Skeleton(height=self.height, segment_scale=scale)

    def shape(self, sk: Skeleton, X: np.ndarray) -> np.ndarray:
        """[K,R] pose-dependent residuals of poses X [K,33] for skeleton sk."""
        # one forward kinematics for every residual
        if self.compiled:
            frames = compiled.skeleton_frames(sk, X)
            (a, b), radii = compiled.skeleton_capsules(sk, frames), sk.radii
        else:
            frames = sk.forward_frames(X)
            a, b, radii, _ = sk.capsules(X, frames)
        pts = a[:, :, None] + self.t[None, None, :, None] * (b - a)[:, :, None]  # [K,B,n,3]
        depth = np.repeat(0.5 * radii, len(self.t))
        pts = pts.reshape(len(X), -1, 3)
        if self.compiled:
            field = self.cues.field
            sdf = compiled.sdf_lookup(pts.reshape(-1, 3), field.sdf, field.origin,
                                      float(field.voxel_size), field._hi).reshape(len(X), -1)
            d = compiled.capsule_gaps(self.voxels, a, b, radii)  # [K,M]
        else:
            sdf = self.cues.field(pts)
            d = (point_segment_distance(self.voxels, a, b) - radii[None, None]).min(-1)
        inside = np.maximum(sdf + depth, 0.0) / self.vs
        filled = np.maximum(d, 0.0) / self.vs * self.w_fill
        res = [inside, filled]
        if self.targets or self.face is not None:
            blobs = compiled.skeleton_blobs(sk, frames) if self.compiled else \
                sk.blob_points(X, frames)
            for k, obs in self.targets:
                res.append((blobs[:, k] - obs) / self.blob_sigma)
            if self.face is not None:
                res.append((blobs[:, 0] - self.face) / self.blob_sigma)
        if self.head is not None:
            res.append((frames[1][:, self.head_joint] - self.head) / self.blob_sigma)
        if self.stature is not None:  # pose-independent: one column for every pose
            res.append(np.full((len(X), 1), (standing_height(sk) - self.stature)
                               / STATURE_SIGMA))
        return np.concatenate(res, axis=1)


def standing_height(sk: Skeleton) -> float:
    """Head top above the soles in the rest pose, metres (``height`` for the textbook
    proportions)."""
    chain = [Skeleton.joint_index(j) for j in ("spine", "chest", "neck", "head", "head_top")]
    return float(sk.rest_pelvis_height + sk.offsets[chain, 2].sum())


def calibrate_skeleton(sk: Skeleton, params: np.ndarray, cues: PersonCues,
                       face_target: str = "head", n_per_bone: int = 4,
                       blob_sigma: float = 0.05, prior_sigma: float = 0.1,
                       max_scale: float = 1.3, max_nfev: int = 40, gate: float = 0.3,
                       stature: float | None = None, kernels: str = "numba"
                       ) -> tuple[Skeleton, np.ndarray]:
    """Fit the proportions ``SEGMENTS`` of ``sk`` and the pose together on one frame.

    Args:
        sk: the person's skeleton (its stature and any other segment scales are kept).
        params: [33] the pose found with ``sk`` on this frame (the starting point).
        cues: the person's cues of the frame; needs ``field`` (the voxel SDF).
        face_target: what the face blob marks (``head`` centre or ``face`` point).
        blob_sigma: metres per unit of blob residual.
        prior_sigma: std of the log-scale prior.
        max_scale: bounds of each scale, [1 / max_scale, max_scale].
        max_nfev: least-squares iterations.
        gate: voxels and blobs farther than this from the starting pose's body (its
            capsules, its blob points), metres, are not this person's (``_Problem._gate``;
            inf = keep all).
        stature: metres; the fitted skeleton keeps this standing height (module
            docstring); None = free (the proportions change it).
        kernels: ``numba`` (the residuals' distance look-ups by the compiled kernels of
            ``plugins.pose.kernels``) or ``numpy`` (the reference); the same bits.

    Returns:
        (the calibrated skeleton, the pose [33] fitted with it).
    """
    sk, poses = calibrate_frames(sk, [params], [cues], face_target, n_per_bone, blob_sigma,
                                 prior_sigma, max_scale, max_nfev, gate, stature, kernels)
    return sk, poses[0]


def calibrate_frames(sk: Skeleton, params: Sequence[np.ndarray], cues: Sequence[PersonCues],
                     face_target: str = "head", n_per_bone: int = 4,
                     blob_sigma: float = 0.05,
                     prior_sigma: float | Mapping[str, float] = 0.1,
                     max_scale: float = 1.3, max_nfev: int = 40, gate: float = 0.3,
                     stature: float | None = None, kernels: str = "numba"
                     ) -> tuple[Skeleton, list[np.ndarray]]:
    """Fit the proportions ``SEGMENTS`` of ``sk`` and F poses together on F frames of one
    person (``calibrate_skeleton``'s arguments, one pose [33] and one cues per frame):
    the proportions are shared, each frame keeps its own pose. One frame cannot tell a
    long spine on short legs from the reverse when the legs stand together; frames
    where the knees bend and the legs part can. Frames without a field are left out.
    ``prior_sigma`` may be one std for all segments or one per ``SEGMENTS`` name.

    Returns:
        (the calibrated skeleton, the F poses [33] fitted with it; a frame left out keeps
        its starting pose).
    """
    poses = [np.asarray(x, dtype=float).copy() for x in params]
    used = [f for f, c in enumerate(cues) if c.field is not None and not c.empty]
    if not used:
        return sk, poses
    # the stature residual once (it does not depend on the poses)
    probs = [_Problem(sk, cues[f], face_target, n_per_bone, blob_sigma, poses[f], gate,
                      stature if k == 0 else None, kernels) for k, f in enumerate(used)]
    if isinstance(prior_sigma, Mapping):
        sigma = np.array([float(prior_sigma[name]) for name in SEGMENTS])
    else:
        sigma = np.full(len(SEGMENTS), float(prior_sigma))
    n_inside = len(sk.radii) * n_per_bone
    for prob in probs:
        prob.w_fill = float(np.sqrt(n_inside / max(len(prob.voxels), 1)))
    F, S = len(used), len(SEGMENTS)
    logs0 = np.log([float(sk.segment_scale.get(s, 1.0)) for s in SEGMENTS])
    lo = np.concatenate([np.tile(sk.lower, F), np.full(S, -np.log(max_scale))])
    hi = np.concatenate([np.tile(sk.upper, F), np.full(S, np.log(max_scale))])
    # strictly inside the bounds (trf freezes a variable that starts on its bound)
    margin = np.minimum(0.02, 0.25 * (hi - lo))
    z0 = np.clip(np.concatenate([poses[f] for f in used] + [logs0]), lo + margin, hi - margin)
    eps = 1e-3
    pose_cols = [slice(f * N_DOF, (f + 1) * N_DOF) for f in range(F)]
    logs_at = slice(F * N_DOF, None)

    def residuals(sk_: Skeleton, z: np.ndarray) -> list[np.ndarray]:
        return [prob.shape(sk_, z[None, cols])[0]
                for prob, cols in zip(probs, pose_cols, strict=True)]

    def fun(z: np.ndarray) -> np.ndarray:
        return np.concatenate(residuals(probs[0].skeleton(z[logs_at]), z)
                              + [z[logs_at] / sigma])

    def jac(z: np.ndarray) -> np.ndarray:
        step = np.where(z + eps <= hi, eps, -eps)
        sk0 = probs[0].skeleton(z[logs_at])
        base, blocks = [], []
        for prob, cols in zip(probs, pose_cols, strict=True):
            # the pose columns: one batch of poses through one skeleton
            X = np.repeat(z[None, cols], N_DOF + 1, axis=0)
            X[1:] += np.diag(step[cols])
            R = prob.shape(sk0, X)  # [34, R]
            base.append(R[0])
            blocks.append(((R[1:] - R[0]) / step[cols, None]).T)
        r0 = np.concatenate(base)
        J = np.zeros((len(r0) + S, len(z)))
        row = 0
        for cols, block in zip(pose_cols, blocks, strict=True):
            J[row:row + len(block), cols] = block
            row += len(block)
        for s in range(S):  # the scale columns: one rebuilt skeleton each
            logs = z[logs_at].copy()
            logs[s] += step[F * N_DOF + s]
            r = np.concatenate(residuals(probs[0].skeleton(logs), z))
            J[:row, F * N_DOF + s] = (r - r0) / step[F * N_DOF + s]
        J[row:, F * N_DOF:] = np.diag(1.0 / sigma)
        return J

    sol = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", loss="soft_l1",
                        f_scale=1.0, max_nfev=max_nfev)
    for f, cols in zip(used, pose_cols, strict=True):
        poses[f] = np.clip(sol.x[cols], sk.lower, sk.upper)
    return probs[0].skeleton(sol.x[logs_at]), poses
