"""Colour classes learned from the take: where skin and shoes are, found by geometry.

Helper module of the ``example_based`` blob plugin (``blobs.model=auto``) and of
``mvmocap colours``. No colour is assumed: the pixels of each class are picked out by
where the body parts are, and a colour model is fitted to them.

1. **Frames.** Frames ``0, stride, 2 stride, ...`` of the take (``SequenceInfo.frame``)
   are carved into a visual hull (``plugins.reconstruction.visual_hull``) from their
   silhouettes; a frame is used when its ``num_persons`` largest 26-connected voxel
   components are all body-sized (each >= 20 % of the largest): the people stand apart.
2. **Parts by geometry**, per component (person) of stature ``h`` (its top above the
   floor): the *head* is the top ``HEAD_FRAC * h`` of its voxels, the *feet* the bottom
   ``FEET_FRAC * h``, the *hands* the voxels between ``HAND_BAND`` of the stature that lie
   more than ``HAND_REACH * h`` horizontally from the torso axis (hands hang or swing
   beside the thighs, further out than the legs).
3. **Pixels.** Every component's surface is splatted into every view with a depth test
   (the nearest voxel owns a pixel), inside the silhouette: each pixel is head, hand,
   foot or "rest of the body" of one person; a ring just outside the silhouettes is the
   background.
4. **Colour densities** in CIE Lab (OpenCV 8-bit; ``BINS`` = 16 L x 64 a x 64 b bins,
   Gaussian-smoothed by ``SMOOTH`` bins): the head holds face and hair, the hand region
   hands, sleeves and the trousers beside them. **Skin** (``skin_cluster``) is what head
   and hands share, ``sqrt(head * hand)`` of the unit densities (lightness compared
   loosely: face and hands are shaded differently), cut into modes by hill climbing
   (``density_modes``); hair is in the head only, but hair of a clothing colour (grey
   hair and grey sleeves, black hair and black trousers) is shared too. Hands are where
   the hand region is, so skin is *enriched* there: its share of the hand region over
   its share of the rest of the body is >> 1 (clothing ~0.3-1, bare arms or a bare
   torso still ~1-3). The mode of the largest ``shared mass * e / (1 + e)`` (e that
   enrichment) is the person's skin; its bins are those where head and hands share at
   least ``BIN_LEVEL`` of the mode's peak with hand/head and hand/rest ratios within
   ``BIN_FACTOR`` of the mode's (no hair, no clothing). The skin density is the shared
   density there, its weight the head and hand pixels in those bins. The shoe density
   is the feet region's.
5. **Classes.** A Lab bin is class k of person p when its posterior
   ``n_k H_k / (n_k H_k + w_body n_body H_body + w n_bg H_bg + other_weight n_k / bins)``
   exceeds 0.5, the negatives pooled over people (the rest of the bodies, at weight
   w_body = 1 for skin and ``SHOE_BODY_WEIGHT`` for shoes, and the background ring at
   weight w = ``BG_WEIGHT``).
   Skin and shoes are not each other's negatives: where their colours meet (white shoes
   and light skin, black shoes and black hair) the blob stage tells them apart by
   position. A class is the union over people, so two people of
   different skin (or shoes) are both found. When the rest of a person's body holds
   more than ``BARE_SHARE`` of the skin pixels head and hands hold (bare arms, a bare
   torso, a skin-coloured shirt) the body is no negative of skin in the skin bins
   (except where it holds ``BODY_EXCESS`` times the skin expected there: clothing)
   and the model says ``bare_skin``: the blob stage then tells faces and hands from
   other skin by size and position (``plugins.blobs.example_based``). It does the same,
   and also tells shoes from skin or hair by position, when a class holds more than
   ``AMBIGUOUS`` of another part's pixels, or shoes a fifth of that of the bodies'
   (``meta["position_rules"]``); otherwise colour decides alone.

The model is two tables (skin, shoe) of one bit per Lab bin, saved with its provenance as
``.npz`` (``ColourModel.save`` / ``load``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from framework.atomic import atomic_path
from framework.data import MultiViewFrame
from framework.errors import DataError
from framework.geometry import CameraRig
from framework.stages import FrameResult, SequenceInfo

log = logging.getLogger(__name__)

KINDS = ("skin", "shoe")
BINS = (16, 64, 64)  # L, a, b bins of 8-bit Lab (shifts 4, 2, 2)
SHIFTS = (4, 2, 2)
SMOOTH = (0.5, 0.5, 0.5)  # Gaussian smoothing of the counts, bins (L, a, b)
FORMAT = "mvmocap-colour-model-1"

HEAD_FRAC = 0.09  # head: top 9 % of the stature (face and hair, ~0.16 m)
FEET_FRAC = 0.045  # feet: bottom 4.5 % (shoes, ~0.08 m)
HAND_BAND = (0.34, 0.54)  # hands hang between 34 % and 54 % of the stature
HAND_REACH = 0.085  # ... further than 8.5 % of the stature from the torso axis (thighs
# reach ~8 %, hands hanging at the sides ~10-12 %)
# margins around the parts that belong to neither a part nor the rest of the body (they
# hold both: neck, ankles, wrists), fractions of the stature
HEAD_MARGIN, FEET_MARGIN, HAND_MARGIN = 0.05, 0.03, 0.02
TORSO_BAND = (0.55, 0.75)  # the torso axis: mean x, y of the voxels in this band
MIN_SHARE = 0.2  # a person's component has >= 20 % of the largest one's voxels
BARE_SHARE = 0.7  # bare skin: the rest of the body holds this share of the skin pixels
# of head and hands (hands spilling out of the hand region: ~0.1)
CLUSTER_LEVEL = 0.05  # the modes: the bins where head and hands share this share of the
# shared density's peak
L_TOLERANCE = 1.0  # face and hands are shaded differently: lightness bins compared with
# this much extra smoothing (Gaussian sigma, L bins)
BIN_LEVEL = 0.15  # a skin bin: head and hands share this share of the best mode's peak
BIN_FACTOR = 8.0  # ... and its hand/head and hand/rest ratios are at least the best
# mode's over this factor
BODY_EXCESS = 4.0  # bare skin: a skin bin where the body holds this many times the
# expected skin is clothing
SHOE_BODY_WEIGHT = 0.25  # weight of the body's pixels as negatives of shoes: shoes are
# a small region (~8 % of a body) and often near a clothing colour in shade (black
# shoes, navy trousers); a shoe blob must end at the silhouette's bottom anyway
RHO_CAP = 1.0  # ... the hand/head ratio test capped here (hair: ~0; hands mostly skin
# against a head mostly hair must not exclude the face)
MIN_PART_SHARE = 0.01  # a skin mode holds at least this share of head and of hand pixels
AMBIGUOUS = 0.05  # a class holding this share of another part's pixels needs position rules
RING_PX = 3  # background ring outside the silhouettes, pixels
BG_WEIGHT = 0.1  # weight of the ring's pixels as negatives: only silhouette pixels are
# classified, and the ring stands for what a loose silhouette lets in
OTHER, HEAD, HAND, FEET, BACKGROUND, IGNORE = 0, 1, 2, 3, 4, 5


def lab_index(rgb: np.ndarray) -> np.ndarray:
    """[...] uint16 Lab bin of RGB pixels [...,3] uint8 (``BINS`` order, C-flattened)."""
    shape = rgb.shape[:-1]
    lab = cv2.cvtColor(np.ascontiguousarray(rgb).reshape(-1, 1, 3), cv2.COLOR_RGB2Lab)
    lab = lab.reshape(-1, 3).astype(np.uint16)
    idx = ((lab[:, 0] >> SHIFTS[0]) << 12) | ((lab[:, 1] >> SHIFTS[1]) << 6) | (
        lab[:, 2] >> SHIFTS[2])
    return idx.reshape(shape)


@dataclass
class ColourModel:
    """Learned colour classes: one bit per Lab bin and class.

    Attributes:
        tables: {kind: [prod(BINS)] bool} bins of each class.
        bare_skin: skin colour also covers body parts other than face and hands.
        meta: provenance (frames used, pixel counts, mean class colours per person).
    """

    tables: dict[str, np.ndarray]
    bare_skin: bool = False
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = int(np.prod(BINS))
        code = np.zeros(n, dtype=np.uint8)
        self.bit_luts: dict[str, np.ndarray] = {}
        v = np.arange(256)
        for i, k in enumerate(KINDS):
            t = np.asarray(self.tables.get(k, np.zeros(n, bool)), dtype=bool).ravel()
            if t.size != n:
                raise DataError(f"colour model: table {k!r} has {t.size} bins, expected {n}")
            self.tables[k] = t
            code |= np.where(t, 1 << i, 0).astype(np.uint8)
            self.bit_luts[k] = np.where(v & (1 << i), 255, 0).astype(np.uint8)
        self._code = code

    def classify(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """{kind: [h,w] uint8 mask (255 = class)} of an RGB image [h,w,3] uint8."""
        code = np.take(self._code, lab_index(rgb))
        return {k: cv2.LUT(code, lut) for k, lut in self.bit_luts.items()}

    def save(self, path: str | Path) -> Path:
        """Write the model as ``.npz`` (atomically); returns the path written."""
        path = Path(path)
        meta = dict(self.meta, format=FORMAT, bins=list(BINS), bare_skin=bool(self.bare_skin))
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, meta=np.array(json.dumps(meta)),
                                    **{f"table_{k}": np.packbits(self.tables[k])
                                       for k in KINDS})
        return path

    @classmethod
    def load(cls, path: str | Path) -> ColourModel:
        """Read a model written by ``save``; DataError naming what is wrong."""
        path = Path(path)
        if not path.is_file():
            raise DataError(f"blobs.model: no such file {str(path)!r}; write one with "
                            "`mvmocap colours TAKE --out FILE` or use blobs.model=auto")
        try:
            with np.load(path) as z:
                meta = json.loads(str(z["meta"]))
                n = int(np.prod(BINS))
                tables = {k: np.unpackbits(z[f"table_{k}"])[:n].astype(bool) for k in KINDS}
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(f"blobs.model: {path} is not a colour model file ({exc})") from None
        if meta.get("format") != FORMAT or list(meta.get("bins", [])) != list(BINS):
            raise DataError(f"blobs.model: {path} has format {meta.get('format')!r}, bins "
                            f"{meta.get('bins')}; expected {FORMAT!r}, {list(BINS)}")
        return cls(tables, bool(meta.get("bare_skin", False)), meta)


# --------------------------------------------------------------------------- silhouettes


def take_silhouettes(info: SequenceInfo, frames: Sequence[MultiViewFrame]
                     ) -> Callable[[MultiViewFrame], np.ndarray]:
    """A function frame -> [N,H,W] bool silhouettes for learning: the frame's own
    silhouettes when it has them, else a difference to ``info.background`` plates, else
    to a per-pixel median of ``frames`` (spread over the take)."""
    plates = info.background
    if plates is None and not all(f.silhouettes is not None for f in frames):
        plates = np.median(np.stack([f.images for f in frames]), axis=0).astype(np.uint8)
        log.info("colour learning: no silhouettes or plates; median of %d frames as plates",
                 len(frames))

    def sil(frame: MultiViewFrame) -> np.ndarray:
        if frame.silhouettes is not None:
            return np.asarray(frame.silhouettes, dtype=bool)
        diff = np.abs(frame.images.astype(np.int16) - plates.astype(np.int16)).max(axis=3)
        masks = diff > 30
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        return np.stack([cv2.morphologyEx(m.view(np.uint8), cv2.MORPH_OPEN, k).astype(bool)
                         for m in masks])

    return sil


# --------------------------------------------------------------------------- geometry


def part_regions(centers: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """[M] int region (OTHER, HEAD, HAND, FEET, IGNORE) of one person's voxel centres
    [M,3] m, floor at z = ``floor``."""
    z = centers[:, 2]
    top = float(z.max())
    h = max(top - floor, 1e-6)
    reg = np.full(len(centers), OTHER, dtype=np.int8)
    torso = (z >= floor + TORSO_BAND[0] * h) & (z <= floor + TORSO_BAND[1] * h)
    axis = centers[torso, :2].mean(axis=0) if torso.any() else centers[:, :2].mean(axis=0)
    band = (z >= floor + HAND_BAND[0] * h) & (z <= floor + HAND_BAND[1] * h)
    reach = np.linalg.norm(centers[:, :2] - axis, axis=1)
    low = max(float(z.min()), floor)
    wide = (z >= floor + (HAND_BAND[0] - HAND_MARGIN) * h) & (
        z <= floor + (HAND_BAND[1] + HAND_MARGIN) * h)
    reg[wide & (reach > (HAND_REACH - HAND_MARGIN) * h)] = IGNORE
    reg[band & (reach > HAND_REACH * h)] = HAND
    reg[z >= top - (HEAD_FRAC + HEAD_MARGIN) * h] = IGNORE
    reg[z >= top - HEAD_FRAC * h] = HEAD
    reg[(z <= low + (FEET_FRAC + FEET_MARGIN) * h) & (reg == OTHER)] = IGNORE
    reg[z <= low + FEET_FRAC * h] = FEET
    return reg


def splat_regions(rig: CameraRig, centers: np.ndarray, label: np.ndarray, voxel: float,
                  silhouettes: np.ndarray) -> np.ndarray:
    """[N,H,W] int16 label image per view: ``label`` [M] (>= 0) of the nearest voxel whose
    footprint (a square of the voxel's projected size) covers the pixel, inside the
    silhouettes; -1 elsewhere. Depth-tested, so a hand behind a torso is not the torso."""
    n, hgt, wid = silhouettes.shape
    out = np.full((n, hgt, wid), -1, dtype=np.int16)
    for v, cam in enumerate(rig):
        uv = cam.project(centers)
        depth = (centers @ cam.R.T + cam.t)[:, 2]
        ok = np.isfinite(uv).all(axis=1) & (depth > 0)
        if not ok.any():
            continue
        f = float(cam.K[0, 0])
        r = int(np.clip(np.ceil(0.5 * f * voxel / np.median(depth[ok])), 1, 8))
        d = np.arange(-r, r + 1)
        dx, dy = np.meshgrid(d, d)
        u = (np.floor(uv[ok, 0] + 0.5).astype(np.int64)[:, None] + dx.ravel()).ravel()
        w = (np.floor(uv[ok, 1] + 0.5).astype(np.int64)[:, None] + dy.ravel()).ravel()
        z = np.repeat(depth[ok], dx.size)
        lab = np.repeat(label[ok], dx.size)
        inside = (u >= 0) & (u < wid) & (w >= 0) & (w < hgt)
        flat, z, lab = w[inside] * wid + u[inside], z[inside], lab[inside]
        zbuf = np.full(hgt * wid, np.inf)
        np.minimum.at(zbuf, flat, z)
        near = z <= zbuf[flat]
        img = np.full(hgt * wid, -1, dtype=np.int16)
        img[flat[near]] = lab[near]
        img[~silhouettes[v].ravel()] = -1
        out[v] = img.reshape(hgt, wid)
    return out


def person_components(volume, num_persons: int) -> list[np.ndarray] | None:
    """Index arrays into ``volume.indices`` of the ``num_persons`` largest components when
    all are body-sized (the people stand apart), else None."""
    from plugins.reconstruction.components import volume_components

    if len(volume) == 0:
        return None
    comp = volume_components(volume)
    sizes = np.bincount(comp.labels, minlength=comp.count + 1)[1:]
    order = np.argsort(sizes)[::-1][:num_persons]
    if len(order) < num_persons or sizes[order[-1]] < MIN_SHARE * sizes[order[0]]:
        return None
    return [np.flatnonzero(comp.labels == o + 1) for o in order]


# --------------------------------------------------------------------------- learning


@dataclass
class LearnConfig:
    """How many frames to learn from and how the classes are decided.

    Attributes:
        frames: frames (people apart) to learn from.
        stride: look at frames 0, stride, 2 stride, ...
        search: look no further than this many frames into the take.
        threshold: minimum posterior of a class bin (0..1).
        other_weight: weight of the uniform "any other colour" density, in units of the
            class's own pixels.
        resolution: voxels per axis of the learning hull.
    """

    frames: int = 3
    stride: int = 2
    search: int = 60
    threshold: float = 0.5
    other_weight: float = 8.0
    resolution: int = 64


def _unit(h: np.ndarray) -> np.ndarray:
    s = h.sum()
    return h / s if s > 0 else h


def density_modes(density: np.ndarray, level: float) -> tuple[np.ndarray, int]:
    """Basins of a density [*BINS] by hill climbing: every bin above ``level`` times the
    peak follows its densest 3x3x3 neighbour up to a local maximum; bins of one maximum
    are one mode. Returns ([nb] int labels, 0 = below the level; number of modes)."""
    d = density.reshape(BINS)
    nb = d.size
    pad = np.pad(d, 1, mode="constant", constant_values=-1.0)
    ids = np.pad(np.arange(nb).reshape(BINS), 1, mode="constant", constant_values=-1)
    best, nxt = d.copy(), np.arange(nb).reshape(BINS)
    for dl in range(3):
        for da in range(3):
            for db in range(3):  # 27 shifts of the whole grid
                sl = (slice(dl, dl + BINS[0]), slice(da, da + BINS[1]), slice(db, db + BINS[2]))
                up = pad[sl] > best
                best = np.where(up, pad[sl], best)
                nxt = np.where(up, ids[sl], nxt)
    nxt = nxt.ravel()
    for _ in range(64):  # pointer jumping: each step doubles the path followed
        jump = nxt[nxt]
        if np.array_equal(jump, nxt):
            break
        nxt = jump
    on = d.ravel() > level * d.max()
    peaks, lab = np.unique(nxt[on], return_inverse=True)
    out = np.zeros(nb, dtype=np.int64)
    out[on] = lab + 1
    return out, len(peaks)


def skin_cluster(head: np.ndarray, hand: np.ndarray, other: np.ndarray) -> dict:
    """The skin colours of one person: {"bins": [nb] bool, "head", "hand", "other",
    "enrichment", "score"} from the smoothed Lab counts [nb] of its head, hand and
    rest-of-body regions.

    Head and hands share skin, but also hair and clothing of the hair's colour (grey
    hair and a grey shirt's sleeves; black hair and black trousers beside the hands).
    The shared density ``sqrt(head * hand)`` (unit densities, lightness compared
    loosely) is cut into clusters connected in Lab; of each, its share of the head, of
    the hand region and of the rest of the body. Hands are where the hand region is, so
    skin is *enriched* there (hand share / rest share: clothing ~0.3-1, skin >> 1, bare
    arms or torso ~1.5-3), and hair is in the head only. The cluster of the largest
    ``shared mass * e / (1 + e)`` (e the enrichment) is skin; no cluster (no hand pixels
    found): the head's densest cluster."""
    uh, uk, uo = _unit(head), _unit(hand), _unit(other)
    nb = uh.size
    none = {"bins": np.zeros(nb, dtype=bool), "head": 0.0, "hand": 0.0, "other": 0.0,
            "enrichment": 0.0, "score": 0.0}
    if not uh.any():
        return none
    if not uk.any():  # no hands found (arms against the body, a coarse hull): the head
        return dict(none, bins=uh > 0, head=1.0)
    if uk.any():
        blur = (L_TOLERANCE, 0, 0)
        shared = np.sqrt(ndimage.gaussian_filter(uh.reshape(BINS), blur, mode="nearest")
                         * ndimage.gaussian_filter(uk.reshape(BINS), blur, mode="nearest"))
    else:
        shared = uh.reshape(BINS)
    lab, n = density_modes(shared, CLUSTER_LEVEL)
    idx = np.arange(1, n + 1)
    fh = ndimage.sum_labels(uh, lab, idx)
    fk = ndimage.sum_labels(uk, lab, idx) if uk.any() else fh
    fo = ndimage.sum_labels(uo, lab, idx) if uo.any() else np.zeros(n)
    mass = ndimage.sum_labels(shared.ravel(), lab, idx)
    e = fk / np.maximum(fo, 1e-3)
    score = mass * e / (1.0 + e)
    score[(fh < MIN_PART_SHARE) | (fk < MIN_PART_SHARE)] = -1.0
    if n == 0 or score.max() < 0:
        return none
    j = int(np.argmax(score))
    # the bins like the best mode: hands hold them about as much as in the mode (not
    # hair: in the head only) and they are as enriched in the hand region (not
    # clothing), within a factor ``BIN_FACTOR``
    # skin shaded differently (a lit and a shadowed face, hands) is several modes, all
    # enriched alike: those with half the best one's score and enrichment join it
    rho = min(fk[j] / max(fh[j], 1e-12), RHO_CAP)
    shared = shared.ravel()
    peak = shared[lab == j + 1].max()
    sel = ((shared > BIN_LEVEL * peak) & (uk >= rho / BIN_FACTOR * uh)
           & (uk * BIN_FACTOR >= e[j] * uo))
    return {"bins": sel, "head": float(uh[sel].sum()), "hand": float(uk[sel].sum()),
            "other": float(uo[sel].sum()), "enrichment": float(e[j]),
            "score": float(score[j]), "mode_head": float(fh[j])}



def learn_frames(rig: CameraRig, info: SequenceInfo, cfg: LearnConfig
                 ) -> tuple[list[MultiViewFrame], list[np.ndarray], list[list[np.ndarray]], object]:
    """Pick the learning frames: (frames, their [N,H,W] silhouettes, per frame the voxel
    centres [M_p,3] of each person, the hull plugin). DataError when the take has none."""
    from plugins.reconstruction.visual_hull import VisualHull

    if info.frame is None or info.num_frames <= 0:
        raise DataError("colour learning needs the take's frames (offline); this source "
                        "gives none (live): use blobs.model=FILE or the sample colours")
    hull = VisualHull(resolution=cfg.resolution)
    hull.prepare(rig, info)
    last = min(info.num_frames, cfg.search)
    cand = list(range(0, last, max(1, cfg.stride)))
    frames, sils, persons = [], [], []
    silf = None
    for i in cand:
        fr = info.frame(i)
        if silf is None:
            # plates for takes without silhouettes: frames spread over the whole take
            spread = [fr] if fr.silhouettes is not None or info.background is not None else [
                info.frame(int(j)) for j in np.linspace(0, info.num_frames - 1,
                                                        min(9, info.num_frames)).astype(int)]
            silf = take_silhouettes(info, spread)
        sil = silf(fr)
        vol = hull(FrameResult(frame=fr, silhouettes=sil))
        parts = person_components(vol, info.num_persons)
        if parts is None:
            continue
        c = vol.centers
        frames.append(fr)
        sils.append(sil)
        persons.append([c[p] for p in parts])
        if len(frames) >= cfg.frames:
            break
    if not frames:
        raise DataError(f"colour learning: in frames 0..{last - 1} the {info.num_persons} "
                        "people never stand apart (separate hull components); start the "
                        "take with them apart, or give blobs.model=FILE")
    return frames, sils, persons, hull


def region_maps(rig: CameraRig, voxel: float, sil: np.ndarray, people: list[np.ndarray]
                ) -> np.ndarray:
    """[N,H,W] int16 code ``person * 8 + region`` per pixel (-1 none) of one frame, plus
    BACKGROUND in a ring just outside the silhouettes (person 0)."""
    centers = np.concatenate(people)
    label = np.concatenate([p * 8 + part_regions(c) for p, c in enumerate(people)])
    maps = splat_regions(rig, centers, label.astype(np.int16), voxel, sil)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * RING_PX + 1, 2 * RING_PX + 1))
    for v in range(len(sil)):
        ring = cv2.dilate(sil[v].view(np.uint8), k).astype(bool) & ~sil[v]
        maps[v][ring] = BACKGROUND
    return maps


def learn_model(rig: CameraRig, info: SequenceInfo, cfg: LearnConfig | None = None
                ) -> tuple[ColourModel, dict]:
    """Learn the colour classes from the take (module docstring). Returns the model and
    what the preview sheet draws: {"frame", "silhouettes", "regions"} of the first frame."""
    cfg = cfg or LearnConfig()
    frames, sils, persons, hull = learn_frames(rig, info, cfg)
    P = info.num_persons
    nb = int(np.prod(BINS))
    H = np.zeros((P, 4, nb))  # per person: OTHER, HEAD, HAND, FEET histograms (counts)
    bg = np.zeros(nb)
    first_maps = None
    for fr, sil, people in zip(frames, sils, persons, strict=True):
        maps = region_maps(rig, hull.voxel_size, sil, people)
        if first_maps is None:
            first_maps = maps
        idx = lab_index(fr.images)  # [N,H,W]
        sel = maps >= 0
        code, bins = maps[sel], idx[sel].astype(np.int64)
        bgm = code == BACKGROUND
        bg += np.bincount(bins[bgm], minlength=nb)
        code, bins = code[~bgm], bins[~bgm]
        flat = np.bincount(code.astype(np.int64) * nb + bins, minlength=P * 8 * nb)
        H += flat.reshape(P, 8, nb)[:, :4]
    model = classes_from_counts(H, bg, cfg)
    model.meta["frames"] = [int(f.index) for f in frames]
    log.info("colour model learned on frames %s: skin %d bins, shoe %d bins%s",
             model.meta["frames"], int(model.tables["skin"].sum()),
             int(model.tables["shoe"].sum()),
             " (bare skin: faces and hands told apart by geometry)" if model.bare_skin else "")
    return model, {"frame": frames[0], "silhouettes": sils[0], "regions": first_maps}


def classes_from_counts(H: np.ndarray, bg: np.ndarray, cfg: LearnConfig) -> ColourModel:
    """The model (module docstring, 4-5) from the Lab-bin counts of the learning frames:
    H [P,4,nb] per person of its OTHER, HEAD, HAND and FEET pixels, bg [nb] of the
    background ring (nb = prod(BINS))."""
    P, _, nb = H.shape
    H = ndimage.gaussian_filter(H.reshape(P, 4, *BINS), (0, 0, *SMOOTH), mode="nearest"
                                ).reshape(P, 4, nb)
    bg = ndimage.gaussian_filter(bg.reshape(BINS), SMOOTH, mode="nearest").ravel()
    body = H[:, OTHER].sum(axis=0)  # pooled negatives: the rest of every body
    counts = H.sum(axis=2)  # [P,4] pixels per region
    # per person: skin = the colour cluster head and hands share that the hand region
    # holds more of than the rest of the body (``skin_cluster``); shoes = the feet
    skin, shoe, n_skin = np.zeros((P, nb)), np.zeros((P, nb)), np.zeros(P)
    core = np.zeros(nb, dtype=bool)  # every person's skin cluster
    body_skin = 0.0
    bare_people = []
    body_skin_est = np.zeros(nb)  # the bare skin the bodies hold, per bin
    picks = []
    for p in range(P):
        pick = skin_cluster(H[p, HEAD], H[p, HAND], H[p, OTHER])
        picks.append({k: round(float(v), 3) for k, v in pick.items() if k != "bins"})
        sel = pick["bins"]
        # the colours of face and hands in the cluster (head and hands alike)
        if counts[p, HAND] > 0:
            dens = np.sqrt(_unit(H[p, HEAD]) * _unit(H[p, HAND])) * sel
            n_skin[p] = float(H[p, HEAD][sel].sum() + H[p, HAND][sel].sum())
        else:  # the head alone (face and hair; half of it skin)
            dens, n_skin[p] = H[p, HEAD] * sel, 0.5 * counts[p, HEAD]
        skin[p] = _unit(dens)
        shoe[p] = _unit(H[p, FEET])
        core |= sel
        own_body = float(H[p, OTHER][sel].sum())
        body_skin += own_body
        # bare skin: the rest of the body holds a good share of the skin colour (bare
        # arms, a bare torso, a skin-coloured shirt)
        bare_people.append(own_body > BARE_SHARE * max(n_skin[p], 1.0))
        if bare_people[-1]:
            # the skin the body holds, shaped like face and hands: not a negative (but
            # clothing in the skin bins beyond that, dark trousers in shaded skin bins,
            # stays one)
            body_skin_est += own_body * skin[p]
    n_shoe = counts[:, FEET]
    S = n_skin[:, None] * skin  # [P,nb] expected class pixels per bin
    F = n_shoe[:, None] * shoe
    bare = any(bare_people)
    tables = {}
    # each class against the rest of the bodies and the background only: skin and shoes
    # of one colour (white shoes, light skin) overlap, and the blob stage tells them
    # apart by position (feet at the bottom of a silhouette, faces and hands above)
    # with bare skin the body is a negative of skin only where it is not skin-coloured
    # (trousers stay negatives; arms and torso cannot be told from hands by colour)
    # in the skin bins the body is no negative, but where it holds many times the skin
    # expected there (shaped like face and hands) that is clothing (dark trousers in
    # the shaded skin bins), and it stays one
    body_not_skin = np.where(core & (body <= BODY_EXCESS * body_skin_est), 0.0, body)
    for k, own in (("skin", S), ("shoe", F)):
        neg = BG_WEIGHT * bg + (body_not_skin if (k == "skin" and bare) else (
            body if k == "skin" else SHOE_BODY_WEIGHT * body))
        t = np.zeros(nb, dtype=bool)
        for p in range(P):
            uni = cfg.other_weight * own[p].sum() / nb
            # the same class of another person is no negative
            post = own[p] / (own[p] + neg + uni + 1e-12)
            t |= post > cfg.threshold
        tables[k] = t
    # where colour cannot tell the parts apart, the blob stage uses position: the share
    # of the other parts' pixels (head and hands for shoes, feet for skin) in a class
    other = {"skin": H[:, FEET].sum(axis=0), "shoe": H[:, HEAD].sum(axis=0) + H[:, HAND].sum(
        axis=0)}
    overlap = {k: float(other[k][tables[k]].sum() / max(other[k].sum(), 1e-12)) for k in KINDS}
    # shoes against a down-weighted body: clothing in the shoe class needs the position
    # rules too (a shoe blob ends at the silhouette's bottom)
    body_shoe = float(body[tables["shoe"]].sum() / max(body.sum(), 1e-12))
    img_means = {}
    for k, D in (("skin", S), ("shoe", F)):
        img_means[k] = [float(d.sum()) for d in D]
    meta = {"frames": [], "bare_skin": bool(bare),
            "pixels": {k: [round(x) for x in v] for k, v in img_means.items()},
            "body_pixels_of_skin_colour": round(body_skin), "skin_clusters": picks,
            "overlap": {k: round(v, 4) for k, v in overlap.items()},
            "body_overlap_shoe": round(body_shoe, 4),
            "position_rules": bool(bare or max(overlap.values()) > AMBIGUOUS
                                   or body_shoe > AMBIGUOUS / 5)}
    return ColourModel(tables, bare, meta)


# --------------------------------------------------------------------------- preview

TINT = {"skin": (255, 40, 40), "shoe": (40, 90, 255)}


def preview_sheet(model: ColourModel, frame: MultiViewFrame, silhouettes: np.ndarray,
                  path: str | Path, cols: int = 4, width: int = 480) -> Path:
    """A PNG of every view of ``frame`` with the pixels of each class (inside the
    silhouettes) tinted: skin red, shoes blue; silhouette outlines white."""
    tiles = []
    for v in range(frame.num_views):
        img = frame.images[v].copy()
        masks = model.classify(img)
        for k, m in masks.items():
            sel = (m > 0) & silhouettes[v]
            img[sel] = (0.35 * img[sel] + 0.65 * np.array(TINT[k])).astype(np.uint8)
        cnt, _ = cv2.findContours(silhouettes[v].astype(np.uint8), cv2.RETR_EXTERNAL,
                                  cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cnt, -1, (255, 255, 255), 1)
        s = width / img.shape[1]
        img = cv2.resize(img, (width, round(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
        cv2.putText(img, f"view {v}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1)
        tiles.append(img)
    cols = min(cols, len(tiles))
    rows = -(-len(tiles) // cols)
    h, w = tiles[0].shape[:2]
    sheet = np.zeros((rows * h + 24, cols * w, 3), np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[24 + r * h:24 + r * h + t.shape[0], c * w:c * w + t.shape[1]] = t
    note = (f"frame {frame.index}: skin red, shoes blue"
            + ("; bare skin: faces/hands by geometry" if model.bare_skin else ""))
    cv2.putText(sheet, note, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return path
