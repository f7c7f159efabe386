"""Person rules of identity tracking: the first frame's assignment of 3D blobs to people
and parts, each person's facing direction, and which hand or foot is the right one.

*First frame* (``first_frame``): the people are apart, so the occupied voxels are split
into connected components (``volume_components``, 26-connectivity); the
``num_persons`` largest are ordered by centroid x, then y, and become persons 1..P (if
fewer components than people exist, the voxels are split by a deterministic k-means in
x/y). Each blob takes the person of its nearest occupied voxel. Per person the shoe blobs
are feet, the highest skin blob is the face and the other skin blobs are hands.

*Right vs left* (documented rule): the person's facing direction ``f`` is the horizontal
offset of the face blob from the centroid of the person's voxels at face height (the face
is skin on the front of the head); if that offset is shorter than ``face_offset_min``
metres (a head that is skin all round, or a coarse hull), the person is taken to face the
centroid of the other people (interacting people face each other); a lone person with no
face offset faces +y. The person's right is ``f x z_up`` (``right_axis``); of two hands
(feet) the one further along the right axis is the right one, a single hand (foot) goes
by the sign (``side_parts``). In later frames the facing is re-estimated from each
observed face blob (``refined_facing``: offset from the voxels at face height within
0.2 m, smoothed).

*A person who comes back* into the capture volume gets his parts by the same rules
(``person_owners``, the per-person step of ``first_frame``), on the blobs of his voxel
component. On both, a skin blob below ``FACE_HEIGHT`` of the person's height (from his
lowest to his highest voxel) is never the face, and one within ``FACE_SPLIT`` of the face
is no hand (the face seen split in two).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from framework.data import Blob3D, VoxelVolume
from plugins.blobs.arrays import norm
from plugins.blobs.kernels import head_band_mean
from plugins.reconstruction.components import volume_components

FACE_HEIGHT = 0.75
"""A face blob found afresh lies above this share of the person's height (from his lowest
to his highest voxel)."""

Owners = dict[int, list[tuple[int, str]]]
"""{blob index: [(person, part), ...]}: who holds each blob of a frame."""

FACING_SMOOTH = 0.3  # weight of a new face-offset measurement in a person's facing
FACE_BAND = 0.12  # half height of the head slice around the face blob, metres
HEAD_RADIUS = 0.2  # horizontal reach of that slice around the face (later frames), metres
FACE_SPLIT = 0.12
"""Metres: a skin blob this close to a person's face blob on the frame he is found is
that face seen split in two (face and neck, or an ear), not a hand."""


def kmeans_split(xy: np.ndarray, k: int, iters: int = 20) -> np.ndarray:
    """Deterministic k-means labels 0..k-1 of points [M,2] (initialised on x quantiles)."""
    order = np.argsort(xy[:, 0], kind="stable")
    groups = np.array_split(order, k)
    cent = np.stack([xy[g].mean(0) if len(g) else xy.mean(0) for g in groups])
    lab = np.zeros(len(xy), dtype=np.int64)
    for _ in range(iters):
        lab = np.argmin(((xy[:, None] - cent[None]) ** 2).sum(2), axis=1)
        new = np.stack([xy[lab == i].mean(0) if np.any(lab == i) else cent[i] for i in range(k)])
        if np.allclose(new, cent):
            break
        cent = new
    return lab


def order_persons(lab: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Relabel groups 0..k-1 (-1 = none) of points [M,3] as persons 1..k (0 = none),
    ordered by centroid x (to the millimetre), then y."""
    ids = [i for i in np.unique(lab) if i >= 0]
    cents = {i: pts[lab == i].mean(0) for i in ids}
    order = sorted(ids, key=lambda i: (round(float(cents[i][0]), 3), float(cents[i][1])))
    out = np.zeros(len(lab), dtype=np.int64)
    for rank, i in enumerate(order):
        out[lab == i] = rank + 1
    return out


def person_voxels(volume: VoxelVolume | None, blobs: list[Blob3D], num_persons: int,
                  min_component_voxels: int) -> tuple[np.ndarray, np.ndarray]:
    """First frame: (person label [M] 1..P or 0, points [M,3] metres) of the occupied
    voxel centres, or of the blob positions without a volume."""
    if volume is None or len(volume) == 0:
        pts = np.array([b.position for b in blobs]).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros(0, np.int64), pts
        lab = kmeans_split(pts[:, :2], min(num_persons, len(pts)))
        return order_persons(lab, pts), pts
    centers = volume.centers
    comp = volume_components(volume, 26)
    lab, n = comp.labels, comp.count
    sizes = np.bincount(lab, minlength=n + 1)[1:]
    big = np.argsort(-sizes, kind="stable")[:num_persons]
    big = big[sizes[big] >= min_component_voxels]
    if len(big) >= num_persons:
        sel = np.full(n + 1, -1, dtype=np.int64)
        sel[big + 1] = np.arange(len(big))
        lab = sel[lab]
    else:  # people touch already: split the voxels deterministically
        lab = kmeans_split(centers[:, :2], num_persons)
    return order_persons(lab, centers), centers


def right_axis(facing: np.ndarray | None) -> np.ndarray:
    """[2] horizontal unit right axis of a person facing ``facing`` [2] (None: +y), i.e.
    ``f x z_up`` in the floor plane."""
    f = facing if facing is not None else np.array([0.0, 1.0])
    return np.array([f[1], -f[0]])


def initial_facing(p: int, face: np.ndarray | None, lab: np.ndarray, pts: np.ndarray,
                   centroid: Mapping[int, np.ndarray], face_offset_min: float) -> np.ndarray:
    """[2] horizontal unit facing direction of person p on the first frame (module doc):
    ``face`` [3] its face blob (m), ``lab``/``pts`` the person labels of the points [M,3]
    (``person_voxels``), ``centroid`` {person: [3]} the persons' centroids."""
    mine = pts[lab == p]
    if face is not None and len(mine):
        head = mine[np.abs(mine[:, 2] - face[2]) < FACE_BAND]
        if len(head):
            off = face[:2] - head[:, :2].mean(0)
            if np.linalg.norm(off) >= face_offset_min:
                return off / np.linalg.norm(off)
    others = [centroid[q][:2] for q in centroid if q != p]
    if others and p in centroid:
        d = np.mean(others, axis=0) - centroid[p][:2]
        if np.linalg.norm(d) > 1e-6:
            return d / np.linalg.norm(d)
    return np.array([0.0, 1.0])


def refined_facing(old: np.ndarray | None, face: np.ndarray, centers: np.ndarray,
                   face_offset_min: float, compiled: bool = False) -> np.ndarray | None:
    """[2] a person's facing after seeing its face blob at ``face`` [3] (m) among the
    occupied voxel centres [M,3]: the offset from the voxels at face height within
    ``HEAD_RADIUS``, smoothed into ``old`` [2]; None (keep ``old``) when there are no such
    voxels or the offset is shorter than ``face_offset_min`` metres. ``compiled``: the
    head slice's mean by ``kernels.head_band_mean`` (one pass, the same bits)."""
    if compiled:
        k, mx, my = head_band_mean(centers, np.asarray(face, dtype=np.float64), FACE_BAND,
                                   HEAD_RADIUS)
        if not k:
            return None
        off = face[:2] - np.array([mx, my])
    else:
        band = centers[np.abs(centers[:, 2] - face[2]) < FACE_BAND, :2]  # face height
        band = band[norm(band - face[:2], axis=1) < HEAD_RADIUS]
        if not len(band):
            return None
        off = face[:2] - band.mean(0)
    n = float(np.linalg.norm(off))
    if n < face_offset_min:
        return None
    new = off / n if old is None else (1 - FACING_SMOOTH) * old + FACING_SMOOTH * off / n
    if np.linalg.norm(new) > 1e-6:
        return new / np.linalg.norm(new)
    return None


def side_parts(blobs: list[Blob3D], kind: str, free: list[str], base: np.ndarray,
               right: np.ndarray) -> dict[int, str]:
    """Right/left part of hand (``kind`` "skin") or foot ("shoe") blobs of one person ->
    {blob index: part}, by their offset from the person's anchor ``base`` [2] (m) along
    its ``right`` axis [2]; only parts in ``free`` are given."""
    names = ("right_hand", "left_hand") if kind == "skin" else ("right_foot", "left_foot")
    proj = [float((b.position[:2] - base) @ right) for b in blobs]
    order = np.argsort(proj)[::-1]
    out: dict[int, str] = {}
    avail = [n for n in names if n in free]
    if len(order) >= 2 and len(avail) == 2:
        out[int(order[0])] = names[0]
        out[int(order[1])] = names[1]
    else:
        for i in order:
            want = names[0] if proj[i] >= 0 else names[1]
            if want in avail:
                out[int(i)] = want
                avail.remove(want)
            elif avail:
                out[int(i)] = avail.pop(0)
    return out


@dataclass
class FirstFrame:
    """``first_frame``'s answer: the owners of the blobs, the persons' centroids {person:
    [3] m} (None: no person found, keep the old ones) and facings {person: [2]}."""

    owners: Owners
    centroid: dict[int, np.ndarray] | None
    facing: dict[int, np.ndarray]


def person_owners(p: int, mine: list[int], blobs: list[Blob3D], lab: np.ndarray,
                  pts: np.ndarray, centroid: Mapping[int, np.ndarray],
                  face_offset_min: float, separation: Mapping[str, float],
                  owners: Owners, face_min_z: float = -np.inf) -> np.ndarray:
    """Parts of person p's blobs ``mine`` (indices into ``blobs``) on a frame where the
    person is found afresh (the first frame, or a return into the volume): the highest
    skin blob is the face, the other skin blobs hands, the shoe blobs feet, right and left
    by the person's facing (module doc). Adds ``(p, part)`` to ``owners`` in place and
    returns the facing [2]. ``lab``/``pts``: person labels of the points [M,3]
    (``person_voxels``); ``centroid``: {person: [3]} of every person known. A skin
    blob below ``face_min_z`` (m) is never the face (then the person has none yet)."""
    skin = sorted((i for i in mine if blobs[i].kind == "skin"),
                  key=lambda i: -blobs[i].position[2])
    shoe = [i for i in mine if blobs[i].kind == "shoe"]
    face = skin[0] if skin and blobs[skin[0]].position[2] >= face_min_z else None
    hands = skin[1:] if face is not None else skin
    if face is not None:
        hands = [i for i in hands if np.linalg.norm(blobs[i].position
                                                    - blobs[face].position) >= FACE_SPLIT]
    facing = initial_facing(p, blobs[face].position if face is not None else None,
                            lab, pts, centroid, face_offset_min)
    if face is not None:
        owners.setdefault(face, []).append((p, "face"))
    # more than two hands/feet: a blob at the midpoint of two others is the
    # triangulation of their merged 2D blobs (two feet side by side seen as one
    # blob in some views), not a part; of the rest keep the best supported ones
    for kind, group in (("skin", hands), ("shoe", shoe)):
        if len(group) > 2:
            sep = separation[kind]
            group = [c for c in group if not any(
                np.linalg.norm(blobs[c].position - 0.5 * (blobs[a].position
                                                          + blobs[b].position)) < sep
                for a, b in itertools.combinations([g for g in group if g != c], 2))]
        group = sorted(group, key=lambda i: (-len(blobs[i].views), blobs[i].error_px))
        group = group[:2]
        free = ["right_hand", "left_hand"] if kind == "skin" else [
            "right_foot", "left_foot"]
        # no tracks yet: the person's anchor is its voxel centroid
        for gi, part in side_parts([blobs[i] for i in group], kind, free,
                                   centroid[p][:2], right_axis(facing)).items():
            owners.setdefault(group[gi], []).append((p, part))
    return facing


def first_frame(blobs: list[Blob3D], volume: VoxelVolume | None, num_persons: int,
                min_component_voxels: int, face_offset_min: float,
                separation: Mapping[str, float]) -> FirstFrame:
    """Persons and parts of the fused blobs of a first frame (module doc).

    ``separation`` {kind: metres} is the closest two distinct blobs of a kind can be:
    of more than two hand (foot) blobs, one at the midpoint of two others is dropped."""
    owners: Owners = {}
    if not blobs:
        return FirstFrame(owners, None, {})
    lab, pts = person_voxels(volume, blobs, num_persons, min_component_voxels)
    if len(pts) == 0 or not np.any(lab > 0):
        return FirstFrame(owners, None, {})
    centroid = {int(p): pts[lab == p].mean(0) for p in np.unique(lab) if p > 0}
    facing: dict[int, np.ndarray] = {}
    good = lab > 0
    gpts, glab = pts[good], lab[good]
    q = np.array([b.position for b in blobs])
    nearest = np.argmin(((q[:, None] - gpts[None]) ** 2).sum(2), axis=1)
    who = glab[nearest]
    for p in sorted(centroid):
        mine = [i for i in range(len(blobs)) if who[i] == p]
        # as for a person who comes back: a skin blob well below the top of the body is
        # never the face (an undetected head must not make a hand the face, which would
        # also turn the person's left and right around)
        z = pts[lab == p, 2]
        facing[p] = person_owners(p, mine, blobs, lab, pts, centroid, face_offset_min,
                                  separation, owners,
                                  face_min_z=float(z.min() + FACE_HEIGHT * (z.max() - z.min())))
    return FirstFrame(owners, centroid, facing)
