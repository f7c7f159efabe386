"""The colour-blob stage base: classify -> detect -> triangulate -> identify.

``ColourBlobStage`` is the base of the colour plugins (``skin_color``,
``example_based``): per frame, the silhouette boxes of all the views are classified into
per-kind colour masks on one canvas (``classify``, the subclass's), each kind's mask is
closed and labelled into 2D blobs (``plugins.blobs.labelling``), each kind's 2D blobs
are triangulated into 3D blobs (``plugins.blobs.triangulation``, the ``fusion``
sub-config), and the 3D blobs get part names and person ids (``plugins.blobs.identity``,
the ``identity`` sub-config). ``kernels: numba`` runs detection and triangulation by the
compiled kernels of ``plugins.blobs.kernels`` (the same bits as this numpy code).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from framework.data import Blob2D, Blob3D, BlobDetections, VoxelVolume
from framework.errors import ConfigError, DataError
from framework.registry import sub_config
from framework.stages import FrameResult
from plugins.blobs import kernels as K
from plugins.blobs.identity import DEFAULT_IDENTITY, KINDS, IdentityConfig, TrackedBlobStage
from plugins.blobs.labelling import column_parts_many, label_sparse
from plugins.blobs.triangulation import (
    DEFAULT_FUSION,
    FusionConfig,
    MultiViewFuser,
    Observations2D,
)


@dataclass(frozen=True)
class KindBlobs:
    """The 2D blobs of one colour kind in a frame, in view order.

    Attributes:
        obs: centres [K,2] px, views [K], areas [K] px, mean colours [K,3] RGB (what
            the triangulator takes).
        bbox: [K,4] int64 boxes (x, y, w, h), pixels.
    """

    obs: Observations2D
    bbox: np.ndarray


def _in_view_order(parts: list[dict[str, KindBlobs]]) -> dict[str, KindBlobs]:
    """The per-kind blobs of disjoint sets of views as one set, in view order (a
    stable sort: the blobs of a view keep their order)."""
    out: dict[str, KindBlobs] = {}
    for kind in dict.fromkeys(k for p in parts for k in p):
        got = [p[kind] for p in parts if kind in p]
        view = np.concatenate([g.obs.view for g in got])
        order = np.argsort(view, kind="stable")
        obs = Observations2D(kind, np.concatenate([g.obs.center for g in got])[order],
                             view[order], np.concatenate([g.obs.area for g in got])[order],
                             np.concatenate([g.obs.color for g in got])[order])
        out[kind] = KindBlobs(obs, np.concatenate([g.bbox for g in got])[order])
    return out


class ColourBlobStage(TrackedBlobStage):
    """Base of the colour-blob plugins: per-view colour classification inside the
    silhouette's bounding box, connected components, multi-view triangulation and
    identity tracking.

    Subclasses implement ``classify(rgb) -> {kind: uint8 mask}`` on an RGB crop.
    Area limits are fractions of the image area (so one config fits any resolution);
    components below 2 pixels are always dropped.

    With ``kernels="numba"`` and a subclass whose classes are a per-colour table
    (``per_pixel_classes``), each view is detected by one compiled kernel
    (``plugins.blobs.kernels.detect_view``: table look-up, closing, labelling and
    statistics in one pass over its silhouette box); the numpy path (the canvas below)
    is the reference it equals, bit for bit.

    Args:
        threads: views detected in parallel by this many threads (1 = serially).
        kernels: "numba" (compiled detection where the classes allow it) or "numpy".
        min_area, max_area: blob area limits, fractions of the image area.
        morph_close: radius (pixels) of the closing applied to each mask (0 = off).
        fusion: the triangulation sub-config, ``FusionConfig`` or a mapping of some of
            its keys (max_ray_dist, max_reproj_px, min_views, hull_margin).
        identity: the identity-tracking sub-config, ``IdentityConfig`` or a mapping of
            some of its keys (max_jump, merge_gate, ..., resolve_dist).
    """

    #: True when ``classify`` decides each pixel by its colour alone, so that a table
    #: over every RGB colour (``kernels.colour_table``) gives the same classes
    per_pixel_classes = False

    def __init__(self, *, threads: int = 1, min_area: float = 3.0e-5, max_area: float = 0.05,
                 morph_close: int = 1, kernels: Literal["numba", "numpy"] = "numba",
                 fusion: FusionConfig | Mapping[str, Any] | None = DEFAULT_FUSION,
                 identity: IdentityConfig | Mapping[str, Any] | None = DEFAULT_IDENTITY
                 ) -> None:
        super().__init__()
        if not 0 <= min_area < max_area:
            raise ConfigError(f"blobs: need 0 <= min_area < max_area, got {min_area}, {max_area}")
        if morph_close < 0:
            raise ConfigError(f"blobs.morph_close must be >= 0 pixels, got {morph_close}")
        if threads < 1:
            raise ConfigError(f"blobs.threads must be >= 1, got {threads}")
        if kernels not in ("numba", "numpy"):
            raise ConfigError(f"blobs.kernels must be numba or numpy, got {kernels!r}")
        self.kernels = kernels
        self.threads = int(threads)
        self._pool: ThreadPoolExecutor | None = None
        self.min_area, self.max_area = float(min_area), float(max_area)
        self.morph_close = int(morph_close)
        self.fuser = MultiViewFuser(sub_config(FusionConfig, fusion, "blobs.fusion"), kernels)
        self.identity_config = sub_config(IdentityConfig, identity, "blobs.identity")
        self._kernel = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                  (2 * morph_close + 1, 2 * morph_close + 1))
                        if morph_close > 0 else None)
        self._offs = K.kernel_offsets(self._kernel)
        self._scratch: dict[int, K.Scratch] = {}

    def prepare(self, rig, info) -> None:
        super().prepare(rig, info)
        self._table()  # the colour table now (~0.5 s once per process), not in frame 1

    def colour_key(self) -> tuple | None:
        """What ``classify`` depends on (the cache key of its colour table); None: no
        table (the numpy path)."""
        return None

    def _table(self) -> tuple[tuple[str, ...], np.ndarray, np.ndarray] | None:
        """The kinds, the class-bit table of every RGB colour and its coarse table
        (``kernels.colour_table``, ``coarse_table``), or None (the numpy path)."""
        key = self.colour_key() if self.kernels == "numba" and self.per_pixel_classes \
            else None
        if key is None:
            return None
        with _TABLE_LOCK:
            if key not in _TABLES:
                kinds, table = K.colour_table(self.classify)
                _TABLES[key] = kinds, table, K.coarse_table(table)
            return _TABLES[key]

    def sort_fused(self, fused: list[Blob3D], volume: VoxelVolume | None) -> list[Blob3D]:
        """The frame's 3D blobs (every kind) before identity tracking; a subclass may
        change their kinds by geometry (``example_based``: skin at the feet is a foot).
        Here: unchanged."""
        return fused

    def classify(self, rgb: np.ndarray) -> dict[str, np.ndarray]:  # pragma: no cover
        """{kind: [h,w] uint8 mask (255 = class)} for an RGB crop [h,w,3] uint8."""
        raise NotImplementedError

    def detect(self, images: np.ndarray, silhouettes: np.ndarray | None,
               valid: np.ndarray | None = None) -> list[list[Blob2D]]:
        """2D blobs per view. images [N,H,W,3] uint8 RGB, silhouettes [N,H,W] bool,
        valid [N] bool (None: every view).

        Per view the blobs are those of the kinds in ``classify``'s order (skin, then
        shoe), each kind in the order of ``label_sparse``."""
        return _blobs2d(self.detect_kinds(images, silhouettes, valid), images.shape[0])

    def detect_kinds(self, images: np.ndarray, silhouettes: np.ndarray | None,
                     valid: np.ndarray | None = None) -> dict[str, KindBlobs]:
        """{kind: its 2D blobs in all the views, in view order}, the arrays ``detect``
        and the triangulator read. Arguments as in ``detect``.

        With ``threads`` > 1 the views are split over a thread pool (the OpenCV calls
        release the GIL); the result is the same as with one thread."""
        n = images.shape[0]
        views = [v for v in range(n) if valid is None or valid[v]]
        table = self._table()
        if table is not None:
            return self._detect_compiled(images, silhouettes, views, *table)
        if self.threads > 1 and len(views) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="blobs")
            return _in_view_order(list(self._pool.map(
                lambda vs: self._detect_views(images, silhouettes, vs),
                [views[i::self.threads] for i in range(self.threads)])))
        return self._detect_views(images, silhouettes, views)

    def _detect_compiled(self, images: np.ndarray, silhouettes: np.ndarray | None,
                         views: list[int], kinds: tuple[str, ...], table: np.ndarray,
                         coarse: np.ndarray) -> dict[str, KindBlobs]:
        """``detect_kinds`` by ``kernels.detect_view``, one call per view (split over
        ``threads`` threads: the kernel releases the GIL)."""
        h, w = images.shape[1:3]
        lo = max(2.0, self.min_area * h * w)
        hi = self.max_area * h * w
        closing = self._kernel is not None
        no_sil = np.zeros((1, 1), dtype=np.uint8)

        def scratch(part: int) -> K.Scratch:
            sc = self._scratch.get(part)
            if sc is None or sc.shape != (h, w) or sc.lists.shape[0] != len(kinds) + 4:
                sc = self._scratch[part] = K.Scratch(h, w, len(kinds), self.morph_close)
            return sc

        if self.threads == 1 or len(views) < 2:  # one call: detection and sorting
            sc = scratch(0)
            sils = (no_sil[None] if silhouettes is None
                    else silhouettes.view(np.uint8))
            any_box, *arrays = K.detect_frame(
                images, sils, silhouettes is not None, np.array(views, dtype=np.int64),
                table, coarse, len(kinds), self._offs, closing, lo, hi, sc.mark, sc.label,
                sc.lists)
            return _sorted_kind_blobs(*arrays, kinds) if any_box else {}

        def run(part: int, vs: list[int]) -> list[tuple[int, np.ndarray]]:
            sc = scratch(part)
            return [(v, K.detect_view(images[v], no_sil if silhouettes is None
                                      else silhouettes[v].view(np.uint8),
                                      silhouettes is not None, table, coarse, len(kinds),
                                      self._offs,
                                      closing, lo, hi, sc.mark, sc.label, sc.lists))
                    for v in vs]

        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="blobs")
        parts = list(self._pool.map(run, range(self.threads),
                                    [views[i::self.threads] for i in range(self.threads)]))
        found = [x for p in parts for x in p]
        if not any(box for _, (_, box) in found):  # no silhouette anywhere: no kinds
            return {}
        rows = np.concatenate([r for _, (r, _) in found])
        view = np.concatenate([np.full(len(r), v, dtype=np.int64) for v, (r, _) in found])
        return _sorted_kind_blobs(*K.sort_rows(rows, view, len(kinds)), kinds)

    def _detect_views(self, images: np.ndarray, silhouettes: np.ndarray | None,
                      views: list[int]) -> dict[str, KindBlobs]:
        """{kind: 2D blobs} of some views (``detect_kinds``).

        The silhouette boxes of all the views are put on one canvas, apart by
        ``2 * morph_close + 1`` empty pixels, so that classification, closing and
        labelling are one call each per frame instead of one per view (OpenCV's per-call
        cost dominates on small masks). A box is cut where the silhouette leaves a wide
        band of empty columns (two people apart; ``column_parts``), so that the canvas
        holds less empty background; the parts lie side by side. Each part is closed as
        an image of its own (``label_sparse`` ``regions``; the margins ``column_parts``
        keeps make that the closing of the whole box): the blobs are those of one view
        after the other, each on its whole silhouette box."""
        h, w = images.shape[1:3]
        lo = max(2.0, self.min_area * h * w)
        hi = self.max_area * h * w
        out: dict[str, KindBlobs] = {}
        gap = 2 * self.morph_close + 1
        boxes = []  # (view, x, y, w, h): the parts of each non-empty silhouette box
        if silhouettes is None:
            boxes = [(v, 0, 0, w, h) for v in views]
        else:
            whole, cols = [], []
            for v in views:
                x, y, bw, bh = cv2.boundingRect(silhouettes[v].view(np.uint8))
                if bw > 0 and bh > 0:
                    whole.append((v, x, y, bw, bh))
                    cols.append(silhouettes[v, y:y + bh, x:x + bw].any(axis=0))
            for (v, x, y, _, bh), parts in zip(whole, column_parts_many(cols, gap), strict=True):
                boxes += [(v, x + a, y, b - a, bh) for a, b in parts]
        if not boxes:
            return out
        # side by side (the parts are about as high as a person; their widths vary)
        lefts = np.cumsum([gap] + [b[3] + gap for b in boxes[:-1]]).tolist()
        # uninitialised: only the parts are read (the masks are cleared beyond the
        # silhouettes, and the closing keeps nothing outside the parts)
        rgb = np.empty((max(b[4] for b in boxes) + 2 * gap, lefts[-1] + boxes[-1][3] + gap, 3),
                       dtype=np.uint8)
        inside = np.zeros(rgb.shape[:2], dtype=np.uint8)
        # per canvas column: canvas -> image (dx, dy, view); the boxes on the canvas
        offset = np.zeros((rgb.shape[1], 3), dtype=np.int64)
        regions = np.array([(t, gap, b[3], b[4]) for b, t in zip(boxes, lefts, strict=True)])
        for (v, x, y, bw, bh), t in zip(boxes, lefts, strict=True):
            rgb[gap:gap + bh, t:t + bw] = images[v, y:y + bh, x:x + bw]
            inside[gap:gap + bh, t:t + bw] = (1 if silhouettes is None
                                              else silhouettes[v, y:y + bh, x:x + bw])
            offset[t - gap:t + bw + gap] = (x - t, y - gap, v)
        for kind, mask in self.classify(rgb).items():
            mask = cv2.bitwise_and(mask, mask, mask=inside)
            cent, area, color, box, view = label_sparse(mask, rgb, self._kernel,
                                                        self.morph_close, lo, hi, offset,
                                                        regions)
            out[kind] = KindBlobs(Observations2D(kind, cent, view, area, color), box)
        return out

    def __call__(self, result: FrameResult) -> BlobDetections:
        frame = result.frame
        if frame.images.ndim != 4 or frame.images.shape[3] != 3:
            raise DataError(f"blobs: images must be [N,H,W,3] RGB, got {frame.images.shape}")
        if frame.num_views != len(self.rig):
            raise DataError(f"blobs: {frame.num_views} images for {len(self.rig)} cameras")
        sil = result.silhouettes if result.silhouettes is not None else frame.silhouettes
        if sil is not None and sil.dtype != bool:
            sil = sil.astype(bool)
        t0 = time.perf_counter()
        found = self.detect_kinds(frame.images, sil, frame.valid_views)
        blobs2d = _blobs2d(found, frame.images.shape[0])
        t1 = time.perf_counter()
        volume = result.volume
        dense = None
        if volume is not None and len(volume):
            dense = (K.dense_grid(volume.indices, volume.shape) if self.kernels == "numba"
                     else volume.dense())
        if dense is None:
            volume = None
        hull = self.fuser.hull(volume, dense)  # shared by both kinds
        fused = [b for blobs, _ in self.fuser.fuse_many(
            [found[kind].obs if kind in found else Observations2D.empty(kind)
             for kind in KINDS], hull) for b in blobs]
        fused = self.sort_fused(fused, volume)
        t2 = time.perf_counter()
        blobs3d = self.tracker.update(fused, volume, dense)
        t3 = time.perf_counter()
        self.timings = {"detect": (t1 - t0) * 1e3, "fuse": (t2 - t1) * 1e3,
                        "identity": (t3 - t2) * 1e3}
        return BlobDetections(blobs2d=blobs2d, blobs3d=blobs3d)


_TABLES: dict[tuple, tuple[tuple[str, ...], np.ndarray, np.ndarray]] = {}
"""Colour tables by ``colour_key`` (16 MB each, built once per process)."""
_TABLE_LOCK = threading.Lock()


def _sorted_kind_blobs(first: np.ndarray, cent: np.ndarray, view: np.ndarray,
                       area: np.ndarray, color: np.ndarray, box: np.ndarray,
                       kinds: tuple[str, ...]) -> dict[str, KindBlobs]:
    """``KindBlobs`` per kind from ``kernels.sort_rows``' arrays (the kinds one after
    the other from ``first``): what ``reference.kind_blobs_plain`` gives."""
    out: dict[str, KindBlobs] = {}
    for k, (a, b) in enumerate(zip(first[:-1].tolist(), first[1:].tolist(), strict=True)):
        out[kinds[k]] = KindBlobs(Observations2D.trusted(kinds[k], cent[a:b], view[a:b],
                                                         area[a:b], color[a:b]), box[a:b])
    return out


def _blobs2d(found: dict[str, KindBlobs], num_views: int) -> list[list[Blob2D]]:
    """``Blob2D`` lists per view of the per-kind blobs: per view the kinds in the order
    of ``found``, each in its own order."""
    out: list[list[Blob2D]] = [[] for _ in range(num_views)]
    for kind, kb in found.items():
        o = kb.obs
        # list(array): the rows as views in one C loop; Blob2D(view, kind, center, area,
        # color, bbox) by position
        for v, c, a, col, bb in zip(o.view.tolist(), list(o.center), o.area.tolist(),
                                    list(o.color), kb.bbox.tolist(), strict=True):
            out[v].append(Blob2D(v, kind, c, a, col, tuple(bb)))
    return out
