"""Voxel fit: the skeleton fitted to the person's voxels by bounded least squares.

Per person and frame, ``scipy.optimize.least_squares`` (trust region reflective, bounds =
the joint limits) minimises, from the previous frame's pose:

* bone points inside the person's voxels: ``max(sdf(x) + depth, 0) / voxel`` per bone point,
  ``sdf`` the signed distance field of the person's voxels (trilinear, metres, negative
  inside; or, with ``distance: kdtree``, the distance to the nearest voxel centre from
  ``VoxelVolume.nearest`` minus half a voxel), ``depth = depth_fraction * capsule radius``;
* blob terms: ``sqrt(blob_weight) * (blob point - observed blob) / blob_sigma`` for the face,
  hands and feet of the person's observed blobs (a foot blob on the floor within 0.3 m of
  another person's last foot is dropped: ``cues.drop_contested_feet``);
* a weak prior toward the previous frame: ``sqrt(prior_weight) * (theta - theta_prev)``.

The Jacobian is a forward difference evaluated as one batch of 34 poses. The loss is
robust (``loss``, default soft_l1) so that a wrong blob does not drag a limb away. First
frame (or after a person had no voxels): the particle filter's initialisation (upright at
the torso centroid, yaw from the blobs); both facing directions are fitted and the lower
cost kept. Prediction as in the particle filter (the root follows the horizontal motion of
the trunk voxels' centroid). Heights as in the particle filter (``heights`` or the top of
the voxels); proportions calibrated on the person's first frame, and with
``calibrate_frames`` > 1 once more on that many spaced frames together, as there.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.optimize import least_squares

from framework.data import PARTS, PersonPose, VoxelVolume
from framework.errors import ConfigError
from framework.registry import hookimpl
from framework.skeleton import DOF_GROUPS, N_DOF
from framework.stages import FrameResult
from plugins.pose.base import JointSamples, PersonPoseStage
from plugins.pose.body_calibration import calibrate_skeleton
from plugins.pose.body_model import (
    HEAD,
    LIMB_CAPSULES,
    LIMB_PART,
    TORSO_CAPSULES,
    BodyModel,
    capsule_indices,
)
from plugins.pose.cues import (
    PersonCues,
    add_refined_head,
    drop_contested_feet,
    other_people_feet,
    person_cues,
    resolve_sides,
)
from plugins.pose.export import write_sequence
from plugins.pose.initialisation import estimate_height, initial_params, torso_centroid
from plugins.pose.kinematics import Skeleton


class VoxelFitPose(PersonPoseStage):
    """Bounded least-squares fit of the skeleton to the person's voxels and blobs.

    Args:
        distance: ``field`` (signed distance field, trilinear) or ``kdtree`` (Open3D
            nearest voxel centre).
        points_per_bone: bone sample points per capsule.
        depth_fraction: required depth of a bone point inside the voxels, in capsule radii.
        blob_sigma, blob_weight: blob residual scale (m) and weight.
        prior_weight: weight of the pull toward the previous frame's pose (per radian/metre).
        loss, f_scale: scipy robust loss and its scale.
        max_nfev: function evaluations per fit.
        heights: person statures [P] in metres (null = estimate from the voxels).
        field_margin: empty voxels around a person's box in the distance field.
        face_target: ``head`` (face blob = head centre, the synthetic studio's whole-skin
            head) or ``face`` (the face point in front of the head, real faces).
        head_refine: Hough-refined head centre (as in the particle filter) instead of the
            face blob, from the person's second frame on (needs the skeleton's size).
        calibrate, calibrate_prior: fit the person's segment proportions on their first
            frame (``plugins.pose.body_calibration``) and the std of its log-scale prior.
        seed: unused (the fit is deterministic); accepted for the common interface.
    """

    def __init__(self, distance: Literal["field", "kdtree"] = "field", points_per_bone: int = 4,
                 depth_fraction: float = 0.5, blob_sigma: float = 0.05,
                 blob_weight: float = 1.0, prior_weight: float = 0.05,
                 loss: Literal["linear", "soft_l1", "huber", "cauchy", "arctan"] = "soft_l1",
                 f_scale: float = 2.0, max_nfev: int = 20, **cues: Any) -> None:
        super().__init__(**cues)  # heights, field_margin, face_target, head_refine, seed
        self.set_requires(self.head_refine)
        if distance not in ("field", "kdtree"):
            raise ConfigError(f"pose.distance must be field or kdtree, got {distance!r}")
        if loss not in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
            raise ConfigError(f"pose.loss {loss!r} is not a scipy least_squares loss")
        self.distance = distance
        self.points_per_bone = int(points_per_bone)
        self.depth_fraction = float(depth_fraction)
        self.blob_sigma = float(blob_sigma)
        self.blob_weight = float(blob_weight)
        self.prior_weight = float(prior_weight)
        self.loss = loss
        self.f_scale = float(f_scale)
        self.max_nfev = int(max_nfev)
        self.reset()

    def reset(self) -> None:
        self.skeletons: dict[int, Skeleton] = {}
        self.calibrated: set[int] = set()  # persons whose proportions are fitted
        self._joint: dict[int, JointSamples] = {}  # frames for the joint fit, until made
        self.bodies: dict[int, BodyModel] = {}
        self.params: dict[int, np.ndarray | None] = {}
        self.centroids: dict[int, np.ndarray] = {}
        self.history: dict[int, list[np.ndarray]] = {}
        self.present_history: dict[int, list[bool]] = {}  # per frame of ``history``
        self.away: set[int] = set()  # absent on the last frame: re-initialise when back
        self.frames: list[int] = []

    def __call__(self, result: FrameResult) -> list[PersonPose]:
        self.timings = {"cues": 0.0, "fit": 0.0}
        out = []
        masks = self.person_masks(result) if self.head_refine else None
        persons = range(1, int(self.info.num_persons) + 1)
        others = other_people_feet({p: (self.skeletons[p], x) for p, x in self.params.items()
                                    if x is not None and p not in self.away}, persons)
        for p in persons:
            t0 = time.perf_counter()
            # calibration (on the person's first frame) needs the field
            first = self.calibrate and (p not in self.calibrated or p in self._joint)
            cues = person_cues(result, p, self.distance == "field" or first, False,
                               self.field_margin)
            if self.head_refine and p in self.skeletons:
                add_refined_head(cues, self.rig, masks, self.skeletons[p])
            # two people's shoes toe to toe make one blob that is neither's
            cues = replace(cues, blobs=drop_contested_feet(cues.blobs, others[p]))
            t1 = time.perf_counter()
            out.append(self._track(p, cues, result, self.present(result, p, not cues.empty)))
            self.timings["cues"] += (t1 - t0) * 1e3
            self.timings["fit"] += (time.perf_counter() - t1) * 1e3
        self.frames.append(int(result.frame.index))
        return out

    def finish(self, out_dir: Path) -> None:
        write_sequence(Path(out_dir), self.skeletons, self.history, self.frames,
                       float(getattr(self.info, "fps", 30.0) or 30.0), "voxel_fit",
                       self.present_history)

    def person_skeletons(self) -> dict[int, Skeleton]:
        return dict(self.skeletons)

    # ------------------------------------------------------------------ per person
    def _track(self, p: int, cues: PersonCues, result: FrameResult, here: bool = True
               ) -> PersonPose:
        """One person's fit this frame; ``here`` False (absent, ``present``) or no
        voxels: the last pose is held and the frame marked (``PersonPose.present``)."""
        if p not in self.skeletons:
            if cues.empty or not here:
                return PersonPose(p, np.full(N_DOF, np.nan), np.full((15, 3), np.nan),
                                  present=False)
            h = None
            if self.heights is not None and p - 1 < len(self.heights):
                h = self.heights[p - 1]
            sk = Skeleton(height=float(h if h is not None else estimate_height(cues)))
            self.skeletons[p] = sk
            self.bodies[p] = BodyModel(sk, self.points_per_bone, self.face_target)
            self.params[p] = None
            self.history[p] = [np.full(N_DOF, np.nan) for _ in self.frames]
            self.present_history[p] = [False for _ in self.frames]
        sk = self.skeletons[p]
        prev = self.params[p]
        if cues.empty or not here:
            par = prev if prev is not None else np.full(N_DOF, np.nan)
            self.history[p].append(par.copy())
            self.present_history[p].append(False)
            self.away.add(p)
            joints = sk.eval_joints(par) if prev is not None else np.full((15, 3), np.nan)
            return PersonPose(p, par.copy(), joints, present=False)
        if p in self.away:  # back after an absence: the held pose is where they left
            self.away.discard(p)
            prev = None
        dist_fn = self._distance_fn(cues, result, p)
        vs = float(result.volume.voxel_size)
        centroid = torso_centroid(cues, sk.height)
        if prev is not None:  # prediction: the root follows the trunk voxels
            prev = prev.copy()
            prev[:2] += centroid - self.centroids[p]
        self.centroids[p] = centroid
        if prev is None:
            x0 = initial_params(sk, cues, self.face_target == "face")
            flipped = x0.copy()
            flipped[3] += np.pi
            fits = [self._fit(p, cues, dist_fn, vs, x, x, True) for x in (x0, flipped)]
            x, cost = min(fits, key=lambda f: f[1])
            if self.calibrate and p not in self.calibrated:
                # the person's proportions from this first view of them, then the fit once
                # more with the calibrated skeleton
                sk, x = calibrate_skeleton(sk, x, cues, self.face_target, self.points_per_bone,
                                           self.blob_sigma, self.calibrate_prior)
                self.skeletons[p] = sk
                self.calibrated.add(p)
                self.bodies[p] = BodyModel(sk, self.points_per_bone, self.face_target)
                x, cost = self._fit(p, cues, dist_fn, vs, x, x)
                joint = self._joint_start(cues, x)
                if joint is not None:
                    self._joint[p] = joint
        else:
            x, cost = self._fit(p, cues, dist_fn, vs, prev, prev)
            fit = self._joint_step(self._joint[p], sk, cues, x) if p in self._joint else None
            if fit is not None:  # the proportions from several frames: fit again
                del self._joint[p]
                sk, x = fit
                self.skeletons[p] = sk
                self.bodies[p] = BodyModel(sk, self.points_per_bone, self.face_target)
                x, cost = self._fit(p, cues, dist_fn, vs, x, x)
        self.params[p] = x
        self.history[p].append(x.copy())
        self.present_history[p].append(True)
        return PersonPose(p, x.copy(), sk.eval_joints(x), -cost)

    def _distance_fn(self, cues: PersonCues, result: FrameResult, p: int):
        """points [...,3] -> approximate signed distance [...] to the person's voxels, m."""
        if self.distance == "field":
            return cues.field
        vol = result.volume
        own = VoxelVolume(vol.origin, vol.voxel_size, vol.shape,
                          vol.indices[result.segmentation.members(p)])
        half = 0.5 * vol.voxel_size

        def fn(points: np.ndarray) -> np.ndarray:
            _, d = own.nearest(points.reshape(-1, 3))
            return (d - half).reshape(points.shape[:-1])

        return fn

    def _fit(self, p: int, cues: PersonCues, dist_fn, vs: float, x0: np.ndarray,
             prior: np.ndarray, init: bool = False) -> tuple[np.ndarray, float]:
        """Fit from x0 [33] with the prior at ``prior`` [33]; returns params and total cost.

        Hierarchical like the particle filter: the torso DOFs (0-12) on the torso bones and
        the face blob, then each limb's 5 DOFs on its bones, its blob and a penalty on
        intruding into the torso.
        """
        sk, body = self.skeletons[p], self.bodies[p]
        x = np.clip(np.asarray(x0, dtype=float), sk.lower, sk.upper)
        total = 0.0
        for dofs, caps, part, limb in _LEVELS:
            if limb == "right_arm" and not init:
                # label the hand/foot blobs by the limbs they fit best (not when
                # initialising: the labels are what tells front from back)
                cues = replace(cues, blobs=resolve_sides(cues.blobs, body.evaluate(x)[2][0]))
            if limb is not None and PARTS[part] in cues.blobs:
                # inverse kinematics to the blob first: the straight path from the previous
                # pose often crosses empty space, a barrier for the voxel term
                far = np.linalg.norm(body.evaluate(x)[2][0, part] - cues.blobs[PARTS[part]])
                if far > 2.0 * self.blob_sigma:
                    x, _ = self._fit_level(sk, body, cues, dist_fn, vs, x, prior, dofs, caps,
                                           part, limb, shape=False)
            x, cost = self._fit_level(sk, body, cues, dist_fn, vs, x, prior, dofs, caps,
                                      part, limb)
            total += cost
        return x, total

    def _fit_level(self, sk: Skeleton, body: BodyModel, cues: PersonCues, dist_fn, vs: float,
                   x: np.ndarray, prior: np.ndarray, dofs: np.ndarray, caps: np.ndarray,
                   part: int, limb: str | None, shape: bool = True
                   ) -> tuple[np.ndarray, float]:
        """Fit the DOFs ``dofs`` of x [33]; ``shape=False`` drops the voxel term."""
        depth = self.depth_fraction * body.point_radii(caps)
        key = PARTS[part]
        if limb is None and "head" in cues.blobs:  # refined head replaces the face blob
            key, part = "head", HEAD
        has_blob = key in cues.blobs
        obs = cues.blobs.get(key)
        wb = np.sqrt(self.blob_weight) / self.blob_sigma
        wp = np.sqrt(self.prior_weight)

        def residuals(Y: np.ndarray) -> np.ndarray:  # Y [B,k] level DOFs -> [B,R]
            X = np.repeat(x[None], len(Y), axis=0)
            X[:, dofs] = Y
            a, b, blob = body.evaluate(X)
            pts = body.bone_points(a, b, caps)
            res = [np.maximum(dist_fn(pts) + depth, 0.0) / vs] if shape else []
            if has_blob:
                res.append((blob[:, part] - obs) * wb)
            if limb is not None:
                res.append(np.maximum(body.limb_penetration(a, b, limb), 0.0) / vs * 3.0)
            res.append((Y - prior[dofs]) * wp)
            return np.concatenate(res, axis=1)

        lo, hi = sk.lower[dofs], sk.upper[dofs]
        eps = 1e-3

        def fun(y: np.ndarray) -> np.ndarray:
            return residuals(y[None])[0]

        def jac(y: np.ndarray) -> np.ndarray:  # forward differences as one batch
            step = np.where(y + eps <= hi, eps, -eps)
            Y = np.repeat(y[None], len(y) + 1, axis=0)
            Y[1:] += np.diag(step)
            R = residuals(Y)
            return ((R[1:] - R[0]) / step[:, None]).T

        # start strictly inside the bounds: trf's Coleman-Li scaling freezes every step
        # when a variable sits on its bound (e.g. a straight elbow or knee)
        margin = np.minimum(0.02, 0.25 * (hi - lo))
        y0 = np.clip(x[dofs], lo + margin, hi - margin)
        sol = least_squares(fun, y0, jac=jac, bounds=(lo, hi),
                            method="trf", loss=self.loss, f_scale=self.f_scale,
                            max_nfev=self.max_nfev)
        out = x.copy()
        out[dofs] = sol.x
        return out, float(sol.cost)


_LEVELS = [(np.arange(13), capsule_indices(TORSO_CAPSULES), 0, None)] + [
    (DOF_GROUPS[limb], capsule_indices(LIMB_CAPSULES[limb]), PARTS.index(LIMB_PART[limb]), limb)
    for limb in ("right_arm", "left_arm", "right_leg", "left_leg")
]


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("pose", "voxel_fit", VoxelFitPose,
                 "skeleton fitted to the person's voxels + blobs by bounded least squares")
