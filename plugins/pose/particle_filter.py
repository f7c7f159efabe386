"""Hierarchical annealed particle filter per person (Egashira et al.'s pose estimator).

Per person and frame:

1. cues: the person's voxel signed distance field (``likelihood: voxel``) or the normalised
   distance transforms of the person's masks in every view (``likelihood: silhouette``,
   the paper's cue), and the person's observed 3D blobs;
2. torso level: root translation and rotation, the 4 torso DOFs and the 3 neck DOFs,
   scored on the torso/girdle/neck/head bones and the face blob;
3. arms, then legs: each limb (5 DOFs) from the shoulder / hip just found, scored on its
   own bones and pulled toward its hand / foot blob (a right/left blob pair is swapped
   first when the swapped labels fit the predicted limb ends better; a lone foot blob
   midway between the predicted feet is two shoes side by side and pulls neither,
   ``cues.drop_between_feet``; a foot blob on the floor within 0.3 m of another person's
   last foot on the floor is two people's shoes toe to toe and pulls neither,
   ``cues.drop_contested_feet``). The two arms (and
   the two legs) share one batch of forward kinematics but keep separate weights and are
   resampled independently, which is the same as filtering them one after the other.
   Given the torso the arms do not interact with the legs either, so with ``fuse_limbs``
   (and equal particle counts and rounds for arms and legs) all four limbs share one batch:
   half the forward-kinematics and likelihood calls, their time split evenly between
   ``arms`` and ``legs`` in ``timings``. Off by default: it reorders the random draws, so
   the estimates differ from the sequential levels' (by the usual seed-to-seed spread).

Each level runs a few annealing rounds: perturb (per-DOF Gaussian random walk, the std per
level from ``noise``, shrinking by ``anneal_decay`` per round), clamp to the joint limits,
score every particle at once, zero the weight of particles whose limb capsules hit the torso
(or the other leg), pick the annealing exponent so that a fraction ``survival`` of the
particles survives, and resample with filterpy (``resampler``). The estimate is the best
particle seen; particle 0 always carries the current best (elitism), so a level never makes
its estimate worse.

Costs (lower is better). ``voxel``: mean over bone points of ``max(sdf, -cap) / voxel``,
``cap`` = the capsule radius for limb bones (so a limb is not pulled into the torso mass)
and unbounded for the torso and head (pulled onto the medial axis). ``silhouette``:
``-silhouette_scale`` times the mean over points and views of the normalised DT inside the
mask, ``-outside_penalty`` outside it. Blob terms: ``blob_weight * huber(d / blob_sigma,
blob_cap)`` (quadratic up to ``blob_cap`` sigmas, linear beyond: a wrong blob pulls with a
bounded force, a fast limb is still guided) for the face (torso level) and the hand/foot
blob (limb level) when observed.

Body extent (``reach``, issue 16): the torso level pays for the top of the head below the
top of the person's voxels, the leg level for the lower sole above their bottom and for
the feet's voxels no leg explains (:func:`reach_cost`, :meth:`ParticleFilterPose._reach`).
The voxel cost alone says nothing about where a body ends, so on a hull much fatter than
the body (four cameras, a background leaking into the silhouettes) the skeleton sank into
the trunk's ghost mass: head at the chest, legs folded, every point inside the hull. A
face blob more than ``face_gate`` (0.5 m) below that top is ignored: a hand, or a bare
chest, that the blob stage called the face.

Head refinement (``head_refine``, the paper's Hough step): circles of the projected head
size are searched with ``cv2.HoughCircles`` in each view's person mask around the projected
face blob and the circle centres are triangulated; that head centre then anchors the torso
level instead of the face blob (which is biased: it is the centroid of the visible skin).

Prediction: the previous frame's estimate, its root moved by the horizontal motion of the
centroid of the person's trunk voxels (45-80 % of the height), so that walking people are
not lost at low frame rates.

Initialisation (first frame, or when a person was lost or had no voxels): upright rest pose
at the torso voxels' centroid with the feet on the floor, yaw from the face blob relative to
the head voxels and the left/right hand and foot blobs; then ``init_rounds`` rounds with
``init_noise`` times the noise, run twice through the whole hierarchy (facing the estimated
direction and the opposite one: the trunk alone is nearly symmetric); the lower total cost
wins. Further starts (``_initialise``) may beat it: the foot blobs swapped when they lie
in a stride (nearly in line with the facing, so the blob tracker's right and left are a
guess; feet side by side keep their labels, which a fat hull's crossed legs could fit as
well) and the yaw of the trunk's front-back axis (``initialisation.trunk_yaw``: a face
blob a few centimetres off turns the face's yaw by tens of degrees); when none does, the
random stream is put back and the run is the one without them. A person is re-initialised
when the torso's shape cost exceeds ``lost_threshold`` on ``reinit_patience`` frames in a
row; with ``reinit_compare`` the fresh pose replaces the tracked one only if its total cost
is lower (one ambiguous frame, as a fat hull of few cameras gives, must not throw a good
track away). Re-initialisations of tracked persons
are counted: ``reinit_total``, and per frame ``FrameResult.extra["pose.reinit"]``, which
the ``pose.reinit`` metric reads (``plugins.pose.terms``).

Speed: ``kernels: numba`` (default) runs a round's perturbation, costs (forward kinematics,
bone points, SDF look-ups, blob terms, collisions), annealing weights and resampling in
compiled kernels (``plugins.pose.kernels``), the same numbers bit for bit as ``kernels:
numpy``, the vectorised reference; with the voxel term alone (no reach, keypoint or
silhouette term) a round is two fused kernel calls (:meth:`ParticleFilterPose._search_fused`).
``threads`` > 1 searches the persons side by side, each
with their own random streams (see ``threads`` below).

Shape-cost terms: ``plugins.pose.terms`` (a weighted list; ``silhouette_weight`` adds the
silhouette term to the voxel term, ``auto`` by the camera count).

Person heights: ``heights`` ([P] metres, entries may be null) or, by default, estimated on
the person's first frame as the top of their voxels. Proportions (``calibrate``, on by
default): after the initialisation on the person's first frame, the spine, thigh, shin,
upper-arm, forearm and shoulder-width scales are fitted together with the pose
(``plugins.pose.body_calibration``, keeping the person's stature where ``reach`` is on),
the skeleton is rebuilt with them and the levels run once more. With ``calibrate_frames``
N > 1, every ``calibrate_spacing``-th tracked frame after that is kept, and at the N-th
the proportions are fitted once more on all N together (shared proportions, one pose
per frame, keeping the stature; ``calibrate_joint_prior``): one standing frame cannot
tell a short spine on long legs from a low pelvis, frames with bent knees and parted
legs can. The person keeps the last skeleton for the rest of the sequence (and its BVH
export; the frames before keep the poses they were given). The fits' milliseconds are the
``calibrate`` step of ``timings`` (0 on the other frames; ``experiments/benchmark.py``
reports those frames apart).

Limb proposals (``ik_fraction``, ``ik_gate``): in the first round of every frame a share of
each limb's particles is drawn by inverse kinematics (``limb_ik``): the hand or foot on its
observed blob, the elbow or knee swivel uniformly at random (one forward kinematics of the
torso serves all four limbs). These are proposals, scored like every other particle; they
let a limb that lost its way (a fast move while the hand was hidden) come back in one frame
and pin the limb end to its blob. With ``ik_gate`` > 0 only a limb whose predicted end
(particle 0 of the first round) is that far off its blob gets them, in the second round.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from framework.config_check import PositiveInt
from framework.data import PARTS, PersonPose
from framework.errors import ConfigError
from framework.registry import hookimpl
from framework.skeleton import DOF_GROUPS, EVAL_INDEX
from framework.stages import FrameResult
from plugins.pose import kernels as compiled
from plugins.pose.annealing import (
    _BETAS,
    RESAMPLERS,
    annealing_weights,
    huber,
    resample,
    systematic_offset,
)
from plugins.pose.base import JointSamples, PersonPoseStage
from plugins.pose.body_calibration import calibrate_skeleton, standing_height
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
    drop_between_feet,
    drop_contested_feet,
    in_stride,
    opencv_single_thread,
    other_people_feet,
    person_cues,
    resolve_sides,
    swapped_feet,
)
from plugins.pose.export import write_sequence
from plugins.pose.ik import limb_ik
from plugins.pose.initialisation import (
    estimate_height,
    initial_params,
    torso_centroid,
    trunk_yaw,
)
from plugins.pose.keypoint_term import KeypointTerm  # keypoint term (issue 17)
from plugins.pose.kinematics import Skeleton, point_segment_distance
from plugins.pose.terms import (
    REINIT_KEY,
    VoxelTerm,
    build_terms,
    gate_face_blob,
    silhouette_weight,
    weight_number,
)
from plugins.projection.amodal import AmodalWindows

LEVELS = ("torso", "arms", "legs")
# sub-step timings per frame; calibrate: the proportion fits (a person's first frame and
# the joint fit), 0 on every other frame
STEPS = ("cues", "calibrate") + LEVELS
_TORSO_CAPS = capsule_indices(("torso",))  # the collision partner of every limb
_HEAD_CAP = int(capsule_indices(("head",))[0])
assert TORSO_CAPSULES[-1] == "head"  # _reach reads the torso group's last points
HAND_PARTS = ("right_hand", "left_hand")
#: ``auto`` reach weight by camera count (linear in between, the end values beyond).
#: Measured (pose.mpjpe_mm, ``reach_slack`` 1; handshake / shoulder touch / kick / CMU,
#: first 20 frames, seeds 0-2): five ring cameras 96.9 / 52.5 / 52.5 / 41.8 without the
#: costs, 31.1 / 58.0 / 32.5 / 41.2 with them; at six ring cameras (seed 0) they cost
#: 30.4 -> 32.3 mm on the mean of the four, so they are off from six on.
AUTO_REACH: dict[int, float] = {5: 1.0, 6: 0.0}
HIPS = np.array([Skeleton.joint_index("right_hip"), Skeleton.joint_index("left_hip")])
_HEAD_TOP = Skeleton.joint_index("head_top")  # its offset: head centre to head top
LOW_VOXELS = 120  # low voxels the leg levels must explain (a fixed stride subsample)
LEG_LIMBS = ("right_leg", "left_leg")
_FOOT_CAP = {limb: int(capsule_indices((LIMB_CAPSULES[limb][-1],))[0]) for limb in LEG_LIMBS}
assert all(LIMB_CAPSULES[limb][-1].endswith("foot") for limb in LEG_LIMBS)
NOISE_KEYS = ("translation", "root", "torso", "head", "arms", "legs")


@dataclass
class _Group:
    """One independently weighted set of DOFs inside a level."""

    name: str
    dofs: np.ndarray
    std: np.ndarray
    caps: np.ndarray
    cap_depth: np.ndarray  # [K] per bone point, metres (inf = unbounded)
    part: int
    limb: str | None


@dataclass
class _PersonState:
    sk: Skeleton
    body: BodyModel
    groups: dict[str, list[_Group]]
    params: np.ndarray | None = None
    centroid: np.ndarray | None = None  # last frame's trunk voxel centroid [2]
    calibrated: bool = False  # proportions fitted (body_calibration)
    joint: JointSamples | None = None  # frames for the joint fit, until it is made
    history: list[np.ndarray] = field(default_factory=list)
    tables: dict[tuple[str, ...], compiled.LevelTables] = field(default_factory=dict)
    targets: tuple | None = None  # (blobs, level key, blob att indices, targets) of a level
    kin: compiled.KinematicTables | None = None  # the skeleton's tables (kernels=numba)
    # threads > 1: the person's own random streams (None: the stage's shared ones)
    rng: np.random.Generator | None = None
    legacy: np.random.RandomState | None = None
    timings: dict[str, float] = field(default_factory=dict)  # ms per step this frame
    present: list[bool] = field(default_factory=list)  # per frame of ``history``
    away: bool = False  # absent on the last frame: re-initialise when back
    bad: int = 0  # frames in a row whose torso shape cost exceeded lost_threshold
    reinits: int = 0  # re-initialisations while tracked
    others: np.ndarray | None = None  # [K,3] the other tracked people's last feet


def _add_ms(timings: dict[str, float], step: str, t0: float) -> None:
    """Add the milliseconds since ``perf_counter()`` was ``t0`` to ``timings[step]``."""
    timings[step] = timings.get(step, 0.0) + (time.perf_counter() - t0) * 1e3


class ParticleFilterPose(PersonPoseStage):
    """Hierarchical annealed particle filter; see the module docstring.

    Args:
        likelihood: ``voxel`` (3D distance field) or ``silhouette`` (mask DTs, the paper).
        particles: particles per level {torso, arms, legs}.
        rounds: annealing rounds per level and frame {torso, arms, legs}.
        init_rounds: rounds per level on an initialisation frame.
        init_noise: noise multiplier on an initialisation frame.
        wide_fraction: share of particles whose first-round noise is ``init_noise`` times
            larger on every frame (lets a level recover from a lost limb).
        noise: random-walk std per DOF group {translation (m), root, torso, head, arms,
            legs (rad)}.
        anneal_decay: noise factor from one round to the next.
        survival: target effective sample size / N of each annealing round.
        resampler: systematic | stratified | residual | multinomial (filterpy) or
            systematic_np (vectorised systematic).
        points_per_bone: bone sample points per capsule.
        blob_sigma, blob_weight, blob_cap: blob term scale (m), weight, and the distance
            (in sigmas) where the term turns from quadratic to linear.
        outside_penalty: silhouette reward of a point outside the mask (negated).
        silhouette_scale: factor of the silhouette cost (so it is on the voxel cost's scale).
        lost_threshold: torso shape cost above which the person is re-initialised.
        heights: person statures [P] in metres (null entries or null = estimate).
        field_margin: empty voxels around a person's box in the distance field.
        face_target: ``head`` (face blob = head centre, the synthetic studio's whole-skin
            head) or ``face`` (the face point in front of the head, real faces).
        head_refine: refine the head centre by Hough circles in the person's masks around
            the face blob, fused over the views (it then replaces the face blob term).
        calibrate, calibrate_prior: fit the person's segment proportions on their first
            frame, and the std of that fit's log-scale prior.
        fuse_limbs: search the arm and leg levels in one batch (independent given the
            torso; needs equal ``particles`` and ``rounds`` for arms and legs, else the
            levels run one after the other).
        ik_fraction: share of a limb's particles drawn by inverse kinematics: the hand/foot
            on its observed blob, the elbow/knee swivel at random (``limb_ik``); 0 = off.
        ik_gate: 0 (default): every limb with an observed blob gets these proposals in the
            first round of every frame; > 0: only a limb whose predicted end is this many
            metres or more off its blob, in the second round (cheaper, less accurate).
        silhouette_weight: ``auto`` or a number >= 0: weight of the silhouette term added
            to the voxel term (``likelihood: voxel``; ``plugins.pose.terms``). ``auto``: by
            the camera count (``AUTO_WEIGHTS``, now 0: the voxel cost alone, bit for bit).
        face_gate: metres; a face blob more than this below the top of the person's voxels
            is ignored (a hand the blob stage called the face); 0 = off.
        reach: ``auto`` or a weight >= 0 of the body-extent costs (:func:`reach_cost`,
            :meth:`_reach`): the top of the head to the top of the person's voxels (torso
            level; not on a frame with a hand blob up there), the lower sole to their
            bottom (leg level); voxels; 0 = off. ``auto``: by the camera count
            (``AUTO_REACH``: on with at most five cameras, off from six).
            Where it is on, the first-frame calibration also keeps the person's stature
            (``calibrate_skeleton``'s ``stature``).
        reach_slack: voxels of those gaps that cost nothing (a few-camera hull's top
            stands above the head).
        head_reach: weight >= 0 of the torso level's head-top cost on a frame where the
            person has no head or face blob, where ``reach`` is 0 (from six cameras on);
            0 = off. Nothing else says where an unseen head is: where a view's mask
            misses the face (skin like the wall behind it) the hull is thin there and
            the skeleton sinks until its head sits in the chest.
        reinit_patience: frames in a row with the torso shape cost above ``lost_threshold``
            before the person is re-initialised (1 = at the first such frame).
        reinit_compare: the re-initialised pose replaces the tracked one only when its
            total cost is lower.
        kernels: ``numba`` (compiled kernels, ``plugins.pose.kernels``) or ``numpy`` (the
            vectorised reference); the same poses (tests/test_pose_kernels.py).
        threads: persons searched side by side in threads (1 = one after the other, the
            stage's one random stream, as before). With 2 or more each person draws from
            their own streams (seeded by ``seed`` and the person id), so the results do
            not depend on the threads' timing but differ from ``threads: 1``'s draws.
        keypoint_weight, keypoint_sigma_px, keypoint_joints, keypoint_offsets,
            keypoint_gate_px, keypoint_min_confidence: the 2D keypoint reprojection term
            (``plugins.pose.keypoint_term.KeypointTerm``'s weight, ..., min_confidence;
            weight 0 = off; ``auto``: on where the frame has keypoints).
        seed: run seed (injected); ``reset()`` reseeds.
    """

    def __init__(
        self,
        likelihood: Literal["voxel", "silhouette"] = "voxel",
        particles: int | Mapping[str, int] | None = None,
        rounds: int | Mapping[str, int] | None = None,
        init_rounds: int = 8,
        init_noise: float = 4.0,
        wide_fraction: float = 0.2,
        noise: Mapping[str, float] | None = None,
        anneal_decay: float = 0.6,
        survival: float = 0.4,
        resampler: Literal["systematic", "stratified", "residual", "multinomial",
                           "systematic_np"] = "systematic",
        points_per_bone: int = 4,
        blob_sigma: float = 0.05,
        blob_weight: float = 1.0,
        blob_cap: float = 3.0,
        outside_penalty: float = 1.0,
        silhouette_scale: float = 3.0,
        lost_threshold: float = 1.0,
        fuse_limbs: bool = False,
        ik_fraction: float = 0.2,
        ik_gate: float = 0.0,
        silhouette_weight: str | float = "auto",
        face_gate: float = 0.5,
        reach: str | float = "auto",
        reach_slack: float = 1.0,
        head_reach: float = 1.0,
        reinit_patience: int = 1,
        reinit_compare: bool = False,
        kernels: Literal["numba", "numpy"] = "numba",
        threads: PositiveInt = 1,
        # -- keypoint term (issue 17, plugins/pose/keypoint_term.py)
        keypoint_weight: str | float = "auto",
        keypoint_sigma_px: float = 6.0,
        keypoint_joints: list[str] | None = None,
        keypoint_offsets: dict[str, list[float]] | None = None,
        keypoint_gate_px: float = 60.0,
        keypoint_min_confidence: float = 0.3,
        # -- end keypoint term
        **cues: Any,
    ) -> None:
        super().__init__(**cues)  # heights, field_margin, face_target, head_refine, seed
        if likelihood not in ("voxel", "silhouette"):
            raise ConfigError(f"pose.likelihood must be voxel or silhouette, got {likelihood!r}")
        self.silhouette_weight = silhouette_weight
        silhouette_weight_value = _check_weight(silhouette_weight)
        self.set_requires(self.head_refine or likelihood == "silhouette"
                          or silhouette_weight_value != 0.0)
        if resampler not in RESAMPLERS and resampler != "systematic_np":
            raise ConfigError(f"pose.resampler {resampler!r} unknown; use one of "
                              f"{', '.join(list(RESAMPLERS) + ['systematic_np'])}")
        self.likelihood = likelihood
        self.particles = _level_dict("particles", particles, {"torso": 150, "arms": 100,
                                                              "legs": 100}, int)
        self.rounds = _level_dict("rounds", rounds, {"torso": 3, "arms": 3, "legs": 3}, int)
        defaults = {"translation": 0.03, "root": 0.05, "torso": 0.05, "head": 0.08,
                    "arms": 0.2, "legs": 0.15}
        self.noise = dict(defaults)
        for k, v in (noise or {}).items():
            if k not in NOISE_KEYS:
                raise ConfigError(f"pose.noise has no key {k!r}; keys: {', '.join(NOISE_KEYS)}")
            self.noise[k] = float(v)
        self.init_rounds = int(init_rounds)
        self.init_noise = float(init_noise)
        self.wide_fraction = float(wide_fraction)
        if not 0.0 <= self.wide_fraction < 1.0:
            raise ConfigError(f"pose.wide_fraction must be in [0, 1), got {wide_fraction}")
        self.anneal_decay = float(anneal_decay)
        self.survival = float(survival)
        self.resampler = resampler
        self.points_per_bone = int(points_per_bone)
        self.blob_sigma = float(blob_sigma)
        self.blob_weight = float(blob_weight)
        self.blob_cap = float(blob_cap)
        self.outside_penalty = float(outside_penalty)
        self.silhouette_scale = float(silhouette_scale)
        self.lost_threshold = float(lost_threshold)
        self.fuse_limbs = bool(fuse_limbs)
        self.ik_fraction = float(ik_fraction)
        self.ik_gate = float(ik_gate)
        self.face_gate = float(face_gate)
        self.reach_setting = reach
        # ``auto``: by the camera count, known in prepare (the largest weight until then)
        self.reach = max(AUTO_REACH.values()) if reach == "auto" else \
            weight_number(reach, "reach")
        self.reach_slack = float(reach_slack)
        self.head_reach = float(head_reach)
        if not self.head_reach >= 0:
            raise ConfigError(f"pose.head_reach must be a number >= 0, got {head_reach}")
        if not self.reach_slack >= 0:
            raise ConfigError(f"pose.reach_slack must be >= 0, got {reach_slack}")
        if (self.reach > 0 or self.head_reach > 0) and self.points_per_bone < 2:
            raise ConfigError("pose.reach and pose.head_reach need points_per_bone >= 2 (they "
                              "find the head's top from its bone points); set them to 0 or "
                              "add points")
        self.reinit_patience = int(reinit_patience)
        if self.reinit_patience < 1:
            raise ConfigError(f"pose.reinit_patience must be >= 1, got {reinit_patience}")
        self.reinit_compare = bool(reinit_compare)
        # -- keypoint term: the config values (as attributes), and the term built from them
        kp = {"weight": keypoint_weight, "sigma_px": keypoint_sigma_px, "joints": keypoint_joints,
              "offsets": keypoint_offsets, "gate_px": keypoint_gate_px,
              "min_confidence": keypoint_min_confidence}
        for k, v in kp.items():
            setattr(self, f"keypoint_{k}", v)
        self.keypoint_term = KeypointTerm(**kp)
        # -- end keypoint term
        self.terms = build_terms(likelihood, 0.0, self.silhouette_scale, self.outside_penalty)
        self._update_voxel_only()
        if kernels not in compiled.KERNELS:
            raise ConfigError(f"pose.kernels must be one of {', '.join(compiled.KERNELS)}, "
                              f"got {kernels!r}")
        self.kernels = kernels
        self.threads = int(threads)
        if self.threads < 1:
            raise ConfigError(f"pose.threads must be >= 1, got {threads}")
        if self.threads > 1 and resampler not in ("systematic", "systematic_np"):
            raise ConfigError(f"pose.threads > 1 needs resampler systematic or systematic_np "
                              f"(filterpy's {resampler!r} draws from numpy's global state)")
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        if self.kernels == "numba":
            compiled.warm_up()
        if not 0.0 <= self.ik_fraction < 1.0:
            raise ConfigError(f"pose.ik_fraction must be in [0, 1), got {ik_fraction}")
        self.reset()

    # ------------------------------------------------------------------ protocol
    def prepare(self, rig, info) -> None:
        super().prepare(rig, info)
        # the silhouette term's weight (``auto``: by the rig's camera count)
        self.terms = build_terms(self.likelihood, silhouette_weight(self.silhouette_weight,
                                                                    len(rig)),
                                 self.silhouette_scale, self.outside_penalty)
        self.reach = auto_reach(len(rig)) if self.reach_setting == "auto" else self.reach
        self._update_voxel_only()

    def _update_voxel_only(self) -> None:
        # the compiled path fuses the voxel term when it is the only weighted term
        used = [(w, t) for w, t in self.terms.terms if w]
        self._voxel_only = len(used) == 1 and used[0][0] == 1.0 and \
            isinstance(used[0][1], VoxelTerm)

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.states: dict[int, _PersonState] = {}
        self.frames: list[int] = []
        self.reinit_total = 0  # re-initialisations of tracked persons (not first frames)
        self._reinit_frame: dict[int, int] = {}

    def __call__(self, result: FrameResult) -> list[PersonPose]:
        self.timings = {k: 0.0 for k in STEPS}
        persons = range(1, int(self.info.num_persons) + 1)
        t0 = time.perf_counter()
        sil = self.terms.needs_silhouette
        if self.head_refine and not sil and self.kernels == "numba" \
                and self.masks == "amodal" and self.info.plugins.get("projection") != "amodal":
            # the head refinement alone reads the amodal masks: only its windows are
            # computed (the same pixels; kernels=numpy builds the full masks as reference)
            masks = AmodalWindows(self.rig, result.volume, result.segmentation,
                                  result.silhouettes)
        else:
            masks = self.person_masks(result) if self.head_refine or sil else None
        self._reinit_frame = {}
        self._share_feet()
        self.keypoint_term.assign(result, self.states, self.rig, persons)  # keypoint term
        self.timings["cues"] += (time.perf_counter() - t0) * 1e3
        # the head refinements' small OpenCV calls on the calling threads (no OpenCV
        # worker threads), with one switch of OpenCV's thread count per frame rather than
        # one per call (``opencv_single_thread``: the same results)
        with opencv_single_thread() if self.head_refine else nullcontext():
            if self.threads > 1 and len(persons) > 1:
                # persons side by side: each has its own random streams (``_state``) and
                # timings; the kernels, OpenCV and most numpy calls release the GIL
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="pose")
                done = list(self._pool.map(lambda p: self._person(result, p, masks),
                                           persons))
            else:
                done = [self._person(result, p, masks) for p in persons]
        out = []
        for pose, timings in done:
            out.append(pose)
            for k, v in timings.items():
                self.timings[k] += v
        self.frames.append(int(result.frame.index))
        if isinstance(getattr(result, "extra", None), dict):
            result.extra[REINIT_KEY] = dict(self._reinit_frame)
        return out

    def _share_feet(self) -> None:
        """Give every person the other tracked people's last feet [K,3]
        (``cues.other_people_feet``; None with no one else tracked)."""
        last = {p: st for p, st in self.states.items()
                if st.params is not None and not st.away}
        others = other_people_feet({p: (st.sk, st.params) for p, st in last.items()},
                                   self.states,
                                   {p: self._frames(st, st.params) for p, st in last.items()})
        for p, st in self.states.items():
            st.others = others[p]

    def _person(self, result: FrameResult, p: int,
                masks: dict[int, np.ndarray] | AmodalWindows | None
                ) -> tuple[PersonPose, dict[str, float]]:
        """Cues and pose of person ``p`` this frame, and the ms per step it took."""
        timings = {k: 0.0 for k in STEPS}
        t0 = time.perf_counter()
        # calibration (on the person's first frame) needs the field
        first = self.calibrate and (p not in self.states or not self.states[p].calibrated
                                    or self.states[p].joint is not None)
        cues = person_cues(result, p, self.terms.needs_field or first,
                           self.terms.needs_silhouette, self.field_margin, masks,
                           compiled=self.kernels == "numba")
        st = self._state(p, cues)
        if st is not None:
            gate_face_blob(cues, self.face_gate)
            st.timings = timings
        here = self.present(result, p, not cues.empty)
        if self.head_refine and st is not None and here:
            add_refined_head(cues, self.rig, masks, st.sk)
        timings["cues"] += (time.perf_counter() - t0) * 1e3
        return self._track(p, cues, here), timings

    def finish(self, out_dir: Path) -> None:
        write_sequence(Path(out_dir), {p: s.sk for p, s in self.states.items()},
                       {p: s.history for p, s in self.states.items()}, self.frames,
                       float(getattr(self.info, "fps", 30.0) or 30.0), "particle_filter",
                       {p: s.present for p, s in self.states.items()})

    def person_skeletons(self) -> dict[int, Skeleton]:
        return {p: s.sk for p, s in self.states.items()}

    # ------------------------------------------------------------------ per person
    def _state(self, p: int, cues: PersonCues) -> _PersonState | None:
        if p in self.states:
            return self.states[p]
        h = None
        if self.heights is not None and p - 1 < len(self.heights):
            h = self.heights[p - 1]
        if h is None:
            if cues.empty:
                return None
            h = estimate_height(cues)
        sk = Skeleton(height=float(h))
        body = BodyModel(sk, self.points_per_bone, self.face_target)
        st = _PersonState(sk, body, self._groups(sk))
        if self.threads > 1:
            # a person's own streams (seeded by run seed and person id), so that the
            # threads' order cannot change the draws
            st.rng = np.random.default_rng(np.random.SeedSequence([self.seed, p]))
            st.legacy = np.random.RandomState(0)
        st.history = [np.full(33, np.nan) for _ in self.frames]  # frames before it appeared
        st.present = [False for _ in self.frames]
        self.states[p] = st
        return st

    def _groups(self, sk: Skeleton) -> dict[str, list[_Group]]:
        nz = self.noise
        n = self.points_per_bone
        torso_dofs = np.arange(0, 13)
        std = np.concatenate([np.full(3, nz["translation"]), np.full(3, nz["root"]),
                              np.full(4, nz["torso"]), np.full(3, nz["head"])])
        caps = capsule_indices(TORSO_CAPSULES)
        groups = {"torso": [_Group("torso", torso_dofs, std, caps,
                                   np.full(len(caps) * n, np.inf), 0, None)]}
        for level, limbs in (("arms", ("right_arm", "left_arm")),
                             ("legs", ("right_leg", "left_leg"))):
            groups[level] = []
            for limb in limbs:
                caps = capsule_indices(LIMB_CAPSULES[limb])
                dofs = DOF_GROUPS[limb]
                groups[level].append(_Group(
                    limb, dofs, np.full(len(dofs), nz[level]), caps,
                    np.repeat(sk.radii[caps], n), PARTS.index(LIMB_PART[limb]), limb))
        return groups

    def _track(self, p: int, cues: PersonCues, here: bool = True) -> PersonPose:
        """One person's pose this frame; ``here`` False (absent, ``present``) or no voxels:
        the last pose is held and the frame marked (``PersonPose.present``)."""
        st = self._state(p, cues)
        if st is None or cues.empty or not here:
            params = st.params if st is not None and st.params is not None else \
                np.full(33, np.nan)
            if st is not None:
                st.history.append(params.copy())
                st.present.append(False)
                st.away = True
            joints = st.sk.eval_joints(params) if st is not None and \
                np.all(np.isfinite(params)) else np.full((15, 3), np.nan)
            return PersonPose(p, params.copy(), joints, float("nan"), present=False)
        use_face = self.face_target == "face"
        centroid = torso_centroid(cues, st.sk.height)
        # back after an absence: the held pose is where they left, not where they are
        lost = st.params is None or st.away
        st.away = False
        tracked = None  # (params, total cost) of the tracked estimate when it may be lost
        if not lost:  # prediction: the root follows the trunk voxels' horizontal motion
            base = st.params.copy()
            base[:2] += centroid - st.centroid
            est, total, shape = self._levels(st, cues, base, False)
            # the torso lies outside the person: re-initialise after reinit_patience such
            # frames in a row (one ambiguous frame must not throw a good track away)
            st.bad = st.bad + 1 if shape > self.lost_threshold else 0
            lost = st.bad >= self.reinit_patience
            tracked = (est, total)
        st.centroid = centroid
        just_calibrated = False
        if lost:
            est, total, cues = self._initialise(st, cues, initial_params(st.sk, cues,
                                                                          use_face))
            if tracked is not None:
                if self.reinit_compare and tracked[1] <= total:
                    est, total = tracked  # the fresh start explains the frame no better
                else:
                    st.reinits += 1
                    st.bad = 0
                    with self._lock:  # persons may run in threads
                        self.reinit_total += 1
                        self._reinit_frame[p] = 1
            if self.calibrate and not st.calibrated:
                # the person's proportions from this first view of them, then the levels
                # once more with the calibrated skeleton
                t0 = time.perf_counter()
                sk, est = calibrate_skeleton(st.sk, est, cues, self.face_target,
                                             self.points_per_bone, self.blob_sigma,
                                             self.calibrate_prior,
                                             stature=standing_height(st.sk)
                                             if self.reach else None,
                                             kernels=self.kernels)
                _add_ms(st.timings, "calibrate", t0)
                st.calibrated = True
                est, total = self._new_skeleton(st, sk, cues, est)
                st.joint = self._joint_start(cues, est)
                just_calibrated = True
        if st.joint is not None and not just_calibrated:
            t0 = time.perf_counter()
            fit = self._joint_step(st.joint, st.sk, cues, est)
            if fit is not None:  # the proportions from several frames: search again
                _add_ms(st.timings, "calibrate", t0)
                st.joint = None
                est, total = self._new_skeleton(st, fit[0], cues, fit[1])
        st.params = est
        st.history.append(est.copy())
        st.present.append(True)
        return PersonPose(p, est.copy(), self._eval_joints(st, est), -total)

    def _new_skeleton(self, st: _PersonState, sk: Skeleton, cues: PersonCues,
                      est: np.ndarray) -> tuple[np.ndarray, float]:
        """Give the person skeleton ``sk`` and search this frame's levels again from
        ``est`` [33] with it: (params [33], total cost)."""
        st.sk = sk
        st.body = BodyModel(sk, self.points_per_bone, self.face_target)
        st.groups = self._groups(sk)
        st.tables, st.kin = {}, None
        est, total, _ = self._levels(st, cues, est, False)
        return est, total

    def _eval_joints(self, st: _PersonState, params: np.ndarray) -> np.ndarray:
        """``st.sk.eval_joints(params)`` [15,3] of one pose [33], metres (compiled with
        ``kernels``: the same arithmetic, a tenth of the numpy path's time)."""
        if self.kernels != "numba":
            return st.sk.eval_joints(params)
        return self._frames(st, params)[1][EVAL_INDEX]

    def _initialise(self, st: _PersonState, cues: PersonCues, base: np.ndarray
                    ) -> tuple[np.ndarray, float, PersonCues]:
        """A fresh fit from the start pose ``base`` [33]: (params [33], total cost, cues)
        of the cheapest start.

        The trunk is nearly symmetric front to back, so every start runs through the whole
        hierarchy facing both ways. After ``base`` come further starts: the foot blobs
        swapped when they lie in a stride (``in_stride``: the blob tracker's right and
        left come from its facing, and in a stride the feet lie nearly in line with it)
        and the yaw of the trunk's axis (``trunk_yaw``). When none beats ``base`` the
        random stream is put back, so the run is the one without them."""
        def both_ways(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            flipped = b.copy()
            flipped[3] += np.pi
            return b, flipped

        est, total, _ = min((self._levels(st, cues, b, True) for b in both_ways(base)),
                            key=lambda r: r[1])
        starts = []
        swapped = swapped_feet(cues.blobs) if in_stride(cues.blobs, float(base[3])) else None
        alt = None if swapped is None else replace(cues, blobs=swapped)
        yaw = trunk_yaw(cues, float(base[3]))
        if yaw is not None:
            turned = base.copy()
            turned[3] = yaw
            starts += [(cues, turned)] + ([(alt, turned)] if alt is not None else [])
        if alt is not None:
            starts.append((alt, base))
        if not starts:
            return est, total, cues
        rng = st.rng if st.rng is not None else self.rng
        best, state = (est, total, cues), rng.bit_generator.state
        for c, b in starts:
            for start in both_ways(b):
                e, t, _ = self._levels(st, c, start, True)
                if t < best[1]:
                    best, state = (e, t, c), rng.bit_generator.state
        rng.bit_generator.state = state  # as after the start that won
        return best

    def _levels(self, st: _PersonState, cues: PersonCues, base: np.ndarray, init: bool
                ) -> tuple[np.ndarray, float, float]:
        """Torso, arms, legs in turn from ``base`` [33]: params, total cost, torso shape cost."""
        total, torso_shape = 0.0, float("nan")
        frames = None
        fuse = self.fuse_limbs and self.particles["arms"] == self.particles["legs"] and \
            self.rounds["arms"] == self.rounds["legs"]
        steps = (("torso",), ("arms", "legs")) if fuse else (("torso",), ("arms",), ("legs",))
        for levels in steps:
            t0 = time.perf_counter()
            if levels[0] == "arms":
                # the limbs hang from the torso just found, which the limb levels keep:
                # one forward kinematics of it serves the side labels below and the IK
                # proposals of all four limbs
                frames = self._frames(st, base)
                if not init:
                    # label the hand/foot blobs by the limbs they fit best (not when
                    # initialising: the labels are what tells front from back), and drop
                    # a lone foot blob that two shoes side by side made
                    ends = st.sk.blob_points(base, frames)
                    cues = replace(cues, blobs=drop_contested_feet(drop_between_feet(
                        resolve_sides(cues.blobs, ends, frames[1][HIPS]), ends),
                        st.others))
            groups = [g for level in levels for g in st.groups[level]]
            base, cost, shape = self._search(st, cues, base, groups, levels[0], init, frames)
            total += float(np.sum(cost))
            if levels[0] == "torso":
                torso_shape = shape
            ms = (time.perf_counter() - t0) * 1e3
            for level in levels:  # a fused batch: its time split evenly
                st.timings[level] += ms / len(levels)
        return base, total, torso_shape

    def _frames(self, st: _PersonState, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``st.sk.forward_frames(base)`` for one pose [33] (compiled with ``kernels``)."""
        if self.kernels != "numba":
            return st.sk.forward_frames(base)
        if st.kin is None:
            st.kin = compiled.KinematicTables(st.sk.offsets, st.body._dof_sign)
        return compiled.forward_frames(st.kin, base)

    # ------------------------------------------------------------------ search
    def _search(self, st: _PersonState, cues: PersonCues, base: np.ndarray,
                groups: list[_Group], level: str, init: bool,
                frames: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray, float]:
        """Annealed search of one level (or of the fused limb levels: ``level`` names the
        one whose particle count and rounds apply). Returns params [33], best cost per
        group [G] and the best shape cost of the first group. ``frames``: the joint frames
        of ``base`` (``Skeleton.forward_frames``) for the IK proposals, if at hand."""
        rng = st.rng if st.rng is not None else self.rng
        fast = self.kernels == "numba"
        n = self.particles[level]
        rounds = self.init_rounds if init else self.rounds[level]
        scale0 = self.init_noise if init else 1.0
        lo, hi = st.sk.lower, st.sk.upper
        P = np.repeat(base[None], n, axis=0)
        n_wide = int(self.wide_fraction * (n - 1))
        n_ik = min(int(round(self.ik_fraction * n)), n - 1 - n_wide)
        best = [base[g.dofs].copy() for g in groups]
        best_cost = np.full(len(groups), np.inf)
        best_shape = np.full(len(groups), np.inf)
        # the groups that get IK proposals: with ik_gate 0 every limb with an observed blob,
        # from the first round; else those whose base limb end (particle 0 of the first
        # round) is ik_gate or more off its blob, from the second round
        always = n_ik > 0 and self.ik_gate <= 0
        far: list[int] = [gi for gi, g in enumerate(groups) if g.limb is not None
                          and PARTS[g.part] in cues.blobs] if always else []
        ik_round = 0 if always else 1
        if fast and self.resampler == "systematic" and self._voxel_only \
                and not self._reach_on(cues, groups) \
                and not any(self.keypoint_term.applies(cues.person, g.name) for g in groups):
            # every term of this level in the fused kernels: two kernel calls a round
            return self._search_fused(st, cues, P, groups, rounds, scale0, n_wide, n_ik,
                                      init, always, far, ik_round, frames, rng)
        for r in range(rounds):
            s = scale0 * self.anneal_decay ** r
            wide = n_wide if r == 0 and not init else 0  # a few broad guesses: recovery
            for g, b in zip(groups, best, strict=True):
                if fast:
                    compiled.perturb(P, rng.standard_normal((n - 1, len(g.dofs))), g.dofs,
                                     g.std, s, wide, self.init_noise, b)
                    continue
                step = rng.standard_normal((n - 1, len(g.dofs))) * (g.std * s)
                if wide:
                    step[:n_wide] *= self.init_noise
                P[1:, g.dofs] += step
                P[0, g.dofs] = b
            if r == ik_round and far:
                frames = self._ik_proposals(st, cues, P, groups, far, base, n_ik, frames, rng)
            if fast:
                compiled.clip_rows(P, lo, hi)
            else:
                np.clip(P, lo, hi, out=P)
            costs, shapes, gaps = self._costs(st, cues, P, groups)
            if r == 0 and n_ik and not always:  # particle 0 is the base pose
                far = [gi for gi, g in enumerate(groups) if g.limb is not None
                       and gaps[gi] is not None and gaps[gi][0] > self.ik_gate]
            for gi, g in enumerate(groups):
                c = costs[gi]
                k = int(np.argmin(c))
                if c[k] < best_cost[gi]:
                    best_cost[gi], best_shape[gi] = c[k], shapes[gi][k]
                    best[gi] = P[k, g.dofs].copy()
                if r + 1 < rounds and fast and self.resampler == "systematic":
                    # weights, systematic resampling and the gather in one kernel call
                    compiled.anneal_resample(P, c, g.dofs, self.survival, _BETAS,
                                             systematic_offset(rng, st.legacy))
                elif r + 1 < rounds:
                    w = compiled.annealing_weights(c, self.survival, _BETAS) \
                        if fast else annealing_weights(c, self.survival)
                    idx = resample(w, self.resampler, rng, st.legacy)
                    P[:, g.dofs] = P[np.ix_(idx, g.dofs)]
        est = base.copy()
        for g, b in zip(groups, best, strict=True):
            est[g.dofs] = b
        return est, best_cost, float(best_shape[0])

    def _search_fused(self, st: _PersonState, cues: PersonCues, P: np.ndarray,
                      groups: list[_Group], rounds: int, scale0: float, n_wide: int,
                      n_ik: int, init: bool, always: bool, far: list[int], ik_round: int,
                      frames: tuple[np.ndarray, np.ndarray] | None, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray, float]:
        """:meth:`_search`'s rounds (its arguments and return) by the fused kernels, for the
        voxel term alone (no reach, keypoint or silhouette term) and the ``systematic``
        resampler: per round one normal draw and :func:`~plugins.pose.kernels.perturb_groups`,
        the IK proposals (numpy), then :meth:`~plugins.pose.kernels.LevelTables.round`.

        The same numbers as the loop of :meth:`_search`: the random draws are taken in the
        same order (every group's normals, the IK swivels, then per group the resampling
        offset's integer), and the kernels do that loop's arithmetic."""
        n = P.shape[0]
        tab, blob_att, targets = self._level_tables(st, cues, groups)
        base = P[0].copy()
        best_flat = base[tab.dof_flat]
        best_cost = np.full(len(groups), np.inf)
        best_shape = np.full(len(groups), np.inf)
        n_draw = (n - 1) * len(tab.dof_flat)
        lo, hi = st.sk.lower, st.sk.upper
        for r in range(rounds):
            s = scale0 * self.anneal_decay ** r
            wide = n_wide if r == 0 and not init else 0  # a few broad guesses: recovery
            compiled.perturb_groups(P, rng.standard_normal(n_draw), tab.dof_flat,
                                    tab.dof_ptr, tab.std_flat, s, wide, self.init_noise,
                                    best_flat)
            if r == ik_round and far:  # as in _search
                frames = self._ik_proposals(st, cues, P, groups, far, base, n_ik, frames, rng)
            # systematic_offset's integer draws, one per group, after the swivels
            seeds = np.array([rng.integers(2**32 - 1) for _ in groups], dtype=np.int64) \
                if r + 1 < rounds else None
            gaps = tab.round(P, lo, hi, cues.field, blob_att, targets, self.blob_sigma,
                             self.blob_weight, self.blob_cap, best_flat, best_cost,
                             best_shape, self.survival, _BETAS, seeds)
            if r == 0 and n_ik and not always:  # particle 0 is the base pose
                far = [gi for gi, g in enumerate(groups) if g.limb is not None
                       and blob_att[gi] >= 0 and gaps[gi, 0] > self.ik_gate]
        est = base.copy()
        est[tab.dof_flat] = best_flat
        return est, best_cost, float(best_shape[0])

    def _ik_proposals(self, st: _PersonState, cues: PersonCues, P: np.ndarray,
                      groups: list[_Group], far: list[int], base: np.ndarray, n_ik: int,
                      frames: tuple[np.ndarray, np.ndarray] | None, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Overwrite the last ``n_ik`` particles [n,33] of each limb group in ``far`` with
        proposals that put the limb's end on its observed blob, the elbow/knee swivel
        drawn at random: a limb that lost its way (a fast move, a hidden hand) is found
        again in one frame instead of crawling back. Returns the base pose's joint frames
        (``frames``, computed here when None)."""
        if frames is None:
            frames = self._frames(st, base)
        n = P.shape[0]
        for gi in far:
            g = groups[gi]
            sw = rng.uniform(-np.pi, np.pi, n_ik)
            P[n - n_ik:, g.dofs] = limb_ik(st.sk, base, g.limb, cues.blobs[PARTS[g.part]],
                                            sw, frames)[:, g.dofs]
        return frames

    def _level_tables(self, st: _PersonState, cues: PersonCues, groups: list[_Group]
                      ) -> tuple[compiled.LevelTables, np.ndarray, np.ndarray]:
        """The level's :class:`~plugins.pose.kernels.LevelTables` (built once per skeleton
        and level) and its blob targets this frame (att indices [G], positions [G,3])."""
        key = tuple(g.name for g in groups)
        tab = st.tables.get(key)
        if tab is None:
            tab = st.tables[key] = compiled.LevelTables(st.body, groups)
        # this level's blob targets, once per level (the rounds share the cues)
        if st.targets is None or st.targets[0] is not cues.blobs or st.targets[1] != key:
            st.targets = (cues.blobs, key, *tab.blob_targets(groups, cues.blobs))
        return tab, st.targets[2], st.targets[3]

    def _costs(self, st: _PersonState, cues: PersonCues, P: np.ndarray,
               groups: list[_Group]
               ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray | None]]:
        """Total and shape cost [n] per group for particles P [n,33], and the distance [n]
        of each group's blob point to its observed blob (None: not observed), metres.
        ``kernels``: ``numba`` (:meth:`_costs_compiled`) or ``numpy`` (this reference)."""
        if self.kernels == "numba":
            return self._costs_compiled(st, cues, P, groups)
        caps = np.unique(np.concatenate([g.caps for g in groups] + [_TORSO_CAPS]))
        # the head centre is the torso level's target only: the limb levels skip the
        # neck and head frames
        parts = [g.part for g in groups] + ([HEAD] if groups[0].limb is None else [])
        a, b, blob = st.body.evaluate(P, caps, np.array(parts))
        pts = [st.body.bone_points(a, b, g.caps) for g in groups]
        allpts = np.concatenate(pts, axis=1)
        depth_cap = np.concatenate([g.cap_depth for g in groups])
        per_point = self.terms(cues, self.rig, allpts, depth_cap)
        limbs = tuple(g.limb for g in groups if g.limb is not None)
        hits = dict(zip(limbs, st.body.collisions(a, b, limbs), strict=True)) if limbs else {}
        costs, shapes, gaps = [], [], []
        start = 0
        reach = self._reach(st, cues, groups, pts)
        for g, q, extra in zip(groups, pts, reach, strict=True):
            shape = per_point[:, start:start + q.shape[1]].mean(axis=1)
            start += q.shape[1]
            cost = shape.copy()
            k, part = g.part, PARTS[g.part]
            if g.limb is None and "head" in cues.blobs:  # refined head replaces the face
                k, part = HEAD, "head"
            d = None
            if part in cues.blobs:
                d = np.linalg.norm(blob[:, k] - cues.blobs[part], axis=1)
                cost += self.blob_weight * huber(d / self.blob_sigma, self.blob_cap)
            if extra is not None:  # after the blob term: the compiled path's order
                cost = cost + extra
            cost = self.keypoint_term.add(cost, cues.person, st.body, P, g.name)  # keypoints
            if g.limb is not None:
                cost[hits[g.limb]] = np.inf
            costs.append(cost)
            shapes.append(shape)
            gaps.append(d)
        return costs, shapes, gaps

    def _head_weight(self, cues: PersonCues) -> float:
        """Weight of the torso level's head-top cost this frame: ``reach``, or where that
        is off ``head_reach`` when the person has no head or face blob."""
        if self.reach:
            return self.reach
        return self.head_reach if "head" not in cues.blobs and "face" not in cues.blobs \
            else 0.0

    def _reach_on(self, cues: PersonCues, groups: list[_Group]) -> bool:
        """Whether this level's groups pay any body-extent cost this frame."""
        return bool(self.reach) or (groups[0].limb is None and self._head_weight(cues) > 0)

    def _reach(self, st: _PersonState, cues: PersonCues, groups: list[_Group],
               points: list[np.ndarray]) -> list[np.ndarray | None]:
        """Per group the weighted body-extent cost [n] (None: none) of its particles, in
        voxels; ``points``: per group its bone points [n,K,3] (its capsules' order). The
        torso's is weighted by :meth:`_head_weight`, the legs' by ``reach``.

        The torso group: :func:`reach_cost` of the top of the head below the top of the
        person's voxels, except on a frame where an observed hand blob is higher than the
        head centre of a head that reaches that top (the top may be a raised hand). A leg
        group: that of the lower of its sole and the other leg's (its current best,
        particle 0) above the bottom of the voxels (either foot may be lifted, not both:
        a jump lifts the voxels too), plus the mean :func:`reach_cost` of the low voxels
        (:func:`_low_voxels`: feet and lower shins) farther from this leg and the other
        leg's best than one voxel (:func:`leg_gaps`): a leg folded into a ghost mass
        leaves its foot's voxels unexplained. No field (the silhouette likelihood): no
        voxel unit, no cost."""
        out: list[np.ndarray | None] = [None] * len(groups)
        if not self._reach_on(cues, groups) or cues.field is None or cues.empty:
            return out
        head_w = self._head_weight(cues)
        vs, m, t = cues.field.voxel_size, st.body.n_per_bone, st.body.t
        soles, legs = {}, {}
        # a palm above the height the head centre has when the head is the top: that top
        # may be the hand's
        raised = cues.top - st.sk.offsets[_HEAD_TOP, 2]
        for gi, g in enumerate(groups):
            if g.limb is None and head_w > 0 and not any(
                    cues.blobs[h][2] > raised for h in HAND_PARTS if h in cues.blobs):
                _, hi = capsule_z_range(points[gi][:, -m:], t, st.body.radii[_HEAD_CAP])
                out[gi] = head_w * reach_cost(cues.top - hi, vs, self.reach_slack)
            elif g.limb in LEG_LIMBS and self.reach:  # the foot capsule is the leg's last
                soles[gi] = capsule_z_range(points[gi][:, -m:], t,
                                            st.body.radii[_FOOT_CAP[g.limb]])[0]
                legs[gi] = g
        if soles:
            bottom = float(cues.centers[:, 2].min()) - 0.5 * vs
            low = _low_voxels(cues.centers, bottom, st.sk)
            gaps = {gi: leg_gaps(low, points[gi], t, st.body.radii[legs[gi].caps])
                    for gi in legs}
            for gi, sole in soles.items():
                others = [k for k in soles if k != gi]
                other = min((soles[k][0] for k in others), default=np.inf)
                cost = reach_cost(np.minimum(sole, other) - bottom, vs, self.reach_slack)
                if len(low):  # the low voxels explained by this leg or the other's best
                    gap = gaps[gi]
                    for k in others:
                        gap = np.minimum(gap, gaps[k][:1])
                    cost = cost + reach_cost(gap, vs, self.reach_slack).mean(axis=1)
                out[gi] = self.reach * cost
        return out

    def _costs_compiled(self, st: _PersonState, cues: PersonCues, P: np.ndarray,
                        groups: list[_Group]
                        ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray | None]]:
        """:meth:`_costs` by the compiled kernels (``plugins.pose.kernels``): the same
        numbers in three kernel calls (the silhouette term, when weighted, stays numpy)."""
        tab, blob_att, targets = self._level_tables(st, cues, groups)
        att, pts = tab.points(P)
        if self._voxel_only:
            fld = cues.field
            per_point = compiled.voxel_point_costs(pts, fld.sdf, fld.origin, fld.voxel_size,
                                                  fld._hi, tab.depth_cap)
        else:
            per_point = self.terms(cues, self.rig, pts, tab.depth_cap)
        costs, shapes, gaps = tab.costs(per_point, att, blob_att, targets, self.blob_sigma,
                                        self.blob_weight, self.blob_cap)
        if self._reach_on(cues, groups):  # mostly off from 6 cameras on: no slices
            reach = self._reach(st, cues, groups, [pts[:, a:a + c] for a, c in
                                                   zip(tab.starts, tab.counts, strict=True)])
            costs = [c if extra is None else c + extra
                     for c, extra in zip(costs, reach, strict=True)]
        if self.keypoint_term.active:  # a collision's inf stays inf
            costs = [self.keypoint_term.add(c, cues.person, st.body, P, g.name)
                     for c, g in zip(costs, groups, strict=True)]
        return (list(costs), list(shapes),
                [gaps[gi] if blob_att[gi] >= 0 else None for gi in range(len(groups))])


def capsule_z_range(points: np.ndarray, t: np.ndarray, radius: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest z [n] of a capsule from its bone points [n,m,3] (m >= 2) at the
    fractions ``t`` [m] from end a to end b, and its radius (metres)."""
    first, last = points[:, 0, 2], points[:, -1, 2]
    dz = (last - first) / (t[-1] - t[0])  # z of b - a
    za, zb = first - t[0] * dz, last + (1.0 - t[-1]) * dz
    return np.minimum(za, zb) - radius, np.maximum(za, zb) + radius


def _low_voxels(centers: np.ndarray, bottom: float, sk: Skeleton) -> np.ndarray:
    """[M,3] the person's voxel centres below half the rest knee height above ``bottom``
    (the feet and lower shins), at most ``LOW_VOXELS`` (a fixed stride subsample)."""
    knee = sk.rest_pelvis_height + sk.offsets[Skeleton.joint_index("right_knee"), 2]
    low = centers[centers[:, 2] < bottom + 0.5 * knee]
    return low[::max(1, int(np.ceil(len(low) / LOW_VOXELS)))]


def leg_gaps(low: np.ndarray, points: np.ndarray, t: np.ndarray, radii: np.ndarray
             ) -> np.ndarray:
    """[n,M] distance (metres) from each low voxel centre [M,3] to the surface of the
    nearest capsule of a leg, from the leg's bone points [n,C*m,3] (C capsules, m >= 2
    points each at the fractions ``t``) and the capsules' radii [C]."""
    n, m = points.shape[0], len(t)
    q = points.reshape(n, -1, m, 3)
    axis = (q[:, :, -1] - q[:, :, 0]) / (t[-1] - t[0])  # [n,C,3] b - a
    a = q[:, :, 0] - t[0] * axis
    d = point_segment_distance(low, a, a + axis) - radii  # [n,M,C]
    return d.min(axis=-1)


def auto_reach(num_cameras: int) -> float:
    """``auto`` reach weight for ``num_cameras`` (``AUTO_REACH``, linear between its
    entries, its end values beyond them)."""
    ks = sorted(AUTO_REACH)
    return float(np.interp(num_cameras, ks, [AUTO_REACH[k] for k in ks]))


def reach_cost(gap: np.ndarray, voxel_size: float, slack: float) -> np.ndarray:
    """[n] body-extent cost, voxels: how far (``gap`` [n], metres) the body's end stops
    short of the end of the person's voxels, beyond ``slack`` voxels; 0 where it reaches.

    Why (the torso's head against the top, the lower foot against the bottom): the voxel
    cost rewards depth, without a bound for the torso (pulled onto the medial axis) and
    up to the capsule radius for the limbs. Where the hull is much fatter than the body
    (few cameras, a background that leaks into the silhouettes) the deepest place for the
    torso and head is the fat trunk mass, and nothing in that cost says where the body
    ends: the skeleton sinks until its head sits at the chest and its legs fold, every
    point still inside the hull. The top of a person's voxels is the top of their head
    (unless a hand is raised above it) and the bottom is a sole, and the stature was
    measured from those voxels, so an upright skeleton pays nothing; a sunken one pays
    for the hull it leaves unexplained. The slack (``reach_slack``) is what a hull carved
    by few cameras adds above a head (its top varies from frame to frame). One voxel
    (the default) against three, four studio sequences, seeds 0-2, 20 frames: the
    four-camera ring 42.8 mm mean against 62.5 (three voxels let a standing person sink
    7 cm and cross his legs), the four corners 43.2 against 43.6; on the real recording
    the head centre at 1.59 m against 1.50 (hull top 1.71). Two voxels: the ring at 54.8
    (seed 0). A sunken skeleton is 10 or more voxels short.
    """
    return np.maximum(gap - slack * voxel_size, 0.0) / voxel_size


def _check_weight(value: str | float) -> float:
    """``silhouette_weight`` checked at construction; ``auto`` -> nan (known later)."""
    return float("nan") if value == "auto" else silhouette_weight(value, 0)


def _level_dict(name: str, given: dict | int | None, default: dict, cast) -> dict:
    """Per-level setting: a dict {torso, arms, legs} (missing keys default) or one number."""
    out = dict(default)
    if given is None:
        return out
    if isinstance(given, (int, float)):
        return {k: cast(given) for k in out}
    for k, v in dict(given).items():
        if k not in out:
            raise ConfigError(f"pose.{name} has no level {k!r}; levels: {', '.join(LEVELS)}")
        out[k] = cast(v)
        if out[k] <= 0:
            raise ConfigError(f"pose.{name}.{k} must be positive, got {v}")
    return out


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("pose", "particle_filter", ParticleFilterPose,
                 "hierarchical annealed particle filter, voxel or silhouette DT (the paper)")
