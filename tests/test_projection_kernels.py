"""The compiled kernels of the ``visible`` projection equal its numpy / Open3D reference:
each kernel against the numpy step it replaces, and the whole stage (``kernels=numba`` vs
``kernels=numpy``) on random voxel scenes and on a studio frame."""

from __future__ import annotations

import numpy as np
import pytest

from framework.data import Segmentation, VoxelVolume
from framework.stages import SequenceInfo
from plugins.projection import kernels as kern
from plugins.projection.amodal import project_person_masks
from plugins.projection.visible import Visible, _person_boxes, surface_mesh
from tests.conftest import ring_cameras

INFO = SequenceInfo("kernels", 2, 10.0, np.zeros((2, 3)))


def _random_scene(seed: int, dual: bool = False, distortion: bool = False):
    """Two persons of random overlapping boxes and balls on a 5 cm grid, seen by six
    ring cameras (160x120): (rig, volume, segmentation, silhouettes, images)."""
    rng = np.random.default_rng(seed)
    dist = (-0.12, 0.03, 0.001, -0.001, 0.0) if distortion else (0, 0, 0, 0, 0)
    rig = ring_cameras(n=6, size=(160, 120), focal=150.0, dist=dist)
    size, dims = 0.05, (24, 24, 30)
    origin = np.array([-0.6, -0.6, 0.25])
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3)
    c = origin + (idx + 0.5) * size
    labels = np.zeros(len(idx), np.int16)
    for person, side in ((1, -1), (2, 1)):
        for _ in range(3):  # each person: a few shapes around its own side, which can touch
            centre = np.array([side * rng.uniform(0.05, 0.35), rng.uniform(-0.3, 0.3),
                               rng.uniform(0.6, 1.4)])
            half = rng.uniform(0.08, 0.25, 3)
            inside = (np.all(np.abs(c - centre) <= half, axis=1) if rng.random() < 0.5
                      else np.linalg.norm(c - centre, axis=1) <= half[0])
            labels[inside & (labels == 0)] = person
    keep = labels > 0
    volume = VoxelVolume(origin, size, dims, idx[keep])
    labels = labels[keep]
    secondary = None
    if dual:  # voxels of person 1 near person 2 carry both labels
        d2 = np.min(np.linalg.norm(volume.centers[:, None] - volume.centers[labels == 2][None],
                                   axis=2), axis=1) if np.any(labels == 2) else np.inf
        secondary = np.where((labels == 1) & (d2 < 0.12), 2, 0).astype(np.int16)
    seg = Segmentation(labels=labels, persons=(1, 2), secondary=secondary)
    amodal = project_person_masks(rig, volume, seg)
    silhouettes = amodal[1] | amodal[2]
    silhouettes &= rng.random(silhouettes.shape) > 0.02  # a few holes
    images = rng.integers(0, 40, silhouettes.shape + (3,), dtype=np.uint8)
    for p, colour in ((1, (200, 60, 40)), (2, (50, 190, 70))):
        images[amodal[p]] = colour
    images = np.clip(images + rng.normal(0, 12, images.shape), 0, 255).astype(np.uint8)
    return rig, volume, seg, silhouettes, images


def _both(rig, **kw) -> tuple[Visible, Visible]:
    out = []
    for k in ("numpy", "numba"):
        st = Visible(kernels=k, **kw)
        st.prepare(rig, INFO)
        out.append(st)
    return tuple(out)


def _assert_same(a: dict, b: dict, share: float = 0.0) -> None:
    """Masks {person: [N,H,W] bool} equal, or differing on at most ``share`` of the
    pixels either path sets (the kernel's float64 ray cast vs Embree's float32 one can
    disagree on a ray that passes within float32 rounding of a face edge)."""
    assert a.keys() == b.keys()
    differ = union = 0
    for p in a:
        assert a[p].shape == b[p].shape
        differ += np.count_nonzero(a[p] != b[p])
        union += np.count_nonzero(a[p] | b[p])
    assert differ <= share * union, (differ, union)


# The numpy steps of the reference path (``_masks_reference``, ``_refine_all``,
# ``_refine``) on the row kernels' arguments: what those kernels are checked against.


def _np_crop_labels(inside: np.ndarray, silhouettes: bool, boxes: np.ndarray, P: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """crops [P,h,w] uint8, px [K,2] and free [F,2] (x, y) of ``crop_labels_rows``: the
    boxes covering each pixel; a pixel of one box inside the silhouette is that box's,
    the silhouette pixels of two or more boxes (every box pixel without silhouettes) are
    cast, those of no box are free (none without silhouettes)."""
    cover = np.zeros(inside.shape, np.int32)
    lab = np.full(inside.shape, -1)
    for k, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
        if x1 >= 0:
            cover[y0:y1, x0:x1] += 1
            lab[y0:y1, x0:x1] = k
    if silhouettes:
        lab[~inside | (cover != 1)] = -1
        cast = inside & (cover > 1)
        fy, fx = np.nonzero(inside & (cover == 0))
    else:
        lab[:] = -1
        cast = cover > 0
        fy = fx = np.zeros(0, np.int64)
    yy, xx = np.nonzero(cast)
    return ((lab == np.arange(P)[:, None, None]).astype(np.uint8), np.stack([xx, yy], 1),
            np.stack([fx, fy], 1))


def _np_owners(crops: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``owners_rows``: ``Visible._single``, each person's box (r0, r1, c0, c1) of its
    own pixels ((h, 0, w, 0) for none) and each row's span (c0, c1) of them ((0, 0) for
    none)."""
    P, h, w = crops.shape
    one = Visible._single(dict(enumerate(crops)), tuple(range(P)))
    single = np.stack([one[k] for k in range(P)])
    boxes = np.tile([h, 0, w, 0], (P, 1))
    for k in range(P):
        ys, xs = np.nonzero(single[k])
        if len(ys):
            boxes[k] = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    spans = np.zeros((P, h, 2), np.int64)
    for k, y in zip(*np.nonzero(single.any(axis=2)), strict=True):
        xs = np.flatnonzero(single[k, y])
        spans[k, y] = xs[0], xs[-1] + 1
    return single, boxes, spans


def _np_sure_hists(rgb: np.ndarray, single: np.ndarray, amb: np.ndarray, dist: np.ndarray,
                   present: np.ndarray, band: float, bins: int) -> np.ndarray:
    """[P,bins^3] counts of ``sure_hists_rows``: per present person, its own pixels that
    cross nobody behind and lie farther than ``band`` from every other present person's
    (crop-sized distances)."""
    codes = Visible(bins=bins)._codes(rgb)
    hist = np.zeros((len(single), bins ** 3))
    live = np.flatnonzero(present)
    for k in live:
        sure = single[k] & (amb == 0)
        for j in live:
            if j != k:
                sure &= dist[j] > band
        hist[k] = np.bincount(codes[sure], minlength=bins ** 3)
    return hist


def _np_refine_band(crop_a: np.ndarray, crop_b: np.ndarray, ma: np.ndarray, mb: np.ndarray,
                    dist_a: np.ndarray, dist_b: np.ndarray, amb: np.ndarray, a: int, b: int,
                    band_px: float) -> tuple[np.ndarray, int, int, int, int]:
    """(band, r0, r1, c0, c1) of ``refine_band_win`` as ``_refine`` builds the band, on
    crop-sized distances; (h, 0, w, 0) for an empty band."""
    near = (dist_a <= band_px) & (dist_b <= band_px)
    dual = crop_a.astype(bool) & crop_b.astype(bool)
    band = ((ma | mb) & (near | np.isin(amb, (a, b)))) | dual
    ys, xs = np.nonzero(band)
    if not len(ys):
        return band, band.shape[0], 0, band.shape[1], 0
    return band, ys.min(), ys.max() + 1, xs.min(), xs.max() + 1


@pytest.mark.parametrize("seed", range(6))
def test_kernel_masks_equal_the_reference_on_random_scenes(seed):
    rig, volume, seg, sil, images = _random_scene(seed, dual=seed % 3 == 1,
                                                  distortion=seed % 2 == 1)
    ref, fast = _both(rig)
    want = ref.masks(volume, seg, sil, images)
    assert any(m.any() for m in want.values())
    _assert_same(want, fast.masks(volume, seg, sil, images), 2e-4)
    # no refinement, no images, no silhouettes: the same too
    _assert_same(ref.masks(volume, seg, sil), fast.masks(volume, seg, sil), 2e-4)
    _assert_same(ref.masks(volume, seg), fast.masks(volume, seg), 2e-4)


def test_two_threads_give_the_same_masks():
    rig, volume, seg, sil, images = _random_scene(3)
    one = Visible(kernels="numba", threads=1)
    two = Visible(kernels="numba", threads=2)
    for st in (one, two):
        st.prepare(rig, INFO)
    _assert_same(one.masks(volume, seg, sil, images), two.masks(volume, seg, sil, images))


@pytest.mark.parametrize("dual", [False, True])
def test_cast_rays_equals_open3d_on_the_face_mesh(dual):
    """First-hit voxel of random rays: the DDA kernel (``cast_rays_grid``) vs Open3D's ray
    cast of ``surface_mesh`` (the primary and secondary label of the voxel hit);
    ``crossing`` vs its list of every intersection; without ``crossing`` the same first
    hits to the bit, no crossing labels."""
    import open3d as o3d

    rig, volume, seg, sil, _ = _random_scene(0, dual=dual)
    lo, hi = volume.box()
    local = (volume.indices - lo).astype(np.int64)
    rows, faces = kern.voxel_grid(local, (hi - lo).astype(np.int64))
    fgrid = kern.face_grid(local, faces, rows.shape)
    assert np.array_equal(fgrid, np.where(rows >= 0, faces[np.maximum(rows, 0)], 0))
    pers = np.array(seg.persons, np.int64)
    boxes = kern.label_boxes(local, seg.labels, pers)
    secondary = (np.zeros_like(seg.labels) if seg.secondary is None
                 else seg.secondary.astype(np.int16))
    assert secondary.any() == dual
    vertices, triangles, owner = surface_mesh(volume, 0.4)
    assert 2 * sum(bin(int(f)).count("1") for f in faces) == len(triangles)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
    rng = np.random.default_rng(1)
    grid_origin = volume.origin + (lo - 1) * volume.voxel_size
    hits = dual_hits = 0
    for v, cam in enumerate(rig):  # rays through silhouette pixels and anywhere
        yy, xx = np.nonzero(sil[v])
        pick = rng.choice(len(xx), min(len(xx), 1500), replace=False)
        px = np.concatenate([np.stack([xx[pick], yy[pick]], 1),
                             np.stack([rng.integers(0, cam.width, 300),
                                       rng.integers(0, cam.height, 300)], 1)])
        o, d = cam.ray(px.astype(float))
        rays = np.concatenate([np.broadcast_to(o, d.shape), d], 1).astype(np.float32)
        prim_ids = scene.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy()
        got = prim_ids != np.iinfo(np.uint32).max
        row = owner[np.where(got, prim_ids, 0).astype(np.int64)]
        want = np.where(got, seg.labels[row], 0)
        want_sec = np.where(got, secondary[row], 0)
        lx = scene.list_intersections(o3d.core.Tensor(rays))
        seen = np.zeros((len(rays), 3), bool)
        seen[lx["ray_ids"].numpy().astype(np.int64),
             seg.labels[owner[lx["primitive_ids"].numpy().astype(np.int64)]]] = True
        seen[np.arange(len(rays)), want] = False
        seen[:, 0] = False
        want_amb = np.where(seen.any(1), seen.argmax(1), 0)
        args = (cam.center.astype(np.float32), rays[:, 3:].copy(), grid_origin,
                volume.voxel_size, rows, fgrid, seg.labels, secondary, pers, boxes, 0.4)
        prim, sec, amb = kern.cast_rays_grid(*args, True)
        # float64 vs Embree's float32: a grazing ray may differ, no more than 1 in 1000
        assert np.count_nonzero(prim != want) <= 2, v
        assert np.count_nonzero(sec != want_sec) <= 2, v
        assert np.count_nonzero(amb != want_amb) <= 2, v
        first = kern.cast_rays_grid(*args, False)
        assert np.array_equal(first[0], prim) and np.array_equal(first[1], sec)
        assert not first[2].any()
        hits += int(got.sum())
        dual_hits += int(np.count_nonzero(want_sec))
    assert hits > 5000 and (dual_hits > 100) == dual


def test_person_boxes_equal_the_reference():
    rig, volume, seg, _, _ = _random_scene(1, dual=True, distortion=True)
    member = {p: seg.members(p) for p in seg.persons}
    pers = np.array(seg.persons, np.int64)
    for cam in rig:
        want = _person_boxes(cam, volume.centers, member, 2)
        got = kern.person_boxes(volume.centers, seg.labels, seg.secondary, pers, cam.R, cam.t,
                                cam.K, cam.dist, cam.width, cam.height, 2)
        for k, p in enumerate(seg.persons):
            assert (tuple(got[k]) == want[p]) if p in want else got[k, 2] < 0


def test_colour_hist_equals_numpy():
    rng = np.random.default_rng(2)
    mask = rng.random((30, 40)) < 0.4
    rgb = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    hist = np.ones(16 ** 3)
    kern.colour_hist(rgb, mask, 16, hist)
    codes = Visible(bins=16)._codes(rgb)
    assert np.array_equal(hist, 1 + np.bincount(codes[mask], minlength=16 ** 3))


@pytest.fixture(scope="module")
def studio_frame():
    """One contact frame of the default studio handshake (8 cameras, 640x480) through
    the default reconstruction and segmentation: the projection stage's inputs."""
    from framework.cli import compose
    from framework.pipeline import run_pipeline
    from framework.registry import default_registry

    if "synthetic_handshake" not in default_registry().names("dataset"):
        pytest.skip("synthetic studio not available")
    cfg = dict(compose(["dataset=synthetic_handshake", "projection=none", "pose=none",
                        "frames.start=10", "frames.stop=11", "output.progress=false",
                        "output.artefacts=false"]))
    summary = run_pipeline(cfg, None, progress=False, keep_results=True)
    from framework.registry import default_registry as reg

    ds = reg().build("dataset", cfg["dataset"], seed=0)
    return ds.rig, summary.results[0]


def test_kernel_masks_equal_the_reference_on_a_studio_frame(studio_frame):
    rig, result = studio_frame
    ref, fast = _both(rig)
    want = ref(result)
    assert sum(np.count_nonzero(m) for m in want.values()) > 50000
    _assert_same(want, fast(result))


@pytest.mark.parametrize("distortion", [False, True])
def test_rotated_view_pixels_equal_camera_pixels(distortion):
    """``rotated_view_pixels`` (the translation added in the kernel) gives the bits of
    ``to_camera`` + ``camera_pixels`` + ``in_image`` + rint + the nearest in-image depth
    (``AmodalWindows``' view), points behind and off the image among them."""
    rng = np.random.default_rng(7)
    dist = (-0.12, 0.03, 0.001, -0.001, 0.002) if distortion else (0, 0, 0, 0, 0)
    rig = ring_cameras(n=4, size=(160, 120), focal=150.0, dist=dist)
    pts = rng.uniform(-3.0, 3.0, (20000, 3))
    for cam in rig:
        uv, depth = cam.project_with_depth(pts)
        ok = cam.in_image(uv)
        px, got_ok, near = kern.rotated_view_pixels(pts @ cam.R.T, cam.t, cam.K, cam.dist,
                                                    cam.width, cam.height)
        assert 0 < ok.sum() < len(pts) and np.any(depth <= 0)
        np.testing.assert_array_equal(got_ok, ok)
        np.testing.assert_array_equal(px[ok], np.rint(uv[ok]).astype(np.int64))
        assert not px[~ok].any()
        assert near == depth[ok].min()


@pytest.mark.parametrize("r", [0, 1, 3, 6])
@pytest.mark.parametrize("element", ["ellipse", "random"])
def test_disc_window_equals_cv2_dilate(element, r):
    """``disc_window`` (rows of ones summed as runs, other rows cell by cell) gives the
    window of ``cv2.dilate`` of the voxel pixels, clipped to the silhouette (or not)."""
    import cv2

    rng = np.random.default_rng(11 + r)
    disc = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            if element == "ellipse" else (rng.random((2 * r + 1, 2 * r + 1)) < 0.6))
    disc = disc.astype(np.uint8)
    H, W = 60, 80
    px = np.stack([rng.integers(0, W, 300), rng.integers(0, H, 300)], 1).astype(np.int64)
    ok = rng.random(300) < 0.9
    mine = np.flatnonzero(rng.random(300) < 0.7).astype(np.int64)
    sil = rng.random((H, W)) < 0.8
    img = np.zeros((H, W), np.uint8)
    sel = mine[ok[mine]]
    img[px[sel, 1], px[sel, 0]] = 1
    full = cv2.dilate(img, disc, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    for y0, x0, h, w in ((10, 15, 30, 40), (0, 0, H, W), (45, 60, 15, 20), (59, 0, 1, W),
                         (0, 79, H, 1), (20, 30, 1, 1)):
        win = (slice(y0, y0 + h), slice(x0, x0 + w))
        got = kern.disc_window(px, ok, mine, y0, x0, h, w, disc, sil[win], True)
        np.testing.assert_array_equal(got, full[win] & sil[win])
        got = kern.disc_window(px, ok, mine, y0, x0, h, w, disc, np.zeros((0, 0), bool),
                               False)
        np.testing.assert_array_equal(got, full[win])


@pytest.mark.parametrize("seed", range(4))
def test_row_kernels_equal_numpy(seed):
    """The row kernels (``*_rows``, ``crossed_count_box``) give the bits of the numpy steps
    they compile, on random crops of three persons (one possibly out of view)."""
    rng = np.random.default_rng(100 + seed)
    h, w, P = 47, 61, 3
    pers = np.array([1, 2, 5], np.int64)
    inside = rng.random((h, w)) < 0.7
    for _ in range(12):  # box layouts: apart, overlapping, nested, out of view
        boxes = np.full((P, 4), -1, np.int64)
        for k in range(P):
            if (seed == 3 and k == 1) or rng.random() < 0.15:
                continue  # out of view
            x0, y0 = rng.integers(0, w - 5), rng.integers(0, h - 5)
            boxes[k] = (x0, y0, rng.integers(x0 + 1, w + 1), rng.integers(y0 + 1, h + 1))
        for sil in (True, False):
            want = _np_crop_labels(inside, sil, boxes, P)
            got = kern.crop_labels_rows(inside, sil, boxes, pers)
            assert all(np.array_equal(a, b) for a, b in zip(want, got, strict=True))
    # scatter_hits: the cast pixels no hit label gives to a person are returned
    crops, px, _ = kern.crop_labels_rows(inside, True, boxes, pers)
    if len(px):
        prim = rng.choice(np.array([0, 1, 2, 5, 7], np.int16), len(px))
        sec = np.where(rng.random(len(px)) < 0.2, 5, 0).astype(np.int16)
        missed = kern.scatter_hits(crops, px, prim, sec, np.zeros(len(px), np.int16),
                                   np.zeros((h, w), np.int16), pers)
        hit = np.isin(prim, pers) | np.isin(sec, pers)
        assert np.array_equal(missed, px[~hit])
        assert not crops[:, px[~hit, 1], px[~hit, 0]].any()
        assert crops[:, px[hit, 1], px[hit, 0]].any(axis=0).all()
    crops = (rng.random((P, h, w)) < 0.3).astype(np.uint8)
    crops[:, : h // 3] = 0  # empty rows
    amb = np.where(rng.random((h, w)) < 0.1, rng.choice(pers, (h, w)), 0).astype(np.int16)
    got = kern.owners_rows(crops)
    assert all(np.array_equal(a, b) for a, b in zip(_np_owners(crops), got, strict=True))
    single, own, spans = got
    has = own[:, 1] > 0
    # distances finite in a window per person, inf elsewhere (``_distances``)
    dist = np.full((P, h, w), np.inf, np.float32)
    windows = np.zeros((P, 4), np.int64)
    for k in range(P):
        r0, c0 = rng.integers(0, h // 2), rng.integers(0, w // 2)
        r1, c1 = rng.integers(r0 + 1, h + 1), rng.integers(c0 + 1, w + 1)
        dist[k, r0:r1, c0:c1] = rng.integers(0, 12, (r1 - r0, c1 - c0)) * 0.955
        windows[k] = (r0, r1, c0, c1)
    image = rng.integers(0, 256, (h + 9, w + 13, 3), dtype=np.uint8)
    y0, x0 = 4, 7
    for present in (has, has & [True, False, True]):  # a person with pixels left out too
        want = _np_sure_hists(image[y0:y0 + h, x0:x0 + w], single, amb, dist, present, 4.0,
                              8)
        got = np.zeros((P, 8 ** 3))
        kern.sure_hists_rows(image, y0, x0, single, amb, dist, windows, present, own, spans,
                             4.0, 8, got)
        assert want.sum() > 0 and np.array_equal(want, got)
    for ka in (0, 2):  # refine_band_win: test_distance_windows_give_the_full_crop_...
        assert np.array_equal(np.bincount(amb[single[ka]], minlength=6),
                              kern.crossed_count_box(amb, single[ka], 6, own[ka]))


@pytest.mark.parametrize("seed", range(5))
def test_distance_windows_give_the_full_crop_comparisons(seed):
    """``_distances``' windowed chamfer distances (each person's own-pixel box grown by
    the reach, met with the hull of the others' boxes, grown by the reach) give the sure
    histograms and the refinement band of the crop-sized distances: the same comparisons
    with ``band_px`` wherever they are read."""
    import cv2

    rng = np.random.default_rng(200 + seed)
    h, w, P = 150, 190, 3
    yy, xx = np.mgrid[:h, :w]
    crops = np.zeros((P, h, w), np.uint8)
    for k in range(P):  # each person a few discs, near or touching the others
        for _ in range(3):
            cy, cx, r = rng.integers(20, h - 20), rng.integers(20, w - 20), rng.integers(6, 30)
            crops[k][(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = 1
    amb = np.where(rng.random((h, w)) < 0.05, rng.integers(1, P + 1, (h, w)), 0).astype(np.int16)
    single, own, spans = kern.owners_rows(crops)
    has = own[:, 1] > 0
    st = Visible(band_px=int(rng.integers(3, 25)))
    dist, windows = st._distances(single, own, has, spans)
    for k in range(P):  # outside its window a distance is never read: make it NaN
        r0, r1, c0, c1 = windows[k]
        inner = dist[k, r0:r1, c0:c1].copy()
        dist[k] = np.nan
        dist[k, r0:r1, c0:c1] = inner
    full = np.stack([cv2.distanceTransform(np.logical_not(single[k]).view(np.uint8),
                                           cv2.DIST_L2, 3) for k in range(P)])
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    band = float(st.band_px)
    want = _np_sure_hists(image, single, amb, full, has, band, 8)
    got = np.zeros((P, 8 ** 3))
    kern.sure_hists_rows(image, 0, 0, single, amb, dist, windows, has, own, spans, band, 8,
                         got)
    assert want.sum() > 0 and np.array_equal(want, got)
    for ka in range(P):
        for kb in range(P):
            if ka != kb:
                a, b = ka + 1, kb + 1
                ref = _np_refine_band(crops[ka], crops[kb], single[ka], single[kb], full[ka],
                                      full[kb], amb, a, b, band)
                out = kern.refine_band_win(crops[ka], crops[kb], single[ka], single[kb],
                                           dist[ka], dist[kb], windows[ka], windows[kb],
                                           amb, a, b, band)
                assert np.array_equal(ref[0], out[0]) and ref[1:] == out[1:]


def test_pixel_directions_equal_the_numpy_directions():
    """``_directions_crop`` (``kern.pixel_directions`` in undistorted views) gives the bits
    of ``_directions`` on every pixel of a skewed, off-centre camera and of ring cameras,
    distorted ones (the numpy path) among them."""
    from framework.geometry import Camera, CameraRig

    rng = np.random.default_rng(12)
    K = np.array([[612.3, 0.7, 318.9], [0.0, 605.1, 241.3], [0.0, 0.0, 1.0]])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    rigs = [CameraRig([Camera("skew", K, np.zeros(5), R, rng.normal(size=3), 640, 480)]),
            ring_cameras(n=3, size=(160, 120), focal=150.0),
            ring_cameras(n=2, size=(160, 120), focal=150.0,
                         dist=(-0.12, 0.03, 0.001, -0.001, 0.0))]
    for rig in rigs:
        st = Visible()
        st.prepare(rig, INFO)
        for v, cam in enumerate(rig):
            yy, xx = np.mgrid[:cam.height, :cam.width]
            px = np.stack([xx.ravel(), yy.ravel()], 1).astype(np.int64)
            x0, y0 = np.int64(rng.integers(0, 40)), np.int64(rng.integers(0, 30))
            local = px[(px[:, 0] >= x0) & (px[:, 1] >= y0)] - (x0, y0)
            want = st._directions(v, local + (x0, y0))
            got = st._directions_crop(v, local, x0, y0)
            assert got.dtype == want.dtype == np.float32
            assert np.array_equal(got, want), v


@pytest.mark.parametrize(("seed", "smooth"), [(0, 4.0), (1, 4.0), (2, 4.0), (3, 4.0),
                                              (4, 2e5)])
def test_compiled_cut_equals_the_grid_graph_cut(seed, smooth):
    """``_refine_compiled`` (``kern.graph_arrays``' graph: no isolated nodes, no edges
    without capacity, no deep fixed pixels unless the edges could drain them: smooth
    2e5) relabels a view crop exactly as ``_refine``'s full grid graph, on random
    overlapping people (discs) with noisy colours, pixels both claim and rays crossing
    the other person."""
    import cv2

    rng = np.random.default_rng(300 + seed)
    h, w, P = 90, 120, 2
    yy, xx = np.mgrid[:h, :w]
    crops = np.zeros((P, h, w), np.uint8)
    for k in range(P):
        for _ in range(3):
            cy, cx, r = rng.integers(15, h - 15), rng.integers(20, w - 20), rng.integers(8, 25)
            crops[k][(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = 1
    amb = np.where(rng.random((h, w)) < 0.03, rng.integers(1, P + 1, (h, w)), 0).astype(np.int16)
    rgb = np.clip(np.where(crops[0, ..., None] > 0, (180, 70, 50), (60, 160, 80))
                  + rng.normal(0, 25, (h, w, 3)), 0, 255).astype(np.uint8)
    st = Visible(band_px=int(rng.integers(4, 12)), bins=8, smooth=smooth)
    nll = -np.log(rng.uniform(0.2, 1.0, (P, 8 ** 3)) / 300.0)
    persons = (1, 2)
    single, own, spans = kern.owners_rows(crops)
    dist, windows = st._distances(single, own, own[:, 1] > 0, spans)
    want = {p: crops[k].copy() for k, p in enumerate(persons)}
    sd = {p: single[k] for k, p in enumerate(persons)}
    dd = {p: cv2.distanceTransform(np.logical_not(single[k]).view(np.uint8), cv2.DIST_L2, 3)
          for k, p in enumerate(persons)}
    st._refine(want, sd, dd, amb, rgb, dict(zip(persons, nll, strict=True)), persons)
    got = crops.copy()
    st._refine_compiled(got, single, dist, amb, rgb, nll, persons, persons, own, windows)
    assert smooth > 4 or any(not np.array_equal(want[p], crops[k])
                             for k, p in enumerate(persons))
    for k, p in enumerate(persons):
        np.testing.assert_array_equal(got[k], want[p])
