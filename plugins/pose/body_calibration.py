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

The Jacobian is a forward difference: the pose columns as one batch of poses through one
skeleton, the scale columns one rebuilt skeleton each. About 0.2-0.5 s per person, once.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from framework.data import PARTS
from framework.skeleton import N_DOF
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
                 blob_sigma: float, prior_sigma: float, params: np.ndarray | None = None,
                 gate: float = np.inf, stature: float | None = None) -> None:
        self.height, self.base_scale = sk.height, dict(sk.segment_scale)
        self.stature = None if stature is None else float(stature)
        self.cues = cues
        self.vs = float(cues.field.voxel_size)
        stride = max(1, int(np.ceil(len(cues.centers) / MAX_VOXELS)))
        self.voxels = cues.centers[::stride]
        self.t = (np.arange(n_per_bone) + 0.5) / n_per_bone
        self.w_fill = 0.0
        self.blob_sigma, self.prior_sigma = float(blob_sigma), float(prior_sigma)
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
        a, b, radii, _ = sk.capsules(X)
        pts = a[:, :, None] + self.t[None, None, :, None] * (b - a)[:, :, None]  # [K,B,n,3]
        depth = np.repeat(0.5 * radii, len(self.t))
        inside = np.maximum(self.cues.field(pts.reshape(len(X), -1, 3)) + depth, 0.0) / self.vs
        d = (point_segment_distance(self.voxels, a, b) - radii[None, None]).min(-1)  # [K,M]
        filled = np.maximum(d, 0.0) / self.vs * self.w_fill
        res = [inside, filled]
        if self.targets or self.face is not None:
            blobs = sk.blob_points(X)
            for k, obs in self.targets:
                res.append((blobs[:, k] - obs) / self.blob_sigma)
            if self.face is not None:
                res.append((blobs[:, 0] - self.face) / self.blob_sigma)
        if self.head is not None:
            res.append((sk.forward(X)[:, self.head_joint] - self.head) / self.blob_sigma)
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
                       stature: float | None = None) -> tuple[Skeleton, np.ndarray]:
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

    Returns:
        (the calibrated skeleton, the pose [33] fitted with it).
    """
    if cues.field is None or cues.empty:
        return sk, np.asarray(params, dtype=float).copy()
    prob = _Problem(sk, cues, face_target, n_per_bone, blob_sigma, prior_sigma, params, gate,
                    stature)
    n_inside = len(sk.radii) * n_per_bone
    prob.w_fill = float(np.sqrt(n_inside / max(len(prob.voxels), 1)))
    logs0 = np.log([float(sk.segment_scale.get(s, 1.0)) for s in SEGMENTS])
    lo = np.concatenate([sk.lower, np.full(len(SEGMENTS), -np.log(max_scale))])
    hi = np.concatenate([sk.upper, np.full(len(SEGMENTS), np.log(max_scale))])
    # strictly inside the bounds (trf freezes a variable that starts on its bound)
    margin = np.minimum(0.02, 0.25 * (hi - lo))
    z0 = np.clip(np.concatenate([params, logs0]), lo + margin, hi - margin)
    eps = 1e-3

    def fun(z: np.ndarray) -> np.ndarray:
        return np.concatenate([prob.shape(prob.skeleton(z[N_DOF:]), z[None, :N_DOF])[0],
                               z[N_DOF:] / prob.prior_sigma])

    def jac(z: np.ndarray) -> np.ndarray:
        step = np.where(z + eps <= hi, eps, -eps)
        sk0 = prob.skeleton(z[N_DOF:])
        X = np.repeat(z[None, :N_DOF], N_DOF + 1, axis=0)
        X[1:] += np.diag(step[:N_DOF])
        R = prob.shape(sk0, X)  # [34, R]
        cols = [((R[1:] - R[0]) / step[:N_DOF, None]).T]
        for s in range(len(SEGMENTS)):
            logs = z[N_DOF:].copy()
            logs[s] += step[N_DOF + s]
            r = prob.shape(prob.skeleton(logs), z[None, :N_DOF])[0]
            cols.append(((r - R[0]) / step[N_DOF + s])[:, None])
        J = np.concatenate(cols, axis=1)
        prior = np.zeros((len(SEGMENTS), len(z)))
        prior[:, N_DOF:] = np.eye(len(SEGMENTS)) / prob.prior_sigma
        return np.concatenate([J, prior], axis=0)

    sol = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", loss="soft_l1",
                        f_scale=1.0, max_nfev=max_nfev)
    return prob.skeleton(sol.x[N_DOF:]), np.clip(sol.x[:N_DOF], sk.lower, sk.upper)
