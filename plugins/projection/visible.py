"""Occlusion-aware per-person masks: each silhouette pixel goes to the person whose voxel
its camera ray meets first.

Per frame, the exposed faces of the occupied voxels become a triangle mesh (two
triangles per face, each tagged with its voxel; each face drawn ``inset`` of a voxel inside
its voxel) and the ray of every silhouette pixel where two people's projections overlap is
cast into it with Open3D's ``RaycastingScene``, so visibility is exact per pixel, not
per splatted disc. A pixel takes the labels of the first voxel its ray hits: the primary
label, and the secondary one too for a voxel that belongs to both people, so the masks
of one view overlap only on such dual-labelled voxels. A silhouette pixel whose ray
misses every voxel (the hull's outline is a voxel staircase) takes the labels of the
nearest hit pixel within ``fill_px`` pixels, or stays unassigned beyond that.
Without silhouettes, every pixel of the people's projected boxes is cast and the masks
are the hits.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import cv2
import numpy as np

from framework.data import Segmentation, VoxelVolume
from framework.errors import ConfigError
from framework.geometry import Camera, CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, ProjectionStage, SequenceInfo
from plugins.projection import kernels as kern

# ``kern.view_crop``'s silhouettes argument when there are none (not read)
_NO_SILHOUETTES = np.zeros((1, 1, 1), dtype=bool)

# (axis, side) of the six faces of a voxel; each face's four corners as offsets on the
# voxel-corner lattice, in order around the face
_FACES: tuple[tuple[int, int, np.ndarray], ...] = tuple(
    (axis, side, np.array(corners, dtype=np.int64))
    for axis, side, corners in (
        (0, 1, [(1, 0, 0), (1, 1, 0), (1, 1, 1), (1, 0, 1)]),
        (0, 0, [(0, 0, 0), (0, 0, 1), (0, 1, 1), (0, 1, 0)]),
        (1, 1, [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)]),
        (1, 0, [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)]),
        (2, 1, [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]),
        (2, 0, [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 0, 0)]),
    )
)


def surface_mesh(volume: VoxelVolume, inset: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exposed faces of the occupied voxels as triangles, each face moved ``inset``
    voxel edges into its voxel (0 = the cubes' own faces).

    Returns:
        vertices [4F,3] float32 world positions (metres) of the F faces' corners,
        triangles [2F,3] uint32 into them, and voxel [2F] int64: the row of
        ``volume.indices`` each triangle belongs to. Empty volume: empty arrays.
    """
    if len(volume) == 0:
        return (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32),
                np.zeros(0, np.int64))
    lo, hi = volume.box()
    size = hi - lo
    local = (volume.indices - lo).astype(np.int64)
    # row of each occupied voxel on a grid padded by one empty voxel on every side
    rows = np.full(tuple(size + 2), -1, dtype=np.int64)
    rows[local[:, 0] + 1, local[:, 1] + 1, local[:, 2] + 1] = np.arange(len(local))
    occ = rows >= 0
    inner = occ[1:-1, 1:-1, 1:-1]
    quads, owner = [], []
    for axis, side, corners in _FACES:
        sl = [slice(1, -1)] * 3
        sl[axis] = slice(2, None) if side else slice(0, -2)
        ijk = np.argwhere(inner & ~occ[tuple(sl)])
        if len(ijk) == 0:
            continue
        quad = (ijk[:, None, :] + corners[None]).astype(np.float64)  # [F,4,3] voxel units
        quad[..., axis] += -inset if side else inset
        quads.append(quad.reshape(-1, 3))
        owner.append(rows[ijk[:, 0] + 1, ijk[:, 1] + 1, ijk[:, 2] + 1])
    first = np.arange(sum(len(q) for q in quads) // 4, dtype=np.int64) * 4
    triangles = np.concatenate([np.stack([first, first + 1, first + 2], 1),
                                np.stack([first, first + 2, first + 3], 1)])
    vertices = volume.origin + (np.concatenate(quads) + lo) * volume.voxel_size
    rows_of = np.concatenate(owner)
    return (vertices.astype(np.float32), triangles.astype(np.uint32),
            np.concatenate([rows_of, rows_of]))


def _crossing(scene, rays: np.ndarray, owner: np.ndarray, labels: np.ndarray,
              primary: np.ndarray) -> np.ndarray:
    """int [K]: a person other than ``primary[k]`` whose voxels the ray rays[k] crosses
    (the lowest such id), 0 = none.

    Only there can the person seen first hide another, so only there the colour
    refinement may relabel far from the boundary between the two people's pixels (a
    person mostly hidden shows through gaps narrower than a voxel, e.g. between the
    front person's arm and torso, that the hull fills).
    """
    import open3d as o3d

    lx = scene.list_intersections(o3d.core.Tensor(rays))
    ray_ids = lx["ray_ids"].numpy().astype(np.int64)
    lab = labels[owner[lx["primitive_ids"].numpy().astype(np.int64)]].astype(np.int64)
    seen = np.zeros((len(rays), int(labels.max(initial=0)) + 1), dtype=bool)
    seen[ray_ids, lab] = True
    seen[np.arange(len(rays)), primary] = False
    seen[:, 0] = False
    return np.where(seen.any(axis=1), seen.argmax(axis=1), 0)


def _person_boxes(cam: Camera, centers: np.ndarray, member: dict[int, np.ndarray],
                  pad: int) -> dict[int, tuple[int, int, int, int]]:
    """{person: (x0, y0, x1, y1)} pixel box (exclusive end, clipped to the image) of each
    person's voxel centres [M,3] in ``cam``, grown by ``pad`` pixels; persons with no
    voxel in view are left out."""
    uv, depth = cam.project_with_depth(centers)
    ok = cam.in_image(uv)
    out = {}
    for p, m in member.items():
        sel = ok & m
        if not sel.any():
            continue
        q = uv[sel]
        x0, y0 = np.floor(q.min(axis=0)).astype(int) - pad
        x1, y1 = np.ceil(q.max(axis=0)).astype(int) + pad + 1
        out[p] = (max(x0, 0), max(y0, 0), min(x1, cam.width), min(y1, cam.height))
    return out


class Visible(ProjectionStage):
    """Per-pixel visibility by ray casting into the voxel surface (module docstring).

    A silhouette pixel that lies in the projected box of one person only is that
    person's without a ray: only pixels where two people's boxes overlap can be
    occluded, so only those are cast (without silhouettes, every box pixel is).

    Args:
        inset: each exposed voxel face is cast this share of a voxel edge inside its
            voxel. A voxel is occupied when its centre projects into every silhouette,
            so its full cube overstates the hull by up to half a voxel, and in a view
            where one person stands in front, that overstatement covers the other.
        fill_px: a silhouette pixel whose ray misses the voxels takes the labels of the
            nearest hit pixel up to this many pixels away; 0 = hits only.
        refine: relabel the pixels along the boundary between two people in a view, and
            the pixels whose rays cross both people's voxels, by a binary graph cut on
            colour (each person's colour histogram, pooled over all views from their
            pixels away from any other person's) with a contrast-sensitive smoothness
            term: the voxel staircase and the hull's excess misplace that boundary by up
            to a voxel's footprint, and fill gaps through which a hidden person shows.
        band_px: the boundary band that ``refine`` may relabel, pixels on either side.
        colour_weight: weight of the colour term (negative log-likelihood, nats).
        prior_weight: cost of giving a pixel another label than its ray's.
        smooth: weight of the contrast-sensitive Potts term between 4-neighbours.
        bins: colour histogram bins per RGB channel.
        kernels: ``numba`` = compiled ray cast and per-pixel steps (``kernels.py``);
            ``numpy`` = the vectorised numpy / Open3D reference the tests compare it to.
        threads: views processed side by side by the ``numba`` path (its kernels release
            the GIL); 1 = in the calling thread.
    """

    def __init__(self, inset: float = 0.4, fill_px: float = 8.0, refine: bool = True,
                 band_px: int = 20,
                 colour_weight: float = 1.0, prior_weight: float = 1.0,
                 smooth: float = 4.0, bins: int = 16,
                 kernels: Literal["numba", "numpy"] = "numba", threads: int = 2) -> None:
        super().__init__()
        if kernels not in ("numba", "numpy"):
            raise ConfigError(f"projection.kernels must be numba or numpy, got {kernels!r}")
        if threads < 1:
            raise ConfigError(f"projection.threads must be >= 1, got {threads}")
        if not 0 <= inset < 0.5:
            raise ConfigError(f"projection.inset must be in [0, 0.5) voxels, got {inset}")
        if fill_px < 0:
            raise ConfigError(f"projection.fill_px must be >= 0 pixels, got {fill_px}")
        if band_px < 1:
            raise ConfigError(f"projection.band_px must be >= 1 pixel, got {band_px}")
        if not 2 <= bins <= 64:
            raise ConfigError(f"projection.bins must be in 2..64, got {bins}")
        self.inset = float(inset)
        self.fill_px = float(fill_px)
        self.refine = bool(refine)
        self.band_px = int(band_px)
        self.colour_weight = float(colour_weight)
        self.prior_weight = float(prior_weight)
        self.smooth = float(smooth)
        self.bins = int(bins)
        self.kernels = kernels
        self.threads = int(threads)
        self._pool: ThreadPoolExecutor | None = None

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        self._normalised: dict[int, np.ndarray] = {}

    def _directions_crop(self, v: int, px: np.ndarray, x0: int, y0: int) -> np.ndarray:
        """``_directions(v, px + (x0, y0))``; in an undistorted view, R^T (x, y, 1) by one
        kernel (``kern.pixel_directions``: the same float operations), normalised as
        there."""
        cam = self.rig[v]
        if cam.has_distortion:
            return self._directions(v, px + (x0, y0))
        d = kern.pixel_directions(px, int(x0), int(y0), cam.K, cam.R.astype(np.float32))
        return d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]

    def _directions(self, v: int, px: np.ndarray) -> np.ndarray:
        """Unit world ray directions [K,3] float32 of pixels px [K,2] (x, y) of view v."""
        cam = self.rig[v]
        if cam.has_distortion:
            table = self._normalised.get(v)
            if table is None:  # undistorted normalised coordinates of every pixel, once
                grid = np.stack(np.meshgrid(np.arange(cam.width), np.arange(cam.height)),
                                -1).reshape(-1, 1, 2).astype(np.float64)
                und = cv2.undistortPoints(grid, cam.K, cam.dist)
                table = und.reshape(cam.height, cam.width, 2).astype(np.float32)
                self._normalised[v] = table
            xy = table[px[:, 1], px[:, 0]]
        else:
            K = cam.K
            xy = np.empty((len(px), 2), np.float32)
            xy[:, 1] = (px[:, 1] - K[1, 2]) / K[1, 1]
            xy[:, 0] = (px[:, 0] - K[0, 2] - K[0, 1] * xy[:, 1]) / K[0, 0]
        R = cam.R.astype(np.float32)
        d = xy[:, :1] * R[0] + xy[:, 1:] * R[1] + R[2]  # R^T (x, y, 1)
        return d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]

    def __call__(self, result: FrameResult) -> dict[int, np.ndarray]:
        return self.masks(result.volume, result.segmentation, result.silhouettes,
                          result.frame.images)

    def masks(self, volume: VoxelVolume, segmentation: Segmentation,
              silhouettes: np.ndarray | None = None,
              images: np.ndarray | None = None) -> dict[int, np.ndarray]:
        """{person: [N,H,W] bool} visible masks (module docstring).

        Args:
            volume, segmentation: the labelled voxels.
            silhouettes: optional [N,H,W] bool, the pixels to label.
            images: optional [N,H,W,3] uint8, for ``refine`` (skipped without them).
        """
        if self.kernels == "numba":
            return self._masks_compiled(volume, segmentation, silhouettes, images)
        return self._masks_reference(volume, segmentation, silhouettes, images)

    def _blank(self, segmentation: Segmentation
               ) -> tuple[CameraRig, int, tuple[int, int, int], tuple[int, ...],
                          dict[int, np.ndarray]]:
        """(rig, views, mask shape [N,H,W], persons, {person: all-False mask}): what
        both mask paths start from."""
        rig = self.rig
        n = len(rig)
        shape = (n, rig[0].height, rig[0].width) if n else (0, 0, 0)
        persons = tuple(segmentation.persons)
        return rig, n, shape, persons, {p: np.zeros(shape, dtype=bool) for p in persons}

    def _masks_reference(self, volume: VoxelVolume, segmentation: Segmentation,
                         silhouettes: np.ndarray | None,
                         images: np.ndarray | None) -> dict[int, np.ndarray]:
        """``masks`` by vectorised numpy and Open3D's ray casting (``kernels: numpy``)."""
        rig, n, shape, persons, out = self._blank(segmentation)
        if len(volume) == 0 or n == 0 or not persons:
            return out
        centers = volume.centers
        member = {p: segmentation.members(p) for p in persons}
        # per view: the crop of all persons' boxes, each pixel's label, the pixels to cast
        views = []
        for v, cam in enumerate(rig):
            boxes = _person_boxes(cam, centers, member, 2)
            if not boxes:
                continue
            b = np.array(list(boxes.values()))
            x0, y0 = b[:, :2].min(axis=0)
            x1, y1 = b[:, 2:].max(axis=0)
            cover = np.zeros((y1 - y0, x1 - x0), dtype=np.int32)  # boxes covering a pixel
            lab = np.zeros((y1 - y0, x1 - x0), dtype=np.int16)
            for p, (a0, c0, a1, c1) in boxes.items():
                cover[c0 - y0:c1 - y0, a0 - x0:a1 - x0] += 1
                lab[c0 - y0:c1 - y0, a0 - x0:a1 - x0] = p
            if silhouettes is None:  # nothing to label wholesale: every box pixel is cast
                lab[:] = 0
                cast = cover > 0
            else:
                inside = silhouettes[v, y0:y1, x0:x1]
                lab[~inside | (cover != 1)] = 0
                cast = inside & (cover > 1)
            yy, xx = np.nonzero(cast)
            views.append((v, (x0, y0, x1, y1), lab, np.stack([xx, yy], 1)))
        rays = [np.zeros((0, 6), np.float32)]
        for v, (x0, y0, _, _), _, px in views:
            r = np.empty((len(px), 6), np.float32)
            r[:, :3] = rig[v].center.astype(np.float32)
            r[:, 3:] = self._directions(v, px + (x0, y0))
            rays.append(r)
        rays = np.concatenate(rays)
        primary = second = ambiguous = None
        if len(rays):
            import open3d as o3d

            vertices, triangles, owner = surface_mesh(volume, self.inset)
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
            prim = scene.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy()
            got = prim != np.iinfo(np.uint32).max  # Open3D's INVALID_ID
            row = np.where(got, owner[np.where(got, prim, 0).astype(np.int64)], 0)
            primary = np.where(got, segmentation.labels[row], 0)
            if segmentation.secondary is not None:
                second = np.where(got, segmentation.secondary[row], 0)
            if self.refine and images is not None and silhouettes is not None:
                ambiguous = _crossing(scene, rays, owner, segmentation.labels, primary)
        start = 0
        done = []  # (view, box, crops, cast, ambiguous) after the rays and the fill
        for v, (x0, y0, x1, y1), lab, px in views:
            k = len(px)
            crops = {p: (lab == p).astype(np.uint8) for p in persons}
            amb = np.zeros(lab.shape, dtype=np.int16)  # person crossed behind the first
            if k:
                hit = primary[start:start + k]
                sec = None if second is None else second[start:start + k]
                if ambiguous is not None:
                    amb[px[:, 1], px[:, 0]] = ambiguous[start:start + k]
                start += k
                for p in persons:
                    sel = hit == p
                    if sec is not None:
                        sel |= sec == p
                    crops[p][px[sel, 1], px[sel, 0]] = 1
            if silhouettes is not None and self.fill_px > 0:
                taken = np.zeros(crops[persons[0]].shape, dtype=bool)
                for m in crops.values():
                    taken |= m.astype(bool)
                yy, xx = np.nonzero(silhouettes[v, y0:y1, x0:x1] & ~taken)
                self._fill(crops, np.stack([xx, yy], 1), persons)
            done.append((v, (x0, y0, x1, y1), crops, k > 0, amb))
        if self.refine and images is not None and silhouettes is not None and len(persons) > 1:
            self._refine_all(done, images, persons)
        for v, (x0, y0, x1, y1), crops, _, _ in done:
            for p in persons:
                out[p][v, y0:y1, x0:x1] = crops[p].astype(bool)
        return out

    def _masks_compiled(self, volume: VoxelVolume, segmentation: Segmentation,
                        silhouettes: np.ndarray | None,
                        images: np.ndarray | None) -> dict[int, np.ndarray]:
        """``masks`` with the compiled kernels (``kernels: numba``): the steps of
        ``_masks_reference``, each view's rays cast on their own by ``kern.cast_rays_grid``
        (views on ``threads`` threads) and the per-pixel refinement steps compiled."""
        t0 = time.perf_counter()
        rig, n, shape, persons, out = self._blank(segmentation)
        if len(volume) == 0 or n == 0 or not persons:
            return out
        refine = self.refine and images is not None and silhouettes is not None
        lo, hi = volume.box()
        local = (volume.indices - lo).astype(np.int64)
        rows, faces = kern.voxel_grid(local, (hi - lo).astype(np.int64))
        secondary = (np.zeros_like(segmentation.labels) if segmentation.secondary is None
                     else segmentation.secondary.astype(np.int16))
        pers = np.array(persons, np.int64)
        scene = (volume.centers, segmentation.labels, secondary, pers, rows,
                 kern.face_grid(local, faces, rows.shape),
                 kern.label_boxes(local, segmentation.labels, pers),
                 volume.origin + (lo - 1) * volume.voxel_size,
                 float(volume.voxel_size))
        colour = refine and len(persons) > 1

        def view(v: int) -> tuple | None:
            # a view's rays and fill, then (while its crops are in cache) its share of
            # the colour histograms (``_colours_compiled``)
            d = self._view_compiled(v, scene, silhouettes, refine)
            if d is None:
                return None
            return d, (self._colours_compiled(d, images, persons) if colour else None)

        t1 = time.perf_counter()
        both = [dc for dc in self._map(view, list(range(n))) if dc is not None]
        done = [d for d, _ in both]
        t2 = t3 = time.perf_counter()
        if colour:
            # histograms pooled over all views (sums of counts: exact in any order), then
            # each view's graph cut on ``threads`` threads
            colours = [c for _, c in both]
            hist = 1.0 + sum(h for h, _ in colours)
            nll = -np.log(hist / hist.sum(axis=1, keepdims=True))
            cuts = [(d, c) for d, (_, c) in zip(done, colours, strict=True) if d[3] and c]
            t3 = time.perf_counter()
            self._map(lambda dc: self._refine_compiled(
                dc[0][2], *dc[1][:2], dc[0][4], images[dc[0][0], dc[0][1][1]:dc[0][1][3],
                                                       dc[0][1][0]:dc[0][1][2]],
                nll, persons, *dc[1][2:]), cuts)
        t4 = time.perf_counter()
        for v, (x0, y0, x1, y1), crops, _, _, _ in done:
            for k, p in enumerate(persons):
                out[p][v, y0:y1, x0:x1] = crops[k].view(np.bool_)  # 0/1 only: no copy
        t5 = time.perf_counter()
        # ms per step (wall clock: the views' steps run on ``threads`` threads; "rays"
        # includes each view's colour histograms, "colours" is their pooling)
        self.timings = {"setup": (t1 - t0) * 1e3, "rays": (t2 - t1) * 1e3,
                        "colours": (t3 - t2) * 1e3, "cut": (t4 - t3) * 1e3,
                        "write": (t5 - t4) * 1e3}
        return out

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_pool"] = None  # a thread pool does not pickle; a copy starts its own
        return state

    def _map(self, fn, items: list) -> list:
        """[fn(item)] in order, on ``threads`` threads when more than one."""
        if self.threads > 1 and len(items) > 1:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads)
            return list(self._pool.map(fn, items))
        return [fn(item) for item in items]

    def _view_compiled(self, v: int, scene: tuple, silhouettes: np.ndarray | None,
                       crossing: bool) -> tuple | None:
        """One view of ``_masks_compiled``: (view, box, crops [P,h,w] uint8, any ray cast,
        ambiguous [h,w] int16, its distinct positive labels ascending) after the rays and
        the fill; None when nobody is in view."""
        centers, labels, secondary, pers, rows, fgrid, boxes3d, grid_origin, size = scene
        cam = self.rig[v]
        # the persons' boxes, the crop spanning them, its wholesale labels and the pixels
        # to cast (``kern.view_crop``: the silhouette crop copied contiguous, so that the
        # row kernel's byte loops vectorise); amb: the person crossed behind the first
        box, crops, px, miss, amb = kern.view_crop(
            centers, labels, secondary, pers, cam.R, cam.t, cam.K, cam.dist, cam.width,
            cam.height, 2, _NO_SILHOUETTES if silhouettes is None else silhouettes, v,
            silhouettes is not None)
        if box[2] < 0:
            return None
        x0, y0, x1, y1 = box.tolist()
        if len(px):
            dirs = self._directions_crop(v, px, x0, y0)
            prim, sec, crossed = kern.cast_rays_grid(
                cam.center.astype(np.float32), dirs, grid_origin, size,
                rows, fgrid, labels, secondary, pers, boxes3d, self.inset, crossing)
            missed = kern.scatter_hits(crops, px, prim, sec, crossed, amb, pers)
            if len(missed):  # the missed pixels: off the boxes, and cast but not hit
                miss = np.concatenate([miss, missed])
            # the persons crossed behind: the distinct labels of amb, which only rays set
            behind = np.unique(crossed[crossed > 0])
        else:
            behind = np.zeros(0, np.int16)
        if silhouettes is not None and self.fill_px > 0 and len(miss):
            self._fill_compiled(crops, miss)
        return v, (x0, y0, x1, y1), crops, len(px) > 0, amb, behind

    def _fill_compiled(self, crops: np.ndarray, miss: np.ndarray) -> None:
        """``_fill`` on stacked crops [P,h,w] uint8 (miss [K,2], K >= 1): the same box,
        the same cv2 distance transforms (written into one [P,...] array), the same
        comparisons (``kern.fill_sources``, ``kern.fill_apply``)."""
        box, src = kern.fill_sources(crops, miss, int(np.ceil(self.fill_px)) + 1)
        dist = np.empty(src.shape, np.float32)
        for k in range(len(src)):
            cv2.distanceTransform(src[k], cv2.DIST_L2, 3, dst=dist[k])
        kern.fill_apply(crops, miss, box, dist, self.fill_px)

    def _colours_compiled(self, view: tuple, images: np.ndarray, persons: tuple[int, ...]
                          ) -> tuple[np.ndarray, tuple | None]:
        """The first loop of ``_refine_all`` for one view of the compiled path: this view's
        share of every person's colour histogram (hist [P,bins^3], counts) and, where two
        people meet, (single [P,h,w], dist [P,h,w], the persons in play in the
        reference's order) for ``_refine_compiled``; else None."""
        v, (x0, y0, x1, y1), crops, _, amb, crossed = view
        P = len(persons)
        hist = np.zeros((P, self.bins ** 3))
        single, own, spans = kern.owners_rows(crops)
        has = own[:, 1] > 0
        present = [p for k, p in enumerate(persons) if has[k]]
        behind = [int(p) for p in crossed if p not in present]
        if len(present) + len(behind) < 2:  # one person alone: all of it is sure
            img = images[v, y0:y1, x0:x1]
            for k in np.flatnonzero(has):  # its pixels lie in its own box
                r0, r1, c0, c1 = own[k].tolist()
                kern.colour_hist(img[r0:r1, c0:c1], single[k, r0:r1, c0:c1], self.bins,
                                 hist[k])
            return hist, None
        dist, windows = self._distances(single, own, has, spans)
        kern.sure_hists_rows(images[v], int(y0), int(x0), single, amb, dist, windows, has,
                             own, spans, float(self.band_px), self.bins, hist)
        return hist, (single, dist, tuple(present + behind), own, windows)

    def _distances(self, single: np.ndarray, own: np.ndarray, has: np.ndarray,
                   spans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """dist [P,h,w] float32: per person, cv2's 3x3 chamfer distance to its own pixels
        (``single[k]``), computed only in the window where another person's pixels lie near
        that person's (inf elsewhere, where it is left unwritten: no reader reads it
        there); and those windows [P,4] int64 (r0, r1, c0, c1; all 0 = none).

        Every use of these distances compares them with ``band_px`` at pixels of one
        person near another (``_refine_all``'s sure pixels, ``_refine``'s band), and a
        chamfer distance <= band_px comes from pixels within band_px / 0.955 (the chamfer's
        unit step) in each axis; so over a window grown by that reach, cv2's result is
        the full crop's wherever it is <= band_px, and above band_px elsewhere. Saves
        the crop-sized transforms of views where the people stand apart.

        Where person k's distance can be <= band_px at another person's pixel, that pixel
        lies in k's own-pixel box grown by the reach and in the hull of the others'
        own-pixel boxes; and a pixel of k's own that is within band_px of another person
        lies within the reach of such a pixel. So the window is that intersection, grown
        by the reach.
        """
        P, h, w = single.shape
        reach = int(self.band_px / 0.955) + 2
        if self.band_px <= kern.CHAMFER_EXACT_BAND:
            # the same windows, cv2's chamfer in exact integers in one kernel: the same
            # comparisons with band_px (``kern.chamfer_windows``)
            return kern.chamfer_windows(single, own, spans, has, reach)
        boxes = own.tolist()  # (r0, r1, c0, c1) of each person's own pixels
        # read only inside the windows (``kern.sure_hists_rows``,
        # ``kern.refine_band_win``): outside, inf, left unwritten
        dist = np.empty(single.shape, np.float32)
        windows = np.zeros((P, 4), np.int64)
        live = np.flatnonzero(has).tolist()
        for k in live:
            rest = [boxes[j] for j in live if j != k]
            if not rest:
                continue
            b = boxes[k]
            g = (b[0] - reach, b[1] + reach, b[2] - reach, b[3] + reach)
            r0 = max(g[0], min(b[0] for b in rest)) - reach
            r1 = min(g[1], max(b[1] for b in rest)) + reach
            c0 = max(g[2], min(b[2] for b in rest)) - reach
            c1 = min(g[3], max(b[3] for b in rest)) + reach
            r0, c0, r1, c1 = max(r0, 0), max(c0, 0), min(r1, h), min(c1, w)
            if r0 >= r1 or c0 >= c1:
                continue
            # the transform's input: 1 off the person's own pixels, 0 on them
            src = np.logical_not(single[k, r0:r1, c0:c1]).view(np.uint8)
            dist[k, r0:r1, c0:c1] = cv2.distanceTransform(src, cv2.DIST_L2, 3)
            windows[k] = (r0, r1, c0, c1)
        return dist, windows

    def _refine_compiled(self, crops: np.ndarray, single: np.ndarray, dist: np.ndarray,
                         ambiguous: np.ndarray, rgb: np.ndarray, nll: np.ndarray,
                         persons: tuple[int, ...], order: tuple[int, ...],
                         own: np.ndarray, windows: np.ndarray) -> None:
        """``_refine`` on the compiled path, on stacked arrays: crops [P,h,w] uint8,
        single [P,h,w] bool, dist [P,h,w] float32, nll [P,bins^3] (rows in ``persons``
        order); ``order`` = the persons in play in the reference's order; own [P,4] the
        persons' own-pixel boxes (``kern.owners_rows``) and windows [P,4] those of dist
        (``_distances``: dist is read only inside them). The same graph but for the
        nodes and edges the max flow never reads (``kern.graph_arrays``), the same
        cut."""
        import maxflow

        index = {p: k for k, p in enumerate(persons)}
        counts = {p: int(np.count_nonzero(single[index[p]])) for p in order}
        ranked = sorted(order, key=lambda p: -counts[p])
        a = ranked[0]
        ka = index[a]
        n = max(max(order) + 1, int(ambiguous.max()) + 1)
        crossed = kern.crossed_count_box(ambiguous, single[ka], n, own[ka])
        crossed[[0, a]] = 0
        b = ranked[1] if counts[ranked[1]] or not crossed.any() else int(crossed.argmax())
        kb = index[b]
        if not counts[a] or not (counts[b] or crossed[b]):
            return
        band, r0, r1, c0, c1 = kern.refine_band_win(
            crops[ka], crops[kb], single[ka], single[kb], dist[ka], dist[kb], windows[ka],
            windows[kb], ambiguous, a, b, float(self.band_px))
        if r1 == 0:
            return
        pad = self.band_px + 1
        r0, r1 = max(r0 - pad, 0), r1 - 1 + pad + 1
        c0, c1 = max(c0 - pad, 0), c1 - 1 + pad + 1
        r1, c1 = min(r1, band.shape[0]), min(c1, band.shape[1])
        # ``_refine``'s grid graph without its inert nodes and edges (``kern.graph_arrays``)
        big = 1e6
        # fixed pixels far inside a person drop out of the graph when no flow through
        # their four edges (each <= smooth) can drain their terminal capacity (>= big
        # less the largest colour cost), with a factor 2 to spare for rounding
        worst = abs(self.colour_weight) * max(float(nll[ka].max()), float(nll[kb].max()))
        prune = 0.0 <= 8.0 * self.smooth < big - worst
        tails, heads, diff2, tnodes, cost_a, cost_b, v0, v1, bnodes, nodes = \
            kern.graph_arrays(np.ascontiguousarray(rgb[r0:r1, c0:c1]), band, single[ka],
                              single[kb], r0, r1, c0, c1, nll[ka],
                              nll[kb], self.bins, self.colour_weight, self.prior_weight, big,
                              prune)
        beta = 1.0 / (2.0 * max(float(np.mean([v0.mean(), v1.mean()])), 1e-6))
        # the edge weights by numpy's float32 exp, as ``_refine``'s (``* keep`` is 1 here)
        cap = (self.smooth * np.exp(-beta * diff2)).astype(np.float64)
        g = maxflow.Graph[float](nodes, len(tails))
        g.add_nodes(nodes)
        if len(tails):
            g.add_edges(tails, heads, cap, cap)
        g.add_grid_tedges(tnodes, cost_a, cost_b)  # sink side = label a (``_refine``)
        g.maxflow()
        kern.apply_cut_nodes(crops[ka], crops[kb], band, g.get_grid_segments(bnodes),
                             r0, r1, c0, c1)

    def _codes(self, rgb: np.ndarray) -> np.ndarray:
        """Colour histogram bin of each pixel of rgb [...,3] uint8 (``bins`` per channel)."""
        q = (rgb.astype(np.int64) * self.bins) >> 8
        return (q[..., 0] * self.bins + q[..., 1]) * self.bins + q[..., 2]

    def _refine_all(self, done: list, images: np.ndarray, persons: tuple[int, ...]) -> None:
        """Per-person colour histograms from the pixels of all views that one person
        holds away from every other person's pixels, then ``_refine`` in every view
        where two people's pixels meet (a person mostly hidden in one view is seen in
        others, so its colours come from there)."""
        nb = self.bins ** 3
        hist = {p: np.ones(nb) for p in persons}
        near = {}
        for v, (x0, y0, x1, y1), crops, _, amb in done:
            single = self._single(crops, persons)
            present = [p for p in persons if single[p].any()]
            behind = [int(p) for p in np.unique(amb) if p and p not in present]
            img = images[v, y0:y1, x0:x1]
            if len(present) + len(behind) < 2:  # one person alone: all of it is sure
                for p in present:
                    hist[p] += np.bincount(self._codes(img[single[p]]), minlength=nb)
                continue
            # a person hidden but for gaps has no pixel of its own: all are far from it
            dist = {p: cv2.distanceTransform((~single[p]).astype(np.uint8), cv2.DIST_L2, 3)
                    if single[p].any() else np.full(amb.shape, np.inf, np.float32)
                    for p in present + behind}
            near[v] = (single, dist)
            for p in present:
                sure = single[p] & (amb == 0)
                for q in present:
                    if q != p:
                        sure &= dist[q] > self.band_px
                hist[p] += np.bincount(self._codes(img[sure]), minlength=nb)
        nll = {p: -np.log(h / h.sum()) for p, h in hist.items()}
        for v, (x0, y0, x1, y1), crops, cast, amb in done:
            if cast and v in near:
                single, dist = near[v]
                self._refine(crops, single, dist, amb, images[v, y0:y1, x0:x1], nll,
                             tuple(dist))

    @staticmethod
    def _single(crops: dict[int, np.ndarray], persons: tuple[int, ...]
                ) -> dict[int, np.ndarray]:
        """{person: bool crop}: the pixels held by that person only."""
        count = sum(crops[p].astype(np.int32) for p in persons)
        return {p: crops[p].astype(bool) & (count == 1) for p in persons}

    def _fill(self, crops: dict[int, np.ndarray], miss: np.ndarray,
              persons: tuple[int, ...]) -> None:
        """Give the missed silhouette pixels miss [K,2] (x, y, crop coordinates) the
        person(s) of the nearest hit pixel within ``fill_px`` (ties: all of them)."""
        if len(miss) == 0:
            return
        # hits farther than fill_px from every miss do not matter: work in the misses' box
        pad = int(np.ceil(self.fill_px)) + 1
        shape = crops[persons[0]].shape
        r0, c0 = max(int(miss[:, 1].min()) - pad, 0), max(int(miss[:, 0].min()) - pad, 0)
        r1 = min(int(miss[:, 1].max()) + pad + 1, shape[0])
        c1 = min(int(miss[:, 0].max()) + pad + 1, shape[1])
        local = miss - (c0, r0)
        dist = np.stack([
            cv2.distanceTransform((1 - crops[p][r0:r1, c0:c1]).astype(np.uint8), cv2.DIST_L2,
                                  3)[local[:, 1], local[:, 0]] for p in persons
        ])  # [P,K] pixels to each person's hits
        best = dist.min(axis=0)
        ok = best <= self.fill_px
        for i, p in enumerate(persons):
            sel = ok & (dist[i] <= best)
            crops[p][miss[sel, 1], miss[sel, 0]] = 1

    def _refine(self, crops: dict[int, np.ndarray], single: dict[int, np.ndarray],
                dist: dict[int, np.ndarray], ambiguous: np.ndarray, rgb: np.ndarray,
                nll: dict[int, np.ndarray], persons: tuple[int, ...]) -> None:
        """Relabel, in one view crop, the band along the boundary of the two persons with
        the most pixels there, the pixels whose rays cross both persons' voxels
        (``ambiguous``: [h,w] the person crossed behind the first hit, 0 = none) and the
        pixels both claim, by a binary graph cut on the colour
        term ``nll`` ({person: [bins^3] negative log-likelihood}), the prior of the
        current labels and a contrast-sensitive Potts term (class docstring)."""
        import maxflow

        ranked = sorted(persons, key=lambda p: -int(np.count_nonzero(single[p])))
        a = ranked[0]
        crossed = np.bincount(ambiguous[single[a]], minlength=max(persons) + 1)
        crossed[[0, a]] = 0
        # the other person: the next with pixels of its own, else the one seen through gaps
        b = ranked[1] if single[ranked[1]].any() or not crossed.any() else int(crossed.argmax())
        ma, mb = single[a], single[b]
        if not ma.any() or not (mb.any() or crossed[b]):
            return
        ambiguous = np.isin(ambiguous, (a, b))
        dual = crops[a].astype(bool) & crops[b].astype(bool)
        near = (dist[a] <= self.band_px) & (dist[b] <= self.band_px)
        band = ((ma | mb) & (near | ambiguous)) | dual
        if not band.any():
            return
        ys, xs = np.nonzero(band)
        pad = self.band_px + 1
        r0, r1 = max(ys.min() - pad, 0), ys.max() + pad + 1
        c0, c1 = max(xs.min() - pad, 0), xs.max() + pad + 1
        sub = (slice(r0, r1), slice(c0, c1))
        img = rgb[sub].astype(np.float32)
        codes = self._codes(rgb[sub])
        bsub, asub, bbsub = band[sub], ma[sub], mb[sub]
        keep = bsub | asub | bbsub  # pixels of the two people; the rest takes no part
        big = 1e6
        cost_a = self.colour_weight * nll[a][codes] + self.prior_weight * bbsub
        cost_b = self.colour_weight * nll[b][codes] + self.prior_weight * asub
        cost_a[~bsub & bbsub] = big  # outside the band the labels are fixed
        cost_b[~bsub & asub] = big
        cost_a[~keep] = 0.0
        cost_b[~keep] = 0.0
        diff2 = []
        for dy, dx in ((0, 1), (1, 0)):
            d = np.zeros(bsub.shape, np.float32)
            h, w = img.shape[0] - dy, img.shape[1] - dx
            dd = img[dy:, dx:] - img[:h, :w]
            d[:h, :w] = np.einsum("ijk,ijk->ij", dd, dd)
            diff2.append(d)
        beta = 1.0 / (2.0 * max(float(np.mean([x[keep].mean() for x in diff2])), 1e-6))
        g = maxflow.Graph[float]()
        ids = g.add_grid_nodes(bsub.shape)
        for (dy, dx), d in zip(((0, 1), (1, 0)), diff2, strict=True):
            structure = np.zeros((3, 3))
            structure[1 + dy, 1 + dx] = 1
            g.add_grid_edges(ids, weights=self.smooth * np.exp(-beta * d) * keep,
                             structure=structure, symmetric=True)
        # add_grid_tedges(ids, source caps, sink caps): a node on the sink side is cut
        # from the source and pays its source capacity, so sink side = label a
        g.add_grid_tedges(ids, cost_a, cost_b)
        g.maxflow()
        sink = g.get_grid_segments(ids)
        to_a, to_b = sink & bsub, ~sink & bsub
        ca, cb = crops[a][sub], crops[b][sub]
        ca[to_a], ca[to_b] = 1, 0
        cb[to_a], cb[to_b] = 0, 1


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("projection", "visible", Visible,
                 "occlusion-aware masks: each pixel to the person its ray meets first")
