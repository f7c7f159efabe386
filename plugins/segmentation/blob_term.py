"""The blob data term of the segmenters: inverse distances from voxels to other people's blobs.

Conventions:
    * persons are ids 1..P; arrays indexed by person use column ``j`` for ``persons[j]``;
    * ``g_p(v) = sum_{s: p not in s.persons} 1 / max(d(v, s), eps)``, d in metres: the
      cost of giving voxel v to person p grows near the blobs of everybody else.

Merged blobs: a 3D blob carrying several ids belongs to all of them, so it counts as
"other" for none of its owners: with two people a merged blob pulls toward neither.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.distance import cdist

from framework.data import BlobDetections, VoxelVolume
from framework.errors import DataError


def person_ids(blobs: BlobDetections | None, num_persons: int | None) -> tuple[int, ...]:
    """Person ids 1..P: P from the sequence info, else the largest id carried by a blob."""
    ids = {int(p) for b in (blobs.blobs3d if blobs else []) for p in b.persons}
    if num_persons is not None and num_persons > 0:
        bad = sorted(p for p in ids if p < 1 or p > num_persons)
        if bad:
            raise DataError(
                f"blob person id(s) {bad} outside 1..{num_persons} (the sequence's "
                "num_persons); fix the blob stage's identities"
            )
        return tuple(range(1, int(num_persons) + 1))
    if any(p < 1 for p in ids):
        raise DataError(f"blob person ids must be >= 1, got {sorted(ids)}")
    return tuple(range(1, max(ids) + 1)) if ids else ()


def blob_arrays(
    blobs: BlobDetections, persons: Sequence[int], use_unobserved: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Blob positions and membership.

    Returns:
        positions [S,3] metres and member [S,P] bool (``member[s, j]``: blob s belongs to
        ``persons[j]``); blobs with ``observed=False`` are dropped unless ``use_unobserved``.
    """
    kept = [b for b in blobs.blobs3d if use_unobserved or b.observed]
    pos = np.array([np.asarray(b.position, dtype=np.float64).reshape(3) for b in kept])
    pos = pos.reshape(-1, 3)
    member = np.array([[p in b.persons for p in persons] for b in kept], dtype=bool)
    return pos, member.reshape(len(kept), len(persons))


COMPILED_MAX_PERSONS = 3
"""Up to this many persons the compiled data term sums in the matrix product's order
(source after source); with more, BLAS blocks the sums differently (a last-bit
difference), so the numpy product is used."""


def inverse_distance_term(
    centers: np.ndarray, positions: np.ndarray, member: np.ndarray, eps: float,
    kernels: str = "numpy",
) -> np.ndarray:
    """The paper's data term g [M,P]: ``g[v, j] = sum of 1/max(d, eps)`` over the sources
    (blobs, metres) that do NOT belong to ``persons[j]``.

    Args:
        centers: [M,3] voxel centres, metres.
        positions: [S,3] source positions, metres.
        member: [S,P] bool membership of each source.
        eps: distance floor, metres.
        kernels: "numba": by ``plugins.segmentation.kernels.inverse_distance_term``
            (same bits) for up to ``COMPILED_MAX_PERSONS`` persons; "numpy": cdist and a
            matrix product (the reference).
    """
    m, p = len(centers), member.shape[1]
    if len(positions) == 0 or m == 0:
        return np.zeros((m, p))
    if kernels == "numba" and p <= COMPILED_MAX_PERSONS:
        from plugins.segmentation.kernels import inverse_distance_term as compiled

        return compiled(np.ascontiguousarray(centers, dtype=np.float64),
                        np.ascontiguousarray(positions, dtype=np.float64),
                        np.ascontiguousarray(member, dtype=bool), float(eps))
    inv = cdist(centers, positions)  # [M,S] metres, turned into 1/max(d, eps) in place
    np.maximum(inv, eps, out=inv)
    np.reciprocal(inv, out=inv)
    return inv @ (~member).astype(np.float64)


def active_columns(member: np.ndarray) -> np.ndarray:
    """Columns (persons) owning at least one blob: only these may receive voxels."""
    return np.flatnonzero(member.any(axis=0)) if member.size else np.zeros(0, dtype=np.int64)


def secondary_near_merged(
    centers: np.ndarray,
    labels: np.ndarray,
    blobs: BlobDetections,
    radius: float,
) -> np.ndarray | None:
    """Second person id [M] int16 for voxels within ``radius`` (metres) of a merged blob
    that carries another person than the voxel's label (0 = none); None if no such voxel.

    This is the paper's "a merged blob's region is projected into both people".
    """
    merged = [b for b in blobs.blobs3d if b.merged]
    if radius <= 0 or not merged or len(centers) == 0:
        return None
    sec = np.zeros(len(centers), dtype=np.int16)
    for b in merged:  # loop over the (few) merged blobs, vectorised over voxels
        near = np.linalg.norm(centers - np.asarray(b.position).reshape(1, 3), axis=1) <= radius
        for p in sorted(b.persons):
            sel = near & (sec == 0) & (labels != p)
            sec[sel] = p
    return sec if sec.any() else None


SOLE_OWNER_COST = 1.0e6
"""Data-term cost of a voxel for a person other than its component's sole owner: larger
than any sum of inverse distances (at most 1/eps per blob), so the cut never pays it."""


def blob_components(labels: np.ndarray, centers: np.ndarray, pos: np.ndarray,
                    near: float, reach: float, count: int) -> np.ndarray:
    """Sorted unique keys ``s * (count + 1) + label``: blob s of ``pos`` [S,3] with the
    component labels (``labels`` [M], 1..count, of the voxels ``centers`` [M,3], metres)
    of the voxels within ``near`` metres of it, and that of its nearest voxel when
    within ``reach`` metres. The numpy reference of ``kernels.blob_components``."""
    d = cdist(pos, centers)  # [S,M] metres: a few blobs
    s, v = np.nonzero(d <= near)
    keys = [s * (count + 1) + labels[v]]
    k = np.argmin(d, axis=1)
    rows = np.flatnonzero(d[np.arange(len(pos)), k] <= reach)
    keys.append(rows * (count + 1) + labels[k[rows]])
    return np.unique(np.concatenate(keys).astype(np.int64))


def sole_owner_term(volume: VoxelVolume, centers: np.ndarray, blobs: BlobDetections,
                    persons: Sequence[int], near: float = 2.0, reach: float = 0.2,
                    kernels: str = "numba") -> np.ndarray | None:
    """[M,P] extra data term: ``SOLE_OWNER_COST`` for every person but q at the voxels of
    a 26-connected hull component whose observed blobs all belong to one person q; 0
    elsewhere. None when no component has a sole owner.

    ``centers``: [M,3] the volume's voxel centres (metres), as the caller has them. A
    blob is in the components of the voxels within ``near`` voxel sizes of it, and in
    that of its nearest voxel when that is within ``reach`` metres (a face above a head
    that one view carved away). The paper's term sums inverse distances to the other
    people's blobs; a person whose blobs are few (one face, the rest unseen) then loses
    his own legs to a person with five blobs far away, although the voxels between them
    are empty. Voxels in separate components share no Potts edge, so the hard term
    decides only such components: those holding blobs of several persons (people
    touching) or of none are cut as before. Coasted blobs (``observed=False``) do not
    count: their positions are last frame's. ``kernels``: "numba" finds each blob's
    components by ``kernels.blob_components`` (one pass over the voxels per blob, no
    [S,M] matrix; the same pairs), "numpy" by ``blob_components``."""
    from plugins.reconstruction.components import volume_components

    obs = [b for b in blobs.blobs3d if b.observed and b.persons]
    if len(volume) == 0 or not obs:
        return None
    comp = volume_components(volume, 26)
    pos = np.array([b.position for b in obs], dtype=np.float64)  # [S,3]
    vs = float(volume.voxel_size)
    labels = comp.labels.astype(np.int64)
    if kernels == "numba":
        from plugins.segmentation.kernels import blob_components as compiled

        keys = compiled(labels, np.ascontiguousarray(centers, dtype=np.float64), pos,
                        near * vs, reach, comp.count)
    else:
        keys = blob_components(labels, centers, pos, near * vs, reach, comp.count)
    col = {p: j for j, p in enumerate(persons)}
    owners: dict[int, set[int]] = {}
    for key in keys.tolist():
        owners.setdefault(key % (comp.count + 1), set()).update(
            int(p) for p in obs[key // (comp.count + 1)].persons)
    sole = np.zeros(comp.count + 1, dtype=np.int64)  # component -> owner column + 1
    for i, who in owners.items():
        if len(who) == 1 and next(iter(who)) in col:
            sole[i] = col[next(iter(who))] + 1
    if not sole.any():
        return None
    owner = sole[comp.labels]  # [M]
    extra = np.full((len(volume), len(persons)), SOLE_OWNER_COST)
    extra[owner == 0] = 0.0
    hit = np.flatnonzero(owner)
    extra[hit, owner[hit] - 1] = 0.0
    return extra
