"""Real two-person motion: CMU subjects 18 and 19, trial 01 ("walk, shake hands").

A helper module (no plugin hooks) for the synthetic studio and for pose-accuracy tests.
:func:`load_cmu_handshake` reads the two BVH files in ``data/cmu`` (see the README there
for the source and attribution), and returns, per selected frame and person, the CMU
joints mapped to our 15 evaluation joints and our 33-DOF skeleton fitted to them.

Conversion (facts from ``data/cmu/README.md``):

- units: 1 file unit = :data:`CMU_UNIT_M` = 0.056444 m;
- axes: the files are Y up; our world is Z up. We use the rigid rotation
  ``world = WORLD_FROM_FILE @ file`` (world x = file z, world y = file x, world z = file
  y), the inverse of :data:`framework.bvh.Y_UP_FROM_Z_UP`. The people approach each other
  along world X: subject 18 walks toward -X, subject 19 toward +X;
- timing: 120 Hz (the 18_01 header's 1/30 s is wrong); the first frame of 19_01 is a
  T-pose and is dropped, after which frame i of 18_01 matches frame i of 19_01
  (303 frames each);
- placement: subject 19 is translated by :data:`SUBJECT19_SHIFT_FILE_Z` = +0.25 m along the
  file's z axis (world +X) before conversion, because the two files come from different
  conversions with different origins; with the shift their right hands touch around
  frames 120-145 (wrists ~0.14 m apart) with the torsos still >= 0.23 m apart;
- the returned clip is centred so that the pair's mean hip (pelvis) position over the clip
  is at the world origin in x and y (z is untouched: the floor stays at z = 0);
- 18_01's root Euler angles jump near frames 260-266 (gimbal lock); the BVH reader turns
  every frame's angles into rotation matrices before composing, so positions and
  orientations are continuous and nothing is interpolated in Euler space.

Joint mapping (CMU 18_01 name / 19_01 name -> our evaluation joint):

============== ========================== ================================================
ours           18_01 / 19_01              note
============== ========================== ================================================
head           head+head_end / Head+Head_end  midpoint of the head joint (skull base) and
                                          its End Site (forehead), ~ our head centre
neck           lowerneck+upperneck / Neck+Neck1  midpoint: the lower neck sits ~4 cm below
                                          the shoulders, the upper ~5 cm above; our neck is
                                          the neck base at shoulder level
pelvis         lfemur+rfemur / LeftUpLeg+RightUpLeg  midpoint of the hip joints (not the
                                          CMU root, which is ~0.1 m higher)
*_shoulder     l/rhumerus / Left/RightArm  glenohumeral joint
*_elbow        l/rradius / Left/RightForeArm
*_wrist        l/rwrist / Left/RightHand
*_hip          l/rfemur / Left/RightUpLeg
*_knee         l/rtibia / Left/RightLeg
*_ankle        l/rfoot / Left/RightFoot
============== ========================== ================================================

Fitting: each person gets a :class:`~plugins.pose.kinematics.Skeleton` whose nominal height is
the least-squares scale of our segment lengths to the CMU ones and whose
``segment_scale`` matches the CMU spine, neck, shoulder and hip widths, arm and leg
segments; then every frame is fitted by inverse kinematics (``scipy.optimize.
least_squares`` within the joint limits, warm-started from the previous frame) to the
15 mapped joints plus the directions of the feet, hands and face.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from framework.bvh import Y_UP_FROM_Z_UP, BVHMotion, read_bvh
from framework.skeleton import EVAL_JOINTS, JOINT_NAMES, N_DOF
from plugins.pose.kinematics import Skeleton

__all__ = [
    "CMU_DATA_DIR",
    "CMU_FPS",
    "CMU_UNIT_M",
    "CMUSequence",
    "SUBJECT19_SHIFT_FILE_Z",
    "WORLD_FROM_FILE",
    "cmu_eval_joints",
    "fit_skeleton_sequence",
    "load_cmu_handshake",
]

CMU_DATA_DIR = Path(__file__).resolve().parent / "data" / "cmu"
CMU_UNIT_M = 0.056444  # metres per file unit: (1 / 0.45) * 2.54 cm
CMU_FPS = 120.0  # true capture rate of both files
SUBJECT19_SHIFT_FILE_Z = 0.25  # metres along the file z axis, applied to subject 19
WORLD_FROM_FILE = Y_UP_FROM_Z_UP.T  # our Z-up world from the files' Y-up frame
N_FRAMES = 303  # synchronised frames (19_01's T-pose frame dropped)

# Per-file joint names: eval joint -> tuple of CMU joints averaged; plus extra landmarks.
_NAMES_18 = {
    "head": ("head", "head_end"), "neck": ("lowerneck", "upperneck"),
    "pelvis": ("lfemur", "rfemur"),
    "right_shoulder": ("rhumerus",), "right_elbow": ("rradius",), "right_wrist": ("rwrist",),
    "left_shoulder": ("lhumerus",), "left_elbow": ("lradius",), "left_wrist": ("lwrist",),
    "right_hip": ("rfemur",), "right_knee": ("rtibia",), "right_ankle": ("rfoot",),
    "left_hip": ("lfemur",), "left_knee": ("ltibia",), "left_ankle": ("lfoot",),
    # landmarks for the direction terms of the fit
    "right_toe": ("rtoes_end",), "left_toe": ("ltoes_end",),
    "right_hand": ("rfingers_end",), "left_hand": ("lfingers_end",),
    "head_rotation": ("head",),
}
_NAMES_19 = {
    "head": ("Head", "Head_end"), "neck": ("Neck", "Neck1"),
    "pelvis": ("LeftUpLeg", "RightUpLeg"),
    "right_shoulder": ("RightArm",), "right_elbow": ("RightForeArm",),
    "right_wrist": ("RightHand",),
    "left_shoulder": ("LeftArm",), "left_elbow": ("LeftForeArm",), "left_wrist": ("LeftHand",),
    "right_hip": ("RightUpLeg",), "right_knee": ("RightLeg",), "right_ankle": ("RightFoot",),
    "left_hip": ("LeftUpLeg",), "left_knee": ("LeftLeg",), "left_ankle": ("LeftFoot",),
    "right_toe": ("RightToeBase_end",), "left_toe": ("LeftToeBase_end",),
    "right_hand": ("RightHandIndex1_end",), "left_hand": ("LeftHandIndex1_end",),
    "head_rotation": ("Head",),
}
_EJ = {n: i for i, n in enumerate(EVAL_JOINTS)}
# Segments fitted to the CMU skeleton: name -> (eval joint pairs whose distances average).
_SEGMENT_PAIRS = {
    "spine": (("pelvis", "neck"),),
    "neck": (("neck", "head"),),
    "shoulder_width": (("left_shoulder", "right_shoulder"),),
    "upper_arm": (("right_shoulder", "right_elbow"), ("left_shoulder", "left_elbow")),
    "forearm": (("right_elbow", "right_wrist"), ("left_elbow", "left_wrist")),
    "hip_width": (("left_hip", "right_hip"),),
    "thigh": (("right_hip", "right_knee"), ("left_hip", "left_knee")),
    "shin": (("right_knee", "right_ankle"), ("left_knee", "left_ankle")),
}


@dataclass
class CMUSequence:
    """The handshake clip, persons ordered (subject 18, subject 19).

    Attributes:
        eval_joints: CMU joints mapped to ``EVAL_JOINTS``, [F, 2, 15, 3] metres, Z-up world,
            centred (pair's mean pelvis over the clip at x = y = 0).
        params: our skeleton parameters fitted to them, [F, 2, 33].
        heights: nominal stature of each person, [2] metres (``skeletons[i].height``).
        skeletons: the two fitted body models (height + segment scales).
        fps: frame rate of the returned frames (``CMU_FPS / stride``).
        frames: indices [F] of the returned frames in the 303 synchronised frames
            (18_01 numbering; 19_01 frame = index + 1).
        fit_error_mm: mean distance [F, 2] between the fitted skeleton's evaluation joints
            and ``eval_joints``, millimetres.
        source_fps: capture rate of the recording (120 Hz).
        offset_xy: the (x, y) translation [2] that was subtracted to centre the clip.
    """

    eval_joints: np.ndarray
    params: np.ndarray
    heights: np.ndarray
    skeletons: list[Skeleton]
    fps: float
    frames: np.ndarray
    fit_error_mm: np.ndarray
    source_fps: float = CMU_FPS
    offset_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    subjects: tuple[str, str] = ("18", "19")


def _landmarks(motion: BVHMotion, names: dict[str, tuple[str, ...]],
               frames: np.ndarray, shift_file: np.ndarray) -> dict[str, np.ndarray]:
    """World landmarks (metres, Z up) {name: [F, 3]} and the head forward axis [F, 3]."""
    pos = motion.positions(CMU_UNIT_M)[frames] + shift_file  # [F, J, 3] file axes, metres
    rot = motion.global_rotations()[frames]
    out = {}
    for key, joints in names.items():
        idx = [motion.index(n) for n in joints]
        if key == "head_rotation":
            # the CMU rest pose faces file +z, so the head frame's z axis is "forward"
            out["head_forward"] = rot[:, idx[0], :, 2] @ WORLD_FROM_FILE.T
        else:
            out[key] = pos[:, idx].mean(axis=1) @ WORLD_FROM_FILE.T
    return out


def cmu_eval_joints(landmarks: dict[str, np.ndarray]) -> np.ndarray:
    """Stack the mapped evaluation joints [F, 15, 3] from :func:`_landmarks` output."""
    return np.stack([landmarks[n] for n in EVAL_JOINTS], axis=1)


def _fit_body(eval_zero: np.ndarray) -> Skeleton:
    """Skeleton sized to CMU segment lengths measured on one frame of joints [15, 3]."""
    base = Skeleton(height=1.70).bone_lengths()
    cmu = {k: float(np.mean([np.linalg.norm(eval_zero[_EJ[a]] - eval_zero[_EJ[b]])
                             for a, b in pairs])) for k, pairs in _SEGMENT_PAIRS.items()}
    ours = np.array([base[k] for k in cmu])
    theirs = np.array(list(cmu.values()))
    s = float(ours @ theirs / (ours @ ours))  # least-squares overall scale
    scale = {k: cmu[k] / (base[k] * s) for k in cmu}
    # Shoulder height above our chest joint, from the CMU shoulders' height above the
    # pelvis (the zero pose is upright): our pelvis->chest is 0.19 H of the 0.29 H spine.
    rest = Skeleton(height=1.70 * s, segment_scale=scale)
    shoulders = 0.5 * (eval_zero[_EJ["left_shoulder"]] + eval_zero[_EJ["right_shoulder"]])
    above_pelvis = shoulders[2] - eval_zero[_EJ["pelvis"], 2]
    ji = Skeleton.joint_index
    chest_above_pelvis = rest.offsets[ji("spine"), 2] + rest.offsets[ji("chest"), 2]
    scale["shoulder_height"] = float(above_pelvis - chest_above_pelvis) / (
        rest.bone_lengths()["shoulder_height"])
    return Skeleton(height=1.70 * s, segment_scale=scale)


# Direction terms (our joint from, our joint to; the landmarks carry the same names) and
# the weights of the soft terms of the fit.
_DIRECTIONS = (("right_ankle", "right_toe"), ("left_ankle", "left_toe"),
               ("right_wrist", "right_hand"), ("left_wrist", "left_hand"))
_W_DIRECTION = 0.05  # metres of residual per unit of direction mismatch
_W_SMOOTH = 0.003  # metres per radian of change from the previous frame's solution


def fit_skeleton_sequence(skeleton: Skeleton, landmarks: dict[str, np.ndarray],
                          x0: np.ndarray | None = None) -> np.ndarray:
    """Fit params [F, 33] of ``skeleton`` to landmark trajectories, frame by frame.

    ``landmarks`` maps each of ``EVAL_JOINTS`` and ``right_toe``, ``left_toe``,
    ``right_hand``, ``left_hand`` to world positions [F, 3] (metres), and
    ``head_forward`` to the face direction [F, 3] (unit vectors). ``x0`` [33] seeds the
    first frame (default: rest pose at the first pelvis position, facing along the hips).

    Least squares on the 15 evaluation joints (metres) plus weak terms for the foot,
    hand and face directions and for staying close to the previous frame; joint limits
    are hard bounds. The Jacobian is a forward difference evaluated as one batched
    forward-kinematics call per iteration.
    """
    ji = {n: i for i, n in enumerate(JOINT_NAMES)}
    targets = cmu_eval_joints(landmarks)  # [F, 15, 3]
    n_frames = targets.shape[0]
    dir_targets = []
    for a, b in _DIRECTIONS:  # landmark names equal our joint names
        d = landmarks[b] - landmarks[a]
        dir_targets.append(d / np.linalg.norm(d, axis=-1, keepdims=True))
    dir_targets.append(landmarks["head_forward"])
    dir_targets = np.stack(dir_targets, axis=1)  # [F, 5, 3]
    dir_from = np.array([ji[a] for a, _ in _DIRECTIONS])
    dir_to = np.array([ji[b] for _, b in _DIRECTIONS])
    head = ji["head"]
    eval_idx = np.array([ji[n] for n in EVAL_JOINTS])
    lo, hi = skeleton.lower, skeleton.upper
    h = 1e-6

    def residuals(x: np.ndarray, f: int, prev: np.ndarray) -> np.ndarray:
        """Residuals [K, R] for candidate params x [K, 33] at frame f."""
        rot, pos = skeleton.forward_frames(x)
        r_joint = (pos[:, eval_idx] - targets[f]).reshape(len(x), -1)
        d = pos[:, dir_to] - pos[:, dir_from]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        d = np.concatenate([d, rot[:, head, None, :, 0]], axis=1)  # + face forward axis
        r_dir = _W_DIRECTION * (d - dir_targets[f]).reshape(len(x), -1)
        r_smooth = _W_SMOOTH * (x[:, 3:] - prev[3:])
        return np.concatenate([r_joint, r_dir, r_smooth], axis=1)

    out = np.empty((n_frames, N_DOF))
    if x0 is None:
        x0 = skeleton.rest_params()
        x0[:3] = targets[0, _EJ["pelvis"]]
        left = targets[0, _EJ["left_hip"]] - targets[0, _EJ["right_hip"]]
        x0[3] = np.arctan2(-left[0], left[1])  # rest pose has its left side toward +Y
    x = skeleton.clamp(x0)
    steps = np.eye(N_DOF) * h
    for f in range(n_frames):
        prev = x.copy()

        def fun(v: np.ndarray, f: int = f, prev: np.ndarray = prev) -> np.ndarray:
            return residuals(v[None], f, prev)[0]

        def jac(v: np.ndarray, f: int = f, prev: np.ndarray = prev) -> np.ndarray:
            r = residuals(np.vstack([v[None], v + steps]), f, prev)
            return ((r[1:] - r[0]) / h).T

        sol = least_squares(fun, x, jac=jac, bounds=(lo, hi), method="trf",
                            max_nfev=200 if f == 0 else 40, xtol=1e-5, ftol=1e-5)
        x = sol.x
        out[f] = x
    return out


def load_cmu_handshake(stride: int = 4, start: int = 0, stop: int | None = None,
                       data_dir: str | Path | None = None) -> CMUSequence:
    """Load the CMU 18/19 handshake and fit our skeleton to it.

    Args:
        stride: keep every ``stride``-th of the 303 synchronised 120 Hz frames.
        start, stop: frame range in the synchronised numbering (``stop`` exclusive,
            None = 303).
        data_dir: folder with ``18_01.bvh`` and ``19_01.bvh`` (default: the copies in
            ``plugins/dataset/data/cmu``).

    Returns:
        A :class:`CMUSequence` (metres, Z-up world, persons = subjects 18 and 19).
    """
    folder = Path(data_dir) if data_dir is not None else CMU_DATA_DIR
    frames = np.arange(N_FRAMES)[start:stop:stride]
    if frames.size == 0:
        raise ValueError(f"empty frame selection start={start} stop={stop} stride={stride}")
    m18 = read_bvh(folder / "18_01.bvh")
    m19 = read_bvh(folder / "19_01.bvh")
    if m18.n_frames != N_FRAMES or m19.n_frames != N_FRAMES + 1:
        raise ValueError(f"expected 303/304 frames, got {m18.n_frames}/{m19.n_frames}")

    shift19 = np.array([0.0, 0.0, SUBJECT19_SHIFT_FILE_Z])
    lm = [_landmarks(m18, _NAMES_18, frames, np.zeros(3)),
          _landmarks(m19, _NAMES_19, frames + 1, shift19)]  # +1: drop 19_01's T-pose

    # Centre the pair's mean pelvis over the clip at x = y = 0.
    offset = np.zeros(3)
    offset[:2] = np.mean([d["pelvis"][:, :2].mean(axis=0) for d in lm], axis=0)
    for d in lm:
        for k in d:
            if k != "head_forward":
                d[k] = d[k] - offset

    # Body sizes from the zero pose (bone lengths are constant in a BVH file).
    skeletons = []
    for motion, names in ((m18, _NAMES_18), (m19, _NAMES_19)):
        zero = BVHMotion(motion.names, motion.parents, motion.offsets, motion.channels,
                         motion.frame_time, np.zeros((1, motion.motion.shape[1])))
        zlm = _landmarks(zero, names, np.array([0]), np.zeros(3))
        skeletons.append(_fit_body(cmu_eval_joints(zlm)[0]))

    eval_joints = np.stack([cmu_eval_joints(d) for d in lm], axis=1)  # [F, 2, 15, 3]
    params = np.stack([fit_skeleton_sequence(sk, d) for sk, d in zip(skeletons, lm, strict=True)],
                      axis=1)
    fitted = np.stack([sk.eval_joints(params[:, i]) for i, sk in enumerate(skeletons)], axis=1)
    err = np.linalg.norm(fitted - eval_joints, axis=-1).mean(axis=-1) * 1e3
    return CMUSequence(
        eval_joints=eval_joints,
        params=params,
        heights=np.array([sk.height for sk in skeletons]),
        skeletons=skeletons,
        fps=CMU_FPS / stride,
        frames=frames,
        fit_error_mm=err,
        offset_xy=offset[:2].copy(),
    )
