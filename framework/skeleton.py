"""The 33-DOF kinematic skeleton shared by the synthetic studio and the pose estimators.

Conventions
-----------
World frame: metres, right-handed, Z up, floor at z = 0. In the rest pose (every rotation
parameter 0) the person stands upright with straight legs, feet flat on the floor (when
the root z translation equals :attr:`Skeleton.rest_pelvis_height`), **facing +X with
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

Joint limits (:attr:`Skeleton.lower`, :attr:`Skeleton.upper`) are anatomical: knees and
elbows flex one way only (0..150 deg), the hip extends 30 deg and flexes 130 deg, etc.
Root translation and yaw are unbounded (+-inf).

Body shape: capsules (segment + radius) per body part, radii proportional to height and
to the per-person ``girth`` factor. Proportions follow the usual anthropometric
fractions of stature (Drillis & Contini, as tabulated by Winter, "Biomechanics and Motor
Control of Human Movement"); ``segment_scale`` rescales individual segments for a
specific person (e.g. one fitted to motion-capture data).

Speed: :meth:`Skeleton.forward` is vectorised over poses (Python loops only over the 22
joints); 500 poses take about 1 ms on one desktop core, about a quarter of it in
``np.sin``/``np.cos`` (``python -m framework.skeleton`` prints a timing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CAPSULE_NAMES",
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
    "Skeleton",
    "capsule_distance",
    "rotate_joint",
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
_COLLISION_PAIRS = tuple(
    [(f"{s}_upper_arm", 0.4, "torso") for s in ("right", "left")]
    + [(f"{s}_{b}", 0.0, "torso") for s in ("right", "left") for b in ("forearm", "hand")]
    + [(f"{s}_thigh", 0.5, "torso") for s in ("right", "left")]
    + [(f"{s}_{b}", 0.0, "torso") for s in ("right", "left") for b in ("shin", "foot")]
    + [("right_thigh", 0.0, "left_thigh"), ("right_shin", 0.0, "left_shin"),
       ("right_thigh", 0.0, "left_shin"), ("right_shin", 0.0, "left_thigh"),
       ("right_foot", 0.0, "left_foot"), ("right_foot", 0.0, "left_shin"),
       ("right_shin", 0.0, "left_foot")]
)


def frame_points(rot: np.ndarray, pos: np.ndarray, local: np.ndarray) -> np.ndarray:
    """World points ``pos + rot @ local`` of local offsets attached to joint frames.

    ``rot`` [..., 3, 3], ``pos`` [..., 3], ``local`` [..., 3] (broadcast), metres. Written
    out per column instead of an einsum (whose tiny inner loops are 3-4 times slower);
    ``Skeleton`` and ``plugins.pose.common.BodyModel`` share it, so both give the same bits.
    """
    return pos + (rot[..., 0] * local[..., 0, None] + rot[..., 1] * local[..., 1, None]
                  + rot[..., 2] * local[..., 2, None])


def rotate_joint(rot: np.ndarray, dofs: tuple[tuple[int, int, int], ...], cos: np.ndarray,
                 sin: np.ndarray, tmp: np.ndarray, tmp2: np.ndarray) -> None:
    """Apply a joint's elementary rotations in place: ``R <- R @ R_axis(t)`` per DOF.

    ``rot`` [3,3,P] (batch axis last), ``dofs`` the joint's ``JOINT_DOFS`` entry, ``cos``
    and ``sin`` [30,P] of the rotation DOFs (``sin`` already times the DOF sign), ``tmp``
    and ``tmp2`` [3,P] scratch. Only columns a, b of R change, without temporaries; the
    forward kinematics of ``Skeleton`` and of ``plugins.pose.common.BodyModel`` share it,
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


@dataclass(eq=False)
class Skeleton:
    """One person's body model: kinematic tree, joint limits and capsule shape.

    Attributes:
        height: nominal stature in metres; every length and radius scales with it.
        girth: capsule radius factor (1 = average build).
        segment_scale: optional per-segment length factors (keys from ``SEGMENTS``),
            applied on top of the height scaling.
        lower, upper: joint limits [33] (radians / metres; +-inf where unbounded).
        offsets: rest offsets [J, 3] of each joint in its parent's frame, metres.
        radii: capsule radii [B] metres, in ``CAPSULE_NAMES`` order.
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

        self._offset_axes = [np.flatnonzero(o) for o in self.offsets]
        # Sign of each rotation DOF about its joint axis (mirrored left/right limbs).
        self._dof_sign = np.zeros(N_DOF - 3)
        for dofs in JOINT_DOFS:
            for idx, _, sign in dofs:
                self._dof_sign[idx - 3] = sign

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
        self._cap_frames_a = np.array(frames_a)
        self._cap_frames_b = np.array(frames_b)
        self._cap_loc_a = np.array(loc_a)
        self._cap_loc_b = np.array(loc_b)
        self.radii = np.array(radii)

        # Blob points: (frame joint, local offset).
        hand_r = self.offsets[_JI["right_hand"]]
        hand_l = self.offsets[_JI["left_hand"]]
        foot_c = 0.5 * (loc_a[_CI["right_foot"]] + loc_b[_CI["right_foot"]])
        self._blob_frames = np.array(
            [_JI["head"], _JI["right_wrist"], _JI["left_wrist"], _JI["right_ankle"],
             _JI["left_ankle"]])
        self._blob_loc = np.array([
            # face: centroid of the skin cap in front of the head (0.4 head radii forward)
            np.array([0.022, 0.0, -0.005]) * h * scale["head"],
            0.45 * hand_r, 0.45 * hand_l,  # palm centre
            foot_c, foot_c,  # shoe centre
        ])

        # Collision pair tables.
        self._col_a = np.array([_CI[a] for a, _, _ in _COLLISION_PAIRS])
        self._col_skip = np.array([f for _, f, _ in _COLLISION_PAIRS])
        self._col_b = np.array([_CI[b] for _, _, b in _COLLISION_PAIRS])

        self.rest_pelvis_height = float(-(self.offsets[_JI["right_knee"], 2]
                                          + self.offsets[_JI["right_ankle"], 2])
                                        + ankle_h)

    # ------------------------------------------------------------------ kinematics
    def rest_params(self, position_xy: tuple[float, float] = (0.0, 0.0),
                    yaw: float = 0.0) -> np.ndarray:
        """Rest pose [33] standing at ``position_xy`` (metres) facing ``yaw`` (radians)."""
        p = np.zeros(N_DOF)
        p[0], p[1] = position_xy
        p[2] = self.rest_pelvis_height
        p[3] = yaw
        return p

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
        out = self._points(rot, pos, self._blob_frames, self._blob_loc)
        return out[0] if params.ndim == 1 else out

    def capsules(self, params: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """The body as capsules: ends a [P, B, 3], b [P, B, 3], radii [B] (metres), names [B].

        Torso (pelvis to upper chest), pelvis and shoulder girdles, neck, head, upper arms,
        forearms, hands, thighs, shins, feet (``CAPSULE_NAMES`` order). For params [33]
        the P axis is dropped.
        """
        params = np.asarray(params, dtype=float)
        rot, pos = self.forward_frames(np.atleast_2d(params))
        a = self._points(rot, pos, self._cap_frames_a, self._cap_loc_a)
        b = self._points(rot, pos, self._cap_frames_b, self._cap_loc_b)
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


if __name__ == "__main__":  # quick timing: python -m framework.skeleton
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
