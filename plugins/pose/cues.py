"""Per-person cues of one frame (:class:`PersonCues`): what a pose search looks at.

* a signed distance field of the person's own voxels (:class:`DistanceField`, an exact
  EDT on their bounding box + margin (:func:`exact_edt`, equal to
  ``scipy.ndimage.distance_transform_edt``); negative inside, metres, trilinear lookup);
* per view, the distance transform of the person's mask on the mask's bounding box,
  normalised by its maximum (:class:`SilhouetteField`, the paper's cue);
* the person's observed 3D blobs by part (a merged blob, carrying two ids, counts for
  both people: both hands really are there), and optionally the head centre refined by a
  Hough-circle search in the masks (:func:`refine_head`).

Speed: :meth:`DistanceField.__call__` gathers the 8 cell corners at once, and
:func:`exact_edt` / :func:`surface_voxels` replace scipy's EDT and erosion; each gives
bit-identical results to the straightforward version (tests/test_pose.py). The head
refinement reads its rig's matrices from a cache and does its per-view arithmetic on
Python floats (the same operations), and from ``AmodalWindows`` takes the 0/255 images
the window kernel writes (:class:`HeadImages`; tests/test_pose_cue_kernels.py).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from framework.data import PARTS, Blob3D, VoxelVolume, index_box
from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.skeleton import CAPSULE_NAMES, SkeletonShape
from framework.stages import FrameResult
from plugins.projection.amodal import AmodalWindows

if TYPE_CHECKING:
    from plugins.pose.kinematics import Skeleton

_HEAD_CAPSULE = CAPSULE_NAMES.index("head")

def surface_voxels(occ: np.ndarray) -> np.ndarray:
    """bool [X,Y,Z]: occupied cells with an empty (or out-of-box) 6-neighbour.

    The same set as ``occ & ~ndimage.binary_erosion(occ, border_value=0)``, by six shifted
    ANDs (a quarter of the erosion's time).
    """
    inner = occ.copy()
    for ax in range(3):
        a = np.moveaxis(inner, ax, 0)  # a view: the ANDs write into ``inner``
        o = np.moveaxis(occ, ax, 0)
        a[1:] &= o[:-1]
        a[:-1] &= o[1:]
        a[0] = a[-1] = False
    return occ & ~inner


def exact_edt(features: np.ndarray) -> np.ndarray:
    """Euclidean distance [X,Y,Z] float64 (cells) of every cell to the nearest True cell.

    Equal, bit for bit, to ``ndimage.distance_transform_edt(~features)`` (tests/test_pose.py)
    at about half its time: OpenCV's exact 2D transform (``DIST_MASK_PRECISE``) per slice
    across the shortest axis, whose squared distances (integers, recovered exactly by
    rounding the float32 result squared) are then minimised along that axis,
    ``D(i) = min_k g(i +- k) + k^2``, one shift per step (the axis is short: ~20 cells).
    The square root of the exact integer is taken in float64, as scipy does.
    ``features`` must hold at least one True cell.
    """
    ax = int(np.argmin(features.shape))
    f = np.moveaxis(features, ax, 0)
    src = np.ascontiguousarray(~f).view(np.uint8)  # nonzero = not a feature
    n = f.shape[0]
    g = np.full(f.shape, np.inf, dtype=np.float32)
    for i in np.flatnonzero(f.reshape(n, -1).any(axis=1)).tolist():
        d = cv2.distanceTransform(src[i], cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        np.rint(d * d, out=g[i])  # exact while d^2 < ~1e6 (person boxes: < 1e4)
    out = g.copy()
    tmp = np.empty_like(g)
    for k in range(1, n):
        k2 = np.float32(k * k)
        t = np.add(g[:-k], k2, out=tmp[k:])
        np.minimum(out[k:], t, out=out[k:])
        t = np.add(g[k:], k2, out=tmp[:-k])
        np.minimum(out[:-k], t, out=out[:-k])
    # the root in float64 (as scipy); C order, what DistanceField's flat gather expects
    return np.ascontiguousarray(np.moveaxis(np.sqrt(out, dtype=np.float64), 0, ax))


@dataclass
class DistanceField:
    """Signed distance to a voxel set on a box around it, metres (negative inside).

    Attributes:
        origin: [3] world position of the centre of grid cell (0, 0, 0).
        voxel_size: metres.
        sdf: [X,Y,Z] float32 at the cell centres.
    """

    origin: np.ndarray
    voxel_size: float
    sdf: np.ndarray

    def __post_init__(self) -> None:
        # look-up tables of __call__, once per field instead of once per call
        shape = np.array(self.sdf.shape)
        sx, sy = int(shape[1] * shape[2]), int(shape[2])
        self._hi = shape - 1.000001
        self._strides = np.array([sx, sy, 1], dtype=np.int64)
        self._corners: np.ndarray | None = None  # built on the first numpy look-up

    @property
    def _stack(self) -> np.ndarray:
        """The 8 corner values of every cell side by side ([cells, 8], by shifted copies
        of the flat field, in (x, y, z) = 000, 001, 010, ... order): a look-up gathers
        one contiguous row per point instead of 8 scattered values. Built lazily: the
        compiled look-up (``plugins.pose.kernels.sdf_lookup``) reads ``sdf`` directly."""
        if self._corners is None:
            shape = self.sdf.shape
            sx, sy = int(shape[1] * shape[2]), int(shape[2])
            flat = self.sdf.ravel()
            n = flat.size
            self._corners = np.zeros((n, 8), dtype=flat.dtype)
            for k, c in enumerate((0, 1, sy, sy + 1, sx, sx + 1, sx + sy, sx + sy + 1)):
                self._corners[: n - c, k] = flat[c:]
        return self._corners

    @classmethod
    def from_indices(cls, indices: np.ndarray, volume: VoxelVolume,
                     margin: int = 3, compiled: bool = False) -> DistanceField:
        """Field of the voxels ``indices`` [M,3] of ``volume``; ``margin`` empty cells around.

        ``compiled``: by ``plugins.pose.kernels.signed_distance`` (one kernel call, the
        same field bit for bit) instead of the numpy/OpenCV steps below."""
        if compiled:
            from plugins.pose.kernels import occupancy_box, signed_distance

            # the box and its occupancy in one pass (the same lo and cells)
            lo, occ = occupancy_box(indices, margin)
            origin = volume.origin + (lo + 0.5) * volume.voxel_size
            return cls(origin, float(volume.voxel_size),
                       signed_distance(occ, float(volume.voxel_size)))
        lo, hi = index_box(indices)
        lo, hi = lo - margin, hi + margin
        occ = np.zeros(tuple(hi - lo), dtype=bool)
        occ[tuple((indices - lo).T)] = True
        origin = volume.origin + (lo + 0.5) * volume.voxel_size
        # One EDT to the surface voxels (occupied with an empty 6-neighbour) instead of two
        # (outside and inside): outside, the nearest occupied voxel is a surface voxel;
        # inside, the nearest empty cell lies one step beyond the nearest surface voxel.
        # The surface between an occupied and an empty centre is at half a voxel.
        d = exact_edt(surface_voxels(occ))
        # in place, the same values as np.where(occ, -d - 0.5, d - 0.5) * voxel_size
        # (-d - 0.5 == -(d + 0.5) exactly) without its temporaries
        np.add(d, 0.5, out=d, where=occ)
        np.subtract(d, 0.5, out=d, where=~occ)
        np.negative(d, out=d, where=occ)
        d *= volume.voxel_size
        return cls(origin, float(volume.voxel_size), d.astype(np.float32))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Trilinear SDF at points [...,3] (outside the box: + distance to the box)."""
        g = (points - self.origin) / self.voxel_size
        gc = np.clip(g, 0.0, self._hi)
        out = g - gc  # 0 inside the box
        # the same sum as np.linalg.norm's add.reduce over the axis of 3, without its slow
        # short inner loop: left to right, so the same bits
        ox, oy, oz = out[..., 0], out[..., 1], out[..., 2]
        beyond = np.sqrt(ox * ox + oy * oy + oz * oz) * self.voxel_size
        i0 = np.floor(gc).astype(np.int64)
        f = (gc - i0).astype(np.float32)
        base = i0 @ self._strides  # exact in int64, the same as the per-axis products
        v = np.take(self._stack, base, axis=0)  # [..., 8] the cell's corners
        fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
        c00 = v[..., 0] * (1 - fz) + v[..., 1] * fz
        c01 = v[..., 2] * (1 - fz) + v[..., 3] * fz
        c10 = v[..., 4] * (1 - fz) + v[..., 5] * fz
        c11 = v[..., 6] * (1 - fz) + v[..., 7] * fz
        c0 = c00 * (1 - fy) + c01 * fy
        c1 = c10 * (1 - fy) + c11 * fy
        return c0 * (1 - fx) + c1 * fx + beyond


@dataclass
class SilhouetteField:
    """Normalised distance transform of one person's mask in every view.

    Attributes:
        boxes: per view (x0, y0) of the crop, or None for an empty mask.
        dts: per view float32 [h,w] distance transform / its max (0 outside the mask).
    """

    boxes: list[tuple[int, int] | None]
    dts: list[np.ndarray | None]

    @classmethod
    def from_masks(cls, masks: np.ndarray) -> SilhouetteField:
        """``masks`` [N,H,W] bool -> field (the DT is computed on each mask's bbox only)."""
        boxes: list[tuple[int, int] | None] = []
        dts: list[np.ndarray | None] = []
        for m in masks:
            rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
            if rows.size == 0:
                boxes.append(None)
                dts.append(None)
                continue
            y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            crop = np.pad(m[y0:y1, x0:x1], 1).astype(np.uint8)  # pad: border = outside
            dt = cv2.distanceTransform(crop, cv2.DIST_L2, 5)[1:-1, 1:-1]
            dts.append((dt / max(float(dt.max()), 1e-6)).astype(np.float32))
            boxes.append((int(x0), int(y0)))
        return cls(boxes, dts)

    def score(self, rig: CameraRig, points: np.ndarray, outside_penalty: float) -> np.ndarray:
        """Mean over views of the per-point reward, [...] for points [...,3].

        Reward: the normalised DT inside the mask, ``-outside_penalty`` outside it, 0 where
        the point leaves the image (that view cannot judge). Views with an empty mask are
        skipped.
        """
        flat = points.reshape(-1, 3)
        total = np.zeros(len(flat), dtype=np.float32)
        used = 0
        for cam, box, dt in zip(rig, self.boxes, self.dts, strict=False):
            if box is None:
                continue
            used += 1
            if cam.has_distortion:
                uv = cam.project(flat)
            else:  # pinhole: one 3x4 product (same pixels as Camera.project)
                h = flat @ cam.projection_matrix()[:, :3].T + cam.projection_matrix()[:, 3]
                with np.errstate(divide="ignore", invalid="ignore"):
                    uv = h[:, :2] / h[:, 2:3]
                uv[cam.to_camera(flat)[:, 2] <= 1e-9] = np.nan
            with np.errstate(invalid="ignore"):
                u = np.rint(uv[:, 0]) - box[0]
                v = np.rint(uv[:, 1]) - box[1]
                inside_img = cam.in_image(uv)
                in_box = (u >= 0) & (u < dt.shape[1]) & (v >= 0) & (v < dt.shape[0])
            val = np.full(len(flat), -outside_penalty, dtype=np.float32)
            ui = np.where(in_box, u, 0).astype(np.int64)
            vi = np.where(in_box, v, 0).astype(np.int64)
            inside = in_box & (dt[vi, ui] > 0)
            val[inside] = dt[vi[inside], ui[inside]]
            val[~inside_img] = 0.0
            total += val
        return (total / max(used, 1)).reshape(points.shape[:-1])


@dataclass
class PersonCues:
    """What one person's pose search looks at in one frame.

    Attributes:
        person: id.
        centers: [M,3] the person's voxel centres, metres.
        field: signed distance field of those voxels (None without voxels).
        silhouette: normalised mask distance transforms (None when not needed).
        blobs: {part: [3] position} of the person's observed blobs (merged ones included);
            the key ``head`` holds the Hough-refined head centre when there is one.
        top: highest point of the person's voxels (z of the top face), metres.
    """

    person: int
    centers: np.ndarray
    field: DistanceField | None
    silhouette: SilhouetteField | None = None
    blobs: dict[str, np.ndarray] = field(default_factory=dict)
    top: float = float("nan")

    @property
    def empty(self) -> bool:
        return len(self.centers) == 0


def person_blobs(blobs3d: list[Blob3D] | None, person: int) -> dict[str, np.ndarray]:
    """{part: position} of the observed blobs of ``person``; a part seen twice keeps the
    single-person blob over a merged one."""
    out: dict[str, np.ndarray] = {}
    merged: dict[str, bool] = {}
    for b in blobs3d or []:
        if person not in b.persons or not b.observed or b.part not in PARTS:
            continue
        pos = np.asarray(b.position, dtype=float)
        # the same test as np.all(np.isfinite(pos)), on Python floats (a few blobs a frame)
        if not all(map(math.isfinite, pos.ravel().tolist())):
            continue
        if b.part not in out or (merged[b.part] and not b.merged):
            out[b.part] = pos
            merged[b.part] = b.merged
    return out


def person_cues(result: FrameResult, person: int, need_field: bool, need_silhouette: bool,
                margin: int = 3, masks: dict[int, np.ndarray] | None = None,
                compiled: bool = False) -> PersonCues:
    """Build the cues of ``person`` from a FrameResult's volume, segmentation and blobs,
    and ``masks`` ({person: [N,H,W] bool}; default ``result.masks``) for the silhouette
    field. ``compiled``: the voxel selection and the distance field by the compiled
    kernels (the same values)."""
    vol, seg = result.volume, result.segmentation
    sel = seg.members(person)
    if len(sel) != len(vol):
        raise ConfigError(f"segmentation has {len(sel)} labels for {len(vol)} voxels")
    if compiled:  # selection, centres and top in one pass (the same values)
        from plugins.pose.kernels import person_voxels

        idx, centers, zmax = person_voxels(vol.indices, sel, vol.origin,
                                           float(vol.voxel_size))
    else:
        idx = vol.indices[sel]
        centers = vol.origin + (idx + 0.5) * vol.voxel_size
        zmax = centers[:, 2].max() if len(idx) else np.nan
    fld = DistanceField.from_indices(idx, vol, margin, compiled) \
        if (need_field and len(idx)) else None
    sil = None
    if need_silhouette:
        mine = ((result.masks if masks is None else masks) or {}).get(person)
        if mine is None:
            raise DataError(f"no per-person masks for person {person}: the silhouette "
                            "likelihood needs the projection stage's or the amodal masks")
        sil = SilhouetteField.from_masks(mine)
    blobs = person_blobs(result.blobs.blobs3d if result.blobs is not None else None, person)
    top = float(zmax + 0.5 * vol.voxel_size) if len(idx) else float("nan")
    return PersonCues(person, centers, fld, sil, blobs, top)


FEET_SIDE_MARGIN = 0.08
"""Metres: foot blobs this far apart along the hips' axis, right one on the right, keep
their labels whatever the predicted feet say (``resolve_sides``)."""


def resolve_sides(blobs: dict[str, np.ndarray], predicted: np.ndarray,
                  hips: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Swap a right/left hand (foot) blob pair when the swapped labels fit the predicted
    limb ends [5,3] (``PARTS`` order) better: blob trackers swap sides during contact and
    crossings, and a swapped foot pair would cross the legs. With ``hips`` [2,3] (the
    predicted right and left hip, m), a foot pair whose right blob lies at least
    ``FEET_SIDE_MARGIN`` on the right of the left one along the hips' axis is kept: then
    it is the prediction's legs that are crossed (the studio's handshake at 12 cameras,
    seed 1: a fit with crossed legs swapped its correct foot blobs in every later
    frame)."""
    out = dict(blobs)
    for r, left in (("right_hand", "left_hand"), ("right_foot", "left_foot")):
        if r in out and left in out:
            pr, pl = predicted[PARTS.index(r)], predicted[PARTS.index(left)]
            straight = np.linalg.norm(pr - out[r]) + np.linalg.norm(pl - out[left])
            swapped = np.linalg.norm(pr - out[left]) + np.linalg.norm(pl - out[r])
            if swapped < straight and not (r == "right_foot" and hips is not None
                                           and _on_their_sides(out[r], out[left], hips)):
                out[r], out[left] = out[left], out[r]
    return out


def _on_their_sides(right: np.ndarray, left: np.ndarray, hips: np.ndarray) -> bool:
    """Whether the right foot blob [3] lies ``FEET_SIDE_MARGIN`` or more on the right of
    the left one [3] along the horizontal axis from the left hip to the right hip
    (``hips`` [2,3]: right, left)."""
    axis = (hips[0] - hips[1])[:2]
    n = float(np.linalg.norm(axis))
    return n > 1e-9 and float((right - left)[:2] @ axis) / n >= FEET_SIDE_MARGIN


def swapped_feet(blobs: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """``blobs`` with the right and left foot blobs exchanged; None without both."""
    if "right_foot" not in blobs or "left_foot" not in blobs:
        return None
    out = dict(blobs)
    out["right_foot"], out["left_foot"] = blobs["left_foot"], blobs["right_foot"]
    return out


def in_stride(blobs: dict[str, np.ndarray], yaw: float) -> bool:
    """Whether both foot blobs are there and the line between them is nearer the facing
    ``yaw`` (rad) than the right-left axis: a stride, whose right and left a facing a few
    tens of degrees off would tell wrongly."""
    if "right_foot" not in blobs or "left_foot" not in blobs:
        return False
    d = (blobs["right_foot"] - blobs["left_foot"])[:2]
    f = np.array([np.cos(yaw), np.sin(yaw)])
    return abs(float(d @ f)) > abs(float(d[0] * f[1] - d[1] * f[0]))


FEET_GAP = 0.1
"""Metres: predicted feet farther apart than this can be told apart by a blob."""


def drop_between_feet(blobs: dict[str, np.ndarray], predicted: np.ndarray
                      ) -> dict[str, np.ndarray]:
    """Drop the one foot blob of a person whose other foot is unseen when it lies between
    the predicted feet (horizontally nearer their midpoint than half its distance to
    the nearer foot): two shoes side by side make one colour blob in most views, which
    triangulates midway between them, and pulling one foot onto it crosses the legs.
    ``predicted`` [5,3] the limb ends in ``PARTS`` order."""
    feet = [f for f in ("right_foot", "left_foot") if f in blobs]
    if len(feet) != 1:
        return blobs
    pr, pl = predicted[PARTS.index("right_foot")], predicted[PARTS.index("left_foot")]
    if np.linalg.norm((pr - pl)[:2]) <= FEET_GAP:
        return blobs
    b = blobs[feet[0]]
    mid = np.linalg.norm((b - 0.5 * (pr + pl))[:2])
    near = min(np.linalg.norm((b - pr)[:2]), np.linalg.norm((b - pl)[:2]))
    if mid >= 0.5 * near:
        return blobs
    out = dict(blobs)
    del out[feet[0]]
    return out


FLOOR_FOOT = 0.15
"""Metres: a foot blob or predicted foot this low stands on the floor
(``drop_contested_feet``)."""

CONTESTED_FEET = 0.3
"""Metres: a foot blob on the floor this near (horizontally) another person's predicted
foot on the floor is contested (``drop_contested_feet``)."""


_FEET = [PARTS.index("right_foot"), PARTS.index("left_foot")]


def other_people_feet(last: Mapping[int, tuple[Skeleton, np.ndarray]],
                      persons: Iterable[int],
                      frames: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None
                      ) -> dict[int, np.ndarray | None]:
    """Per person of ``persons``, the feet of the other people of ``last`` ({person:
    (skeleton, last pose [33])}, the people tracked on the last frame): [K,3] metres,
    None when there is no one else; what ``drop_contested_feet`` takes as ``others``.
    Computed once per frame before anyone moves, so the order the people are searched
    in cannot matter. ``frames``: per person of ``last``, the ``forward_frames`` of the
    pose if already at hand (the particle filter's compiled ones)."""
    frames = frames or {}
    feet = {p: sk.blob_points(x, frames.get(p))[_FEET] for p, (sk, x) in last.items()}
    out: dict[int, np.ndarray | None] = {}
    for p in persons:
        rest = [f for q, f in feet.items() if q != p]
        out[p] = np.concatenate(rest) if rest else None
    return out


def drop_contested_feet(blobs: dict[str, np.ndarray], others: np.ndarray | None
                        ) -> dict[str, np.ndarray]:
    """Drop the person's foot blobs on the floor that lie within ``CONTESTED_FEET``
    (horizontally) of another person's predicted foot on the floor (all below
    ``FLOOR_FOOT``); the legs then follow the person's own voxels. Two people standing
    toe to toe make one colour blob of two or four shoes in most views; it triangulates
    between the shoes and belongs to no one (the studio's shoulder touch: foot blobs
    105-123 mm off both people's feet, pulling their legs toward each other). A foot in
    the air (a kick) keeps its blob.

    Args:
        blobs: {part: [3] position} of the person's observed blobs, metres.
        others: [K,3] the other people's predicted feet (None or K = 0: nothing to do).
    """
    if others is None or len(others) == 0:
        return blobs
    others = np.asarray(others, dtype=float)
    ground = others[others[:, 2] < FLOOR_FOOT, :2]
    if len(ground) == 0:
        return blobs
    out = blobs
    for part in ("right_foot", "left_foot"):
        b = blobs.get(part)
        if b is None or b[2] >= FLOOR_FOOT:
            continue
        if float(np.min(np.linalg.norm(ground - b[:2], axis=1))) < CONTESTED_FEET:
            if out is blobs:
                out = dict(blobs)
            del out[part]
    return out


_CV_LOCK = threading.Lock()
_cv_state = {"depth": 0, "threads": 1}  # open blocks, OpenCV's thread count before them


@contextmanager
def opencv_single_thread() -> Iterator[None]:
    """OpenCV on the calling thread only inside the block; its thread count is restored
    when the last open block (of any thread: blocks nest and overlap) closes.

    Why: the head refinement's OpenCV calls are small (one ~70x70 window per view), and
    ``cv2.HoughCircles`` splits each across OpenCV's worker threads, which then spin
    (active wait) after every call: on 2 cores that nearly doubled the cues step's CPU
    time for no wall-clock gain. Results do not depend on the thread count (the votes are
    integer counts summed over the threads' accumulators, the circles sorted by a total
    order; tests/test_pose_kernels.py compares). Switching costs a worker thread's stop
    and restart, so callers open one block per frame rather than one per call.
    """
    with _CV_LOCK:
        if _cv_state["depth"] == 0:
            _cv_state["threads"] = cv2.getNumThreads()
            if _cv_state["threads"] != 1:
                cv2.setNumThreads(1)
        _cv_state["depth"] += 1
    try:
        yield
    finally:
        with _CV_LOCK:
            _cv_state["depth"] -= 1
            if _cv_state["depth"] == 0 and _cv_state["threads"] != 1:
                cv2.setNumThreads(_cv_state["threads"])


MaskCrop = Callable[[int, slice, slice], np.ndarray]
"""``crop(view, rows, cols)`` -> bool [h,w]: the window ``masks[view, rows, cols]`` of a
person's masks (e.g. ``AmodalWindows.crop`` bound to the person)."""


class _RigTables:
    """What the head refinement reads of a rig, stacked or computed once instead of once
    per call: ``CameraRig.project_with_depth``'s stacked R^T and t (the same arrays, so
    the same products), its intrinsics and distortion as Python floats (the same IEEE
    operations as ``camera_pixels``' numpy expressions, on 8 numbers instead of 8-element
    arrays), and per camera its centre (``Camera.center``) and mean focal length. Valid
    while the rig holds the same camera objects with the same matrix objects
    (:func:`_rig_tables` checks by identity)."""

    def __init__(self, rig: CameraRig) -> None:
        self.rig = rig
        cams = list(rig.cameras)
        self.key = [(c, c.K, c.dist, c.R, c.t) for c in cams]
        R = np.stack([c.R for c in cams])
        t = np.stack([c.t for c in cams])
        self.Rt, self.t = R.transpose(0, 2, 1), t[:, None]
        # camera_pixels distorts every view when any view has distortion
        self.distorted = bool(np.any(np.stack([c.dist for c in cams]) != 0))
        self.intrinsics = [tuple(float(c.K[i, j]) for i, j in ((0, 0), (0, 1), (0, 2),
                                                               (1, 1), (1, 2)))
                           for c in cams]
        self.dists = [tuple(float(d) for d in c.dist) for c in cams]
        # Python floats: the same IEEE operations as on numpy scalars
        self.focal = [0.5 * (float(c.K[0, 0]) + float(c.K[1, 1])) for c in cams]
        self.center = [c.center for c in cams]

    def valid(self, rig: CameraRig) -> bool:
        cams = rig.cameras
        return self.rig is rig and len(cams) == len(self.key) and all(
            c is k[0] and c.K is k[1] and c.dist is k[2] and c.R is k[3] and c.t is k[4]
            for c, k in zip(cams, self.key, strict=True))

    def project_point(self, point: np.ndarray) -> list[tuple[float, float, float]]:
        """``rig.project_with_depth(point[None])`` as (u, v, depth) per view (u, v NaN
        behind the camera): the same stacked product, then ``camera_pixels``' arithmetic
        in the same order on Python floats."""
        pc = (np.asarray(point, dtype=np.float64)[None][None] @ self.Rt + self.t)[:, 0]
        out = []
        nan = math.nan
        for (px, py, z), (k00, k01, k02, k11, k12), (k1, k2, p1, p2, k3) in zip(
                pc.tolist(), self.intrinsics, self.dists, strict=True):
            if not z > 1e-9:  # camera_pixels' NaN pixels (and its divisions skipped)
                out.append((nan, nan, z))
                continue
            x, y = px / z, py / z
            if self.distorted:
                r2 = x * x + y * y
                radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
                yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
                x, y = xd, yd
            out.append((k00 * x + k01 * y + k02, k11 * y + k12, z))
        return out


_RIG_TABLES: dict[int, _RigTables] = {}
_RIG_LOCK = threading.Lock()


def _rig_tables(rig: CameraRig) -> _RigTables:
    """The (cached) :class:`_RigTables` of ``rig``; a few rigs are kept."""
    tab = _RIG_TABLES.get(id(rig))
    if tab is not None and tab.valid(rig):
        return tab
    tab = _RigTables(rig)
    with _RIG_LOCK:
        if len(_RIG_TABLES) >= 8:
            _RIG_TABLES.clear()
        _RIG_TABLES[id(rig)] = tab
    return tab


class HeadImages:
    """One person's head-refinement images from :class:`AmodalWindows` (compiled): a
    ``MaskCrop`` (``crop(view, rows, cols)``) that also gives the window as the 0/255
    uint8 image the refinement blurs, written by the window kernel directly
    (:meth:`AmodalWindows.image`), without the bool window, its ``any`` and the product."""

    def __init__(self, windows: AmodalWindows, person: int) -> None:
        self.windows, self.person = windows, person
        self.height, self.width = windows.shape[1], windows.shape[2]

    def __call__(self, v: int, rows: slice, cols: slice) -> np.ndarray:
        return self.windows.crop(self.person, v, rows, cols)

    def image(self, v: int, rows: slice, cols: slice) -> np.ndarray | None:
        """uint8 0/255 window (``crop`` times 255), or None when it has no pixel set."""
        y0, y1, _ = rows.indices(self.height)
        x0, x1, _ = cols.indices(self.width)
        return self.windows.image(self.person, v, y0, y1, x0, x1)


def refine_head(rig: CameraRig, masks: np.ndarray | MaskCrop, guess: np.ndarray,
                radius: float, min_views: int = 2) -> np.ndarray | None:
    """Head centre [3] from circles in the person's masks around a guess (the face blob).

    Per view: project the guess, crop a window of 2.5 projected head radii from the mask,
    find circles of 0.7-1.4 projected radii with ``cv2.HoughCircles`` (gradient method)
    and keep the one nearest the projected guess (within one radius); the kept circle
    centres' rays are intersected in least squares. None when fewer than ``min_views``
    views found a circle. ``masks`` [N,H,W] bool, or a ``MaskCrop`` giving the same
    windows (only the windows are read; a :class:`HeadImages` gives them as the 0/255
    images directly); ``radius`` the head radius in metres.

    Speed: the projection of the guess, the circle choice and the rays are the
    straightforward steps' operations (``rig.project_with_depth``, numpy's mixed sums,
    ``Camera.ray``) on Python floats and the same small arrays, with the rig's stacked
    matrices, centres and focal lengths from a cache (:class:`_RigTables`) and the rays'
    norms in one call: the same bits with a fraction of the calls
    (tests/test_pose_cue_kernels.py compares with the straightforward version).
    """
    guess = np.asarray(guess, dtype=float)
    origins, raw = [], []
    lazy = callable(masks)
    images = masks.image if isinstance(masks, HeadImages) and masks.windows.compiled \
        else None
    if not lazy and len(masks) != len(rig):
        raise ValueError(f"{len(masks)} masks for {len(rig)} views")
    if len(rig) == 0:
        return None
    tab = _rig_tables(rig)
    with opencv_single_thread():  # small calls: no worker threads (see there)
        for v, (cam, (u, vv, depth)) in enumerate(zip(rig, tab.project_point(guess),
                                                      strict=True)):
            if not (depth > 0 and math.isfinite(u) and math.isfinite(vv)):
                continue
            # Python floats and math.ceil: the same IEEE operations as on numpy scalars
            r = tab.focal[v] * radius / depth
            w = math.ceil(2.5 * r)
            x0, y0 = int(round(u)) - w, int(round(vv)) - w
            xc, yc = max(x0, 0), max(y0, 0)
            rows, cols = slice(yc, y0 + 2 * w + 1), slice(xc, x0 + 2 * w + 1)
            if images is not None:
                img = images(v, rows, cols)
                if img is None:
                    continue
            else:
                crop = masks(v, rows, cols) if lazy else masks[v][rows, cols]
                if crop.size == 0 or not crop.any():
                    continue
                # a bool window read as uint8 (0/1, no copy), times 255
                u8 = crop.view(np.uint8) if crop.dtype == np.bool_ else crop.astype(np.uint8)
                img = u8 * np.uint8(255)
            img = cv2.GaussianBlur(img, (5, 5), 1.5)
            circles = cv2.HoughCircles(img, cv2.HOUGH_GRADIENT, dp=1, minDist=max(r, 1.0),
                                       param1=100, param2=max(4, int(0.5 * r)),
                                       minRadius=int(0.7 * r), maxRadius=math.ceil(1.4 * r))
            if circles is None:
                continue
            # the circle nearest the guess (the first of equals): float32 centre + the
            # window's int corner in float64, as numpy's mixed sum
            best, cu, cv = math.inf, 0.0, 0.0
            for x, y, _ in circles[0].tolist():
                x, y = x + xc, y + yc
                g = math.hypot(x - u, y - vv)
                if g < best:
                    best, cu, cv = g, x, y
            if best > r:
                continue
            # Camera.ray of the pixel: its undistortion and product (the norms below)
            und = cv2.undistortPoints(np.array([[[cu, cv]]]), cam.K, cam.dist)
            raw.append(np.array([[und[0, 0, 0], und[0, 0, 1], 1.0]]) @ cam.R)
            origins.append(tab.center[v])
    if len(raw) < min_views:
        return None
    d = np.concatenate(raw)
    dirs = d / np.linalg.norm(d, axis=1, keepdims=True)  # row by row, as Camera.ray
    # least-squares intersection of the rays: sum_i (I - d d^T)(x - o_i) = 0
    proj = np.eye(3)[None] - np.einsum("ni,nj->nij", dirs, dirs)
    return np.linalg.solve(proj.sum(axis=0), np.einsum("nij,nj->i", proj, np.array(origins)))


def add_refined_head(cues: PersonCues, rig: CameraRig,
                     masks: dict[int, np.ndarray] | AmodalWindows | None,
                     sk: SkeletonShape) -> None:
    """Put the Hough-refined head centre into ``cues.blobs["head"]`` when it is found
    (needs the face blob and the person's entry of ``masks``: {person: [N,H,W] bool}, or
    ``AmodalWindows``, which computes only the windows the refinement reads)."""
    if isinstance(masks, AmodalWindows):
        windows = masks
        masks = None
        if cues.person in windows.persons:
            masks = HeadImages(windows, cues.person)
    else:
        masks = (masks or {}).get(cues.person)
    if "face" not in cues.blobs or masks is None:
        return
    radius = float(sk.radii[_HEAD_CAPSULE])
    head = refine_head(rig, masks, cues.blobs["face"], radius)
    if head is not None and np.linalg.norm(head - cues.blobs["face"]) < 3 * radius:
        cues.blobs["head"] = head
