"""BVH (Biovision Hierarchy) motion files: a reader and a writer.

Reader
    :func:`read_bvh` parses any BVH hierarchy: CRLF or LF line ends, any Euler order per
    ``CHANNELS`` line (the rotations are applied as *intrinsic* rotations in the declared
    order, i.e. ``R_local = R_c1 @ R_c2 @ R_c3``), position channels on any joint (added
    to the joint's ``OFFSET``), and ``End Site`` blocks, which become channel-less joints
    named ``"<parent>_end"``. Forward kinematics (:meth:`BVHMotion.positions`,
    :meth:`BVHMotion.global_rotations`) is vectorised over frames; units are those of the
    file unless ``scale`` is given. Axes are the file's own (BVH files are usually Y up).
    The channel rotations are products of elementary cos/sin matrices
    (:func:`plugins.pose.kinematics.axis_rotation`) rather than scipy's quaternion path,
    which rounds differently: the synthetic studio's CMU sequence is fitted to this
    reader's joints, so its rendered images depend on these bits.

Writer
    :func:`write_bvh` writes a motion of our 33-DOF skeleton
    (:class:`plugins.pose.kinematics.Skeleton`, which supplies the joint frames).
    Every internal joint of the skeleton becomes a BVH ``JOINT`` with the same name and its
    rest ``OFFSET``; the five leaf joints (``head_top``, hand and toe ends) become
    ``End Site`` blocks (read back as ``"<parent>_end"``, see :func:`bvh_joint_name`).
    The root (``pelvis``) has ``Xposition Yposition Zposition Zrotation Yrotation
    Xrotation``, every other joint ``Zrotation Yrotation Xrotation`` (the ZYX order that
    Blender and MotionBuilder use), angles in degrees, from scipy's
    :class:`~scipy.spatial.transform.Rotation` (at gimbal lock the X angle is 0). Lengths
    are written in metres times ``scale`` (``scale=100`` gives centimetres). By default the
    file is in our Z-up world (x forward, y left, z up for a person at yaw 0); ``y_up=True``
    rotates the whole world rigidly to the usual BVH Y-up frame (file x = our y, file y =
    our z, file z = our x, so the person faces file +z with their left toward file +x, like
    the CMU files).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from framework.atomic import write_text_atomic
from framework.skeleton import JOINT_NAMES, JOINT_PARENTS
from plugins.pose.kinematics import Skeleton, axis_rotation

__all__ = [
    "BVHMotion",
    "Y_UP_FROM_Z_UP",
    "bvh_joint_name",
    "read_bvh",
    "write_bvh",
]

#: Rotation taking our Z-up world coordinates to the Y-up file frame used with ``y_up=True``
#: (file x = our y, file y = our z, file z = our x). A proper rotation (det +1).
Y_UP_FROM_Z_UP = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


# ----------------------------------------------------------------------------- rotations
def _zyx_degrees(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] -> intrinsic ZYX Euler angles [..., 3] (z, y, x) in
    degrees, y in [-90, 90]; at gimbal lock (|y| = 90) x is 0 and z takes the rest."""
    flat = Rotation.from_matrix(np.asarray(rot, dtype=float).reshape(-1, 3, 3))
    with warnings.catch_warnings():
        # at |y| = 90 only z -+ x is determined: x = 0 is an exact choice, not a failure
        warnings.filterwarnings("ignore", "Gimbal lock", UserWarning)
        angles = flat.as_euler("ZYX", degrees=True)
    return angles.reshape(np.shape(rot)[:-2] + (3,))


# ----------------------------------------------------------------------------- reading
@dataclass
class BVHMotion:
    """A parsed BVH file.

    Attributes:
        names: joint names [J] in file order (parents before children); End Sites are
            named ``"<parent>_end"``.
        parents: parent index per joint [J], -1 for the root.
        offsets: rest offsets [J, 3] in file units, in the parent's frame.
        channels: channel names per joint, e.g. ``["Zrotation", "Yrotation", "Xrotation"]``
            (empty for End Sites).
        frame_time: seconds per frame as stated in the file.
        motion: channel values [F, C] (degrees for rotations, file units for positions).
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[list[str]]
    frame_time: float
    motion: np.ndarray
    channel_start: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        counts = np.array([len(c) for c in self.channels], dtype=int)
        self.channel_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of joint ``name`` (KeyError listing the names if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r}; joints are {self.names}") from None

    def _local(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Local translation [F, 3] (offset + position channels) and rotation [F, 3, 3]."""
        f = self.n_frames
        trans = np.broadcast_to(self.offsets[j], (f, 3)).copy()
        rot = np.broadcast_to(np.eye(3), (f, 3, 3)).copy()
        start = self.channel_start[j]
        for k, ch in enumerate(self.channels[j]):
            values = self.motion[:, start + k]
            axis = _AXIS_INDEX[ch[0].upper()]
            if ch.lower().endswith("position"):
                trans[:, axis] += values
            else:  # intrinsic: post-multiply in declared order
                rot = rot @ axis_rotation(axis, np.deg2rad(values))
        return trans, rot

    def _forward(self) -> tuple[np.ndarray, np.ndarray]:
        f, nj = self.n_frames, self.n_joints
        pos = np.zeros((f, nj, 3))
        rot = np.zeros((f, nj, 3, 3))
        for j in range(nj):  # file order: parents come first
            trans, local = self._local(j)
            p = self.parents[j]
            if p < 0:
                pos[:, j] = trans
                rot[:, j] = local
            else:
                pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", rot[:, p], trans)
                rot[:, j] = rot[:, p] @ local
        return rot, pos

    def positions(self, scale: float = 1.0) -> np.ndarray:
        """World positions [F, J, 3] of every joint (incl. End Sites), file units * ``scale``."""
        return self._forward()[1] * scale

    def global_rotations(self) -> np.ndarray:
        """World rotation [F, J, 3, 3] of every joint frame (End Sites: their parent's)."""
        return self._forward()[0]


def read_bvh(path: str | Path) -> BVHMotion:
    """Parse a BVH file (see the module docstring for the conventions)."""
    tokens = Path(path).read_text().split()  # whitespace split: CRLF/tabs don't matter
    pos = 0

    def take() -> str:
        nonlocal pos
        tok = tokens[pos]
        pos += 1
        return tok

    def expect(word: str) -> None:
        tok = take()
        if tok.upper() != word.upper():
            raise ValueError(f"{path}: expected {word!r}, found {tok!r} (token {pos - 1})")

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []

    expect("HIERARCHY")
    stack: list[int] = []  # indices of the open joints
    while True:
        tok = take()
        up = tok.upper()
        if up in ("ROOT", "JOINT"):
            name = take()
            parent = stack[-1] if stack else -1
        elif up == "END":
            expect("Site")
            parent = stack[-1]
            name = f"{names[parent]}_end"
        elif up == "}":
            stack.pop()
            continue
        elif up == "MOTION":
            break
        else:
            raise ValueError(f"{path}: unexpected token {tok!r} in HIERARCHY")
        expect("{")
        expect("OFFSET")
        off = [float(take()) for _ in range(3)]
        chans: list[str] = []
        if up != "END" and tokens[pos].upper() == "CHANNELS":
            take()
            chans = [take() for _ in range(int(take()))]
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        channels.append(chans)
        stack.append(len(names) - 1)
    if stack:
        raise ValueError(f"{path}: unbalanced braces in HIERARCHY")

    expect("Frames:")
    n_frames = int(take())
    expect("Frame")
    expect("Time:")
    frame_time = float(take())
    n_channels = sum(len(c) for c in channels)
    values = np.asarray(tokens[pos:pos + n_frames * n_channels], dtype=float)
    if values.size != n_frames * n_channels:
        raise ValueError(f"{path}: expected {n_frames}x{n_channels} values, got {values.size}")
    return BVHMotion(
        names=names,
        parents=np.asarray(parents, dtype=int),
        offsets=np.asarray(offsets, dtype=float).reshape(-1, 3),
        channels=channels,
        frame_time=frame_time,
        motion=values.reshape(n_frames, n_channels),
    )


# ----------------------------------------------------------------------------- writing
def bvh_joint_name(skeleton_joint: str) -> str:
    """Name under which :func:`read_bvh` returns a skeleton joint from a written file.

    Internal joints keep their name; a leaf (written as an End Site) is ``"<parent>_end"``.
    """
    j = JOINT_NAMES.index(skeleton_joint)
    if j in JOINT_PARENTS:
        return skeleton_joint
    return f"{JOINT_NAMES[JOINT_PARENTS[j]]}_end"


def write_bvh(
    path: str | Path,
    skeleton: Skeleton,
    params: np.ndarray,
    frame_time: float,
    *,
    scale: float = 1.0,
    y_up: bool = False,
) -> None:
    """Write a motion of ``skeleton`` to a BVH file.

    Args:
        path: output file.
        skeleton: the body model (its rest offsets become the BVH ``OFFSET`` lines).
        params: skeleton parameters [F, 33] (or [33] for one frame), metres / radians.
        frame_time: seconds per frame.
        scale: file units per metre (1 = metres, 100 = centimetres).
        y_up: rotate the world to Y up (see the module docstring); default Z up.
    """
    params = np.atleast_2d(np.asarray(params, dtype=float))
    rot, pos = skeleton.forward_frames(params)  # [F,J,3,3], [F,J,3]
    parents = JOINT_PARENTS
    offsets = skeleton.offsets * scale  # [J,3] in the parent's frame
    conv = Y_UP_FROM_Z_UP if y_up else np.eye(3)

    # Local rotation of each joint relative to its parent, conjugated into the file frame.
    local = rot.copy()
    child_rot = rot[:, 1:]
    par_rot = rot[:, [parents[j] for j in range(1, len(JOINT_NAMES))]]
    local[:, 1:] = np.swapaxes(par_rot, -1, -2) @ child_rot
    local = conv @ local @ conv.T  # root: R' = C R C^T; others: L' = C L C^T
    euler = _zyx_degrees(local)  # [F,J,3] degrees
    root_pos = (pos[:, 0] @ conv.T) * scale
    offsets = offsets @ conv.T

    children: dict[int, list[int]] = {j: [] for j in range(len(JOINT_NAMES))}
    for j in range(1, len(JOINT_NAMES)):
        children[parents[j]].append(j)

    lines: list[str] = ["HIERARCHY"]
    columns: list[np.ndarray] = []

    def fmt(v: np.ndarray) -> str:
        return " ".join(f"{x:.6f}" for x in v)

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        if not children[j]:
            lines.extend([f"{ind}End Site", f"{ind}{{", f"{ind}\tOFFSET {fmt(offsets[j])}",
                          f"{ind}}}"])
            return
        if j == 0:
            lines.append(f"ROOT {JOINT_NAMES[j]}")
        else:
            lines.append(f"{ind}JOINT {JOINT_NAMES[j]}")
        lines.extend([f"{ind}{{", f"{ind}\tOFFSET {fmt(offsets[j] if j else np.zeros(3))}"])
        if j == 0:
            lines.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition "
                         "Zrotation Yrotation Xrotation")
            columns.append(root_pos)
        else:
            lines.append(f"{ind}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        columns.append(euler[:, j])
        for c in children[j]:
            emit(c, depth + 1)
        lines.append(f"{ind}}}")

    emit(0, 0)
    data = np.concatenate(columns, axis=1)
    lines += ["MOTION", f"Frames: {data.shape[0]}", f"Frame Time: {frame_time:.8f}"]
    lines += [" ".join(f"{x:.6f}" for x in row) for row in data]
    write_text_atomic(path, "\n".join(lines) + "\n")
