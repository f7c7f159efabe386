"""Identity tracking: part names and person ids of the fused 3D blobs, over a sequence.

``IdentityTracker.update`` takes a frame's 3D blobs of every kind (from
``MultiViewFuser`` or any other source; ``kind`` "skin" = face and hands, "shoe" = feet)
and the visual hull, and returns them labelled. The first frame and the facing and
right/left rules are in ``plugins.blobs.persons``.

*Later frames*: tracks (person, part) keep their position, a constant-velocity estimate
(per-frame displacement, smoothed; damped and coasted while unseen) and colour. Each
frame:

1. *Voxel components as identity* (the people apart): the occupied voxels are split into
   26-connected components; when the ``num_persons`` largest are all body-sized (each >=
   20% of the largest), every track votes for the component its prediction lies in (the
   face counts double), the best assignment of components to people must beat every
   other one and each component centroid must lie within ``component_gate`` of its
   person's anchor. Then a blob inside person X's component can only be X's. This is
   what restores identities as soon as two people separate after a handshake or a
   touch, whatever the tracks did while they were one blob of voxels.
2. Blobs of a kind are matched to tracks of that kind by the Hungarian method on
   ``distance to the prediction + anchor_weight * horizontal distance to the part's body
   anchor + color_weight * colour difference``. The body anchor is the mean of the
   person's face and feet tracks, shifted along the person's right axis for the hands
   (+-0.2 m, the shoulders) and feet (+-0.1 m): when two clasped hands part, each goes to
   the body side it hangs from. The gate is adaptive: ``min(max_jump, min_jump +
   speed_gate * speed)`` around the prediction (a part at rest cannot take a ghost 0.15 m
   away, a moving one is followed). Faces are never within ``FACE_SEPARATION`` of each
   other: a face whose prediction would run to within it of another person's face is
   predicted at its last position (people who walk up to each other stop where they
   meet), and two people's faces matched closer than that are one face, kept by the
   person whose face was nearer to it.
1b. *2D groups as identity* (a blob source that groups its points by person, e.g. a
   keypoint detector's people: ``SourceGroups``): where the components leave a blob's
   person unknown, a blob that shares most of its 2D detections with a seed (a face)
   can only be that seed's person's; the seeds' groups go to the people whose tracks
   are nearest (``_group_persons``).
3. A track left unmatched whose prediction is within ``min(merge_gate, its gate)`` of a
   blob taken by another person joins that blob (never a face: two heads are never in
   one place; only where the people touch, i.e. not
   inside a person's own component; a merged blob carries both identities, and both
   people's part labels apply: ``part`` is the common part, or the part of the lowest
   person id when they differ).
4. A free blob closer than ``resolve_dist`` (hands; x2 for shoes) to a matched blob of
   its kind is a duplicate (a triangulation of merged 2D blobs) and starts nothing.
   Remaining tracks may re-acquire a free blob within twice their gate, or within
   ``reacquire_gate`` inside their own person's component; a free blob next to a person
   that lacks a part of its kind starts that track (same part rule as the first frame;
   never for a person whose component it is not in).
5. Two output blobs of one kind of different people closer than ``resolve_dist`` (x2 for
   shoes) cannot be two parts: they become one merged blob (the one seen in more views),
   so no identity rides on an arbitrary pick between them.
6. Facing directions are re-estimated from each observed face blob. A track seen nowhere
   is output at its coasted position with ``observed=False`` (not when that lies outside
   the capture volume). Per person there is at most one output blob per part.

*Presence* (people who leave the capture volume and come back; the tracker's
``bounds``, the run's volume, ``None`` = no bounds test):

* blobs farther than ``bounds_margin`` outside the bounds are rejected before anything
  else (a blob there is no part of anyone the hull can see);
* a person none of whose tracks is observed this frame, and whose voxels near its
  anchor (within ``presence_radius`` horizontally, and nearer to it than to any other
  person's anchor) fill less than ``min_person_volume``, is *absent*: its tracks are
  dropped, it has no output blob (so later stages give it no voxels) until it comes
  back, and its last anchor is kept (``absent``);
* a person without tracks comes back when a voxel component of at least
  ``min_person_volume`` holds a blob and no present person claims it (none of their
  track predictions lies in it, none of their anchors within ``component_gate`` of its
  centroid): the absent people take such components by the Hungarian method on the
  horizontal distance from where each was last seen, and the component's blobs get
  their parts as on a first frame (``persons.person_owners``). With two people, the one
  who left gets his own id back while the other is tracked.

A person is present in a frame exactly when an output blob carries its id.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from framework.data import PARTS, Blob3D, VoxelVolume
from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.stages import BlobStage, SequenceInfo
from plugins.blobs import kernels as K
from plugins.blobs.arrays import norm, voxel_offsets
from plugins.blobs.persons import (
    FACE_HEIGHT,
    FACE_SPLIT,
    Owners,
    first_frame,
    person_owners,
    refined_facing,
    right_axis,
    side_parts,
)
from plugins.pose.kernels import voxel_centers
from plugins.reconstruction.components import volume_components

KINDS: tuple[str, ...] = ("skin", "shoe")
"""Blob kinds of the part model: skin = face and hands, shoe = feet."""
PART_KIND: dict[str, str] = {
    "face": "skin",
    "right_hand": "skin",
    "left_hand": "skin",
    "right_foot": "shoe",
    "left_foot": "shoe",
}
"""The kind of blob each part of ``framework.data.PARTS`` is seen as."""

# where a part's track is expected to sit relative to its person, along the person's right
# axis (metres): hands hang from the shoulders, feet below the hips
SIDE_OFFSET: dict[str, float] = {"face": 0.0, "right_hand": 0.2, "left_hand": -0.2,
                                 "right_foot": 0.1, "left_foot": -0.1}
VEL_SMOOTH = 0.6  # weight of the newest per-frame displacement in a track's velocity
VEL_DECAY = 0.5  # velocity damping per frame a track is not seen
REACQUIRE_SCALE = 2.0  # gate of a left-over track for free blobs, in units of its gate
# closest centres of two distinct blobs, in units of resolve_dist: clasped hands touch
# palm to palm (~4 cm), two shoes side by side are a shoe width apart (~9 cm)
KIND_SCALE = {"skin": 1.0, "shoe": 2.0}
FACE_SEPARATION = 0.15
"""Metres: two people's faces are never this close. Two face blobs of different people
this close are one face (``_one_face_per_head``); a face track whose prediction comes
this close to another person's face, and closer than its own last position was, is not
extrapolated (``_held_predictions``)."""
MIN_PERSON_SHARE = 0.2  # a person's component has >= this share of the largest one's voxels
# source groups (``SourceGroups``): a blob joins the seed whose 2D detections it shares in
# at least GROUP_MIN_SHARED views and in GROUP_RATIO times as many as any other seed's (a
# detector's wrong-person limb in one view does not move it); a group goes to the person
# whose tracks are nearest its blobs (each distance capped at GROUP_CAP) by GROUP_MARGIN
GROUP_MIN_SHARED = 2
GROUP_RATIO = 2.0
GROUP_CAP = 0.5
GROUP_MARGIN = 0.3


@dataclass(frozen=True)
class IdentityConfig:
    """Parameters of ``IdentityTracker`` (the ``blobs.identity`` config).

    Attributes:
        max_jump: upper bound of the frame-to-frame gate around a track's prediction, m.
        merge_gate: an unmatched track this close to another person's blob joins it, m.
        reacquire_gate: upper bound of the gate for a lost track to pick up a free blob, m.
        birth_radius: a free blob within this horizontal distance of a person's anchor
            may start a missing part of that person, metres.
        anchor_weight: weight of the horizontal distance to the part's body anchor.
        color_weight: metres of cost per unit of RGB distance / 255.
        face_offset_min: shortest face offset that defines the facing direction, m.
        min_jump: gate of a track at rest, metres; the gate grows with the track's speed.
        speed_gate: metres of gate per metre-per-frame of track speed.
        component_gate: a voxel component is given to the person whose anchor is within
            this horizontal distance of its centroid, metres.
        resolve_dist: two blobs of one kind of different people closer than this are
            output as one merged blob, metres (0 = off).
        bounds_margin: blobs farther than this outside the capture volume (the run's
            bounds) are rejected, and a coasted track there is not output, metres
            (< 0 = no bounds test).
        min_person_volume: a person with no observed blob whose voxels near its anchor
            (``presence_radius``) fill less than this is absent; a voxel component this
            big with a blob in it, claimed by nobody, brings an absent person back, m^3.
        presence_radius: horizontal reach of a person's voxels around its anchor, m.
    """

    max_jump: float = 0.35
    merge_gate: float = 0.2
    reacquire_gate: float = 0.6
    birth_radius: float = 0.8
    anchor_weight: float = 0.5
    color_weight: float = 0.1
    face_offset_min: float = 0.03
    min_jump: float = 0.12
    speed_gate: float = 1.0
    component_gate: float = 0.6
    resolve_dist: float = 0.045
    bounds_margin: float = 0.1
    min_person_volume: float = 0.01
    presence_radius: float = 0.5

    def __post_init__(self) -> None:
        if not 0 < self.min_jump <= self.max_jump:
            raise ConfigError(f"blobs.identity: need 0 < min_jump <= max_jump, got "
                              f"{self.min_jump}, {self.max_jump}")
        if self.speed_gate < 0 or self.component_gate < 0:
            raise ConfigError("blobs.identity: speed_gate and component_gate must be >= 0")
        if self.min_person_volume < 0 or self.presence_radius <= 0:
            raise ConfigError("blobs.identity: need min_person_volume >= 0 and "
                              "presence_radius > 0")


DEFAULT_IDENTITY = IdentityConfig()


@dataclass(frozen=True)
class SourceGroups:
    """Which 2D detections each fused blob came from, for a blob source that groups its
    2D points by person (a keypoint detector's people; ``IdentityTracker.update``).

    Attributes:
        sources: per blob, the keys of the 2D detections (for keypoints: (view, detector
            person)) whose points it was triangulated from.
        seeds: indices of the blobs that each stand for one person (the faces): a blob
            sharing most of its detections with a seed is that seed's person's.
    """

    sources: list[frozenset]
    seeds: tuple[int, ...]

    def select(self, keep: list[bool]) -> SourceGroups:
        """The groups of the blobs with ``keep`` True (indices renumbered)."""
        new = np.cumsum(keep) - 1
        return SourceGroups([s for s, k in zip(self.sources, keep, strict=True) if k],
                            tuple(int(new[i]) for i in self.seeds if keep[i]))


@dataclass
class _Track:
    position: np.ndarray  # [3] last estimate (coasted with the velocity while unseen), m
    color: np.ndarray  # [3] RGB
    kind: str
    observed: bool = True
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [3] m per frame
    missed: int = 0  # frames since last seen

    def predict(self) -> np.ndarray:
        """[3] constant-velocity prediction for this frame."""
        return self.position + self.velocity


class IdentityTracker:
    """Part and person labels for fused 3D blobs, tracked over a sequence (module doc).

    Use: a new tracker (or ``reset``) per sequence; per frame ``update(blobs, volume)``
    with the frame's fused 3D blobs of every kind (``part="unknown"``, no persons).

    Args:
        num_persons: P, person ids 1..P.
        config: ``IdentityConfig`` (gates, weights, facing and merge rules).
        min_component_voxels: voxel components smaller than this are ignored.
        bounds: [2,3] capture volume (min, max corner), metres; None = no bounds test
            and no blob rejection (``config.bounds_margin`` < 0 switches them off too).
    """

    def __init__(self, num_persons: int, config: IdentityConfig = DEFAULT_IDENTITY,
                 min_component_voxels: int = 20, bounds: np.ndarray | None = None,
                 kernels: str = "numba") -> None:
        if num_persons < 1:
            raise DataError(f"blobs: the sequence must have >= 1 person, got {num_persons}")
        self.config = config
        self.compiled = kernels == "numba"
        self.P = int(num_persons)
        self.max_jump = float(config.max_jump)
        self.merge_gate = float(config.merge_gate)
        self.reacquire_gate = float(config.reacquire_gate)
        self.birth_radius = float(config.birth_radius)
        self.anchor_weight = float(config.anchor_weight)
        self.color_weight = float(config.color_weight)
        self.face_offset_min = float(config.face_offset_min)
        self.min_jump = float(config.min_jump)
        self.speed_gate = float(config.speed_gate)
        self.component_gate = float(config.component_gate)
        self.resolve_dist = float(config.resolve_dist)
        self.min_component_voxels = int(min_component_voxels)
        self.bounds_margin = float(config.bounds_margin)
        self.min_person_volume = float(config.min_person_volume)
        self.presence_radius = float(config.presence_radius)
        self.bounds = None
        if bounds is not None and self.bounds_margin >= 0:
            b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
            self.bounds = np.stack([b[0] - self.bounds_margin, b[1] + self.bounds_margin])
        self.reset()

    def reset(self) -> None:
        """Forget every track: the next frame is a first frame."""
        self.tracks: dict[tuple[int, str], _Track] = {}
        self._centers_of: VoxelVolume | None = None  # volume of the cached voxel centres
        self._frame_centers = np.zeros((0, 3))
        self.facing: dict[int, np.ndarray] = {}
        self.centroid: dict[int, np.ndarray] = {}
        # absent persons -> [2] horizontal anchor where each was last seen
        self.absent: dict[int, np.ndarray] = {}

    # -- helpers

    def _inside(self, points: np.ndarray) -> np.ndarray:
        """bool [Q]: points [Q,3] (m) within the bounds grown by ``bounds_margin`` (all
        True without bounds)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.bounds is None:
            return np.ones(len(points), dtype=bool)
        return ((points >= self.bounds[0]) & (points <= self.bounds[1])).all(axis=1)

    def _centers(self, volume: VoxelVolume) -> np.ndarray:
        """[M,3] ``volume.centers``, computed once per volume (i.e. per frame)."""
        if self._centers_of is not volume:
            self._centers_of = volume
            self._frame_centers = (voxel_centers(volume.indices, volume.origin,
                                                 float(volume.voxel_size))
                                   if self.compiled else volume.centers)
        return self._frame_centers

    def _anchor(self, p: int) -> np.ndarray | None:
        """[2] horizontal anchor of person p: mean of its face/feet tracks (else all)."""
        keys = [k for k in self.tracks if k[0] == p]
        body = [k for k in keys if k[1] in ("face", "right_foot", "left_foot")]
        keys = body or keys
        if not keys:
            return self.centroid[p][:2] if p in self.centroid else None
        # np.mean(predictions[:, :2], axis=0) in floats: the same sums in the same order
        # (row after row), divided once
        sx = sy = 0.0
        for i, k in enumerate(keys):
            x, y = self.tracks[k].predict()[:2].tolist()
            sx, sy = (x, y) if i == 0 else (sx + x, sy + y)
        return np.array([sx / len(keys), sy / len(keys)])

    def _right(self, p: int) -> np.ndarray:
        """[2] horizontal unit right axis of person p (facing x up)."""
        return right_axis(self.facing.get(p))

    def _part_anchor(self, p: int, part: str, anchor: np.ndarray | None,
                     right: np.ndarray | None = None) -> np.ndarray | None:
        """[2] where part of person p is expected horizontally: its side of the body
        (``right``: the person's right axis if at hand, else ``_right(p)``)."""
        if anchor is None:
            return None
        return anchor + SIDE_OFFSET.get(part, 0.0) * (self._right(p) if right is None
                                                       else right)

    def _gate(self, t: _Track) -> float:
        """Matching gate of a track: tight at rest, wider when it moves (m)."""
        v = t.velocity  # |v| as np.linalg.norm computes it, without its overhead
        return min(self.max_jump, self.min_jump + self.speed_gate * math.sqrt(float(v @ v)))

    def _components(self, volume: VoxelVolume | None, dense: np.ndarray | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Connected components (26-connected) of the occupied voxels.

        Returns (label grid int32 (0 = empty) of the occupied bounding box, the box's
        min corner [3] (voxel index), big component ids [K] (largest first, >=
        ``min_component_voxels``), their centroids [K,3], their sizes [K]) or None."""
        if volume is None or dense is None or len(volume) == 0:
            return None
        comp = volume_components(volume, 26, dense)  # shared with later stages of the frame
        lab3, lo, lab, n = comp.grid, comp.lo, comp.labels, comp.count
        if n == 0:
            return None
        sizes = np.bincount(lab, minlength=n + 1)
        sizes[0] = 0
        big = np.argsort(-sizes, kind="stable")
        big = big[sizes[big] >= self.min_component_voxels]
        if len(big) == 0:
            return None
        c = self._centers(volume)
        if self.compiled:
            cent = K.label_sums(lab, c, n + 1)
        else:
            cent = np.stack([np.bincount(lab, c[:, i], minlength=n + 1) for i in range(3)], 1)
        cent = cent[big] / sizes[big, None]
        return lab3, lo, big, cent, sizes[big]

    def _point_components(self, q: np.ndarray, volume: VoxelVolume, lab3: np.ndarray,
                          lo: np.ndarray, margin: int = 1) -> np.ndarray:
        """[Q] voxel component id of each point of q [Q,3] (most common non-empty label
        in the voxel neighbourhood of the point; 0 = none). ``lab3`` is the label box
        whose min corner is voxel ``lo``. Compiled: ``kernels.point_components``."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        if len(q) == 0:
            return np.zeros(0, dtype=np.int64)
        if self.compiled:
            return K.point_components(q, volume.origin, float(volume.voxel_size), lab3,
                                      np.asarray(lo, dtype=np.int64), voxel_offsets(margin))
        idx = np.floor((q - volume.origin) / volume.voxel_size).astype(np.int64) - lo
        nb = idx[:, None, :] + voxel_offsets(margin)[None]
        shape = np.asarray(lab3.shape)
        inside = np.all((nb >= 0) & (nb < shape), axis=2)
        nb = np.clip(nb, 0, shape - 1)
        lab = np.where(inside, lab3[nb[..., 0], nb[..., 1], nb[..., 2]], 0)  # [B,K]
        # most common non-zero label per row: count equal labels pairwise ([Q,K,K], K=27)
        same = (lab[:, :, None] == lab[:, None, :]) & (lab[:, :, None] > 0)
        cnt = same.sum(2)
        best = np.argmax(cnt, axis=1)
        return np.where(cnt.max(1) > 0, lab[np.arange(len(q)), best], 0).astype(np.int64)

    def _blob_persons(self, blobs: list[Blob3D], volume: VoxelVolume | None,
                      dense: np.ndarray | None) -> np.ndarray:
        """[B] person that owns each blob by the voxel components (0 = unknown).

        Only when the people are apart (P body-sized components), the tracks vote
        unambiguously for which person is in which component and each component is
        within ``component_gate`` of its person's anchor: a blob inside a person's
        component belongs to that person, whatever the tracks say."""
        none = np.zeros(len(blobs), dtype=np.int64)
        if self.P < 2 or not blobs:
            return none
        comps = self._components(volume, dense)
        if comps is None:
            return none
        lab3, lo, big, cent, sizes = comps
        # the P largest must each be body-sized: a small fragment next to one merged
        # body is clutter, not a second person
        if len(big) < self.P:
            return none
        if sizes[self.P - 1] < MIN_PERSON_SHARE * sizes[0]:
            return none
        big, cent = big[: self.P], cent[: self.P]
        # votes: each track whose prediction lies in a component votes for its person
        # there (the face, never merged with another person's, counts double); the
        # people take the components by the best total, which must beat every other
        # assignment and agree with the anchors within component_gate
        keys = sorted(self.tracks)
        pred = np.array([self.tracks[k].predict() for k in keys]).reshape(-1, 3)
        where = self._point_components(pred, volume, lab3, lo)
        votes = np.zeros((self.P, self.P))
        row_of = {}  # component id -> its row in big (the first, as np.nonzero's [0])
        for r, b in enumerate(big.tolist()):
            row_of.setdefault(b, r)
        for k, c in zip(keys, where.tolist(), strict=True):
            r = row_of.get(c)
            if r is not None and 1 <= k[0] <= self.P:
                votes[r, k[0] - 1] += 2.0 if k[1] == "face" else 1.0
        rows, cols = linear_sum_assignment(votes, maximize=True)
        best = votes[rows, cols].sum()
        if best <= 0:
            return none
        # the runner-up assignment: any other permutation (P is small)
        for perm in itertools.permutations(range(self.P)):
            if list(perm) != list(cols) and votes[rows, list(perm)].sum() >= best:
                return none
        anchors = [self._anchor(p) for p in range(1, self.P + 1)]
        for r, c in zip(rows, cols, strict=True):
            a = anchors[c]
            if a is not None and np.linalg.norm(cent[r, :2] - a) > self.component_gate:
                return none
        comp_person = np.zeros(int(lab3.max()) + 1, dtype=np.int64)
        comp_person[big[rows]] = cols + 1
        for r, c in zip(rows, cols, strict=True):
            self.centroid[int(c) + 1] = cent[r]
        return comp_person[self._point_components(
            np.array([b.position for b in blobs]), volume, lab3, lo)]

    def _group_persons(self, blobs: list[Blob3D], groups: SourceGroups) -> np.ndarray:
        """[B] person of each blob by its 2D detections' grouping (0 = unknown).

        Each seed and the blobs that share its detections (``GROUP_MIN_SHARED``,
        ``GROUP_RATIO``) form a group; the group goes to the person whose track
        predictions of each blob's kind are nearest (the sum over its blobs, each capped
        at ``GROUP_CAP``) when that beats every other person by ``GROUP_MARGIN``; two
        groups never take one person. Where two people touch, this keeps a hand with
        the face and feet of the 2D person it was detected on."""
        hint = np.zeros(len(blobs), dtype=np.int64)
        seeds = list(groups.seeds)
        if self.P < 2 or not seeds or not self.tracks or len(groups.sources) != len(blobs):
            return hint
        shared = np.array([[len(src & groups.sources[s]) for s in seeds]
                           for src in groups.sources], dtype=np.float64)  # [B,S]
        member = np.full(len(blobs), -1)
        if len(seeds) > 1:
            top2 = np.sort(shared, axis=1)[:, -2:]
            best, second = top2[:, 1], top2[:, 0]
        else:
            best, second = shared[:, 0], np.zeros(len(blobs))
        ok = (best >= GROUP_MIN_SHARED) & (best >= GROUP_RATIO * second)
        member[ok] = np.argmax(shared[ok], axis=1)
        member[seeds] = np.arange(len(seeds))
        pos = np.array([b.position for b in blobs])
        kinds = np.array([b.kind for b in blobs])
        cost = np.zeros((len(seeds), self.P))
        for kind in KINDS:
            rows = np.flatnonzero((member >= 0) & (kinds == kind))
            if not len(rows):
                continue
            for p in range(1, self.P + 1):
                pred = [t.predict() for k, t in self.tracks.items() if k[0] == p
                        and t.kind == kind]
                d = (norm(pos[rows][:, None] - np.array(pred)[None], axis=2).min(axis=1)
                     if pred else np.full(len(rows), GROUP_CAP))
                np.add.at(cost[:, p - 1], member[rows], np.minimum(d, GROUP_CAP))
        rows, cols = linear_sum_assignment(cost)
        for g, p in zip(rows, cols, strict=True):
            others = np.delete(cost[g], p)
            if np.all(cost[g, p] + GROUP_MARGIN <= others):
                hint[member == g] = p + 1
        return hint

    def _update_facing(self, blobs: list[Blob3D], owners: Owners,
                       volume: VoxelVolume | None) -> None:
        """Re-estimate each person's facing from the offset of its observed face blob
        from the voxels of its head (``refined_facing``; kept when there is none)."""
        if volume is None or len(volume) == 0:
            return
        centers = self._centers(volume)
        for i, keys in owners.items():
            if len(keys) != 1 or keys[0][1] != "face":
                continue
            p = keys[0][0]
            new = refined_facing(self.facing.get(p), blobs[i].position, centers,
                                 self.face_offset_min, self.compiled)
            if new is not None:
                self.facing[p] = new

    def _side_parts(self, p: int, blobs: list[Blob3D], kind: str,
                    free: list[str]) -> dict[int, str]:
        """Right/left part for hand or foot blobs of person p -> {blob index: part}."""
        anchor = self._anchor(p)  # the voxel centroid until the person has tracks
        base = anchor if anchor is not None else np.zeros(2)
        return side_parts(blobs, kind, free, base, self._right(p))

    def _set(self, key: tuple[int, str], blob: Blob3D) -> None:
        """Track ``key`` observed at ``blob``: new position, velocity from the per-frame
        displacement since it was last seen."""
        t = self.tracks.get(key)
        pos = np.array(blob.position, dtype=np.float64)  # copies
        color = np.array(blob.color, dtype=np.float64)
        if t is None:
            self.tracks[key] = _Track(pos, color, blob.kind, True)
            return
        if t.missed:  # re-acquired: the jump from the coasted guess is no velocity
            vel = np.zeros(3)
        else:
            vel = VEL_SMOOTH * (pos - t.position) + (1.0 - VEL_SMOOTH) * t.velocity
        self.tracks[key] = _Track(pos, color, blob.kind, True, vel, 0)

    def _coast(self, key: tuple[int, str]) -> None:
        """Track ``key`` unseen this frame: move it along its damped velocity."""
        t = self.tracks[key]
        t.position = t.predict()
        t.velocity = t.velocity * VEL_DECAY
        t.missed += 1
        t.observed = False

    # -- first frame

    def _init(self, blobs: list[Blob3D], volume: VoxelVolume | None) -> Owners:
        """Owners of a first frame's blobs (``persons.first_frame``)."""
        first = first_frame(blobs, volume, self.P, self.min_component_voxels,
                            self.face_offset_min,
                            {k: self.resolve_dist * s for k, s in KIND_SCALE.items()})
        if first.centroid is not None:
            self.centroid = first.centroid
        self.facing.update(first.facing)
        return first.owners

    # -- later frames

    def _match(self, blobs: list[Blob3D], who: np.ndarray) -> Owners:
        """Owners {blob index: [(person, part)]} of this frame's blobs; ``who`` [B] is the
        person each blob's voxel component belongs to (0 = unknown)."""
        owners: Owners = {}
        anchors = {p: self._anchor(p) for p in range(1, self.P + 1)}
        rights = {p: self._right(p) for p in range(1, self.P + 1)}
        for kind in KINDS:
            bi = [i for i, b in enumerate(blobs) if b.kind == kind]
            keys = [k for k, t in self.tracks.items() if t.kind == kind]
            if not bi and not keys:
                continue
            B = np.array([blobs[i].position for i in bi]).reshape(-1, 3)
            Bc = np.array([blobs[i].color for i in bi]).reshape(-1, 3)
            T = np.array([self.tracks[k].predict() for k in keys]).reshape(-1, 3)
            if kind == "skin":  # the face rules (module doc, step 2)
                T = self._held_predictions(keys, T)
            Tc = np.array([self.tracks[k].color for k in keys]).reshape(-1, 3)
            gate = np.array([self._gate(self.tracks[k]) for k in keys]).reshape(-1, 1)
            bwho = who[bi] if len(bi) else np.zeros(0, dtype=np.int64)
            tp = np.array([k[0] for k in keys], dtype=np.int64).reshape(-1, 1)
            pa = [self._part_anchor(k[0], k[1], anchors[k[0]], rights[k[0]]) for k in keys]
            dist, anc, cost, allowed, own, ok = self._tables(T, Tc, B, Bc, pa, gate, tp, bwho)
            taken: dict[int, list[tuple[int, str]]] = {}
            free_t = set(range(len(keys)))
            free_b = set(range(len(bi)))
            if len(keys) and len(bi):
                rows, cols = linear_sum_assignment(np.where(ok, cost, 1e6))
                for r, c in zip(rows, cols, strict=True):
                    if ok[r, c]:
                        taken.setdefault(c, []).append(keys[r])
                        free_t.discard(r)
                        free_b.discard(c)
            if kind == "skin":
                self._one_face_per_head(keys, B, taken, free_t)
            # merges: an unmatched track right next to a blob another person holds (only
            # where the people touch: the blob's component is nobody's alone)
            for r in sorted(free_t):
                if not len(bi):
                    break
                c = int(np.argmin(dist[r]))
                holders = {k[0] for k in taken.get(c, [])}
                if (keys[r][1] != "face"  # two heads are never in one place
                        and dist[r, c] <= min(self.merge_gate, gate[r, 0]) and holders
                        and keys[r][0] not in holders and bwho[c] == 0):
                    taken[c].append(keys[r])
                    free_t.discard(r)
            # a free blob closer to a matched blob of its kind than two such parts can be
            # is a duplicate of it (a ghost of merged 2D blobs): it starts nothing; a
            # skin blob within FACE_SPLIT of a matched face is that face seen split in
            # two (face and neck, an ear): no hand is born or found there
            sep = self.resolve_dist * KIND_SCALE[kind]
            held = sorted(taken)
            if held and free_b:
                fb = sorted(free_b)
                lim = np.array([max(sep, FACE_SPLIT) if kind == "skin" and any(
                    k[1] == "face" for k in taken[c]) else sep for c in held])
                dd = norm(B[fb][:, None] - B[held][None], axis=2)
                free_b -= {fb[i] for i in np.nonzero((dd < lim[None]).any(1))[0]}
            # re-acquisition by free blobs of tracks left over: twice the track's gate (a
            # part at rest stays near where it was hidden, a fast one may outrun its
            # prediction); inside the person's own voxel component, reacquire_gate
            rt, rb = sorted(free_t), sorted(free_b)
            if rt and rb:
                g = np.minimum(self.reacquire_gate, REACQUIRE_SCALE * gate)
                g = np.where(own, self.reacquire_gate, g)
                # inside the person's own component the blob is certainly this person's,
                # and a part that was hidden (or moved fast) may be anywhere on the body:
                # near the part's body anchor is enough, wherever the track coasted to
                okr = ((allowed & (dist <= g)) | (own & (anc <= self.birth_radius)))[
                    np.ix_(rt, rb)]
                sub = cost[np.ix_(rt, rb)] - np.where(own, 1.0, 0.0)[np.ix_(rt, rb)]
                rows, cols = linear_sum_assignment(np.where(okr, sub, 1e6))
                for r, c in zip(rows, cols, strict=True):
                    if okr[r, c]:
                        taken.setdefault(rb[c], []).append(keys[rt[r]])
                        free_b.discard(rb[c])
            # births: free blobs next to a person missing a part of this kind
            for c in sorted(free_b, key=lambda c: -len(blobs[bi[c]].views)):
                b = blobs[bi[c]]
                best = None
                for p in range(1, self.P + 1):
                    a = anchors[p]
                    if a is None or (bwho[c] != 0 and bwho[c] != p):
                        continue
                    d = float(np.linalg.norm(b.position[:2] - a))
                    missing = [n for n, kd in PART_KIND.items()
                               if kd == kind and (p, n) not in self.tracks]
                    if missing and d <= self.birth_radius and (best is None or d < best[0]):
                        best = (d, p, missing)
                if best is None:
                    continue
                _, p, missing = best
                part = self._birth_part(p, b, kind, missing)
                if part is not None:
                    taken.setdefault(c, []).append((p, part))
                    self.tracks[(p, part)] = _Track(b.position.copy(), b.color, kind)
            for c, ks in taken.items():
                owners[bi[c]] = ks
        return owners

    def _held_predictions(self, keys: list[tuple[int, str]], T: np.ndarray) -> np.ndarray:
        """The predictions T [T,3] (m) of the tracks ``keys``, with a face's held at its
        last position where extrapolating would carry it to within ``FACE_SEPARATION``
        of another person's face, nearer than its last position was: two people who
        walk up to each other stop where they meet, and the constant-velocity guess
        would then lie on the other's face and hand it to the wrong person (the
        studio's shoulder touch at 12 cameras: a head-on approach, each face
        half-hidden by the other head). Feet are not held: on the 6-camera shoulder
        touch that moved its toe-to-toe shoes from one wrong person to the other."""
        faces = [(r, k) for r, k in enumerate(keys) if k[1] == "face"]
        if len(faces) < 2:
            return T
        out = T
        for r, k in faces:
            last = self.tracks[k].position
            for _, k2 in faces:
                if k2[0] == k[0]:
                    continue
                other = self.tracks[k2].position
                ahead = float(np.linalg.norm(T[r] - other))
                if ahead < FACE_SEPARATION and ahead < float(np.linalg.norm(last - other)):
                    out = out.copy() if out is T else out
                    out[r] = last
                    break
        return out

    def _one_face_per_head(self, keys: list[tuple[int, str]], B: np.ndarray,
                           taken: dict[int, list[tuple[int, str]]], free_t: set[int]) -> None:
        """Two people's faces matched to blobs B [B,3] closer than ``FACE_SEPARATION`` are
        two triangulations of one face (a face half-hidden by the other head, seen whole
        in some views and merged with the other face in others): the track whose last
        position is farther from its blob loses it (back to ``free_t``, so it may take
        another blob; the blob is dropped as a duplicate). ``taken`` {blob: [keys]} is
        changed in place."""
        row = {k: r for r, k in enumerate(keys)}
        while True:
            faces = [(c, ks[0]) for c, ks in taken.items()
                     if len(ks) == 1 and ks[0][1] == "face"]
            worst = None
            for (c1, k1), (c2, k2) in itertools.combinations(faces, 2):
                if k1[0] == k2[0] or np.linalg.norm(B[c1] - B[c2]) >= FACE_SEPARATION:
                    continue
                d1 = float(np.linalg.norm(B[c1] - self.tracks[k1].position))
                d2 = float(np.linalg.norm(B[c2] - self.tracks[k2].position))
                lose = (c1, k1, d1) if d1 > d2 else (c2, k2, d2)
                if worst is None or lose[2] > worst[2]:
                    worst = lose
            if worst is None:
                return
            c, k, _ = worst
            del taken[c]
            free_t.add(row[k])

    def _tables(self, T: np.ndarray, Tc: np.ndarray, B: np.ndarray, Bc: np.ndarray,
                pa: list[np.ndarray | None], gate: np.ndarray, tp: np.ndarray,
                bwho: np.ndarray) -> tuple[np.ndarray, ...]:
        """``_match``'s [T,B] tables of one kind: (distance of each track's prediction T
        [T,3] to each blob B [B,3], horizontal distance of each blob to the track's part
        anchor ``pa`` (0 without one), matching cost with the colours Tc, Bc, whether
        the blob may be the track's by its component's person ``bwho`` [B] against the
        track's person ``tp`` [T,1], whether it lies in that person's component,
        ``allowed & (dist <= gate)``). Compiled: ``kernels.match_tables`` (same bits)."""
        if self.compiled:
            has = np.array([a is not None for a in pa], dtype=bool)
            A = np.array([a if a is not None else (0.0, 0.0) for a in pa]).reshape(-1, 2)
            return K.match_tables(T, Tc, B, Bc, A, has, gate[:, 0], tp[:, 0], bwho,
                                  self.anchor_weight, self.color_weight)
        # a blob inside another person's voxel component is never this track's
        allowed = (bwho[None, :] == 0) | (bwho[None, :] == tp)  # [T,B]
        own = bwho[None, :] == tp  # the blob lies in this track's person
        dist = norm(T[:, None] - B[None], axis=2)  # [T,B]
        anc = np.zeros_like(dist)  # horizontal distance to each track's part anchor
        rows_a = [r for r, a in enumerate(pa) if a is not None]
        if rows_a:
            A = np.array([pa[r] for r in rows_a])  # [T',2]
            anc[rows_a] = norm(B[None, :, :2] - A[:, None, :], axis=2)
        col = norm(Tc[:, None] - Bc[None], axis=2) / 255.0
        cost = dist + self.anchor_weight * anc + self.color_weight * col
        ok = allowed & (dist <= gate)
        return dist, anc, cost, allowed, own, ok

    def _birth_part(self, p: int, b: Blob3D, kind: str, missing: list[str]) -> str | None:
        if kind == "skin" and "face" in missing:
            others = [t.position[2] for k, t in self.tracks.items()
                      if k[0] == p and t.kind == "skin"]
            if not others or b.position[2] > max(others):
                return "face"
        sides = [m for m in missing if m != "face"]
        if not sides:
            return None
        return self._side_parts(p, [b], kind, sides).get(0)

    def _fuse_unresolved(self, blobs: list[Blob3D], owners: Owners
                         ) -> Owners:
        """Two blobs of one kind held by different people closer than
        ``resolve_dist`` are one blob seen twice (two clasped hands, or a ghost of the
        pair): the one with more views carries both people (a merged blob), so neither
        identity rides on an arbitrary choice between them (the other blob is dropped).
        Returns the new owners."""
        if self.resolve_dist <= 0 or len(owners) < 2:
            return owners
        idx = sorted(owners)
        P = np.array([blobs[i].position for i in idx])
        d = norm(P[:, None] - P[None], axis=2)
        out = {i: list(owners[i]) for i in idx}
        for a, b in zip(*np.nonzero(np.triu(d < self.resolve_dist * KIND_SCALE["shoe"], k=1)),
                        strict=True):
            i, j = idx[a], idx[b]
            if i not in out or j not in out or blobs[i].kind != blobs[j].kind:
                continue
            if d[a, b] >= self.resolve_dist * KIND_SCALE[blobs[i].kind]:
                continue
            pi, pj = {k[0] for k in out[i]}, {k[0] for k in out[j]}
            if pi & pj:
                continue
            keep, drop = (i, j) if (len(blobs[i].views), -blobs[i].error_px) >= (
                len(blobs[j].views), -blobs[j].error_px) else (j, i)
            out[keep] += out.pop(drop)
        return out

    # -- presence

    def _missing(self) -> list[int]:
        """Persons 1..P without any track (absent, or not found yet)."""
        have = {k[0] for k in self.tracks}
        return [p for p in range(1, self.P + 1) if p not in have]

    def _reacquire(self, blobs: list[Blob3D], volume: VoxelVolume, dense: np.ndarray
                   ) -> None:
        """Bring back persons without tracks (module doc, *Presence*): new tracks at the
        blobs of the unclaimed body-sized voxel components they take."""
        missing = self._missing()
        if not missing or not blobs or not self.tracks and not self.absent:
            return
        comps = self._components(volume, dense)
        if comps is None:
            return
        lab3, lo, big, cent, sizes = comps
        body = sizes * float(volume.voxel_size) ** 3 >= self.min_person_volume
        if not body.any():
            return
        present = sorted({k[0] for k in self.tracks})
        anchors = {p: self._anchor(p) for p in present}
        claimed: set[int] = set()
        if self.tracks:
            keys = sorted(self.tracks)
            pred = np.array([self.tracks[k].predict() for k in keys]).reshape(-1, 3)
            claimed = set(self._point_components(pred, volume, lab3, lo).tolist())
        bcomp = self._point_components(np.array([b.position for b in blobs]), volume,
                                       lab3, lo)
        cand = [r for r in range(len(big)) if body[r] and int(big[r]) not in claimed
                and np.any(bcomp == big[r])
                and all(a is None or np.linalg.norm(cent[r, :2] - a) > self.component_gate
                        for a in anchors.values())]
        if not cand:
            return
        # who takes which: nearest to where each was last seen (unknown: no preference)
        cost = np.array([[0.0 if p not in self.absent else
                          float(np.linalg.norm(cent[r, :2] - self.absent[p]))
                          for r in cand] for p in missing])
        rows, cols = linear_sum_assignment(cost)
        labels = volume_components(volume, 26, dense).labels
        centers = self._centers(volume)
        others = {q: np.append(a, 0.0) for q, a in anchors.items() if a is not None}
        sep = {k: self.resolve_dist * s for k, s in KIND_SCALE.items()}
        # the blobs a returning person may take: in no present person's component, within
        # birth_radius of its component's centroid and nearer to it than to anyone else
        bxy = np.array([b.position[:2] for b in blobs])
        held = np.array(list(others.values())).reshape(-1, 3)[:, :2]
        ref = np.concatenate([cent[cand, :2], held])
        closest = np.argmin(norm(bxy[:, None] - ref[None], axis=2), axis=1)
        free = np.array([int(c) not in claimed or c == 0 for c in bcomp.tolist()])
        for i, j in zip(rows, cols, strict=True):
            p, r = missing[i], cand[j]
            mine = np.flatnonzero(free & (closest == j) & (
                norm(bxy - cent[r, :2], axis=1) <= self.birth_radius)).tolist()
            pts = centers[labels == big[r]]
            owners: Owners = {}
            # the face is the highest skin blob only near the top of the body (a face not
            # yet seen must not make a hand the face)
            low, top = (float(pts[:, 2].min()), float(pts[:, 2].max())) if len(pts) \
                else (0.0, 0.0)
            facing = person_owners(p, mine, blobs, np.full(len(pts), p), pts,
                                   {**others, p: cent[r]}, self.face_offset_min, sep, owners,
                                   face_min_z=low + FACE_HEIGHT * (top - low))
            if not owners:
                continue
            for b, ks in owners.items():
                for k in ks:
                    self._set(k, blobs[b])
            self.facing[p] = facing
            self.centroid[p] = cent[r]
            self.absent.pop(p, None)

    def _update_presence(self, volume: VoxelVolume | None, seen: set[tuple[int, str]]
                         ) -> set[int]:
        """Mark absent the persons not seen this frame whose voxels are gone (module
        doc, *Presence*); returns the persons marked absent now."""
        persons = sorted({k[0] for k in self.tracks})
        observed = {k[0] for k in seen if self.tracks[k].observed}
        unseen = [p for p in persons if p not in observed]
        if not unseen:
            return set()
        anchors = np.array([self._anchor(p) for p in persons]).reshape(-1, 2)
        gone: set[int] = set()
        if volume is None:
            gone = set(unseen)
        else:
            xy = self._centers(volume)[:, :2]
            d = norm(xy[:, None] - anchors[None], axis=2)  # [M, persons]
            nearest = np.argmin(d, axis=1)
            vox = float(volume.voxel_size) ** 3
            for p in unseen:
                j = persons.index(p)
                support = np.count_nonzero((nearest == j) & (d[:, j] <= self.presence_radius))
                if support * vox < self.min_person_volume:
                    gone.add(p)
        for p in gone:
            self.absent[p] = anchors[persons.index(p)].copy()
            for k in [k for k in self.tracks if k[0] == p]:
                del self.tracks[k]
            self.centroid.pop(p, None)
        return gone

    # -- public

    def update(self, blobs: list[Blob3D], volume: VoxelVolume | None,
               dense: np.ndarray | None = None, groups: SourceGroups | None = None
               ) -> list[Blob3D]:
        """Label this frame's fused blobs.

        Args:
            blobs: the frame's 3D blobs of every kind (``position`` [3] m, ``kind``,
                ``views``, ``error_px``, ``color`` [3] RGB); part and persons are ignored.
            volume: the frame's occupied voxels (None: no voxel rules).
            dense: ``volume.dense()`` if already at hand.
            groups: the blobs' 2D detections, from a source that groups its points by
                person (``SourceGroups``): where the voxel components cannot tell the
                people apart, a blob can only go to its group's person
                (``_group_persons``).

        Returns:
            One ``Blob3D`` per output blob with ``part`` and ``persons`` set: merged blobs
            once, with all their persons; unseen tracks with ``observed=False``, at their
            coasted position (inside the bounds); none of an absent person (module doc,
            *Presence*).
        """
        if volume is not None and len(volume) == 0:
            volume = None
        if self.bounds is not None and blobs:
            inside = self._inside(np.array([b.position for b in blobs])).tolist()
            blobs = [b for b, ok in zip(blobs, inside, strict=True) if ok]
            if groups is not None:
                groups = groups.select(inside)
        if self.tracks or self.absent:
            if volume is not None and dense is None:
                dense = volume.dense()
            if volume is not None and self._missing():
                self._reacquire(blobs, volume, dense)
            owners = {}
            if self.tracks:
                who = self._blob_persons(blobs, volume, dense)
                if groups is not None:
                    who = np.where(who == 0, self._group_persons(blobs, groups), who)
                owners = self._match(blobs, who)
        else:
            owners = self._init(blobs, volume)
        owners = self._fuse_unresolved(blobs, owners)
        out: list[Blob3D] = []
        seen: set[tuple[int, str]] = set()
        for i in sorted(owners):
            keys = sorted(set(owners[i]))
            b = blobs[i]
            for k in keys:
                self._set(k, b)
                seen.add(k)
            parts = {k[1] for k in keys}
            part = keys[0][1] if len(parts) > 1 else next(iter(parts))
            out.append(Blob3D(b.position, part, {k[0] for k in keys}, b.kind, b.views,
                              b.error_px, True, b.color))
        self._update_facing(blobs, owners, volume)
        for k in sorted(self.tracks):
            if k not in seen:
                self._coast(k)
        gone = self._update_presence(volume, seen)
        for k in sorted(self.tracks):
            t = self.tracks[k]
            if k not in seen and k[0] not in gone and self._inside(t.position)[0]:
                out.append(Blob3D(t.position.copy(), k[1], {k[0]}, t.kind, (), float("nan"),
                                  False, t.color.copy()))
        return out


def check_parts() -> None:
    """Sanity check that PART_KIND covers ``framework.data.PARTS`` (import-time)."""
    if set(PART_KIND) != set(PARTS):  # pragma: no cover
        raise RuntimeError("plugins.blobs.identity.PART_KIND is out of sync with PARTS")


check_parts()


class TrackedBlobStage(BlobStage):
    """Base of the blob plugins that fuse 2D blobs in 3D (``self.fuser``, a
    ``MultiViewFuser``) and track them (``self.identity_config``): the fuser is prepared
    for the rig, and the tracker is built for the sequence's people with its capture
    volume (blobs outside it are rejected) and reset with the stage."""

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        self.fuser.prepare(rig)
        self.tracker = IdentityTracker(info.num_persons, self.identity_config,
                                       bounds=info.bounds, kernels=self.fuser.kernels)

    def reset(self) -> None:
        if hasattr(self, "tracker"):
            self.tracker.reset()
