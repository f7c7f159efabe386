"""Blob plugin ``keypoints``: faces, hands and feet from a 2D pose detector's keypoints.

Needs no colour: per view and detected person (``MultiViewFrame.keypoints``, read from
the take's OpenPose / Pose2Sim files or synthesised by the studio), points below
``min_confidence`` are dropped and the rest give up to five 2D blobs (``part_points``):

* face: the weighted mean of nose, eyes and ears (weights 1, 1, 1, 2, 2: the ears pull
  the point back from the nose to the face's skin centre, the colour plugins' face
  blob, about 0.4 head radii in front of the head centre);
* hands: with hand points, 0.1 wrist + 0.9 x the mean of the four finger bases (the
  palm centre); else the wrist extended along the forearm by a third of the
  elbow-wrist segment (palm centre 0.45 hand lengths beyond the wrist; needs the elbow);
* feet: 0.46 heel + 0.54 x the mean of the toes found (the shoe's centre, halfway
  along the sole); formats without feet (COCO-17): the ankle extended along the shin by
  12 % of the knee-ankle segment.

The 2D blobs carry their part, confidence and the detector's person index. Faces,
hands and feet are triangulated as three separate kinds by the colour plugins'
``MultiViewFuser`` (pair candidates, outlier rejection, visual-hull check), then
labelled and tracked by the same ``IdentityTracker`` (faces and hands as kind "skin",
feet "shoe"; right and left from the body's geometry, not from the detector's sides,
so a left/right inversion in a view changes nothing in 3D). The detector's person
indices are never used as identities across views or frames; blobs of people outside
the capture volume fail the hull test and the tracker's bounds (bystanders).

*Person grouping* (``group_fusion``): the face, hands and feet of one 2D person belong
together. The faces are fused first; each 3D face links, per view, the 2D person whose
face supports it. The hands (and the feet) are fused once from all points; when no
3D blob draws on two groups' 2D persons that result stands (the usual case: people
apart). Otherwise each group's hands and feet are fused from the points of its own 2D
persons (plus those of 2D persons no face claimed), so a hand is never triangulated
from two people's hands; what is left (2D persons no face claimed) is fused as one
pool. A frame's fusion is two ``MultiViewFuser.fuse_many`` calls: the faces with the
pooled hands and feet, and all the per-group re-fusions at once
(``KeypointBlobs._regroup``).

*Person grouping as identity* (``group_identity``): the tracker is given each 3D blob's
2D persons (``SourceGroups``, faces as seeds). Where the people touch and the voxel
components cannot tell them apart, a hand or foot that shares most of its 2D persons
with a face goes to that face's person (``IdentityTracker._group_persons``), so two
clasped hands do not swap owners.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from framework.data import Blob2D, Blob3D, BlobDetections, Keypoints2D
from framework.errors import ConfigError, DataError
from framework.keypoints import FORMATS, format_index
from framework.registry import hookimpl, sub_config
from framework.stages import FrameResult
from plugins.blobs.identity import (
    DEFAULT_IDENTITY,
    IdentityConfig,
    SourceGroups,
    TrackedBlobStage,
)
from plugins.blobs.triangulation import (
    FusionConfig,
    HullMask,
    MultiViewFuser,
    Observations2D,
)

FUSE_KINDS = ("face", "hand", "foot")
"""The kinds triangulated separately (a face never matches a hand)."""
BLOB_KIND = {"face": "skin", "hand": "skin", "foot": "shoe"}
"""The identity tracker's kind of each fused kind."""
FACE_WEIGHTS = {"nose": 1.0, "left_eye": 1.0, "right_eye": 1.0, "left_ear": 2.0,
                "right_ear": 2.0}
PALM_FROM_WRIST = 0.1  # palm = 0.1 wrist + 0.9 mean finger base
FOREARM_EXTENSION = 1.0 / 3.0  # palm = wrist + this x (wrist - elbow)
HEEL_WEIGHT = 0.46  # shoe centre = 0.46 heel + 0.54 mean toe
SHIN_EXTENSION = 0.12  # shoe centre (no foot points) = ankle + this x (ankle - knee)
KEYPOINT_FUSION = FusionConfig(max_ray_dist=0.08, max_reproj_px=12.0, min_views=3)
"""Wider gates than the colour plugins': a keypoint is a few pixels off where a colour
blob's centroid is not (on the handshake with 3 px noise: 16 mm median blob error, all
blobs found, against 19 mm and 98 % with the colour gates of 0.05 m / 6 px)."""
FINGER_BASES = (5, 9, 13, 17)
KEY = 1 << 20  # (view, detector person) -> view * KEY + person


PARTS_OUT = (("face", "face"), ("hand", "left_hand"), ("foot", "left_foot"),
             ("hand", "right_hand"), ("foot", "right_foot"))
"""(fused kind, part) of the columns of ``PartExtractor.points``, in output order."""


class PartExtractor:
    """2D part points of the people of one keypoint format (module doc), for all the
    detected people of a frame at once.

    Args:
        fmt: the format (``framework.keypoints.FORMATS``).
        min_confidence: points below this confidence are ignored.
    """

    def __init__(self, fmt: str, min_confidence: float) -> None:
        self.format = fmt
        self.idx = format_index(fmt)
        self.min_confidence = float(min_confidence)
        ix = self.idx
        self.K = len(FORMATS[fmt])
        none = self.K  # a padding point of confidence 0 stands for a point the format lacks

        def at(name: str) -> int:
            return ix.get(name, none)

        face = [(ix[n], w) for n, w in FACE_WEIGHTS.items() if n in ix]
        self.face_idx = np.array([i for i, _ in face], dtype=np.int64)
        self.face_w = np.array([w for _, w in face])
        self.sides = []
        for s in ("left", "right"):
            toes = [t for t in (ix.get(f"{s}_big_toe"), ix.get(f"{s}_small_toe"))
                    if t is not None]
            self.sides.append({
                "wrist": at(f"{s}_wrist"), "elbow": at(f"{s}_elbow"),
                "hand0": at(f"{s}_hand_0"),
                "bases": np.array([ix[f"{s}_hand_{i}"] for i in FINGER_BASES
                                   if f"{s}_hand_{i}" in ix], dtype=np.int64),
                "ankle": at(f"{s}_ankle"), "knee": at(f"{s}_knee"),
                "heel": at(f"{s}_heel"), "toes": np.array(toes, dtype=np.int64),
                "footless": f"{s}_heel" not in ix and not toes,
            })

    def points(self, people: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Part points of M people [M,K,3] (x, y pixels, confidence): pixel points
        [M,5,2], confidences [M,5] and found [M,5], columns as ``PARTS_OUT``."""
        M = len(people)
        pad = np.concatenate([people, np.zeros((M, 1, 3))], axis=1)  # [M,K+1,3]
        xy, c = pad[:, :, :2], pad[:, :, 2]
        ok = (c >= self.min_confidence) & (c > 0)
        pts = np.zeros((M, 5, 2))
        conf = np.zeros((M, 5))
        found = np.zeros((M, 5), dtype=bool)
        if len(self.face_idx):
            okf = ok[:, self.face_idx]
            w = okf * self.face_w
            found[:, 0] = okf.any(1)
            ws = np.where(found[:, 0], w.sum(1), 1.0)
            pts[:, 0] = (w[:, :, None] * xy[:, self.face_idx]).sum(1) / ws[:, None]
            conf[:, 0] = (okf * c[:, self.face_idx]).sum(1) / np.maximum(okf.sum(1), 1)
        rows = np.arange(M)
        for k, t in enumerate(self.sides):
            self._hand(xy, c, ok, rows, t, pts[:, 1 + 2 * k], conf[:, 1 + 2 * k],
                       found[:, 1 + 2 * k])
            self._foot(xy, c, ok, t, pts[:, 2 + 2 * k], conf[:, 2 + 2 * k],
                       found[:, 2 + 2 * k])
        return pts, conf, found

    @staticmethod
    def _hand(xy, c, ok, rows, t, pts, conf, found) -> None:
        """Palm centres of one side into pts [M,2], conf [M], found [M] (in place)."""
        h0 = t["hand0"]
        wrist = np.where(ok[:, h0], h0, t["wrist"])  # [M]; a missing point is never ok
        bases = t["bases"]
        okb = ok[:, bases]
        nb = okb.sum(1)
        a = ok[rows, wrist] & (nb >= 3) if len(bases) >= 3 else np.zeros(len(xy), bool)
        if a.any():
            mean_b = (okb[:, :, None] * xy[:, bases]).sum(1) / np.maximum(nb, 1)[:, None]
            pts[a] = (PALM_FROM_WRIST * xy[rows, wrist]
                      + (1 - PALM_FROM_WRIST) * mean_b)[a]
            conf[a] = ((c[rows, wrist] + (okb * c[:, bases]).sum(1)) / (1 + nb))[a]
        w, e = t["wrist"], t["elbow"]
        b = ~a & ok[:, w] & ok[:, e]
        pts[b] = (xy[:, w] + FOREARM_EXTENSION * (xy[:, w] - xy[:, e]))[b]
        conf[b] = (0.5 * (c[:, w] + c[:, e]))[b]
        found[:] = a | b

    @staticmethod
    def _foot(xy, c, ok, t, pts, conf, found) -> None:
        """Shoe centres of one side into pts [M,2], conf [M], found [M] (in place)."""
        toes, h = t["toes"], t["heel"]
        if len(toes):
            okt = ok[:, toes]
            nt = okt.sum(1)
            a = ok[:, h] & (nt > 0)
            mean_t = (okt[:, :, None] * xy[:, toes]).sum(1) / np.maximum(nt, 1)[:, None]
            pts[a] = (HEEL_WEIGHT * xy[:, h] + (1 - HEEL_WEIGHT) * mean_t)[a]
            conf[a] = ((c[:, h] + (okt * c[:, toes]).sum(1)) / (1 + nt))[a]
            found[:] = a
        elif t["footless"]:  # a format without foot points: from the shin
            a, k = t["ankle"], t["knee"]
            b = ok[:, a] & ok[:, k]
            pts[b] = (xy[:, a] + SHIN_EXTENSION * (xy[:, a] - xy[:, k]))[b]
            conf[b] = (0.5 * (c[:, a] + c[:, k]))[b]
            found[:] = b


class KeypointBlobs(TrackedBlobStage):
    """Face, hand and foot blobs from 2D detector keypoints, fused and tracked in 3D
    (module doc).

    Args:
        format: the keypoints' format (None: as read; a format of the same point count
            reinterprets them).
        min_confidence: keypoints below this detector confidence are ignored.
        group_fusion: fuse each 2D person's hands and feet together (module doc).
        group_identity: give the tracker the blobs' 2D persons (module doc).
        fusion: triangulation sub-config (``FusionConfig`` keys).
        identity: identity-tracking sub-config (``IdentityConfig`` keys).
        kernels: "numba" (the fusion's compiled kernels, ``MultiViewFuser``) or "numpy".
        detector: None, or the path of an RTMPose-style ``.onnx`` model run on the images
            of frames without keypoints (``plugins/blobs/detector.py``; needs the
            ``detector`` extra).
        detector_threads: ONNX Runtime threads (0: its default).
        detector_boxes: the detector's person boxes: ``hull`` (the visual hull's
            components projected) or ``silhouette`` (each view's silhouette regions).
    """

    requires = ("volume",)

    def __init__(self, format: str | None = None, min_confidence: float = 0.3,
                 group_fusion: bool = True, group_identity: bool = True,
                 fusion: FusionConfig | Mapping[str, Any] | None = KEYPOINT_FUSION,
                 identity: IdentityConfig | Mapping[str, Any] | None = DEFAULT_IDENTITY,
                 kernels: Literal["numba", "numpy"] = "numba",
                 detector: str | None = None, detector_threads: int = 0,
                 detector_boxes: Literal["hull", "silhouette"] = "hull") -> None:
        super().__init__()
        if kernels not in ("numba", "numpy"):
            raise ConfigError(f"blobs.kernels must be numba or numpy, got {kernels!r}")
        if format is not None and format not in FORMATS:
            raise ConfigError(f"blobs.format is {format!r}; use one of {sorted(FORMATS)} "
                              f"or null (the keypoints' own)")
        if not 0.0 <= float(min_confidence) < 1.0:
            raise ConfigError(f"blobs.min_confidence must be in 0..1, got {min_confidence}")
        self.format = format
        self.min_confidence = float(min_confidence)
        self.group_fusion = bool(group_fusion)
        self.group_identity = bool(group_identity)
        if fusion is None or isinstance(fusion, Mapping):  # keys not given: this plugin's
            fusion = {**dataclasses.asdict(KEYPOINT_FUSION), **dict(fusion or {})}
        self.fuser = MultiViewFuser(sub_config(FusionConfig, fusion, "blobs.fusion"), kernels)
        self.identity_config = sub_config(IdentityConfig, identity, "blobs.identity")
        self._extractors: dict[str, PartExtractor] = {}
        self.timings: dict[str, float] = {}
        self.detector = None
        if detector:  # imported here: mvmocap never imports onnxruntime otherwise
            from plugins.blobs.detector import PoseDetector

            self.detector = PoseDetector(detector, detector_threads, detector_boxes, format)
            if detector_boxes == "silhouette":
                self.requires = ("silhouettes", "volume")

    # -- 2D

    def _extractor(self, kp: Keypoints2D) -> PartExtractor:
        fmt = kp.format
        if self.format is not None and self.format != fmt:
            if len(FORMATS[self.format]) != len(FORMATS[fmt]):
                raise DataError(f"blobs.format={self.format} has {len(FORMATS[self.format])} "
                                f"points, the keypoints ({fmt}) {len(FORMATS[fmt])}; set "
                                f"blobs.format=null or the right format")
            fmt = self.format
        if fmt not in self._extractors:
            self._extractors[fmt] = PartExtractor(fmt, self.min_confidence)
        return self._extractors[fmt]

    def detect(self, kp: Keypoints2D, valid: np.ndarray | None = None
               ) -> list[list[Blob2D]]:
        """2D part blobs per view of the frame's keypoints (views with ``valid`` False
        give none)."""
        if len(kp.views) != len(self.rig):
            raise DataError(f"blobs=keypoints: keypoints of {len(kp.views)} views, the rig "
                            f"has {len(self.rig)} cameras")
        ext = self._extractor(kp)
        K = len(FORMATS[ext.format])
        people, where = [], []
        for v, persons in enumerate(kp.views):
            if valid is not None and not valid[v]:
                continue
            for j, person in enumerate(persons):
                person = np.asarray(person, dtype=np.float64)
                if person.shape != (K, 3):
                    raise DataError(f"blobs=keypoints: view {v} person {j} is "
                                    f"{person.shape}, format {ext.format} needs ({K}, 3)")
                people.append(person)
                where.append((v, j))
        out: list[list[Blob2D]] = [[] for _ in kp.views]
        if not people:
            return out
        pts, conf, found = ext.points(np.stack(people))
        for m, q in zip(*np.nonzero(found), strict=True):  # person-major, PARTS_OUT order
            v, j = where[m]
            kind, part = PARTS_OUT[q]
            cf = float(conf[m, q])
            out[v].append(Blob2D(view=v, kind=kind, center=pts[m, q], area=cf, part=part,
                                 confidence=cf, person=j))
        return out

    # -- 3D

    def fuse(self, blobs2d: list[list[Blob2D]], hull: HullMask | None) -> list[Blob3D]:
        """3D blobs (kind skin / shoe, no part or person yet) of the frame's 2D blobs."""
        return self.fuse_persons(blobs2d, hull)[0]

    def fuse_persons(self, blobs2d: list[list[Blob2D]], hull: HullMask | None
                     ) -> tuple[list[Blob3D], list[set[tuple[int, int]]], int]:
        """``fuse``, per 3D blob the 2D persons (view, detector index) whose points it
        was triangulated from, and the number of face blobs (the first ones).

        Two ``MultiViewFuser.fuse_many`` calls: the faces and the pooled hands and feet;
        then, where a pooled result mixes two groups, every per-group re-fusion
        (``_regroup``)."""
        flat = [b for bl in blobs2d for b in bl]  # in view order
        center = np.array([b.center for b in flat]).reshape(-1, 2)
        view = np.array([b.view for b in flat], dtype=np.int64)
        conf = np.array([b.confidence for b in flat])
        person = np.array([b.person for b in flat], dtype=np.int64)
        kinds = np.array([b.kind for b in flat])
        xn = self.fuser.normalise(center, view)  # once for every kind and call
        arrays = {}
        for kind in FUSE_KINDS:
            sel = kinds == kind
            arrays[kind] = (center[sel], view[sel], conf[sel], person[sel], xn[sel])
        out: list[Blob3D] = []
        persons: list[set[tuple[int, int]]] = []

        def obs(kind: str, mask: np.ndarray | None) -> Observations2D:
            """The kind's points in ``mask`` (None: all) as one fusion problem."""
            c, v, w, _, x = arrays[kind]
            if mask is None:
                return Observations2D(kind, c, v, w, np.zeros((len(v), 3)), x)
            return Observations2D(kind, c[mask], v[mask], w[mask],
                                  np.zeros((int(mask.sum()), 3)), x[mask])

        def take(kind: str, mask: np.ndarray | None,
                 got: tuple[list[Blob3D], list[np.ndarray]]) -> list[np.ndarray]:
            """Add one problem's result to the output; the source indices (into the
            kind's arrays) of each blob."""
            _, v, _, pid, _ = arrays[kind]
            blobs, src = got
            if mask is not None:
                at = np.flatnonzero(mask)
                src = [at[i] for i in src]
            out.extend(blobs)
            vl, pl = v.tolist(), pid.tolist()
            persons.extend({(vl[i], pl[i]) for i in s.tolist()} for s in src)
            return src

        # the pooled hands and feet do not depend on the faces: one call for the three
        faces, *hands_feet = self.fuser.fuse_many([obs(k, None) for k in FUSE_KINDS], hull)
        face_src = take("face", None, faces)
        # a 2D person is (view, detector index): one integer key per point
        _, v, _, pid, _ = arrays["face"]
        groups = ([set((v[i] * KEY + pid[i]).tolist()) for i in face_src]
                  if self.group_fusion else [])
        pooled = dict(zip(("hand", "foot"), hands_feet, strict=True))
        members: dict[str, list[np.ndarray]] = {}  # kind -> per group: its points
        # the face group of each 2D person (the last group holding it, like np.isin
        # masks applied in group order)
        group_of = {k: n for n, g in enumerate(groups) for k in g}
        for kind in ("hand", "foot"):
            if not groups:
                continue
            _, v, _, pid, _ = arrays[kind]
            keys = (v * KEY + pid).tolist()
            label = [group_of.get(k, -1) for k in keys]
            # the pooled fusion is kept when no blob mixes two groups' people (it then
            # obeys the grouping, and costs one fusion instead of one per group)
            if any(len({label[i] for i in src.tolist()} - {-1}) > 1
                   for src in pooled[kind][1]):
                members[kind] = [np.array([k in g for k in keys], dtype=bool)
                                 for g in groups]
        regrouped = self._regroup(arrays, members, obs, hull)
        for kind in ("hand", "foot"):
            if kind not in regrouped:
                take(kind, None, pooled[kind])
                continue
            for mask, got in regrouped[kind]:
                take(kind, mask, got)
        for blob in out:
            blob.kind = BLOB_KIND[blob.kind]
        return out, persons, len(face_src)

    def _regroup(self, arrays: dict, members: dict[str, list[np.ndarray]], obs,
                 hull: HullMask | None
                 ) -> dict[str, list[tuple[np.ndarray, tuple[list[Blob3D], list[np.ndarray]]]]]:
        """Per kind of ``members`` (kind -> per face group a bool [K] of its points), the
        per-group fusions: each group's points plus those of 2D persons no face claimed
        (``unclaimed``) that an earlier group left free, then what is left of the
        unclaimed as one pool; as (mask [K], ``fuse_sources`` result) in that order.

        The groups are disjoint, so the only dependency between them is an unclaimed
        point an earlier group takes. One ``fuse_many`` call fuses every group with all
        the unclaimed points, and the pool of all of them; that is the sequential result
        unless a group took an unclaimed point while a later group ran (then that
        kind's groups from the later one on are fused one by one, a call each:
        ``_regroup_sequential``) or the last group took one (then the pool is fused
        again from what is left, one more call). Both happen only where people touch."""
        mv = self.fuser.min_views
        plan = []  # (kind, group index or -1 for the pool, mask) per problem of the call
        pools = {}
        for kind, inn in members.items():
            unclaimed = ~np.logical_or.reduce(inn) if inn else np.ones(0, dtype=bool)
            pools[kind] = unclaimed
            for n, m in enumerate(inn):
                mask = unclaimed | m
                if mask.sum() >= mv:
                    plan.append((kind, n, mask))
            if unclaimed.sum() >= mv:
                plan.append((kind, -1, unclaimed))
        got = self.fuser.fuse_many([obs(k, m) for k, _, m in plan], hull)
        result: dict[str, list] = {}
        for kind, inn in members.items():
            unclaimed = pools[kind]
            free = np.ones(len(unclaimed), dtype=bool)
            took = False  # a group took an unclaimed point
            done, pool, redo = [], None, -1
            for (k, n, mask), g in zip(plan, got, strict=True):
                if k != kind:
                    continue
                if n < 0:
                    pool = (mask, g)
                    continue
                if took:  # this group saw a point an earlier group took: from here on
                    redo = n  # one group after another
                    break
                at = np.flatnonzero(mask)
                for s in g[1]:
                    took |= bool(unclaimed[at[s]].any())
                    free[at[s]] = False
                done.append((mask, g))
            if redo >= 0:
                result[kind] = self._regroup_sequential(kind, inn, unclaimed, obs, hull,
                                                        redo, free, done)
                continue
            rest = free & unclaimed
            if not took and pool is not None:
                done.append(pool)  # rest == unclaimed: the pool as fused
            elif took and rest.sum() >= mv:
                done.append((rest, self.fuser.fuse_many([obs(kind, rest)], hull)[0]))
            result[kind] = done
        return result

    def _regroup_sequential(self, kind: str, inn: list[np.ndarray], unclaimed: np.ndarray,
                            obs, hull: HullMask | None, start: int = 0,
                            free: np.ndarray | None = None, done: list | None = None
                            ) -> list[tuple]:
        """``_regroup`` of one kind one group after another from group ``start`` on
        (each group sees only the unclaimed points the earlier ones left ``free``;
        ``done``: the results of the groups before ``start``), then the pool of what is
        left: the reference order, and the path of frames where a group's fusion takes
        an unclaimed point a later group sees."""
        free = np.ones(len(unclaimed), dtype=bool) if free is None else free
        done = [] if done is None else done
        for m in inn[start:]:
            mask = free & (unclaimed | m)
            if mask.sum() < self.fuser.min_views:
                continue
            g = self.fuser.fuse_many([obs(kind, mask)], hull)[0]
            at = np.flatnonzero(mask)
            for s in g[1]:
                free[at[s]] = False
            done.append((mask, g))
        rest = free & unclaimed
        if rest.sum() >= self.fuser.min_views:
            done.append((rest, self.fuser.fuse_many([obs(kind, rest)], hull)[0]))
        return done

    def __call__(self, result: FrameResult) -> BlobDetections:
        frame = result.frame
        kp = frame.keypoints
        td = time.perf_counter()
        if kp is None and self.detector is not None:
            # the model's keypoints stand in for files, for the pose stage too
            kp = frame.keypoints = self.detector(frame, result.silhouettes, result.volume,
                                                 self.rig)
        if kp is None:
            raise DataError(f"blobs=keypoints: frame {frame.index} has no keypoints; give "
                            f"the take keypoint files (TAKE/keypoints/<camera>/"
                            f"<stem>_keypoints.json), a model (blobs.detector=PATH.onnx) "
                            f"or, in the studio, set dataset.keypoints.format=halpe26")
        t0 = time.perf_counter()
        blobs2d = self.detect(kp, frame.valid_views)
        t1 = time.perf_counter()
        volume = result.volume
        dense = volume.dense() if volume is not None and len(volume) else None
        if dense is None:
            volume = None
        fused, persons, faces = self.fuse_persons(blobs2d, self.fuser.hull(volume, dense))
        t2 = time.perf_counter()
        groups = (SourceGroups([frozenset(p) for p in persons], tuple(range(faces)))
                  if self.group_identity else None)
        blobs3d = self.tracker.update(fused, volume, dense, groups)
        t3 = time.perf_counter()
        self.timings = {"detect": (t1 - t0) * 1e3, "fuse": (t2 - t1) * 1e3,
                        "identity": (t3 - t2) * 1e3}
        if self.detector is not None:
            self.timings["detector"] = (t0 - td) * 1e3
        return BlobDetections(blobs2d=blobs2d, blobs3d=blobs3d)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("blobs", "keypoints", KeypointBlobs,
                 "faces, hands and feet from 2D detector keypoints (OpenPose / RTMPose "
                 "files, or the studio's) + multi-view 3D fusion + ids; no colour")
