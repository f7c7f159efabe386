"""Example-based colour blobs: an HS-histogram colour model learned from examples.

The paper's answer to complex backgrounds: instead of fixed thresholds, each colour class
(skin, shoe) is a 2D hue-saturation histogram fitted in ``prepare`` from example pixels,
and a pixel belongs to class k when the posterior

    p(k | h, s) = H_k(h, s) / (sum_j H_j(h, s) + H_neg(h, s) + other_weight / bins)

exceeds ``threshold`` (H_k normalised to sum 1 and smoothed by a Gaussian of ``smooth``
bins, hue wrapping; the uniform term is "any other colour"). Pixels darker than
``min_value`` (V) have no reliable hue and are never blobs. Back-projection is a table
lookup per pixel, inside the silhouette's bounding box. 2D blobs, triangulation, parts
and identities as in ``plugins.blobs.colour``.

Where the examples come from (all are combined):

- ``examples``: a list of ``{image: PATH, mask: PATH, kind: skin|shoe}``; the pixels of
  ``image`` where ``mask`` is non-zero are examples of ``kind`` (images read with OpenCV,
  paths relative to the working directory). A ``kind: negative`` entry adds pixels that
  must not be skin or shoe (e.g. a crop of a wooden floor).
- ``samples``: ``{skin: [[R,G,B], ...], shoe: [...]}`` colour samples, each expanded to
  shaded copies (brightness x0.45..x1.1), used when no example files are configured or
  to complete them. The defaults are the synthetic studio palette
  (``plugins.dataset.studio_render``).
- ``negative_samples``: [[R,G,B], ...] colours known to be neither (clothing, background),
  expanded the same way.

``model`` replaces all of these with colour classes learned from the take
(``plugins.blobs.learn_colours``): ``auto`` learns them at ``prepare`` from the first
frames where the people stand apart (heads, hands and feet located on the visual hull;
offline only: without ``SequenceInfo.frame`` it warns and keeps the sample colours), a
path reads a model written by ``mvmocap colours TAKE --out FILE``. With a model, skin
that cannot be a face or a hand is sorted out by geometry (``skin_geometry``): a 2D skin
blob larger than ``part_size`` times the person's height in that view (squared), or
longer than that times the height, is a bare arm or torso; when it reaches the top of
the person's silhouette its top band (``face_band`` of the height) is kept as the face,
and the hand-sized pieces of its bottom band are kept as hands (a hanging bare arm ends
in its hand; a bare torso's arms reach below it); the rest is dropped. A shoe blob
that does not end at the bottom of the silhouette under it is not a shoe (black hair for
black shoes). In 3D (``sort_fused``, before identity tracking) a fused skin blob lower
than ``foot_height`` of its person's height is a foot (bare feet, skin-coloured shoes:
it becomes a shoe blob), and blobs on specks of the hull far smaller than a body (a
skin-coloured object of the room that every camera sees) are dropped.
"""

from __future__ import annotations

import dataclasses
import logging
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy import ndimage

from framework.data import Blob3D, VoxelVolume
from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.registry import hookimpl, sub_config
from framework.stages import SequenceInfo
from plugins.blobs.colour import KINDS, ColourBlobStage, KindBlobs
from plugins.blobs.learn_colours import ColourModel, LearnConfig, learn_model
from plugins.blobs.triangulation import Observations2D

log = logging.getLogger(__name__)

FOOT_BAND = 0.06  # a shoe blob ends within this share of the person's height of the
# silhouette's bottom under it
FOOT_RAISE = 0.3  # ... and no higher than this share of the height above the person's
# lowest row (a lifted foot stays below the knee; hands hang at ~40 %)
COLUMN_RADIUS = 0.4  # the person of a 3D blob: the voxels this close horizontally, m
SAME_FOOT = 0.09  # a skin foot this close to a shoe blob is that shoe seen again, m
SPECK_SHARE = 0.02  # a hull component under this share of the largest one is a ghost
HEAD_GAP = 0.15  # ... unless it starts at most this high (m) over a body's top beneath it
# speck (a static skin-coloured object seen by every camera), not a body

SHADES = np.linspace(0.45, 1.1, 14)

DEFAULT_SAMPLES: dict[str, list[list[int]]] = {
    "skin": [[220, 170, 130]],
    "shoe": [[40, 170, 60]],
}
DEFAULT_NEGATIVES: list[list[int]] = [
    [40, 70, 160], [75, 78, 88], [90, 60, 160], [30, 40, 90], [60, 100, 140], [50, 50, 55],
    [165, 163, 158],
]


def _shaded(rgb: Sequence[Sequence[float]]) -> np.ndarray:
    """[K,3] RGB samples -> [K*len(SHADES),3] uint8 under brightness changes."""
    a = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    return np.clip(a[:, None, :] * SHADES[None, :, None], 0, 255).reshape(-1, 3).astype(np.uint8)


def _body_rows(silhouette: np.ndarray, x: int, w: int
               ) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """Silhouette rows [K] (indices into silhouette [H,W]) under columns x..x+w of a blob,
    and the rows of the body around it: the columns widened by a third of that span on
    each side (a hand's columns may hold only the arm). (None, None): no silhouette
    under the blob."""
    rows = np.flatnonzero(silhouette[:, x:x + w].any(axis=1))
    if rows.size == 0:
        return None, None
    pad = int(rows[-1] - rows[0] + 1) // 3
    return rows, np.flatnonzero(silhouette[:, max(0, x - pad):x + w + pad].any(axis=1))


def _read(path: str, flags: int) -> np.ndarray:
    if not Path(path).is_file():
        raise DataError(f"blobs.examples: no such file {path!r}; fix the path in the config")
    img = cv2.imread(path, flags)
    if img is None:
        raise DataError(f"blobs.examples: cannot read image {path!r}")
    return img


class ExampleBasedBlobs(ColourBlobStage):
    """Learned HS-histogram colour classes + multi-view fusion + identity tracking.

    Args:
        examples: list of {image, mask, kind} example files (see module doc).
        samples: {kind: [[R,G,B], ...]} example colours per class.
        negative_samples: [[R,G,B], ...] colours that are neither class.
        hist_bins: [hue bins, saturation bins].
        smooth: Gaussian smoothing of the histograms, in bins.
        threshold: minimum posterior of a class pixel (0..1).
        other_weight: weight of the uniform "other colour" density.
        min_value: minimum V (0..255) of a class pixel (sample / example colours).
        model: None (the colours above), "auto" (learn from the take at ``prepare``) or
            the path of a model file (``mvmocap colours``).
        learn: how ``auto`` learns (``plugins.blobs.learn_colours.LearnConfig``: frames,
            stride, search, threshold, other_weight, resolution).
        skin_geometry: tell faces and hands from other skin, and shoes from hair, by size
            and position (None: where the model says colour cannot, i.e. bare skin or
            classes that overlap other parts; off without a model).
        part_size: largest face or hand blob side, fraction of the person's height in
            the view (its area limit is this squared).
        face_band: height of the face kept from a larger skin blob that reaches the top
            of the person, fraction of the person's height in the view.
        foot_height: with ``skin_geometry``, a fused skin blob lower than this share of
            its person's height above the person's lowest voxel is a foot (bare feet,
            skin-coloured shoes): it becomes a shoe blob (0 = off).
        threads, min_area, max_area, morph_close, fusion, identity: as in
            ``skin_color`` (``plugins.blobs.colour.ColourBlobStage``).
    """

    def __init__(
        self,
        examples: Sequence[Mapping[str, str]] = (),
        samples: Mapping[str, Sequence[Sequence[float]]] | None = None,
        negative_samples: Sequence[Sequence[float]] | None = None,
        hist_bins: tuple[int, int] = (30, 32),
        smooth: float = 1.0,
        threshold: float = 0.5,
        other_weight: float = 1.0,
        min_value: int = 40,
        model: str | None = None,
        learn: LearnConfig | Mapping[str, Any] | None = None,
        skin_geometry: bool | None = None,
        part_size: float = 0.16,
        face_band: float = 0.1,
        foot_height: float = 0.25,
        **common: Any,
    ) -> None:
        # detection, fusion and identity parameters: ColourBlobStage (plugins/blobs/colour.py)
        super().__init__(**common)
        bins = [int(b) for b in hist_bins]
        if len(bins) != 2 or min(bins) < 2 or bins[0] > 180 or bins[1] > 256:
            raise ConfigError(f"blobs.hist_bins must be [2..180, 2..256], got {list(hist_bins)}")
        if not 0 < threshold < 1:
            raise ConfigError(f"blobs.threshold must be in (0, 1), got {threshold}")
        self.examples = [dict(e) for e in examples]
        for e in self.examples:
            if not {"image", "mask", "kind"} <= set(e) or e["kind"] not in (*KINDS, "negative"):
                raise ConfigError(f"blobs.examples entries need image, mask and kind in "
                                  f"{(*KINDS, 'negative')}, got {e}")
        self.samples = {k: list(v) for k, v in (DEFAULT_SAMPLES if samples is None
                                                 else samples).items()}
        unknown = set(self.samples) - set(KINDS)
        if unknown:
            raise ConfigError(f"blobs.samples: unknown kinds {sorted(unknown)}; use {KINDS}")
        self.negatives = DEFAULT_NEGATIVES if negative_samples is None else list(negative_samples)
        self.bins = bins
        self.smooth = float(smooth)
        self.threshold = float(threshold)
        self.other_weight = float(other_weight)
        self.min_value = int(min_value)
        self.model_source = None if model in (None, "", "none") else str(model)
        self.learn = sub_config(LearnConfig, learn, "blobs.learn")
        if not 0 < part_size < 1 or not 0 < face_band < 1:
            raise ConfigError(f"blobs.part_size and blobs.face_band must be in (0, 1), got "
                              f"{part_size}, {face_band}")
        self.part_size, self.face_band = float(part_size), float(face_band)
        if not 0 <= foot_height < 1:
            raise ConfigError(f"blobs.foot_height must be in [0, 1), got {foot_height}")
        self.foot_height = float(foot_height)
        # None: on where the model says colour alone cannot tell the parts apart
        self.skin_geometry = None if skin_geometry is None else bool(skin_geometry)
        self.model: ColourModel | None = None
        if self.model_source not in (None, "auto"):
            self.model = ColourModel.load(self.model_source)  # a bad file fails at build
        self.fit()  # from samples now, so the stage works before ``prepare`` too

    def _pixels(self) -> dict[str, np.ndarray]:
        """{kind or "negative": [M,3] uint8 RGB example pixels}."""
        px: dict[str, list[np.ndarray]] = {k: [] for k in (*KINDS, "negative")}
        for k, rgb in self.samples.items():
            if len(rgb):
                px[k].append(_shaded(rgb))
        if len(self.negatives):
            px["negative"].append(_shaded(self.negatives))
        for e in self.examples:
            img = cv2.cvtColor(_read(e["image"], cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            mask = _read(e["mask"], cv2.IMREAD_GRAYSCALE)
            if mask.shape != img.shape[:2]:
                raise DataError(f"blobs.examples: mask {e['mask']!r} is {mask.shape}, image "
                                f"{e['image']!r} is {img.shape[:2]}")
            px[e["kind"]].append(img[mask > 0])
        return {k: np.concatenate(v) if v else np.zeros((0, 3), np.uint8) for k, v in px.items()}

    def _hist(self, rgb: np.ndarray) -> np.ndarray:
        """[hb,sb] smoothed HS density of RGB pixels [M,3] (sums to 1; zeros if none)."""
        hb, sb = self.bins
        if len(rgb) == 0:
            return np.zeros((hb, sb))
        hsv = cv2.cvtColor(rgb.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)
        h = (hsv[:, 0].astype(np.int64) * hb) // 180
        s = (hsv[:, 1].astype(np.int64) * sb) // 256
        hist = np.bincount(h * sb + s, minlength=hb * sb).reshape(hb, sb).astype(np.float64)
        if self.smooth > 0:
            hist = ndimage.gaussian_filter(hist, self.smooth, mode=("wrap", "nearest"))
        return hist / hist.sum()

    def fit(self) -> None:
        """Fit the class histograms and the per-bin lookup tables from the examples."""
        px = self._pixels()
        if not any(len(px[k]) for k in KINDS):
            raise ConfigError("blobs: example_based has no skin or shoe examples; set "
                              "blobs.samples or blobs.examples")
        hists = {k: self._hist(px[k]) for k in KINDS}
        denom = sum(hists.values()) + self._hist(px["negative"]) + (
            self.other_weight / (self.bins[0] * self.bins[1]))
        # bin -> 255 where the class wins: [hb*sb] uint8 tables
        self.tables = {k: ((hists[k] / denom) > self.threshold).astype(np.uint8).ravel() * 255
                       for k in KINDS if len(px[k])}
        # the same per (H, S) byte pair: [65536] uint8 class bits (bit i: i-th table's
        # class) at index H + 256 S, and per class a 256-entry table bits -> 0/255
        hb, sb = self.bins
        v = np.arange(256)
        hbin = np.minimum(v * hb // 180, hb - 1)
        sbin = v * sb // 256
        flat = (hbin[None, :] * sb + sbin[:, None]).ravel()  # [S,H] order: index H + 256 S
        self._code = np.zeros(65536, dtype=np.uint8)
        self._bit_luts = {}
        for i, (k, t) in enumerate(self.tables.items()):
            self._code |= np.where(t[flat] > 0, 1 << i, 0).astype(np.uint8)
            self._bit_luts[k] = np.where(v & (1 << i), 255, 0).astype(np.uint8)

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        self.fit()
        if self.model_source == "auto":
            if info.frame is None:
                warnings.warn("blobs.model=auto: the source gives no look-ahead (live); "
                              "using the sample colours", stacklevel=2)
                self.model = None
            else:
                self.model = learn_model(rig, info, self.learn)[0]

    def classify(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """{kind: [h,w] uint8 mask} by back-projection of the class tables."""
        if self.model is not None:
            return self.model.classify(rgb)
        hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
        h, w = hsv.shape[:2]
        # each pixel's H and S bytes read as one little-endian uint16 H + 256 S: the
        # index of its (H bin, S bin) class bits, with no per-channel arithmetic
        hs = np.ndarray((h, w), dtype="<u2", buffer=hsv, strides=(hsv.strides[0], 3))
        code = np.take(self._code, hs)
        bright = cv2.compare(cv2.extractChannel(hsv, 2), self.min_value, cv2.CMP_GE)
        code = cv2.bitwise_and(code, bright)  # dark pixels have no reliable hue
        return {k: cv2.LUT(code, lut) for k, lut in self._bit_luts.items()}


    def _geometry(self) -> bool:
        """Whether faces, hands and feet are told apart by position (``skin_geometry``)."""
        if self.skin_geometry is not None:
            return self.skin_geometry
        # where the model says colour cannot decide alone
        return self.model is not None and bool(self.model.meta.get("position_rules", True))

    def sort_fused(self, fused: list[Blob3D], volume: VoxelVolume | None) -> list[Blob3D]:
        """With ``skin_geometry``: blobs on ghost specks of the hull are dropped
        (``_on_bodies``), and skin blobs at the feet are feet: a fused skin blob
        lower than ``foot_height`` of its person's height (the voxels within
        ``COLUMN_RADIUS`` horizontally: their lowest and highest points) becomes a shoe
        blob, unless a shoe blob is already within ``SAME_FOOT`` of it (a skin-coloured
        shoe found by both classes). Bare feet have the skin colour, and a hand that low
        is rare (a person standing, walking, stepping: the hands hang at ~40 % of the
        stature, a lifted foot stays below the knee, ~28 %)."""
        if not self._geometry() or volume is None or len(volume) == 0 or not fused:
            return fused
        c = volume.centers
        fused = self._on_bodies(fused, volume)
        if self.foot_height <= 0:
            return fused
        shoes = np.array([b.position for b in fused if b.kind == "shoe"]).reshape(-1, 3)
        out = []
        for b in fused:  # a handful of blobs per frame
            if b.kind == "skin":
                near = np.linalg.norm(c[:, :2] - b.position[:2], axis=1) <= COLUMN_RADIUS
                if near.any():
                    lo, hi = float(c[near, 2].min()), float(c[near, 2].max())
                    if b.position[2] - lo < self.foot_height * (hi - lo):
                        if len(shoes) and np.min(np.linalg.norm(
                                shoes - b.position, axis=1)) < SAME_FOOT:
                            continue  # the shoe blob there already is this foot
                        b = dataclasses.replace(b, kind="shoe")
            out.append(b)
        return out

    @staticmethod
    def _on_bodies(fused: list[Blob3D], volume: VoxelVolume) -> list[Blob3D]:
        """The blobs whose nearest voxel lies in a body-sized hull component (at
        least ``SPECK_SHARE`` of the largest), or in a smaller one that starts at most
        ``HEAD_GAP`` above the top of a body-sized one beneath it (the voxels within
        ``HEAD_GAP`` horizontally of its centre): a skin-coloured object of the room
        that every camera sees is carved into a speck of its own, and a blob there is
        no face, hand or foot; a head whose neck two views lost is such a piece too, but
        it sits on its body."""
        from plugins.reconstruction.components import volume_components

        comp = volume_components(volume)
        if comp.count < 2:
            return fused
        sizes = np.bincount(comp.labels, minlength=comp.count + 1)
        big = sizes >= SPECK_SHARE * sizes[1:].max()
        big[0] = False
        pos = np.array([b.position for b in fused])  # [B,3]
        c = volume.centers
        near = np.argmin(((c[None] - pos[:, None]) ** 2).sum(-1), axis=1)  # [B]
        label = comp.labels[near]
        body = big[label]
        on_body = big[comp.labels]
        for i in np.flatnonzero(~body):  # the few blobs on small pieces
            piece = c[comp.labels == label[i]]
            centre, low = piece[:, :2].mean(axis=0), float(piece[:, 2].min())
            under = on_body & (np.linalg.norm(c[:, :2] - centre, axis=1) <= HEAD_GAP)
            if under.any() and 0.0 <= low - float(c[under, 2].max()) <= HEAD_GAP:
                body[i] = True
        return [b for b, ok in zip(fused, body.tolist(), strict=True) if ok]

    def detect_kinds(self, images: np.ndarray, silhouettes: np.ndarray | None,
                     valid: np.ndarray | None = None) -> dict[str, KindBlobs]:
        found = super().detect_kinds(images, silhouettes, valid)
        if self._geometry() and silhouettes is not None:
            if "skin" in found:
                skin = self._face_or_hand(found["skin"], images, silhouettes)
                # skin at the bottom of a silhouette is a foot: kept and sorted out in 3D
                # (``sort_fused``), or dropped here when that is off
                found["skin"] = skin if self.foot_height > 0 else self._at_bottom(
                    skin, silhouettes, False)
            if "shoe" in found:
                found["shoe"] = self._at_bottom(found["shoe"], silhouettes, True)
        return found

    def _at_bottom(self, kb: KindBlobs, silhouettes: np.ndarray, keep_bottom: bool
                   ) -> KindBlobs:
        """Shoe blobs (``keep_bottom``) that end within ``FOOT_BAND`` of the person's
        height of the silhouette's lowest row under the blob (its own columns: a raised
        foot too; hair does not) and within ``FOOT_RAISE`` of its silhouette part's
        height of that part's lowest row (not a hand hanging clear of the body), or skin
        blobs that do not end that close to the person's lowest row (the silhouette
        beside the blob too: those are feet, and a hand hanging beside the body is
        kept)."""
        o = kb.obs
        if len(o.area) == 0:
            return kb
        keep = np.ones(len(o.area), dtype=bool)
        comps: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # per view: silhouette parts
        for i in range(len(o.area)):  # per blob
            v = int(o.view[i])
            x, y, w, h = (int(c) for c in kb.bbox[i])
            rows, body = _body_rows(silhouettes[v], x, w)
            if rows is None:
                continue
            tall = int(body[-1] - body[0] + 1)
            if keep_bottom:  # a shoe: the lowest silhouette row under it (a raised foot
                # too), and no higher than a raised foot above the person's lowest row (a
                # hand of the shoes' colour hanging clear of the body ends its columns)
                if v not in comps:
                    comps[v] = cv2.connectedComponentsWithStats(
                        silhouettes[v].view(np.uint8), connectivity=8)[1:3]
                lab, stats = comps[v]
                c = int(np.bincount(lab[y:y + h, x:x + w].ravel()).argmax()) if (
                    lab[y:y + h, x:x + w].any()) else 0
                top, hgt = (int(stats[c, cv2.CC_STAT_TOP]), int(stats[c, cv2.CC_STAT_HEIGHT])
                            ) if c > 0 else (int(body[0]), tall)
                keep[i] = (rows[-1] - (y + h - 1) <= FOOT_BAND * tall
                           and top + hgt - 1 - (y + h - 1) <= FOOT_RAISE * hgt)
            else:  # skin is a foot at the bottom of the person (a hand has no body below)
                keep[i] = body[-1] - (y + h - 1) > FOOT_BAND * tall
        if keep.all():
            return kb
        return KindBlobs(Observations2D(o.kind, o.center[keep], o.view[keep], o.area[keep],
                                        o.color[keep]), kb.bbox[keep])

    def _face_or_hand(self, kb: KindBlobs, images: np.ndarray,
                      silhouettes: np.ndarray) -> KindBlobs:
        """The skin blobs that can be a face or a hand, by size and position on the body:
        a blob larger than (part_size * person height)^2 pixels, or longer than
        part_size * person height, is other skin (bare arms, a bare torso). If it
        reaches the top of the person's silhouette its top band is the face, and the
        hand-sized pieces of its bottom band (``face_band`` high, at most
        ``part_size`` of the height wide, reaching its lower half) are hands unless it
        ends at the person's lowest row (``FOOT_BAND``: skin-coloured trousers): a hanging
        bare arm ends in its hand, and a bare torso's arms reach below it. Person
        height: the silhouette's rows over the blob's columns, pixels."""
        o = kb.obs
        if len(o.area) == 0:
            return kb
        min_px = max(2.0, self.min_area * images.shape[1] * images.shape[2])
        rows_out: list[tuple] = []  # (view, cx, cy, area, r, g, b, x, y, w, h)
        changed = False
        for i in range(len(o.area)):  # per blob (a handful per view), not per pixel
            v = int(o.view[i])
            x, y, w, h = (int(c) for c in kb.bbox[i])
            _, rows = _body_rows(silhouettes[v], x, w)
            side = self.part_size * (rows[-1] - rows[0] + 1) if rows is not None else 0.0
            if rows is None or (o.area[i] <= side ** 2 and max(w, h) <= side):
                rows_out.append((v, *o.center[i], o.area[i], *o.color[i], x, y, w, h))
                continue
            changed = True
            top, tall = int(rows[0]), int(rows[-1] - rows[0] + 1)
            limit = (self.part_size * tall) ** 2
            band = max(2, int(round(self.face_band * tall)))
            if y - top <= 0.5 * self.face_band * tall:  # reaches the top: the face
                for piece in self._pieces(images, silhouettes, v, x, y, w, min(band, h),
                                          limit, min_px, topmost=True):
                    rows_out.append((v, *piece))
            if h > 2 * band and rows[-1] - (y + h - 1) > FOOT_BAND * tall:
                # the bottom band, when above the feet: hands at the ends of bare arms
                # (a blob down to the feet is skin-coloured trousers, not arms)
                for piece in self._pieces(images, silhouettes, v, x, y + h - band, w, band,
                                          limit, min_px, topmost=False,
                                          max_width=self.part_size * tall):
                    # the ends of the arms reach the lower half of the band (not the
                    # bottom edge of a bare torso just above a hanging hand)
                    if piece[7] + piece[9] - 1 >= y + h - 1 - band // 2:
                        rows_out.append((v, *piece))
        if not changed:
            return kb
        r = np.array(rows_out, dtype=np.float64).reshape(-1, 11)
        return KindBlobs(Observations2D(o.kind, r[:, 1:3].copy(), r[:, 0].astype(np.int64),
                                        r[:, 3].copy(), r[:, 4:7].copy()),
                         r[:, 7:11].astype(np.int64))

    def _pieces(self, images: np.ndarray, silhouettes: np.ndarray, v: int, x: int, y: int,
                w: int, h: int, limit: float, min_px: float, topmost: bool,
                max_width: float | None = None) -> list[tuple]:
        """Skin pieces of the box (x, y, w, h) of view ``v``: (cx, cy, area, r, g, b, x,
        y, w, h) per 8-connected skin component inside the silhouette, of min_px..limit
        pixels (and at most ``max_width`` wide); ``topmost``: only the component of the
        topmost skin pixel (the face under the hair)."""
        crop = images[v, y:y + h, x:x + w]
        m = (self.classify(crop)["skin"] > 0) & silhouettes[v, y:y + h, x:x + w]
        n, lab = cv2.connectedComponents(m.view(np.uint8), connectivity=8)
        if n < 2:
            return []
        ids = [int(lab[m].reshape(-1)[0])] if topmost else range(1, n)
        out = []
        for c in ids:  # a few components
            sel = lab == c
            cnt = int(sel.sum())
            if cnt > limit or cnt < min_px:
                continue
            ys, xs = np.nonzero(sel)
            bw = int(xs.max() - xs.min() + 1)
            if max_width is not None and bw > max_width:
                continue
            col = crop[sel].mean(axis=0)
            out.append((xs.mean() + x, ys.mean() + y, float(cnt), *col, x + int(xs.min()),
                        y + int(ys.min()), bw, int(ys.max() - ys.min() + 1)))
        return out


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("blobs", "example_based", ExampleBasedBlobs,
                 "colour model learned from examples (HS histograms) + 3D fusion + ids")
