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
face supports it. Each such group's hands and feet are then fused from the points of
its own 2D persons (plus those of 2D persons no face claimed), so a hand is never
triangulated from two people's hands; what is left (2D persons no face claimed) is
fused as one pool.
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
from plugins.blobs.identity import DEFAULT_IDENTITY, IdentityConfig, TrackedBlobStage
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
KEYPOINT_FUSION = FusionConfig(max_ray_dist=0.08, max_reproj_px=12.0)
"""Wider gates than the colour plugins': a keypoint is a few pixels off where a colour
blob's centroid is not (on the handshake with 3 px noise: 16 mm median blob error, all
blobs found, against 19 mm and 98 % with the colour gates of 0.05 m / 6 px)."""
FINGER_BASES = (5, 9, 13, 17)


class PartExtractor:
    """2D part points of the people of one keypoint format (module doc).

    Args:
        fmt: the format (``framework.keypoints.FORMATS``).
        min_confidence: points below this confidence are ignored.
    """

    def __init__(self, fmt: str, min_confidence: float) -> None:
        self.format = fmt
        self.idx = format_index(fmt)
        self.min_confidence = float(min_confidence)
        ix = self.idx
        self.face = [(ix[n], w) for n, w in FACE_WEIGHTS.items() if n in ix]
        self.sides = {}
        for s in ("left", "right"):
            hand = [ix.get(f"{s}_hand_{i}") for i in FINGER_BASES]
            self.sides[s] = {
                "wrist": ix.get(f"{s}_wrist"), "elbow": ix.get(f"{s}_elbow"),
                "hand0": ix.get(f"{s}_hand_0"),
                "bases": [h for h in hand if h is not None],
                "ankle": ix.get(f"{s}_ankle"), "knee": ix.get(f"{s}_knee"),
                "heel": ix.get(f"{s}_heel"),
                "toes": [t for t in (ix.get(f"{s}_big_toe"), ix.get(f"{s}_small_toe"))
                         if t is not None],
            }

    def parts(self, person: np.ndarray) -> list[tuple[str, str, np.ndarray, float]]:
        """[(fused kind, part, [2] pixel point, confidence)] of one person [K,3]."""
        xy, c = person[:, :2], person[:, 2]
        ok = (c >= self.min_confidence) & (c > 0)
        out = []
        fw = [(i, w) for i, w in self.face if ok[i]]
        if fw:
            w = np.array([w for _, w in fw])
            ii = [i for i, _ in fw]
            out.append(("face", "face", w @ xy[ii] / w.sum(), float(c[ii].mean())))
        for s, t in self.sides.items():
            hand = self._hand(xy, c, ok, t)
            if hand is not None:
                out.append(("hand", f"{s}_hand", *hand))
            foot = self._foot(xy, c, ok, t)
            if foot is not None:
                out.append(("foot", f"{s}_foot", *foot))
        return out

    @staticmethod
    def _hand(xy, c, ok, t) -> tuple[np.ndarray, float] | None:
        wrist = t["hand0"] if t["hand0"] is not None and ok[t["hand0"]] else t["wrist"]
        bases = [b for b in t["bases"] if ok[b]]
        if wrist is not None and ok[wrist] and len(bases) >= 3:
            p = PALM_FROM_WRIST * xy[wrist] + (1 - PALM_FROM_WRIST) * xy[bases].mean(0)
            return p, float(c[[wrist, *bases]].mean())
        w, e = t["wrist"], t["elbow"]
        if w is not None and e is not None and ok[w] and ok[e]:
            return xy[w] + FOREARM_EXTENSION * (xy[w] - xy[e]), float(c[[w, e]].mean())
        return None

    @staticmethod
    def _foot(xy, c, ok, t) -> tuple[np.ndarray, float] | None:
        heel = t["heel"]
        toes = [i for i in t["toes"] if ok[i]]
        if heel is not None and ok[heel] and toes:
            p = HEEL_WEIGHT * xy[heel] + (1 - HEEL_WEIGHT) * xy[toes].mean(0)
            return p, float(c[[heel, *toes]].mean())
        if heel is None and not t["toes"]:  # a format without foot points
            a, k = t["ankle"], t["knee"]
            if a is not None and k is not None and ok[a] and ok[k]:
                return xy[a] + SHIN_EXTENSION * (xy[a] - xy[k]), float(c[[a, k]].mean())
        return None


class KeypointBlobs(TrackedBlobStage):
    """Face, hand and foot blobs from 2D detector keypoints, fused and tracked in 3D
    (module doc).

    Args:
        format: the keypoints' format (None: as read; a format of the same point count
            reinterprets them).
        min_confidence: keypoints below this detector confidence are ignored.
        group_fusion: fuse each 2D person's hands and feet together (module doc).
        fusion: triangulation sub-config (``FusionConfig`` keys).
        identity: identity-tracking sub-config (``IdentityConfig`` keys).
        kernels: "numba" (the fusion's compiled kernels, ``MultiViewFuser``) or "numpy".
    """

    requires = ("volume",)

    def __init__(self, format: str | None = None, min_confidence: float = 0.3,
                 group_fusion: bool = True,
                 fusion: FusionConfig | Mapping[str, Any] | None = KEYPOINT_FUSION,
                 identity: IdentityConfig | Mapping[str, Any] | None = DEFAULT_IDENTITY,
                 kernels: Literal["numba", "numpy"] = "numba") -> None:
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
        if fusion is None or isinstance(fusion, Mapping):  # keys not given: this plugin's
            fusion = {**dataclasses.asdict(KEYPOINT_FUSION), **dict(fusion or {})}
        self.fuser = MultiViewFuser(sub_config(FusionConfig, fusion, "blobs.fusion"), kernels)
        self.identity_config = sub_config(IdentityConfig, identity, "blobs.identity")
        self._extractors: dict[str, PartExtractor] = {}
        self.timings: dict[str, float] = {}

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
        out: list[list[Blob2D]] = []
        for v, people in enumerate(kp.views):
            blobs: list[Blob2D] = []
            if valid is None or valid[v]:
                for j, person in enumerate(people):
                    person = np.asarray(person, dtype=np.float64)
                    if person.shape != (K, 3):
                        raise DataError(f"blobs=keypoints: view {v} person {j} is "
                                        f"{person.shape}, format {ext.format} needs ({K}, 3)")
                    for kind, part, xy, conf in ext.parts(person):
                        blobs.append(Blob2D(view=v, kind=kind, center=xy, area=conf,
                                            part=part, confidence=conf, person=j))
            out.append(blobs)
        return out

    # -- 3D

    def _nearest(self, X: np.ndarray, views: tuple[int, ...], center: np.ndarray,
                 view: np.ndarray, mask: np.ndarray) -> list[int]:
        """Per view of ``views``, the observation (index, among ``mask``) nearest to the
        projection of X [3]: the 2D points a fused blob came from."""
        out = []
        for v in views:
            cand = np.flatnonzero(mask & (view == v))
            if len(cand) == 0:
                continue
            uv = self.rig[v].project(X[None])[0]
            out.append(int(cand[np.argmin(np.linalg.norm(center[cand] - uv, axis=1))]))
        return out

    def fuse(self, blobs2d: list[list[Blob2D]], hull: HullMask | None) -> list[Blob3D]:
        """3D blobs (kind skin / shoe, no part or person yet) of the frame's 2D blobs."""
        flat = [b for bl in blobs2d for b in bl]  # in view order
        arrays = {}
        for kind in FUSE_KINDS:
            sel = [b for b in flat if b.kind == kind]
            arrays[kind] = (np.array([b.center for b in sel]).reshape(-1, 2),
                            np.array([b.view for b in sel], dtype=np.int64),
                            np.array([b.confidence for b in sel]),
                            np.array([b.person for b in sel], dtype=np.int64))

        def run(kind: str, mask: np.ndarray) -> list[Blob3D]:
            c, v, w, _ = arrays[kind]
            obs = Observations2D(kind, c[mask], v[mask], w[mask], np.zeros((int(mask.sum()), 3)))
            return self.fuser.fuse(obs, hull)

        out: list[Blob3D] = []
        c, v, _, pid = arrays["face"]
        faces = run("face", np.ones(len(v), dtype=bool))
        out += faces
        groups: list[set[tuple[int, int]]] = []
        if self.group_fusion:
            allm = np.ones(len(v), dtype=bool)
            for f in faces:
                groups.append({(int(v[i]), int(pid[i]))
                               for i in self._nearest(f.position, f.views, c, v, allm)})
        for kind in ("hand", "foot"):
            c, v, _, pid = arrays[kind]
            if not groups:
                out += run(kind, np.ones(len(v), dtype=bool))
                continue
            key = list(zip(v.tolist(), pid.tolist(), strict=True))
            claimed = set().union(*groups)
            unclaimed = np.array([k not in claimed for k in key], dtype=bool)
            free = np.ones(len(v), dtype=bool)
            for g in groups:
                mask = free & (unclaimed | np.array([k in g for k in key], dtype=bool))
                if mask.sum() < self.fuser.min_views:
                    continue
                got = run(kind, mask)
                for b in got:
                    free[self._nearest(b.position, b.views, c, v, mask)] = False
                out += got
            rest = free & unclaimed
            if rest.sum() >= self.fuser.min_views:
                out += run(kind, rest)
        for b in out:
            b.kind = BLOB_KIND[b.kind]
        return out

    def __call__(self, result: FrameResult) -> BlobDetections:
        frame = result.frame
        kp = frame.keypoints
        if kp is None:
            raise DataError(f"blobs=keypoints: frame {frame.index} has no keypoints; give "
                            f"the take keypoint files (TAKE/keypoints/<camera>/"
                            f"<stem>_keypoints.json) or, in the studio, set "
                            f"dataset.keypoints.format=halpe26")
        t0 = time.perf_counter()
        blobs2d = self.detect(kp, frame.valid_views)
        t1 = time.perf_counter()
        volume = result.volume
        dense = volume.dense() if volume is not None and len(volume) else None
        if dense is None:
            volume = None
        fused = self.fuse(blobs2d, self.fuser.hull(volume, dense))
        t2 = time.perf_counter()
        blobs3d = self.tracker.update(fused, volume, dense)
        t3 = time.perf_counter()
        self.timings = {"detect": (t1 - t0) * 1e3, "fuse": (t2 - t1) * 1e3,
                        "identity": (t3 - t2) * 1e3}
        return BlobDetections(blobs2d=blobs2d, blobs3d=blobs3d)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("blobs", "keypoints", KeypointBlobs,
                 "faces, hands and feet from 2D detector keypoints (OpenPose / RTMPose "
                 "files, or the studio's) + multi-view 3D fusion + ids; no colour")
