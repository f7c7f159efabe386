"""Visual hull by visual-cone intersection in a voxel grid, with a precomputed pixel LUT.

``prepare`` projects every voxel centre into every camera once (lens distortion
included, via ``Camera.project``) and stores the flat pixel index ``v * W + u`` per view
as int32 (-1 where the centre falls outside the image or behind the camera). Carving a
frame is then, view by view, a gather of the silhouette at the still-alive voxels and a
compaction: after the first view only the voxels inside its silhouette cone are looked
at, so the cost is dominated by one full 64^3 gather.

With ``test="center"`` a voxel is tested by its centre only. That loses the rim: a voxel
whose centre lies inside the body but within half a pixel of a silhouette edge rounds to
a pixel outside it (completeness 0.986-0.989 on the studio sequences with ground-truth
masks), and it can miss parts thinner than a voxel (an arm seen edge-on). The default,
``test="bilinear"``, keeps the centre when any of the 2x2 pixels around its sub-pixel
projection is set (a positive bilinear mask value): completeness 0.9998-1.0 at the same
cost (one gather per voxel and view), for about twice the excess volume. Two more
conservative options:
``dilate_px > 0`` dilates each silhouette by that many pixels before the test, so a voxel
also survives when its centre is within ``dilate_px`` pixels of the mask (a voxel of
size s at depth d has a footprint radius of about ``f * s / (2 d)`` pixels); and
``test="corners"`` keeps a voxel in a view when any of its 8 corners projects into the
mask with a positive bilinear value, which is Open3D's ``carve_silhouette`` rule (a
second LUT over the corner lattice; slower, ~1 ms per view at 64^3); it is the mode to
compare with ``open3d_carve``. All masks empty -> an empty volume.

The grid helpers here (``grid_geometry``, ``check_silhouettes``) are shared with the
other reconstruction plugins so that every implementation uses the same grid.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Literal

import cv2
import numba
import numpy as np

from framework.data import VoxelVolume
from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, ReconstructionStage, SequenceInfo
from plugins.silhouette.background import HEAD_CAPS, clean_mask
from plugins.silhouette.plates import cap_grid

OUTSIDE_MODES = ("keep", "reject")
_BOX2 = np.ones((2, 2), np.uint8)  # the 2x2 dilation of the bilinear test
TESTS = ("center", "bilinear", "corners")
AUTO_TOLERATE_VIEWS = 6  # tolerate="auto": cameras from which one view may miss a voxel
MIN_PART_VOXELS = 30  # tolerate_where="truncated": strict parts of a tolerant component ...
STACKED_DZ = 0.3  # ... one of which starts this much higher (m) over the other's footprint
TOLERATE_WHERE = ("everywhere", "truncated")
HEAD_PASSES = 4  # tolerate_heads: caps stacked over a body cut in slices (``_heads``)
HEAD_FOOTPRINT = 0.015  # ... least floor area (m^2) of a cap's added piece: a head or more


def grid_shape(resolution: int | Sequence[int]) -> tuple[int, int, int]:
    """Resolution config (int or [X,Y,Z]) -> (X, Y, Z); ConfigError when invalid."""
    if isinstance(resolution, (int, np.integer)):
        shape = (int(resolution),) * 3
    else:
        try:
            shape = tuple(int(r) for r in resolution)
        except TypeError:
            shape = ()
    if len(shape) != 3 or min(shape) < 1:
        raise ConfigError(
            f"reconstruction.resolution must be a positive int or [X,Y,Z], got {resolution!r}"
        )
    return shape  # type: ignore[return-value]


def grid_geometry(
    bounds: np.ndarray | Sequence[Sequence[float]], resolution: int | Sequence[int]
) -> tuple[np.ndarray, float, tuple[int, int, int]]:
    """The voxel grid covering ``bounds``: (origin [3] m, voxel_size m, shape (X,Y,Z)).

    Voxels are cubes; the edge is the smallest that lets ``shape`` cover the bounds on
    every axis (so a 64^3 grid over a 3 x 3 x 2.2 m volume has 3/64 m voxels and reaches
    3 m high). The grid is centred on the bounds in x and y and starts at the bounds'
    minimum z (the floor), so no voxels are wasted below the floor.
    """
    b = np.asarray(bounds, dtype=np.float64)
    if b.shape != (2, 3) or not np.all(np.isfinite(b)) or np.any(b[1] <= b[0]):
        raise ConfigError(f"reconstruction.bounds must be [[xmin,ymin,zmin],[xmax,ymax,zmax]], "
                          f"got {np.asarray(bounds).tolist()}")
    shape = grid_shape(resolution)
    extent = b[1] - b[0]
    size = float(np.max(extent / np.asarray(shape)))
    span = size * np.asarray(shape)
    origin = b[0] + (extent - span) / 2
    origin[2] = b[0, 2]
    return origin, size, shape


def check_silhouettes(rig: CameraRig, silhouettes: np.ndarray | None) -> np.ndarray:
    """Validate [N,H,W] silhouettes against the rig; DataError naming the camera if not."""
    if silhouettes is None:
        raise DataError("reconstruction needs silhouettes; configure a silhouette stage, "
                        "e.g. silhouette=given")
    sil = np.asarray(silhouettes)
    if sil.ndim != 3:
        raise DataError(f"silhouettes must be [N,H,W], got shape {sil.shape}")
    if sil.shape[0] != len(rig):
        raise DataError(
            f"got {sil.shape[0]} silhouettes for {len(rig)} cameras ({', '.join(rig.names)}); "
            "every camera needs one mask per frame"
        )
    for cam in rig:
        if (cam.height, cam.width) != sil.shape[1:]:
            raise DataError(
                f"camera {cam.name!r}: silhouette is {sil.shape[2]}x{sil.shape[1]} but the "
                f"calibration says {cam.width}x{cam.height}; fix the calibration image size"
            )
    return sil


def valid_view_mask(result: FrameResult, n: int) -> np.ndarray:
    """[N] bool of views that vote (``frame.valid_views``, all True when absent)."""
    vv = result.frame.valid_views
    if vv is None:
        return np.ones(n, dtype=bool)
    vv = np.asarray(vv, dtype=bool).ravel()
    if vv.size != n:
        raise DataError(f"frame.valid_views has {vv.size} entries for {n} cameras")
    return vv


def required_views(min_views: int | None, n_valid: int) -> int:
    """Number of valid views that must accept a voxel (clamped to 1..n_valid)."""
    if min_views is None:
        return n_valid
    return max(1, min(int(min_views), n_valid))


def pixel_lut(rig: CameraRig, points: np.ndarray, rounding: str = "nearest") -> np.ndarray:
    """[N,M] int32 flat pixel index ``row * W + col`` of each point [M,3] in each camera
    (lens distortion applied), -1 outside the image or behind the camera.

    ``rounding="nearest"``: the pixel containing the point. ``"floor"``: the top-left
    pixel of the 2x2 bilinear neighbourhood, inside when 0 <= u <= W-1 and 0 <= v <= H-1
    (Open3D's ``Image.FloatValueAt`` convention).
    """
    lut = np.empty((len(rig), len(points)), dtype=np.int32)
    for v, cam in enumerate(rig):
        uv = cam.project(points)
        px = np.full(len(points), -1, dtype=np.int64)
        if rounding == "nearest":
            inside = cam.in_image(uv)
            u = np.floor(uv[inside, 0] + 0.5).astype(np.int64)
            w = np.floor(uv[inside, 1] + 0.5).astype(np.int64)
        else:
            with np.errstate(invalid="ignore"):
                inside = ((uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1)
                          & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1))
            u = np.minimum(np.floor(uv[inside, 0]).astype(np.int64), cam.width - 2)
            w = np.minimum(np.floor(uv[inside, 1]).astype(np.int64), cam.height - 2)
        px[inside] = w * cam.width + u
        lut[v] = px
    return lut


@numba.njit(cache=True, nogil=True)
def keep_subset(flat: np.ndarray, views: np.ndarray, lut: np.ndarray, allowed: int,
                ids: np.ndarray) -> np.ndarray:
    """The ``ids`` (int64 [M], kept in order) that at most ``allowed`` of ``views``
    reject in ``flat`` (``carve_lut``'s test, over a subset of the voxels)."""
    sentinel = flat.shape[1] - 1
    out = np.empty(ids.shape[0], dtype=np.int64)
    n = 0
    for j in range(ids.shape[0]):
        i = ids[j]
        r = 0
        for k in range(views.shape[0]):
            v = views[k]
            p = lut[v, i]
            if not flat[v, p if p >= 0 else sentinel]:
                r += 1
                if r > allowed:
                    break
        if r <= allowed:
            out[n] = i
            n += 1
    return out[:n].copy()


@numba.njit(cache=True, nogil=True)
def carve_lut(flat: np.ndarray, views: np.ndarray, lut: np.ndarray, allowed: int,
              alive: np.ndarray) -> np.ndarray:
    """``VisualHull.carve``'s loop over the views, compiled: ascending flat ids (int64)
    of the voxels that at most ``allowed`` of ``views`` reject. One gather and
    compaction per view over the voxels still alive, fused (no temporaries).

    Args:
        flat: [N, H*W+1] bool per-view test masks with the "outside" sentinel last
            (``VisualHull._flat``).
        views: [K] the voting views, in the order they are tested.
        lut: [N,V] int32 pixel of each voxel in each view (-1: the sentinel).
        allowed: rejections a voxel may take.
        alive: [V] int64 work buffer.
    """
    n_vox = lut.shape[1]
    sentinel = flat.shape[1] - 1
    n = 0
    if allowed == 0:
        v = views[0]
        for i in range(n_vox):  # the first view over every voxel
            p = lut[v, i]
            if flat[v, p if p >= 0 else sentinel]:
                alive[n] = i
                n += 1
        for k in range(1, views.shape[0]):
            v = views[k]
            m = 0
            for j in range(n):
                i = alive[j]
                p = lut[v, i]
                if flat[v, p if p >= 0 else sentinel]:
                    alive[m] = i
                    m += 1
            n = m
            if n == 0:
                break
        return alive[:n].copy()
    rejects = np.zeros(n_vox, dtype=np.int64)
    for i in range(n_vox):
        alive[i] = i
    n = n_vox
    for k in range(views.shape[0]):
        v = views[k]
        m = 0
        for j in range(n):
            i = alive[j]
            p = lut[v, i]
            r = rejects[j] + (0 if flat[v, p if p >= 0 else sentinel] else 1)
            if r <= allowed:
                alive[m] = i
                rejects[m] = r
                m += 1
        n = m
        if n == 0:
            break
    return alive[:n].copy()


def _broad(ids: np.ndarray, shape: tuple[int, int, int], voxel: float) -> np.ndarray:
    """The ``ids`` (flat in a grid of ``shape``, ascending) in 26-connected pieces whose
    footprint (the floor columns they occupy, ``voxel`` metres square) is at least
    ``HEAD_FOOTPRINT`` square metres."""
    from plugins.reconstruction.components import label_grid

    if ids.size == 0:
        return ids
    grid = np.zeros(shape, dtype=bool)
    grid.reshape(-1)[ids] = True
    lab = label_grid(grid, 26)[0].reshape(-1)[ids].astype(np.int64)
    columns = shape[0] * shape[1]
    pairs = np.unique(lab * columns + ids // shape[2])  # C order: (i * Y + j) * Z + k
    area = np.bincount(pairs // columns) * voxel ** 2
    return ids[area[lab] >= HEAD_FOOTPRINT]


class VisualHull(ReconstructionStage):
    """Shape from silhouettes by LUT gather (see the module docstring).

    Args:
        resolution: voxels per axis, int or [X,Y,Z] (default 64^3, as in the paper).
        bounds: [[xmin,ymin,zmin],[xmax,ymax,zmax]] metres; None = the dataset's volume.
        outside: "reject" (default: a camera rejects voxels projecting outside its image,
            the classical hull; right when every camera sees the whole volume) or "keep"
            (it does not; for rigs whose cameras each see part of the volume, together
            with ``min_views``).
        min_views: a voxel survives if at least this many valid views accept it, i.e.
            at most ``N_valid - min_views`` reject it; None = all valid views must accept.
            Views with ``frame.valid_views == False`` never vote.
        dilate_px: dilate each silhouette by this many pixels before the test (0 = off).
        test: "bilinear" (default: any of the 2x2 pixels around the centre's projection
            in the mask), "center" (the pixel of the voxel centre) or "corners" (any
            corner in the mask, Open3D's rule).
        kernels: "numba" (``carve_lut``: the gathers of the center and bilinear tests
            and their compaction in one compiled pass per view; the same voxels) or
            "numpy" (the reference; the corners test always).
        tolerate: views that may reject a voxel when their outline encloses it (the
            mask closed by a disc of radius ``tolerate_close`` times the image diagonal
            and its holes up to ``tolerate_holes`` of the image area filled): a person's
            colours that match the background behind him leave holes in one view's mask
            that would carve his body away; 0 = off (every rejection counts); "auto":
            1 when the silhouettes are estimated (any silhouette plugin but ``given``),
            the rig has at least ``AUTO_TOLERATE_VIEWS`` cameras and the source is a
            take (offline), else 0 (given masks have no such holes; with fewer views
            the hull is fat already; a live frame cannot spare the outlines' time).
        tolerate_where: ``everywhere`` (every voxel may take the ``tolerate`` misses) or
            ``truncated``: a 26-connected component of the tolerant hull takes its
            tolerant voxels only where the strict hull cuts it into parts (of at least
            ``MIN_PART_VOXELS``) one above the other (over a common footprint, starting
            ``STACKED_DZ`` apart): a body whose middle one view's holes carved away;
            elsewhere the strict hull stays.
        tolerate_heads: with ``tolerate_where: truncated``, also the space just above
            each standing person's top (``_heads``) takes the ``tolerate`` misses, from
            the raw masks (no outline needed): a head one view lost to the wall behind.
    """

    def __init__(
        self,
        resolution: int | list[int] = 64,
        bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
        outside: Literal["keep", "reject"] = "reject",
        min_views: int | None = None,
        dilate_px: int = 0,
        test: Literal["center", "bilinear", "corners"] = "bilinear",
        kernels: Literal["numba", "numpy"] = "numba",
        tolerate: int | Literal["auto"] = "auto",
        tolerate_close: float = 0.01,
        tolerate_holes: float = 0.01,
        tolerate_where: Literal["everywhere", "truncated"] = "truncated",
        tolerate_heads: bool = True,
    ) -> None:
        super().__init__()
        if outside not in OUTSIDE_MODES:
            raise ConfigError(f"reconstruction.outside must be one of {OUTSIDE_MODES}, "
                              f"got {outside!r}")
        if min_views is not None and int(min_views) < 1:
            raise ConfigError(f"reconstruction.min_views must be >= 1 or null, got {min_views}")
        if test not in TESTS:
            raise ConfigError(f"reconstruction.test must be one of {TESTS}, got {test!r}")
        if int(dilate_px) < 0:
            raise ConfigError(f"reconstruction.dilate_px must be >= 0, got {dilate_px}")
        if kernels not in ("numba", "numpy"):
            raise ConfigError(f"reconstruction.kernels must be numba or numpy, got {kernels!r}")
        if tolerate != "auto" and (not isinstance(tolerate, (int, np.integer))
                                   or int(tolerate) < 0):
            raise ConfigError(f"reconstruction.tolerate must be an integer >= 0 or auto, "
                              f"got {tolerate!r}")
        if float(tolerate_close) < 0 or float(tolerate_holes) < 0:
            raise ConfigError("reconstruction.tolerate_close and tolerate_holes must be "
                              f">= 0, got {tolerate_close}, {tolerate_holes}")
        if tolerate_where not in TOLERATE_WHERE:
            raise ConfigError(f"reconstruction.tolerate_where must be one of "
                              f"{TOLERATE_WHERE}, got {tolerate_where!r}")
        self.tolerate_where = tolerate_where
        self.tolerate_heads = bool(tolerate_heads)
        self.kernels = kernels
        self.tolerate_config = tolerate
        self.tolerate = 0 if tolerate == "auto" else int(tolerate)
        self.tolerate_close = float(tolerate_close)
        self.tolerate_holes = float(tolerate_holes)
        self.shape = grid_shape(resolution)
        self.bounds = None if bounds is None else np.asarray(bounds, dtype=np.float64)
        self.outside = outside
        self.min_views = None if min_views is None else int(min_views)
        self.dilate_px = int(dilate_px)
        self.test = test

    @property
    def _compiled(self) -> bool:
        """The compiled kernels carve (they cover the center and bilinear tests)."""
        return self.kernels == "numba" and self.test != "corners"

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        if self.tolerate_config == "auto":
            # offline only (``info.frame`` set): the outlines cost ~1.4 ms a view
            # (640x480), more than a live frame can spare
            estimated = info.plugins.get("silhouette", "given") != "given"
            self.tolerate = int(estimated and len(rig) >= AUTO_TOLERATE_VIEWS
                                and info.frame is not None)
        bounds = self.bounds if self.bounds is not None else info.bounds
        self.origin, self.voxel_size, self.shape = grid_geometry(bounds, self.shape)
        # [V,3] int32 voxel indices in C order, so a flat voxel id indexes them directly
        self.ijk = np.indices(self.shape, dtype=np.int32).reshape(3, -1).T.copy()
        self.lut = pixel_lut(rig, self.origin + (self.ijk + 0.5) * self.voxel_size,
                             "floor" if self.test == "bilinear" else "nearest")
        if self.test == "corners":
            X, Y, Z = self.shape
            lattice = np.indices((X + 1, Y + 1, Z + 1)).reshape(3, -1).T
            self.clut = pixel_lut(rig, self.origin + lattice * self.voxel_size, "floor")
            i, j, k = self.ijk.T.astype(np.int64)
            self._cbase = (i * (Y + 1) + j) * (Z + 1) + k  # corner (i,j,k) of each voxel
            d = np.indices((2, 2, 2)).reshape(3, -1)
            self._coffs = (d[0] * (Y + 1) + d[1]) * (Z + 1) + d[2]  # [8] to the others
        # per-view flat mask buffer with one sentinel at the end: LUT index -1 reads it,
        # so "outside the image" costs nothing in the hot loop
        hw = (rig[0].height * rig[0].width) if len(rig) else 0
        self._flat = np.zeros((len(rig), hw + 1), dtype=bool)
        self._flat[:, -1] = self.outside == "keep"
        self._alive: np.ndarray | None = None  # carve_lut's work buffer
        self._kernel = (
            cv2.getStructuringElement(
                cv2.MORPH_ELLIPSE, (2 * self.dilate_px + 1, 2 * self.dilate_px + 1)
            )
            if self.dilate_px
            else None
        )

    def empty(self) -> VoxelVolume:
        return VoxelVolume(self.origin, self.voxel_size, self.shape, np.zeros((0, 3), np.int32))

    def carve(self, silhouettes: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Flat ids (int64 [M], ascending) of the voxels that survive.

        Args:
            silhouettes: [N,H,W] bool, already validated.
            valid: [N] bool, views that vote.
        """
        views = np.flatnonzero(valid)
        need = required_views(self.min_views, len(views))
        allowed = len(views) - need  # rejections a voxel may take
        if len(views) == 0:
            return np.zeros(0, dtype=np.int64)
        if self.tolerate == 0:
            return self._carve(silhouettes, views, allowed)
        # a view may miss a voxel only where its outline encloses it: carve with the
        # closed, hole-filled masks, then allow ``tolerate`` more rejections by the masks
        ids = self._carve(np.stack([self._outline(silhouettes[v]) if valid[v] else
                                    silhouettes[v] for v in range(len(silhouettes))]),
                          views, allowed)
        if ids.size == 0:
            return ids
        self._load(silhouettes, views)
        if self._compiled:
            tol = keep_subset(self._flat, views, self.lut, allowed + self.tolerate, ids)
            strict = None if self.tolerate_where == "everywhere" else \
                keep_subset(self._flat, views, self.lut, allowed, tol)
        else:
            rejects = np.zeros(ids.size, dtype=np.int64)
            for v in views:
                rejects += ~self._accept(v, ids)
            tol = ids[rejects <= allowed + self.tolerate]
            strict = ids[rejects <= allowed]
        if self.tolerate_where == "everywhere":
            return tol
        out = self._truncated(strict, tol)
        return self._heads(out, views, allowed) if self.tolerate_heads else out

    def _heads(self, ids: np.ndarray, views: np.ndarray, allowed: int) -> np.ndarray:
        """Flat ids (ascending): ``ids`` plus the voxels of the space just above each
        standing person's top (``plates.cap_grid``, ``HEAD_CAPS``) that at most
        ``allowed + tolerate`` of the raw masks in ``_flat`` reject: a head whose colours
        match the wall behind it in one view is a notch in that view's outline, which no
        closing encloses, and the hull would end at the chin. Repeated from the new top
        (at most ``HEAD_PASSES`` times) while it adds voxels: a striped top that matches
        the wall in one view cuts the body in slices, and the first cap only bridges the
        lowest gap. Each pass keeps the 26-connected pieces of what it adds whose
        footprint is at least ``HEAD_FOOTPRINT``: a lost head, or a band of a torso; the
        tolerance's slack around a head that is there (the hull of all views but one is
        wider) comes as thin shells on its sides, which would shift the face."""
        if ids.size == 0:
            return ids
        X, Y, Z = self.shape
        zs = (np.arange(Z) + 0.5) * self.voxel_size  # origin z is the floor
        # the floor columns around the hull only: caps reach ``grow`` beyond it
        pad = round(HEAD_CAPS[3] / self.voxel_size) + 2
        ij = self.ijk[ids, :2]
        (i0, j0), (i1, j1) = np.maximum(ij.min(0) - pad, 0), np.minimum(ij.max(0) + pad + 1,
                                                                        (X, Y))
        sub = (int(i1 - i0), int(j1 - j0), Z)
        glob = ((np.arange(i0, i1)[:, None, None] * Y + np.arange(j0, j1)[None, :, None]) * Z
                + np.arange(Z)[None, None, :]).reshape(-1)  # sub-grid flat id -> flat id
        grid = np.zeros(sub, dtype=bool)
        i, j, k = self.ijk[ids].T
        grid[i - i0, j - j0, k] = True
        flat = grid.reshape(-1)
        for _ in range(HEAD_PASSES):
            cand = np.flatnonzero(cap_grid(grid, zs, self.voxel_size, HEAD_CAPS).reshape(-1)
                                  & ~flat)
            if cand.size == 0:
                break
            cand_ids = glob[cand]
            if self._compiled:
                ok = np.isin(cand_ids, keep_subset(self._flat, views, self.lut,
                                                   allowed + self.tolerate, cand_ids))
            else:
                rejects = np.zeros(cand.size, dtype=np.int64)
                for v in views:
                    rejects += ~self._accept(v, cand_ids)
                ok = rejects <= allowed + self.tolerate
            head = _broad(cand[ok], sub, self.voxel_size)
            if head.size == 0:
                break
            flat[head] = True
        return np.sort(glob[np.flatnonzero(flat)])

    def _truncated(self, strict: np.ndarray, tol: np.ndarray) -> np.ndarray:
        """Flat ids (ascending): ``strict`` [M] plus the voxels of each component of the
        tolerant hull ``tol`` [K] (a superset) that the strict hull cuts in two, one part
        above the other: a body whose middle one view's holes carved away (its upper
        part, cut off from the legs, would go to whoever's blobs are nearest)."""
        import cc3d

        if tol.size == 0 or tol.size == strict.size:
            return strict
        grid = np.zeros(self.shape, dtype=np.uint8)
        grid.reshape(-1)[tol] = 1
        lab = cc3d.connected_components(grid, connectivity=26).reshape(-1)
        grid[:] = 0
        grid.reshape(-1)[strict] = 1
        sub = cc3d.connected_components(grid, connectivity=26).reshape(-1)
        comp_of = lab[strict]  # the tolerant component of each strict voxel
        rescue = []
        for comp in np.unique(comp_of):
            parts = strict[comp_of == comp]
            part_of = sub[parts]
            ids, counts = np.unique(part_of, return_counts=True)
            big = ids[counts >= MIN_PART_VOXELS]
            if len(big) < 2:
                continue
            boxes = [(q.min(0), q.max(0))
                     for q in (self.ijk[parts[part_of == b]] for b in big)]
            if any(np.all(lo_a[:2] <= hi_b[:2]) and np.all(lo_b[:2] <= hi_a[:2])
                   and abs(int(lo_a[2]) - int(lo_b[2])) * self.voxel_size >= STACKED_DZ
                   for (lo_a, hi_a), (lo_b, hi_b) in itertools.combinations(boxes, 2)):
                rescue.append(int(comp))
        if not rescue:
            return strict
        return np.union1d(strict, tol[np.isin(lab[tol], rescue)])

    def _outline(self, mask: np.ndarray) -> np.ndarray:
        """[H,W] bool: ``mask`` closed and its holes filled (the ``tolerate`` sizes)."""
        h, w = mask.shape
        # kernels numba: the closing near the foreground only and the holes' areas by a
        # compiled kernel (``clean_mask``'s compiled path: the same mask)
        return clean_mask(mask, 0, max(1, round(self.tolerate_close * np.hypot(h, w))),
                          max(1, round(self.tolerate_holes * h * w)), 0,
                          kernels=self.kernels).astype(bool)

    def _load(self, silhouettes: np.ndarray, views: np.ndarray) -> np.ndarray:
        """Fill the test buffers ``_flat`` of ``views`` from ``silhouettes``; [K] the set
        pixels of each."""
        hw = self._flat.shape[1] - 1
        for v in views:
            m = silhouettes[v]
            if self._kernel is not None:
                m = cv2.dilate(m.view(np.uint8), self._kernel).view(bool)
            if self._compiled and self.test == "bilinear":  # straight into the buffer
                cv2.dilate(m.view(np.uint8), _BOX2, anchor=(0, 0),
                           dst=self._flat[v, :hw].view(np.uint8).reshape(m.shape))
                continue
            if self.test in ("corners", "bilinear"):
                # bilinear lookup > 0 <=> any of the 2x2 pixels right/below is set
                m = cv2.dilate(m.view(np.uint8), _BOX2, anchor=(0, 0)).view(bool)
            self._flat[v, :hw] = m.reshape(-1)
        return np.array([np.count_nonzero(self._flat[v, :hw]) for v in views])

    def _carve(self, silhouettes: np.ndarray, views: np.ndarray, allowed: int) -> np.ndarray:
        """``carve`` of ``views`` (non-empty) with ``allowed`` rejections per voxel."""
        area = self._load(silhouettes, views)
        if not area.any():
            return np.zeros(0, dtype=np.int64)  # nothing seen anywhere: nothing there
        # views with the smallest masks first: they reject the most voxels early
        views = views[np.argsort(area, kind="stable")]
        if self._compiled:
            if self._alive is None:
                self._alive = np.empty(self.lut.shape[1], dtype=np.int64)
            return carve_lut(self._flat, views, self.lut, int(allowed), self._alive)
        alive: np.ndarray | None = None
        rejects: np.ndarray | None = None
        for v in views:
            ok = self._accept(v, alive)
            if allowed == 0:
                alive = np.flatnonzero(ok) if alive is None else alive[ok]
            else:
                if alive is None:
                    alive = np.arange(ok.size, dtype=np.int64)
                    rejects = np.zeros(ok.size, dtype=np.uint8)
                rejects = rejects + ~ok  # type: ignore[operator]
                keep = rejects <= allowed
                alive, rejects = alive[keep], rejects[keep]
            if alive.size == 0:
                break
        return alive  # type: ignore[return-value]

    def _accept(self, v: int, alive: np.ndarray | None) -> np.ndarray:
        """bool per voxel (all when ``alive`` is None, else the ``alive`` ids): view v
        accepts it."""
        flat = self._flat[v]
        if self.test in ("center", "bilinear"):
            return flat.take(self.lut[v] if alive is None else self.lut[v].take(alive))
        if alive is None:  # dense: OR the 8 corner shifts of the lattice
            c = flat.take(self.clut[v]).reshape(tuple(n + 1 for n in self.shape))
            ok = np.zeros(self.shape, dtype=bool)
            for di in (0, 1):
                for dj in (0, 1):
                    for dk in (0, 1):
                        ok |= c[di : di + self.shape[0], dj : dj + self.shape[1],
                                dk : dk + self.shape[2]]
            return ok.reshape(-1)
        ids = self._cbase.take(alive)[:, None] + self._coffs
        return flat.take(self.clut[v].take(ids)).any(axis=1)

    def __call__(self, result: FrameResult) -> VoxelVolume:
        sil = check_silhouettes(self.rig, result.silhouettes).astype(bool, copy=False)
        valid = valid_view_mask(result, len(self.rig))
        alive = self.carve(sil, valid)
        return VoxelVolume(self.origin, self.voxel_size, self.shape, self.ijk[alive])


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add(
        "reconstruction",
        "visual_hull",
        VisualHull,
        "visual hull: voxel-centre LUT per camera, carved by gather + AND (64^3 default)",
    )
