"""Synthetic studio rendering: camera ring, capsule bodies, Open3D ray casting.

Helper module of the synthetic dataset plugins (no hooks). Everything is in metres, world
Z up, floor z = 0; cameras follow OpenCV (``framework.geometry.Camera``).

Palette (module constants, the blob detector derives its thresholds from them):

- ``SKIN_RGB`` (220, 170, 130): face and hands; YCrCb Cr ~ 156. The face is the front
  of the head (surface normal n with n . forward >= ``FACE_COS``); the rest of the head
  is ``HAIR_RGB``, near black, so the face blob sits in front of the head centre as on
  a real person and its offset tells which way the person faces.
- ``SHOE_RGB`` (40, 170, 60): saturated green shoes, Cr ~ 71, hue ~ 128 deg.
- ``CLOTHING_RGB``: blues, purple and greys (Cr <= 135, none red / orange / brown /
  pink, none green); person p (0-based) wears shirt ``CLOTHING_RGB[2p % 6]`` (torso,
  shoulders, neck, arms) and trousers ``CLOTHING_RGB[(2p + 1) % 6]`` (pelvis, legs).
- ``BACKGROUND_RGB``: mean of the low-saturation grey background texture.

Shading is Lambertian with a strong ambient term, pixel = albedo * (AMBIENT + DIFFUSE *
max(0, n . light)), so the darkest skin is still 0.5 * SKIN_RGB (same hue, Cr ~ 142).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtri

from framework.geometry import Camera, CameraRig
from plugins.pose.kinematics import capsule_distance

SKIN_RGB: tuple[int, int, int] = (220, 170, 130)
SHOE_RGB: tuple[int, int, int] = (40, 170, 60)
CLOTHING_RGB: tuple[tuple[int, int, int], ...] = (
    (40, 70, 160),    # blue        (shirt of person 1)
    (75, 78, 88),     # dark grey   (trousers of person 1)
    (90, 60, 160),    # purple      (shirt of person 2)
    (30, 40, 90),     # navy        (trousers of person 2)
    (60, 100, 140),   # steel blue  (shirt of person 3)
    (50, 50, 55),     # charcoal    (trousers of person 3)
)
BACKGROUND_RGB: tuple[int, int, int] = (165, 163, 158)
HAIR_RGB: tuple[int, int, int] = (35, 32, 35)
FACE_COS = -0.2
AMBIENT, DIFFUSE = 0.5, 0.5
LIGHT_DIR = np.array([0.4, 0.3, 1.0]) / np.linalg.norm([0.4, 0.3, 1.0])

SKIN_CAPSULES = ("head", "right_hand", "left_hand")
SHOE_CAPSULES = ("right_foot", "left_foot")
TROUSER_CAPSULES = ("pelvis_girdle", "right_thigh", "left_thigh", "right_shin", "left_shin")


APPEARANCE_KEYS = ("skin", "shoe", "shirt", "trousers", "hair")
"""Keys of a person's appearance override (each an RGB triple 0..255)."""


def person_colors(person: int, names: Sequence[str],
                  appearance: dict | None = None) -> np.ndarray:
    """Albedo [B,3] float (0..255) of each capsule of person ``person`` (0-based).

    ``appearance`` overrides the palette for this person: any of ``APPEARANCE_KEYS``
    mapped to an RGB triple; missing keys keep the studio palette.
    """
    look = {"skin": SKIN_RGB, "shoe": SHOE_RGB,
            "shirt": CLOTHING_RGB[(2 * person) % len(CLOTHING_RGB)],
            "trousers": CLOTHING_RGB[(2 * person + 1) % len(CLOTHING_RGB)]}
    for key, rgb in (appearance or {}).items():
        if key not in APPEARANCE_KEYS:
            raise ValueError(f"appearance key {key!r} is not one of {APPEARANCE_KEYS}")
        look[key] = tuple(float(c) for c in rgb)
    out = []
    for n in names:
        if n in SKIN_CAPSULES:
            out.append(look["skin"])
        elif n in SHOE_CAPSULES:
            out.append(look["shoe"])
        elif n in TROUSER_CAPSULES:
            out.append(look["trousers"])
        else:
            out.append(look["shirt"])
    return np.asarray(out, dtype=np.float32)


def ring_rig(
    num_cameras: int = 8,
    radius: float = 4.0,
    camera_height: float = 2.0,
    width: int = 640,
    height: int = 480,
    focal: float = 650.0,
    distortion: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    target: Sequence[float] = (0.0, 0.0, 0.9),
    azimuth: float = 0.0,
) -> CameraRig:
    """A ring of ``num_cameras`` cameras around ``target`` looking at it.

    Camera k sits at azimuth (k + 0.5) * 360 / N degrees plus ``azimuth`` radians (so by
    default none looks exactly along the people's approach axis X), ``radius`` metres
    from the target's vertical axis and
    ``camera_height`` metres above the floor. Principal point at the image centre,
    square pixels of focal length ``focal`` pixels, distortion (k1, k2, p1, p2, k3).
    """
    target = np.asarray(target, dtype=np.float64)
    cams = []
    for k in range(int(num_cameras)):
        az = 2 * np.pi * (k + 0.5) / num_cameras + azimuth
        c = np.array([target[0] + radius * np.cos(az), target[1] + radius * np.sin(az),
                      camera_height])
        z = target - c
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0],
                      [0.0, 0.0, 1.0]])
        cams.append(Camera(f"cam{k}", K, np.asarray(distortion, float), R, -R @ c,
                           width, height))
    return CameraRig(cams)


def camera_rays(cam: Camera) -> np.ndarray:
    """Unit world ray directions [H,W,3] float32 through every pixel centre.

    Goes through the lens model (``cv2.undistortPoints``), so a 3D point hit by the ray of
    pixel (u, v) projects back to (u, v) with ``Camera.project``.
    """
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64),
                       np.arange(cam.height, dtype=np.float64))
    pix = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
    if cam.has_distortion:
        xy = cv2.undistortPoints(pix, cam.K, cam.dist).reshape(-1, 2)
    else:
        Kinv = np.linalg.inv(cam.K)
        xy = pix.reshape(-1, 2) @ Kinv[:2, :2].T + Kinv[:2, 2]
    d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ cam.R  # R^T per row
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d.reshape(cam.height, cam.width, 3).astype(np.float32)


def background_plate(cam_index: int, width: int, height: int, seed: int) -> np.ndarray:
    """Seeded low-saturation grey texture [H,W,3] uint8 (multi-scale smooth noise)."""
    rng = np.random.default_rng([int(seed), int(cam_index), 2])
    lum = np.zeros((height, width), np.float32)
    for cell, amp in ((64, 10.0), (16, 6.0), (4, 3.0)):
        small = rng.standard_normal((height // cell + 2, width // cell + 2)).astype(np.float32)
        lum += amp * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    tint = rng.standard_normal((height // 32 + 2, width // 32 + 2, 3)).astype(np.float32)
    tint = 2.0 * cv2.resize(tint, (width, height), interpolation=cv2.INTER_CUBIC)
    img = np.asarray(BACKGROUND_RGB, np.float32) + lum[..., None] + tint
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# Gaussian quantiles at the 65536 mid-points of (0, 1): indexing this table with uniform
# random 16-bit integers draws standard normal samples (inverse-CDF method), ~4x faster
# than ``Generator.standard_normal`` (which dominated the render time).
_GAUSS_TABLE = ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


def sensor_noise(shape: tuple[int, ...], std: float, seed: int, frame_index: int) -> np.ndarray:
    """Zero-mean Gaussian noise [shape] float32 with standard deviation ``std`` (grey
    levels), seeded by (seed, frame index); drawn by inverse CDF from 16-bit uniforms."""
    rng = np.random.default_rng([int(seed), int(frame_index), 1])
    n = int(np.prod(shape))
    u = np.frombuffer(rng.bytes(2 * n), np.uint16)
    return (_GAUSS_TABLE[u] * np.float32(std)).reshape(shape)


# --------------------------------------------------------------------------- bodies


@dataclass
class Bodies:
    """All capsules of all people in one frame.

    Attributes:
        a, b: [C,3] segment ends, metres.
        radius: [C] metres.
        person: [C] person id 1..P.
        albedo: [C,3] float32 colour 0..255.
        facing: [C,3] unit forward direction of the head for head capsules (hair behind
            the face), zeros for every other capsule.
    """

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    person: np.ndarray
    albedo: np.ndarray
    facing: np.ndarray | None = None
    hair: np.ndarray | None = None

    @classmethod
    def from_skeletons(cls, skeletons: Sequence, params: np.ndarray,
                       appearance: Sequence[dict] | None = None) -> Bodies:
        """Capsules of person p+1 from ``skeletons[p].capsules(params[p])``;
        ``appearance[p]`` overrides person p's colours (see ``person_colors``)."""
        looks = list(appearance or [])
        a, b, r, per, alb, fac, hair = [], [], [], [], [], [], []
        for p, (sk, prm) in enumerate(zip(skeletons, params, strict=True)):
            prm = np.asarray(prm, float)
            pa, pb, pr, names = sk.capsules(prm)
            a.append(pa)
            b.append(pb)
            r.append(pr)
            per.append(np.full(len(pr), p + 1, np.int32))
            look = looks[p] if p < len(looks) else None
            alb.append(person_colors(p, names, look))
            hair.append(np.tile(np.asarray((look or {}).get("hair", HAIR_RGB), np.float32),
                                (len(pr), 1)))
            rot, _ = sk.forward_frames(prm)
            f = np.zeros((len(pr), 3))
            f[names.index("head")] = rot[sk.joint_index("head"), :, 0]  # local x = forward
            fac.append(f)
        return cls(np.concatenate(a), np.concatenate(b), np.concatenate(r),
                   np.concatenate(per), np.concatenate(alb), np.concatenate(fac),
                   np.concatenate(hair))

    def label_points(self, points: np.ndarray) -> np.ndarray:
        """Person id [M] uint8 of world points [M,3] (0 outside every body).

        A point inside capsules of two people (contact overlap) takes the person whose
        capsule it is deepest inside. One vectorised pass over the points per capsule,
        restricted to the capsule's bounding box.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        best = np.zeros(len(pts))  # depth inside the best capsule so far (0 = outside)
        out = np.zeros(len(pts), np.uint8)
        lo = np.minimum(self.a, self.b) - self.radius[:, None]
        hi = np.maximum(self.a, self.b) + self.radius[:, None]
        for c in range(len(self.radius)):
            idx = np.flatnonzero(np.all((pts >= lo[c]) & (pts <= hi[c]), axis=1))
            if idx.size == 0:
                continue
            ab = self.b[c] - self.a[c]
            ap = pts[idx] - self.a[c]
            t = np.clip(ap @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            depth = self.radius[c] - np.linalg.norm(ap - t[:, None] * ab, axis=1)
            win = depth > best[idx]
            best[idx[win]] = depth[win]
            out[idx[win]] = self.person[c]
        return out

    def min_gap(self, p: int, q: int) -> float:
        """Smallest surface gap between persons p and q, metres (< 0: overlap)."""
        i, j = self.person == p, self.person == q
        d = capsule_distance(self.a[i][:, None], self.b[i][:, None],
                             self.a[j][None], self.b[j][None])
        return float(np.min(d - self.radius[i][:, None] - self.radius[j][None]))

    def touching(self, tolerance: float = 0.01) -> bool:
        """True when some pair of people is within ``tolerance`` metres of contact."""
        ids = np.unique(self.person)
        return any(self.min_gap(p, q) < tolerance for k, p in enumerate(ids) for q in ids[k + 1:])

    def bounds(self) -> np.ndarray:
        """[2,3] axis-aligned box of all capsules, metres."""
        r = self.radius[:, None]
        lo = np.minimum(self.a - r, self.b - r).min(axis=0)
        hi = np.maximum(self.a + r, self.b + r).max(axis=0)
        return np.stack([lo, hi])


def _capsule_template(n_theta: int, n_lat: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit capsule grid: directions [V,3], upper-end flag [V], triangles [T,3].

    Rows run from the pole at the b end (+z) to the pole at the a end; each row has
    ``n_theta`` vertices (pole rows are degenerate, which Embree ignores).
    """
    lat_up = np.linspace(np.pi / 2, 0.0, n_lat + 1)
    lats = np.concatenate([lat_up, -lat_up[::-1]])
    upper = np.concatenate([np.ones(n_lat + 1, bool), np.zeros(n_lat + 1, bool)])
    th = 2 * np.pi * np.arange(n_theta) / n_theta
    lat, theta = np.meshgrid(lats, th, indexing="ij")
    dirs = np.stack([np.cos(lat) * np.cos(theta), np.cos(lat) * np.sin(theta), np.sin(lat)],
                    axis=-1).reshape(-1, 3)
    flags = np.repeat(upper, n_theta)
    rows = len(lats)
    r0 = np.arange(rows - 1)[:, None] * n_theta
    j0 = np.arange(n_theta)[None]
    j1 = (j0 + 1) % n_theta
    v00, v01, v10, v11 = r0 + j0, r0 + j1, r0 + n_theta + j0, r0 + n_theta + j1
    tris = np.concatenate([np.stack([v00, v10, v11], -1).reshape(-1, 3),
                           np.stack([v00, v11, v01], -1).reshape(-1, 3)])
    return dirs, flags, tris


N_THETA, N_LAT = 16, 4
_DIRS, _UPPER, _TRIS = _capsule_template(N_THETA, N_LAT)
# The polygon is inscribed in the circle; enlarge it to the mean of in- and circumcircle.
_RADIUS_FIX = 0.5 * (1.0 + 1.0 / np.cos(np.pi / N_THETA))


def capsule_mesh(bodies: Bodies) -> tuple[np.ndarray, np.ndarray]:
    """Low-poly triangle mesh of all capsules: vertices [C*V,3] float32, triangles [C*T,3].

    Triangle ``k`` belongs to capsule ``k // len(_TRIS)``.
    """
    a, b = bodies.a, bodies.b
    axis = b - a
    length = np.linalg.norm(axis, axis=1)
    w = np.where(length[:, None] > 1e-9, axis / np.maximum(length, 1e-9)[:, None],
                 np.array([0.0, 0.0, 1.0]))
    helper = np.where(np.abs(w[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]),
                      np.array([1.0, 0.0, 0.0]))
    u = np.cross(w, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(w, u)
    frame = np.stack([u, v, w], axis=1)  # [C,3(local),3(world)]
    r = (bodies.radius * _RADIUS_FIX)[:, None, None]
    verts = (a[:, None] + r * np.einsum("vk,ckj->cvj", _DIRS, frame)
             + (_UPPER[None, :, None] * length[:, None, None]) * w[:, None])
    nv = len(_DIRS)
    tris = (_TRIS[None] + (np.arange(len(a)) * nv)[:, None, None]).reshape(-1, 3)
    return verts.reshape(-1, 3).astype(np.float32), tris.astype(np.uint32)


# --------------------------------------------------------------------------- renderer


class StudioRenderer:
    """Renders capsule bodies into every camera of a rig with one batched ray cast.

    Ray bundles and background plates are computed once; each frame builds one triangle
    mesh for all bodies, casts only the rays inside each view's projected bounding box
    (the rest is background), and shades hits with smooth analytic capsule normals.
    """

    def __init__(self, rig: CameraRig, seed: int = 0, noise_std: float = 2.0,
                 textured_background: bool = True) -> None:
        self.rig = rig
        self.seed = int(seed)
        self.noise_std = float(noise_std)
        self.rays = [camera_rays(c) for c in rig]
        self.origins = [c.center.astype(np.float32) for c in rig]
        if textured_background:
            self.plates = np.stack([background_plate(k, c.width, c.height, seed)
                                    for k, c in enumerate(rig)])
        else:
            self.plates = np.stack([np.full((c.height, c.width, 3), BACKGROUND_RGB, np.uint8)
                                    for c in rig])

    def _candidates(self, verts: np.ndarray, pad: int = 2) -> np.ndarray:
        """[N,H,W] bool: pixels inside some capsule's projected bounding box (+ ``pad``).

        Only these pixels can show a body, so only their rays are cast.
        """
        n_caps = len(verts) // len(_DIRS)
        out = np.zeros((len(self.rig), self.rig[0].height, self.rig[0].width), bool)
        for k, cam in enumerate(self.rig):
            uv = cam.project(verts.astype(np.float64)).reshape(n_caps, -1, 2)
            with np.errstate(invalid="ignore"):
                lo = np.floor(np.nanmin(uv, axis=1)) - pad
                hi = np.ceil(np.nanmax(uv, axis=1)) + pad + 1
            lo = np.nan_to_num(lo, nan=0.0)
            hi = np.nan_to_num(hi, nan=0.0)
            lo = np.clip(lo, 0, [cam.width, cam.height]).astype(int)
            hi = np.clip(hi, 0, [cam.width, cam.height]).astype(int)
            for (u0, v0), (u1, v1) in zip(lo, hi, strict=True):
                out[k, v0:v1, u0:u1] = True
        return out

    def render(self, bodies: Bodies, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        """Images [N,H,W,3] uint8 RGB and label maps [N,H,W] uint8 (0 bg, 1..P)."""
        import open3d as o3d

        verts, tris = capsule_mesh(bodies)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
        cand = self._candidates(verts)
        counts = cand.reshape(len(self.rig), -1).sum(axis=1)
        rays = np.empty((int(counts.sum()), 6), np.float32)
        start = 0
        for k in range(len(self.rig)):
            sl = slice(start, start + int(counts[k]))
            rays[sl, :3] = self.origins[k]
            rays[sl, 3:] = self.rays[k][cand[k]]
            start += int(counts[k])
        if len(rays):
            hit = scene.cast_rays(o3d.core.Tensor(rays))
            t_hit = hit["t_hit"].numpy()
            prim = hit["primitive_ids"].numpy()
        else:
            t_hit, prim = np.zeros(0, np.float32), np.zeros(0, np.uint32)
        ok = np.isfinite(t_hit)
        hit_idx = np.flatnonzero(ok)
        cap = prim[hit_idx].astype(np.int64) // len(_TRIS)

        # shading of the hit rays: smooth normals from the closest capsule axis point
        p = rays[hit_idx, :3].astype(np.float64) + t_hit[hit_idx, None] * rays[hit_idx, 3:]
        a, ab = bodies.a[cap], bodies.b[cap] - bodies.a[cap]
        s = np.clip(np.einsum("ij,ij->i", p - a, ab)
                    / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
        n = p - (a + s[:, None] * ab)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        shade = (AMBIENT + DIFFUSE * np.clip(n @ LIGHT_DIR, 0.0, None)).astype(np.float32)
        albedo = bodies.albedo[cap]
        if bodies.facing is not None:
            fwd = bodies.facing[cap]
            hair = (np.abs(fwd).sum(1) > 0) & (np.einsum("ij,ij->i", n, fwd) < FACE_COS)
            hair_rgb = (np.float32(HAIR_RGB) if bodies.hair is None else bodies.hair[cap])
            albedo = np.where(hair[:, None], hair_rgb, albedo)
        colors = albedo * shade[:, None]
        labels_hit = bodies.person[cap].astype(np.uint8)

        # scatter: candidate pixels -> rays -> hits
        flat_cand = np.flatnonzero(cand.ravel())
        pix = flat_cand[hit_idx]  # flat index into [N,H,W] of every hit
        label_maps = np.zeros(cand.shape, np.uint8)
        label_maps.ravel()[pix] = labels_hit
        images = self.plates.astype(np.float32)
        images.reshape(-1, 3)[pix] = colors
        if self.noise_std > 0:
            images += sensor_noise(images.shape, self.noise_std, self.seed, frame_index)
        np.clip(np.rint(images, out=images), 0, 255, out=images)
        return images.astype(np.uint8), label_maps
