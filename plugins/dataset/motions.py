"""Keyframed interaction motions of the synthetic studio (helper module, no hooks).

Every sequence returns skeleton parameters [F,P,33] sampled from keyframes placed at
normalised times u in [0, 1] and interpolated per DOF with a shape-preserving cubic
(PCHIP, no overshoot), then clamped to the joint limits. The contact poses are not
hand-tuned distances: the approach distance is solved by bisection so that the touching
capsules overlap by ``CONTACT_DEPTH`` metres, which makes the contact real 3D overlap
(one connected visual hull) for any person heights.

World: metres, Z up. Person A (id 1) stands at -X facing +X, person B (id 2) at +X facing
-X (yaw pi, so B's left side is toward -Y).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.interpolate import PchipInterpolator

from framework.skeleton import DOF_NAMES
from plugins.pose.kinematics import Skeleton, capsule_distance

CONTACT_DEPTH = 0.03
"""How deep (metres) the touching capsules overlap at the contact keyframes."""

_D = {n: i for i, n in enumerate(DOF_NAMES)}


def pose(sk: Skeleton, x: float, y: float, yaw: float, **deg: float) -> np.ndarray:
    """Params [33]: rest pose at (x, y) facing ``yaw`` (rad) plus DOFs in degrees."""
    p = sk.rest_params((x, y), yaw)
    for name, value in deg.items():
        p[_D[name]] += np.deg2rad(value)
    return p


def interpolate(times: Sequence[float], poses: np.ndarray, num_frames: int,
                sk: Skeleton) -> np.ndarray:
    """PCHIP through keyframes [K,33] at ``times`` [K]; returns clamped params [F,33]."""
    u = np.linspace(0.0, 1.0, int(num_frames))
    out = PchipInterpolator(np.asarray(times, float), np.asarray(poses, float), axis=0)(u)
    return lift_to_floor(sk, sk.clamp(out))


def lift_to_floor(sk: Skeleton, params: np.ndarray) -> np.ndarray:
    """Raise the root of poses [F,33] whose body would go below the floor z = 0."""
    a, b, r, _ = sk.capsules(params)
    low = np.minimum(a[..., 2], b[..., 2]) - r
    out = params.copy()
    out[:, 2] += np.maximum(0.0, -low.min(axis=1))
    return out


def gap(sk_a: Skeleton, pa: np.ndarray, parts_a: Sequence[str],
        sk_b: Skeleton, pb: np.ndarray, parts_b: Sequence[str]) -> float:
    """Smallest surface gap (metres, < 0 = overlap) between named capsules of two bodies."""
    a0, a1, ra, na = sk_a.capsules(pa)
    b0, b1, rb, nb = sk_b.capsules(pb)
    ia = [na.index(n) for n in parts_a]
    ib = [nb.index(n) for n in parts_b]
    d = capsule_distance(a0[ia][:, None], a1[ia][:, None], b0[ib][None], b1[ib][None])
    return float(np.min(d - ra[ia][:, None] - rb[ib][None]))


def bisect(f: Callable[[float], float], lo: float, hi: float, target: float = 0.0,
           iters: int = 40) -> float:
    """x in [lo, hi] with f(x) = target for a monotone f (either direction)."""
    flo = f(lo) - target
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        fm = f(mid) - target
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _hand_z(sk: Skeleton, p: np.ndarray) -> float:
    return float(sk.blob_points(p)[1, 2])


# --------------------------------------------------------------------------- sequences


def handshake(sks: Sequence[Skeleton], num_frames: int = 16) -> np.ndarray:
    """A and B step in, shake right hands (hands overlap), let go and step back. [F,2,33]"""
    A, B = sks[0], sks[1]
    arm = dict(right_shoulder_flexion=45.0, right_elbow_flexion=35.0, right_wrist_flexion=-10.0)

    def arm_pose(sk: Skeleton, x: float, yaw: float, flex: float, abd: float,
                 shake: float = 0.0) -> np.ndarray:
        return pose(sk, x, 0.0, yaw, **dict(arm, right_shoulder_flexion=flex + shake,
                                             right_shoulder_abduction=abd))

    # each brings the right hand (adduction) to 1.5 cm right of the midline, so the two
    # hands pass side by side 3 cm apart (less than two hand radii: they overlap) ...
    def lateral(sk: Skeleton, abd: float) -> float:
        return float(sk.blob_points(arm_pose(sk, 0.0, 0.0, 45.0, abd))[1, 1])

    abd_a = bisect(lambda v: lateral(A, v), -30.0, 10.0, -0.015)
    abd_b = bisect(lambda v: lateral(B, v), -30.0, 10.0, -0.015)
    # ... B raises the arm to A's hand height ...
    za = _hand_z(A, arm_pose(A, 0.0, 0.0, 45.0, abd_a))
    flex_b = bisect(lambda f: _hand_z(B, arm_pose(B, 0.0, 0.0, f, abd_b)), 10.0, 90.0, za)

    def touch(s: float, shake: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        return (arm_pose(A, -s / 2, 0.0, 45.0, abd_a, shake),
                arm_pose(B, s / 2, np.pi, flex_b, abd_b, shake))

    # ... and the distance is solved on the approaching side (gap grows with s there)
    hands = ("right_hand",)

    def s_contact(shake: float) -> float:
        def hand_gap(s: float) -> float:
            pa, pb = touch(s, shake)
            return gap(A, pa, hands, B, pb, hands)

        grid = np.linspace(0.3, 1.6, 66)
        s_min = float(grid[np.argmin([hand_gap(s) for s in grid])])
        return bisect(hand_gap, s_min, 1.6, -CONTACT_DEPTH)

    # the shake changes the reach, so the distance is re-solved for each shake angle
    s_touch, s_up, s_down = s_contact(0.0), s_contact(5.0), s_contact(-4.0)
    s0, s1 = 1.5, 1.4
    walk = dict(left_hip_flexion=15.0, right_hip_flexion=-8.0, left_knee_flexion=15.0)
    keys_a, keys_b = [], []
    spec = [  # u, distance, arm fraction, shake (deg), step
        (0.00, s0, 0.0, 0.0, 0.0),
        (0.18, 0.5 * (s0 + s_touch), 0.3, 0.0, 1.0),
        (0.30, s_touch + 0.12, 0.85, 0.0, 0.0),
        (0.40, s_touch, 1.0, 0.0, 0.0),
        (0.52, s_up, 1.0, 5.0, 0.0),
        (0.62, s_down, 1.0, -4.0, 0.0),
        (0.70, s_touch, 1.0, 0.0, 0.0),
        (0.80, s_touch + 0.12, 0.6, 0.0, 0.0),
        (0.90, 0.5 * (s1 + s_touch), 0.2, 0.0, 1.0),
        (1.00, s1, 0.0, 0.0, 0.0),
    ]
    for _, s, frac, shake, step in spec:
        pa, pb = touch(s, shake)
        ra, rb = pose(A, -s / 2, 0.0, 0.0), pose(B, s / 2, 0.0, np.pi)
        pa = ra + frac * (pa - ra)
        pb = rb + frac * (pb - rb)
        for k, v in walk.items():
            pa[_D[k]] += step * np.deg2rad(v)
            pb[_D[k]] += step * np.deg2rad(v)
        keys_a.append(pa)
        keys_b.append(pb)
    times = [k[0] for k in spec]
    return np.stack([interpolate(times, keys_a, num_frames, A),
                     interpolate(times, keys_b, num_frames, B)], axis=1)


def shoulder_touch(sks: Sequence[Skeleton], num_frames: int = 12) -> np.ndarray:
    """A steps in and puts the right hand on B's left shoulder, then withdraws. [F,2,33]"""
    A, B = sks[0], sks[1]
    xb = 0.65
    pb = pose(B, xb, 0.0, np.pi, neck_twist=-10.0)
    target_z = float(B.forward(pb)[B.joint_index("left_shoulder"), 2]) + 0.03

    def reach(x: float, flex: float) -> np.ndarray:
        return pose(A, x, 0.0, 0.0, right_shoulder_flexion=flex, right_elbow_flexion=12.0,
                    right_wrist_flexion=-15.0, thoracic_flexion=5.0)

    flex = bisect(lambda f: _hand_z(A, reach(-0.2, f)), 40.0, 120.0, target_z)
    x_touch = bisect(lambda x: gap(A, reach(x, flex), ("right_hand",), B, pb,
                                   ("shoulder_girdle", "left_upper_arm")),
                     -1.2, 0.3, -CONTACT_DEPTH)
    x0 = xb - 1.45
    rest_a = pose(A, x0, 0.0, 0.0)
    step = pose(A, 0.5 * (x0 + x_touch), 0.0, 0.0, right_hip_flexion=18.0,
                right_knee_flexion=20.0, left_hip_flexion=-6.0,
                right_shoulder_flexion=0.4 * flex, right_elbow_flexion=25.0)
    near = reach(x_touch - 0.10, flex - 15.0)
    t = reach(x_touch, flex)
    t2 = reach(x_touch, flex + 1.0)
    back = reach(x_touch - 0.12, 0.5 * flex)
    end = pose(A, x0 + 0.1, 0.0, 0.0)
    times = [0.0, 0.2, 0.33, 0.42, 0.62, 0.74, 1.0]
    keys_a = [rest_a, step, near, t, t2, back, end]
    turn = pose(B, xb, 0.0, np.pi, neck_twist=-10.0, neck_flexion=8.0)
    keys_b = [pose(B, xb, 0.0, np.pi), pb, pb, pb, turn, turn, pose(B, xb, 0.0, np.pi)]
    return np.stack([interpolate(times, keys_a, num_frames, A),
                     interpolate(times, keys_b, num_frames, B)], axis=1)


def kick(sks: Sequence[Skeleton], num_frames: int = 20) -> np.ndarray:
    """A kicks B's left thigh with the right foot, then puts the foot down. [F,2,33]"""
    A, B = sks[0], sks[1]
    xb = 0.6
    pb = pose(B, xb, 0.0, np.pi)

    def kick_pose(x: float) -> np.ndarray:
        return pose(A, x, 0.0, 0.0, root_pitch=-8.0, right_hip_flexion=62.0,
                    right_knee_flexion=20.0, right_ankle_dorsiflexion=-30.0,
                    left_knee_flexion=8.0, right_shoulder_flexion=-15.0,
                    left_shoulder_flexion=25.0, left_shoulder_abduction=20.0)

    x_touch = bisect(lambda x: gap(A, kick_pose(x), ("right_foot", "right_shin"), B, pb,
                                   ("left_thigh",)), -1.2, 0.2, -CONTACT_DEPTH)
    x0 = xb - 1.5
    chamber = pose(A, x_touch - 0.05, 0.0, 0.0, root_pitch=-4.0, right_hip_flexion=70.0,
                   right_knee_flexion=95.0, left_knee_flexion=8.0, right_ankle_dorsiflexion=-20.0,
                   left_shoulder_flexion=20.0)
    k = kick_pose(x_touch)
    recoil = chamber.copy()
    keys_a = [pose(A, x0, 0.0, 0.0),
              pose(A, 0.5 * (x0 + x_touch), 0.0, 0.0, left_hip_flexion=20.0,
                   left_knee_flexion=25.0, right_hip_flexion=-10.0),
              pose(A, x_touch, 0.0, 0.0),
              chamber, k, k, recoil,
              pose(A, x_touch - 0.1, 0.0, 0.0),
              pose(A, x0 + 0.1, 0.0, 0.0)]
    times = [0.0, 0.15, 0.28, 0.36, 0.44, 0.62, 0.72, 0.84, 1.0]
    flinch = pose(B, xb, 0.0, np.pi, left_shoulder_abduction=12.0, neck_flexion=10.0)
    keys_b = [pb, pb, pb, pb, pb, flinch, flinch, pb, pb]
    return np.stack([interpolate(times, keys_a, num_frames, A),
                     interpolate(times, keys_b, num_frames, B)], axis=1)


def walk_by(sk: Skeleton, num_frames: int, y: float, x0: float, x1: float,
            strides: float = 3.0) -> np.ndarray:
    """A person walking along +X at lateral position ``y`` (legs and arms swing). [F,33]"""
    u = np.linspace(0.0, 1.0, int(num_frames))
    phase = 2 * np.pi * strides * u
    out = np.repeat(pose(sk, x0, y, 0.0)[None], len(u), axis=0)
    out[:, 0] = x0 + (x1 - x0) * u
    swing = np.deg2rad(22.0) * np.sin(phase)
    out[:, _D["right_hip_flexion"]] = swing
    out[:, _D["left_hip_flexion"]] = -swing
    out[:, _D["right_knee_flexion"]] = np.deg2rad(30.0) * np.clip(np.sin(phase + 1.2), 0, None)
    out[:, _D["left_knee_flexion"]] = np.deg2rad(30.0) * np.clip(-np.sin(phase + 1.2), 0, None)
    out[:, _D["right_shoulder_flexion"]] = -0.8 * swing
    out[:, _D["left_shoulder_flexion"]] = 0.8 * swing
    out[:, _D["right_elbow_flexion"]] = np.deg2rad(15.0)
    out[:, _D["left_elbow_flexion"]] = np.deg2rad(15.0)
    return lift_to_floor(sk, sk.clamp(out))


def three(sks: Sequence[Skeleton], num_frames: int = 24) -> np.ndarray:
    """A shakes B's hand while C walks past behind them (y = +0.9 m). [F,3,33]"""
    ab = handshake(sks[:2], num_frames)
    c = walk_by(sks[2], num_frames, y=0.9, x0=-1.4, x1=1.4)
    return np.concatenate([ab, c[:, None]], axis=1)


SEQUENCES: dict[str, Callable[[Sequence[Skeleton], int], np.ndarray]] = {
    "handshake": handshake,
    "shoulder_touch": shoulder_touch,
    "kick": kick,
    "three": three,
}
