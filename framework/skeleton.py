"""The 33-DOF skeleton contract: DOF and joint names, joint limits, proportions and capsules.

Conventions
-----------
World frame: metres, right-handed, Z up, floor at z = 0. In the rest pose (every rotation
parameter 0) the person stands upright with straight legs, feet flat on the floor (when
the root z translation equals :attr:`SkeletonShape.rest_pelvis_height`), **facing +X with
their left side toward +Y**, arms hanging straight down by the sides (not a T-pose),
palms toward the thighs. Angles are radians.

Every joint frame is aligned with the world in the rest pose: local x = forward,
y = the person's left, z = up. Forward kinematics is the BVH one: a joint's local
rotation rotates the bones *below* it, ``R_j = R_parent @ L_j`` and
``p_j = p_parent + R_parent @ offset_j``. ``L_j`` is the product of the joint's elementary
rotations in the order listed below (intrinsic order: the first one is about the parent's
axis, the next ones about the already rotated axes).

DOF layout (``DOF_NAMES``; index: name — rotation; positive direction)
----------------------------------------------------------------------
 0- 2  root_x, root_y, root_z       pelvis position in the world (metres)
 3- 5  root_yaw, root_pitch, root_roll
                                    ``R_root = Rz(yaw) Ry(pitch) Rx(roll)``; yaw turns left
                                    (+X facing -> +Y), pitch leans forward, roll leans right
 6- 7  lumbar_flexion, lumbar_lateral   at ``spine`` (lumbar): Ry bend forward, Rx lean right
 8- 9  thoracic_flexion, thoracic_twist at ``chest``: Ry bend forward, Rz twist left
10-12  neck_flexion, neck_lateral, neck_twist
                                    at ``neck``: Ry chin down, Rx tilt right, Rz turn left
13-17  right_shoulder_flexion, _abduction, _rotation, right_elbow_flexion, right_wrist_flexion
                                    shoulder: flexion raises the arm forward, abduction
                                    sideways (away from the body), rotation = internal
                                    (medial) rotation about the upper-arm axis; the elbow
                                    flexes the forearm forward; the wrist bends the hand
                                    toward the palm
18-22  the same for the left arm (mirrored so that the same sign means the same motion)
23-27  right_hip_flexion, _abduction, _rotation, right_knee_flexion, right_ankle_dorsiflexion
                                    hip: flexion lifts the thigh forward, abduction sideways,
                                    rotation internal; the knee flexes the shin backward;
                                    dorsiflexion lifts the toes
28-32  the same for the left leg (mirrored)

So 33 = 3 translation + 30 rotation, 4 of them in the torso, as in Egashira et al.
The elbow group's second DOF is the wrist flexion (rather than a forearm twist, which
would not move any point of a capsule body and could not be observed).

Joint limits (:attr:`SkeletonShape.lower`, :attr:`SkeletonShape.upper`) are anatomical:
knees and elbows flex one way only (0..150 deg), the hip extends 30 deg and flexes 130 deg,
etc. Root translation and yaw are unbounded (+-inf).

Body shape: capsules (segment + radius) per body part, radii proportional to height and
to the per-person ``girth`` factor. Proportions follow the usual anthropometric
fractions of stature (Drillis & Contini, as tabulated by Winter, "Biomechanics and Motor
Control of Human Movement"); ``segment_scale`` rescales individual segments for a
specific person (e.g. one fitted to motion-capture data).

This module holds the contract only: the tables below and :class:`SkeletonShape`, one
person's proportions (rest offsets, limits, capsule radii, and where capsule ends and blob
points sit on the joint frames). Posing a skeleton (forward kinematics, the capsules and
blob points of a pose, self-collisions) is :class:`plugins.pose.kinematics.Skeleton`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CAPSULE_NAMES",
    "COLLISION_PAIRS",
    "DOF_GROUPS",
    "DOF_NAMES",
    "EVAL_INDEX",
    "EVAL_JOINTS",
    "JOINT_DOFS",
    "JOINT_NAMES",
    "JOINT_PARENTS",
    "N_DOF",
    "PARTS",
    "SEGMENTS",
    "SkeletonShape",
]

DOF_NAMES: tuple[str, ...] = (
    "root_x", "root_y", "root_z", "root_yaw", "root_pitch", "root_roll",
    "lumbar_flexion", "lumbar_lateral", "thoracic_flexion", "thoracic_twist",
    "neck_flexion", "neck_lateral", "neck_twist",
    "right_shoulder_flexion", "right_shoulder_abduction", "right_shoulder_rotation",
    "right_elbow_flexion", "right_wrist_flexion",
    "left_shoulder_flexion", "left_shoulder_abduction", "left_shoulder_rotation",
    "left_elbow_flexion", "left_wrist_flexion",
    "right_hip_flexion", "right_hip_abduction", "right_hip_rotation",
    "right_knee_flexion", "right_ankle_dorsiflexion",
    "left_hip_flexion", "left_hip_abduction", "left_hip_rotation",
    "left_knee_flexion", "left_ankle_dorsiflexion",
)
N_DOF = 33
assert len(DOF_NAMES) == N_DOF

DOF_GROUPS: dict[str, np.ndarray] = {
    "root_translation": np.arange(0, 3),
    "root_rotation": np.arange(3, 6),
    "torso": np.arange(6, 10),
    "head": np.arange(10, 13),
    "right_arm": np.arange(13, 18),
    "left_arm": np.arange(18, 23),
    "right_leg": np.arange(23, 28),
    "left_leg": np.arange(28, 33),
}

#: Anthropometric segments; ``Skeleton.segment_scale`` keys and ``bone_lengths()`` keys.
SEGMENTS: tuple[str, ...] = (
    "spine", "neck", "head", "shoulder_width", "shoulder_height", "upper_arm", "forearm", "hand",
    "hip_width", "thigh", "shin", "foot",
)

_X, _Y, _Z = 0, 1, 2
# Joint table: name, parent, rest offset in the parent frame as a fraction of the height,
# the segment scaling each offset component, and the joint's DOFs (index, axis, sign):
# a joint's DOFs rotate the bones below it (hip -> thigh, knee -> shin, ...).
# Heights at 1.70 m: hips 0.53 H, lumbar 0.60 H, chest 0.72 H, shoulders 0.80 H,
# neck 0.82 H, head centre 0.935 H, head top 1.0 H, ankles 0.039 H.
_S = ("spine",) * 3
_JOINTS: tuple[tuple[str, int, tuple[float, float, float], tuple[str, str, str],
                     tuple[tuple[int, int, int], ...]], ...] = (
    ("pelvis", -1, (0.0, 0.0, 0.0), _S, ((3, _Z, 1), (4, _Y, 1), (5, _X, 1))),
    ("spine", 0, (0.0, 0.0, 0.07), _S, ((6, _Y, 1), (7, _X, 1))),
    ("chest", 1, (0.0, 0.0, 0.12), _S, ((8, _Y, 1), (9, _Z, 1))),
    ("neck", 2, (0.0, 0.0, 0.10), _S, ((10, _Y, 1), (11, _X, 1), (12, _Z, 1))),
    ("head", 3, (0.0, 0.0, 0.115), ("neck",) * 3, ()),
    ("head_top", 4, (0.0, 0.0, 0.065), ("head",) * 3, ()),
    ("right_shoulder", 2, (0.0, -0.105, 0.08), ("spine", "shoulder_width", "shoulder_height"),
     ((13, _Y, -1), (14, _X, -1), (15, _Z, 1))),
    ("right_elbow", 6, (0.0, 0.0, -0.186), ("upper_arm",) * 3, ((16, _Y, -1),)),
    ("right_wrist", 7, (0.0, 0.0, -0.146), ("forearm",) * 3, ((17, _X, 1),)),
    ("right_hand", 8, (0.0, 0.0, -0.108), ("hand",) * 3, ()),
    ("left_shoulder", 2, (0.0, 0.105, 0.08), ("spine", "shoulder_width", "shoulder_height"),
     ((18, _Y, -1), (19, _X, 1), (20, _Z, -1))),
    ("left_elbow", 10, (0.0, 0.0, -0.186), ("upper_arm",) * 3, ((21, _Y, -1),)),
    ("left_wrist", 11, (0.0, 0.0, -0.146), ("forearm",) * 3, ((22, _X, -1),)),
    ("left_hand", 12, (0.0, 0.0, -0.108), ("hand",) * 3, ()),
    ("right_hip", 0, (0.0, -0.048, 0.0), ("hip_width",) * 3,
     ((23, _Y, -1), (24, _X, -1), (25, _Z, 1))),
    ("right_knee", 14, (0.0, 0.0, -0.245), ("thigh",) * 3, ((26, _Y, 1),)),
    ("right_ankle", 15, (0.0, 0.0, -0.246), ("shin",) * 3, ((27, _Y, -1),)),
    ("right_toe", 16, (0.11, 0.0, -0.03), ("foot",) * 3, ()),
    ("left_hip", 0, (0.0, 0.048, 0.0), ("hip_width",) * 3,
     ((28, _Y, -1), (29, _X, 1), (30, _Z, -1))),
    ("left_knee", 18, (0.0, 0.0, -0.245), ("thigh",) * 3, ((31, _Y, 1),)),
    ("left_ankle", 19, (0.0, 0.0, -0.246), ("shin",) * 3, ((32, _Y, -1),)),
    ("left_toe", 20, (0.11, 0.0, -0.03), ("foot",) * 3, ()),
)

JOINT_NAMES: tuple[str, ...] = tuple(j[0] for j in _JOINTS)
JOINT_PARENTS: tuple[int, ...] = tuple(j[1] for j in _JOINTS)
JOINT_DOFS: tuple[tuple[tuple[int, int, int], ...], ...] = tuple(j[4] for j in _JOINTS)
"""Per joint, its elementary rotations in order: (DOF index, axis 0/1/2 = x/y/z, sign)."""
_JI = {n: i for i, n in enumerate(JOINT_NAMES)}

EVAL_JOINTS: tuple[str, ...] = (
    "head", "neck", "pelvis", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle",
    "left_hip", "left_knee", "left_ankle",
)
EVAL_INDEX = np.array([_JI[n] for n in EVAL_JOINTS])  #: EVAL_JOINTS as JOINT_NAMES indices
PARTS: tuple[str, ...] = ("face", "right_hand", "left_hand", "right_foot", "left_foot")

# Joint limits in degrees for the 30 rotation DOFs (root translation/yaw unbounded).
_LIMITS_DEG = {
    "root_pitch": (-90, 90), "root_roll": (-90, 90),
    "lumbar_flexion": (-30, 70), "lumbar_lateral": (-35, 35),
    "thoracic_flexion": (-25, 45), "thoracic_twist": (-45, 45),
    "neck_flexion": (-60, 70), "neck_lateral": (-45, 45), "neck_twist": (-80, 80),
    "shoulder_flexion": (-60, 180), "shoulder_abduction": (-30, 170),
    "shoulder_rotation": (-90, 90), "elbow_flexion": (0, 150), "wrist_flexion": (-70, 80),
    "hip_flexion": (-30, 130), "hip_abduction": (-30, 60), "hip_rotation": (-40, 50),
    "knee_flexion": (0, 150), "ankle_dorsiflexion": (-50, 30),
}

# Capsules: name, end a, end b, radius / height. An end is either (frame joint, local
# point as a fraction of the height) or a joint name, meaning that joint's origin (so that
# bone capsules follow segment_scale exactly). Feet and hands are refined in __post_init__.
_CAPSULES = (
    ("torso", ("pelvis", (0.0, 0.0, 0.01)), ("chest", (0.0, 0.0, 0.06)), 0.068),
    ("pelvis_girdle", ("pelvis", (-0.005, -0.045, 0.01)), ("pelvis", (-0.005, 0.045, 0.01)),
     0.06),
    ("shoulder_girdle", ("chest", (0.0, -0.09, 0.075)), ("chest", (0.0, 0.09, 0.075)), 0.035),
    ("neck", ("neck", (0.0, 0.0, 0.0)), ("neck", (0.01, 0.0, 0.06)), 0.03),
    ("head", ("head", (0.005, 0.0, -0.015)), ("head", (0.0, 0.0, 0.01)), 0.055),
    ("right_upper_arm", "right_shoulder", "right_elbow", 0.024),
    ("right_forearm", "right_elbow", "right_wrist", 0.02),
    ("right_hand", "right_wrist", "right_hand", 0.02),
    ("left_upper_arm", "left_shoulder", "left_elbow", 0.024),
    ("left_forearm", "left_elbow", "left_wrist", 0.02),
    ("left_hand", "left_wrist", "left_hand", 0.02),
    ("right_thigh", "right_hip", "right_knee", 0.038),
    ("right_shin", "right_knee", "right_ankle", 0.027),
    ("right_foot", "right_ankle", "right_toe", 0.02),
    ("left_thigh", "left_hip", "left_knee", 0.038),
    ("left_shin", "left_knee", "left_ankle", 0.027),
    ("left_foot", "left_ankle", "left_toe", 0.02),
)
CAPSULE_NAMES: tuple[str, ...] = tuple(c[0] for c in _CAPSULES)
_CI = {n: i for i, n in enumerate(CAPSULE_NAMES)}

# Self-collision pairs: (capsule a, fraction of a skipped from its proximal end, capsule b).
# The upper arm and thigh touch the torso at the shoulder / hip by construction, so only
# their distal part is tested; hands, forearms, shins and feet are tested whole.
COLLISION_PAIRS = tuple(
    [(f"{s}_upper_arm", 0.4, "torso") for s in ("right", "left")]
    + [(f"{s}_{b}", 0.0, "torso") for s in ("right", "left") for b in ("forearm", "hand")]
    + [(f"{s}_thigh", 0.5, "torso") for s in ("right", "left")]
    + [(f"{s}_{b}", 0.0, "torso") for s in ("right", "left") for b in ("shin", "foot")]
    + [("right_thigh", 0.0, "left_thigh"), ("right_shin", 0.0, "left_shin"),
       ("right_thigh", 0.0, "left_shin"), ("right_shin", 0.0, "left_thigh"),
       ("right_foot", 0.0, "left_foot"), ("right_foot", 0.0, "left_shin"),
       ("right_shin", 0.0, "left_foot")]
)


@dataclass(eq=False)
class SkeletonShape:
    """One person's skeleton without a pose: proportions, joint limits and capsule shape.

    Attributes:
        height: nominal stature in metres; every length and radius scales with it.
        girth: capsule radius factor (1 = average build).
        segment_scale: optional per-segment length factors (keys from ``SEGMENTS``),
            applied on top of the height scaling.
        lower, upper: joint limits [33] (radians / metres; +-inf where unbounded).
        offsets: rest offsets [J, 3] of each joint in its parent's frame, metres.
        radii: capsule radii [B] metres, in ``CAPSULE_NAMES`` order.
        capsule_frames_a, capsule_frames_b: [B] joint (``JOINT_NAMES`` index) whose frame
            carries each capsule's end a / b.
        capsule_local_a, capsule_local_b: [B, 3] those ends in their joint's frame, metres.
        blob_frames, blob_local: [5] joint and [5, 3] local offset (metres) of each colour
            blob centre (``PARTS`` order: face surface, palm centres, shoe centres).
        rest_pelvis_height: root z (metres) at which the rest pose stands on z = 0.
    """

    height: float = 1.70
    girth: float = 1.0
    segment_scale: dict[str, float] = field(default_factory=dict)
    lower: np.ndarray = field(init=False, repr=False)
    upper: np.ndarray = field(init=False, repr=False)
    offsets: np.ndarray = field(init=False, repr=False)
    radii: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        unknown = set(self.segment_scale) - set(SEGMENTS)
        if unknown:
            raise ValueError(f"unknown segments {sorted(unknown)}; known: {SEGMENTS}")
        h = float(self.height)
        scale = {k: float(self.segment_scale.get(k, 1.0)) for k in SEGMENTS}
        self.offsets = np.array([
            [ratio * h * scale[key] for ratio, key in zip(j[2], j[3], strict=True)]
            for j in _JOINTS])

        lower = np.full(N_DOF, -np.inf)
        upper = np.full(N_DOF, np.inf)
        for i, name in enumerate(DOF_NAMES):
            key = name.removeprefix("right_").removeprefix("left_")
            if key in _LIMITS_DEG:
                lower[i], upper[i] = np.deg2rad(_LIMITS_DEG[key])
        self.lower, self.upper = lower, upper

        # Capsule end points as (frame joint index, local offset in metres).
        frames_a, frames_b, loc_a, loc_b, radii = [], [], [], [], []
        for name, end_a, end_b, radius in _CAPSULES:
            for end, frames, locs in ((end_a, frames_a, loc_a), (end_b, frames_b, loc_b)):
                if isinstance(end, str):  # a joint origin
                    frames.append(_JI[end])
                    locs.append(np.zeros(3))
                else:
                    frames.append(_JI[end[0]])
                    locs.append(np.asarray(end[1]) * h)
            radii.append(radius * h * self.girth)
            if name == "head":  # the head follows the "head" segment scale
                loc_a[-1] = loc_a[-1] * scale["head"]
                loc_b[-1] = loc_b[-1] * scale["head"]
        # Feet: a sole-level capsule from heel to toe, so that the rest pose stands on z=0.
        r_foot = 0.02 * h * self.girth
        ankle_h = 0.039 * h * scale["foot"]
        for side in ("right", "left"):
            c = _CI[f"{side}_foot"]
            toe = self.offsets[_JI[f"{side}_toe"]]
            frames_a[c] = frames_b[c] = _JI[f"{side}_ankle"]
            loc_a[c] = np.array([-0.025 * h * scale["foot"], 0.0, -ankle_h + r_foot])
            loc_b[c] = np.array([toe[0] - r_foot, 0.0, -ankle_h + r_foot])
        # Hands: from just below the wrist to one radius short of the hand end.
        for side in ("right", "left"):
            c = _CI[f"{side}_hand"]
            end = self.offsets[_JI[f"{side}_hand"]]
            length = np.linalg.norm(end)
            frames_a[c] = frames_b[c] = _JI[f"{side}_wrist"]
            loc_a[c] = 0.12 * end
            loc_b[c] = end * (1.0 - radii[c] / length)
        self.capsule_frames_a = np.array(frames_a)
        self.capsule_frames_b = np.array(frames_b)
        self.capsule_local_a = np.array(loc_a)
        self.capsule_local_b = np.array(loc_b)
        self.radii = np.array(radii)

        # Blob points: (frame joint, local offset).
        hand_r = self.offsets[_JI["right_hand"]]
        hand_l = self.offsets[_JI["left_hand"]]
        foot_c = 0.5 * (loc_a[_CI["right_foot"]] + loc_b[_CI["right_foot"]])
        self.blob_frames = np.array(
            [_JI["head"], _JI["right_wrist"], _JI["left_wrist"], _JI["right_ankle"],
             _JI["left_ankle"]])
        self.blob_local = np.array([
            # face: centroid of the skin cap in front of the head (0.4 head radii forward)
            np.array([0.022, 0.0, -0.005]) * h * scale["head"],
            0.45 * hand_r, 0.45 * hand_l,  # palm centre
            foot_c, foot_c,  # shoe centre
        ])

        self.rest_pelvis_height = float(-(self.offsets[_JI["right_knee"], 2]
                                          + self.offsets[_JI["right_ankle"], 2])
                                        + ankle_h)

    # ------------------------------------------------------------------ poses
    def rest_params(self, position_xy: tuple[float, float] = (0.0, 0.0),
                    yaw: float = 0.0) -> np.ndarray:
        """Rest pose [33] standing at ``position_xy`` (metres) facing ``yaw`` (radians)."""
        p = np.zeros(N_DOF)
        p[0], p[1] = position_xy
        p[2] = self.rest_pelvis_height
        p[3] = yaw
        return p

    # ------------------------------------------------------------------ limits
    def clamp(self, params: np.ndarray) -> np.ndarray:
        """Params clipped to the joint limits (same shape as the input)."""
        return np.clip(params, self.lower, self.upper)

    def within_limits(self, params: np.ndarray, atol: float = 1e-9) -> np.ndarray:
        """Bool [P] (or a bool for [33]): every DOF within its limits (+ ``atol``)."""
        params = np.asarray(params, dtype=float)
        return np.all((params >= self.lower - atol) & (params <= self.upper + atol), axis=-1)

    # ------------------------------------------------------------------ sizes
    def bone_lengths(self) -> dict[str, float]:
        """Rest lengths of the ``SEGMENTS`` (metres).

        ``spine`` is pelvis to neck, ``neck`` neck to head centre, ``head`` head centre to
        head top, the widths are between the left and right joint centres,
        ``shoulder_height`` is the height of the shoulder joints above the chest joint,
        ``foot`` ankle to toe; the limb segments are joint to joint.
        """
        off = self.offsets
        ji = _JI
        return {
            "spine": float(sum(np.linalg.norm(off[ji[n]]) for n in ("spine", "chest", "neck"))),
            "neck": float(np.linalg.norm(off[ji["head"]])),
            "head": float(np.linalg.norm(off[ji["head_top"]])),
            "shoulder_width": float(abs(off[ji["left_shoulder"], 1] -
                                        off[ji["right_shoulder"], 1])),
            "shoulder_height": float(off[ji["right_shoulder"], 2]),
            "upper_arm": float(np.linalg.norm(off[ji["right_elbow"]])),
            "forearm": float(np.linalg.norm(off[ji["right_wrist"]])),
            "hand": float(np.linalg.norm(off[ji["right_hand"]])),
            "hip_width": float(abs(off[ji["left_hip"], 1] - off[ji["right_hip"], 1])),
            "thigh": float(np.linalg.norm(off[ji["right_knee"]])),
            "shin": float(np.linalg.norm(off[ji["right_ankle"]])),
            "foot": float(np.linalg.norm(off[ji["right_toe"]])),
        }

    @staticmethod
    def joint_index(name: str) -> int:
        """Index of a joint in ``JOINT_NAMES``."""
        return _JI[name]

    @staticmethod
    def dof_index(name: str) -> int:
        """Index of a DOF in ``DOF_NAMES``."""
        return DOF_NAMES.index(name)

