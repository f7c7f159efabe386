"""Segmentation plugins on tiny hand-built voxel scenes (real solvers, no mocks)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from framework.data import (
    Blob3D,
    BlobDetections,
    GroundTruth,
    MultiViewFrame,
    Segmentation,
    VoxelVolume,
)
from framework.errors import ConfigError, DataError
from framework.registry import default_registry
from framework.stages import FrameResult, SequenceInfo
from plugins.evaluation.segmentation import mvmocap_evaluate
from plugins.segmentation.connected_components import ConnectedComponents
from plugins.segmentation.graph_cut import GraphCut
from plugins.segmentation.nearest_blob import NearestBlob
from plugins.segmentation.potts import neighbour_offsets

VS = 0.05  # voxel size, metres
ORIGIN = np.zeros(3)


def boxes(*spans: tuple[tuple[int, int], tuple[int, int], tuple[int, int]]) -> np.ndarray:
    """Occupancy [X,Y,Z] of the union of boxes given as ((x0,x1),(y0,y1),(z0,z1))."""
    grid = np.zeros((24, 12, 12), dtype=bool)
    for (x0, x1), (y0, y1), (z0, z1) in spans:
        grid[x0:x1, y0:y1, z0:z1] = True
    return grid


def center(i: float, j: float, k: float) -> np.ndarray:
    return ORIGIN + (np.array([i, j, k], dtype=float) + 0.5) * VS


def result_of(grid: np.ndarray, blobs: list[Blob3D], gt: GroundTruth | None = None):
    vol = VoxelVolume.from_dense(grid, ORIGIN, VS)
    frame = MultiViewFrame(0, 0.0, np.zeros((0, 1, 1, 3), np.uint8), gt=gt)
    return FrameResult(frame=frame, volume=vol, blobs=BlobDetections([], blobs))


def far_end_blobs(person: int, x: int, y0=0, y1=6, z0=0, z1=6) -> list[Blob3D]:
    """Five blobs on the face x of a box: its four corners and its middle."""
    pts = [(x, y0, z0), (x, y1 - 1, z0), (x, y0, z1 - 1), (x, y1 - 1, z1 - 1),
           (x, (y0 + y1 - 1) / 2, (z0 + z1 - 1) / 2)]
    return [Blob3D(center(*p), part, {person}) for p, part in
            zip(pts, ("face", "right_hand", "left_hand", "right_foot", "left_foot"), strict=True)]


def prepared(stage, num_persons: int):
    stage.prepare(None, SequenceInfo("test", num_persons, 30.0, np.zeros((2, 3))))
    stage.reset()
    return stage


def independent_energy(vol: VoxelVolume, labels: np.ndarray, blobs: list[Blob3D],
                       k: float, eps: float, neighbourhood: int) -> np.ndarray:
    """E for a batch of labellings labels [B,M] (person ids), written from the paper's
    definition with explicit voxel pairs (tiny scenes only)."""
    labels = np.atleast_2d(labels)
    c = vol.centers
    persons = sorted({p for b in blobs for p in b.persons})
    g = {p: sum(1.0 / np.maximum(np.linalg.norm(c - b.position, axis=1), eps)
                for b in blobs if p not in b.persons) * np.ones(len(c)) for p in persons}
    data = np.zeros(labels.shape)
    for p in persons:
        data += np.where(labels == p, g[p], 0.0)
    idx = [tuple(v) for v in vol.indices]
    where = {v: i for i, v in enumerate(idx)}
    smooth = np.zeros(labels.shape[0])
    for i, v in enumerate(idx):
        for d in itertools.product((-1, 0, 1), repeat=3):
            n1 = sum(abs(x) for x in d)
            if n1 == 0 or (neighbourhood == 6 and n1 != 1):
                continue
            j = where.get(tuple(np.add(v, d)))
            if j is not None and j > i:
                smooth += (labels[:, i] != labels[:, j]) / math.sqrt(n1)
    return k * data.sum(axis=1) + smooth


# ------------------------------------------------------------------- graph cut


@pytest.mark.parametrize("neighbourhood", [6, 26])
@pytest.mark.parametrize("graph", ["pairs", "grid"])
def test_cut_falls_at_contact_plane(neighbourhood: int, graph: str) -> None:
    # box A x in [2,10), box B x in [10,18): contact plane between x=9 and x=10
    grid = boxes(((2, 10), (0, 6), (0, 6)), ((10, 18), (0, 6), (0, 6)))
    blobs = far_end_blobs(1, 2) + far_end_blobs(2, 17)
    res = result_of(grid, blobs)
    seg = prepared(GraphCut(k=1.0, neighbourhood=neighbourhood, graph=graph), 2)(res)
    x = res.volume.indices[:, 0]
    assert seg.persons == (1, 2)
    assert set(np.unique(seg.labels)) == {1, 2}
    # every x-slice has one label and the boundary is a plane within a voxel of x=10
    for xi in np.unique(x):
        assert len(np.unique(seg.labels[x == xi])) == 1
    boundary = x[seg.labels == 2].min()
    assert x[seg.labels == 1].max() == boundary - 1
    assert abs(boundary - 10) <= 1
    assert math.isclose(
        seg.energy,
        independent_energy(res.volume, seg.labels, blobs, 1.0, 0.02, neighbourhood)[0],
        rel_tol=1e-9)


@pytest.mark.parametrize("neighbourhood", [6, 26])
@pytest.mark.parametrize("graph", ["pairs", "grid"])
def test_two_person_cut_is_the_brute_force_minimum(neighbourhood: int, graph: str) -> None:
    rng = np.random.default_rng(7)
    for trial in range(12):
        m = int(rng.integers(4, 13))
        cells = rng.permutation(27)[:m]
        grid = np.zeros((24, 12, 12), dtype=bool)
        grid[np.unravel_index(cells, (3, 3, 3))] = True
        blobs = [Blob3D(rng.uniform(0, 3 * VS, 3), "face", {1 + i % 2})
                 for i in range(int(rng.integers(2, 5)))]
        if trial % 3 == 0:
            blobs.append(Blob3D(rng.uniform(0, 3 * VS, 3), "right_hand", {1, 2}))
        k = float(rng.choice([0.002, 0.01, 0.05, 0.3]))
        res = result_of(grid, blobs)
        seg = GraphCut(k=k, neighbourhood=neighbourhood, graph=graph)(res)
        every = np.array(list(itertools.product((1, 2), repeat=m)))
        energies = independent_energy(res.volume, every, blobs, k, 0.02, neighbourhood)
        mine = independent_energy(res.volume, seg.labels, blobs, k, 0.02, neighbourhood)[0]
        assert mine == pytest.approx(energies.min(), rel=1e-9, abs=1e-9)
        assert seg.energy == pytest.approx(mine, rel=1e-9)


def test_alpha_expansion_is_near_the_brute_force_minimum() -> None:
    rng = np.random.default_rng(3)
    for _ in range(8):
        m = 7
        cells = rng.permutation(27)[:m]
        grid = np.zeros((24, 12, 12), dtype=bool)
        grid[np.unravel_index(cells, (3, 3, 3))] = True
        blobs = [Blob3D(rng.uniform(0, 3 * VS, 3), "face", {1 + i % 3}) for i in range(4)]
        res = result_of(grid, blobs)
        seg = GraphCut(k=0.01, neighbourhood=26)(res)
        every = np.array(list(itertools.product((1, 2, 3), repeat=m)))
        best = independent_energy(res.volume, every, blobs, 0.01, 0.02, 26).min()
        assert seg.energy == pytest.approx(
            independent_energy(res.volume, seg.labels, blobs, 0.01, 0.02, 26)[0])
        # expansion moves: a local minimum within a factor 2 of the optimum (Potts)
        assert best - 1e-9 <= seg.energy <= 2 * best + 1e-9


@pytest.mark.parametrize("graph", ["pairs", "grid"])
def test_alpha_expansion_labels_three_separated_boxes(graph: str) -> None:
    spans = [((0, 5), (0, 6), (0, 6)), ((8, 13), (0, 6), (0, 6)), ((16, 21), (0, 6), (0, 6))]
    grid = boxes(*spans)
    blobs = far_end_blobs(1, 0) + far_end_blobs(2, 10) + far_end_blobs(3, 20)
    res = result_of(grid, blobs)
    seg = prepared(GraphCut(k=1.0, graph=graph), 3)(res)
    x = res.volume.indices[:, 0]
    for person, (x0, x1) in enumerate([s[0] for s in spans], start=1):
        assert np.all(seg.labels[(x >= x0) & (x < x1)] == person)


def test_alpha_expansion_three_touching_boxes_cut_at_the_contacts() -> None:
    grid = boxes(((0, 8), (0, 6), (0, 6)), ((8, 16), (0, 6), (0, 6)), ((16, 24), (0, 6), (0, 6)))
    # five blobs per person, on planes x=4, 12, 20: the midplanes are the contacts
    blobs = far_end_blobs(1, 4) + far_end_blobs(2, 12) + far_end_blobs(3, 20)
    res = result_of(grid, blobs)
    seg = prepared(GraphCut(k=1.0), 3)(res)
    x = res.volume.indices[:, 0]
    truth = 1 + (x >= 8) + (x >= 16)
    assert np.mean(seg.labels == truth) >= 1 - 2 * 36 / len(x)  # within a voxel per contact


def test_graph_builders_agree_and_are_deterministic() -> None:
    rng = np.random.default_rng(11)
    grid = rng.random((24, 12, 12)) < 0.5
    blobs = [Blob3D(rng.uniform(0, 0.6, 3), "face", {1 + i % 3}) for i in range(9)]
    res = result_of(grid, blobs)
    for nb in (6, 26):
        a = GraphCut(k=0.5, neighbourhood=nb, graph="pairs")(res)
        b = GraphCut(k=0.5, neighbourhood=nb, graph="grid")(res)
        c = GraphCut(k=0.5, neighbourhood=nb, graph="pairs")(res)
        assert a.energy == pytest.approx(b.energy, rel=1e-9)
        np.testing.assert_array_equal(a.labels, c.labels)
        assert a.energy == c.energy


def test_neighbourhood_weights() -> None:
    offs, w = neighbour_offsets(26)
    assert len(offs) == 13 and sorted(set(np.round(w, 6))) == sorted(
        np.round([1 / math.sqrt(3), 1 / math.sqrt(2), 1.0], 6))
    with pytest.raises(ConfigError):
        GraphCut(neighbourhood=8)
    with pytest.raises(ConfigError):
        GraphCut(k=0)


# ------------------------------------------------------------------- edge cases


STAGES = [GraphCut, NearestBlob, ConnectedComponents]


@pytest.mark.parametrize("factory", STAGES)
def test_zero_voxels_give_an_empty_segmentation(factory) -> None:
    res = result_of(np.zeros((24, 12, 12), bool), far_end_blobs(1, 0) + far_end_blobs(2, 9))
    seg = prepared(factory(), 2)(res)
    assert seg.labels.shape == (0,) and seg.persons == (1, 2)


@pytest.mark.parametrize("factory", STAGES)
def test_person_without_blobs_gets_no_voxels(factory) -> None:
    grid = boxes(((0, 5), (0, 6), (0, 6)), ((8, 13), (0, 6), (0, 6)))
    res = result_of(grid, far_end_blobs(1, 0))
    seg = prepared(factory(), 2)(res)
    assert seg.persons == (1, 2)
    assert np.all(seg.labels == 1)
    # no blobs at all: every voxel to person 1
    res.blobs = BlobDetections([], [])
    seg = prepared(factory(), 2)(res)
    assert np.all(seg.labels == 1) and seg.persons == (1, 2)


def test_blob_ids_outside_the_sequence_are_a_data_error() -> None:
    grid = boxes(((0, 5), (0, 6), (0, 6)))
    with pytest.raises(DataError):
        prepared(GraphCut(), 2)(result_of(grid, far_end_blobs(3, 0)))
    # a missing blob stage is caught when the pipeline is built (tests/test_stage_table.py)
    for stage in (GraphCut(), NearestBlob(), ConnectedComponents()):
        assert set(stage.requires) == {"volume", "blobs"}


# ------------------------------------------------------------------- baselines


def test_connected_components_split_separated_boxes() -> None:
    grid = boxes(((0, 6), (0, 6), (0, 6)), ((8, 13), (0, 6), (0, 6)))
    # person 1's blobs at the far end of box 1, person 2's at the near end of box 2:
    # the voxels of box 1 nearest box 2 are nearer person 2's blobs, yet the components
    # keep them with person 1, and nearest_blob does not
    res = result_of(grid, far_end_blobs(1, 0) + far_end_blobs(2, 8))
    seg = prepared(ConnectedComponents(), 2)(res)
    truth = 1 + (res.volume.indices[:, 0] >= 8)
    np.testing.assert_array_equal(seg.labels, truth)
    nb = prepared(NearestBlob(), 2)(res)
    assert 0.8 < np.mean(nb.labels == truth) < 1.0


def test_connected_components_on_contact_is_the_unsmoothed_data_term() -> None:
    """Touching boxes form one component; it is split voxel by voxel by the data term
    (what nearest_blob does), so a blob of B reaching into A carves out a lump that the
    graph cut's smoothing removes or keeps as one clean region."""
    grid = boxes(((2, 10), (0, 6), (0, 6)), ((10, 18), (0, 6), (0, 6)))
    blobs = far_end_blobs(1, 2) + far_end_blobs(2, 17)
    blobs[5].position = center(7, 2.5, 2.5)  # B's hand pressed into A's box
    res = result_of(grid, blobs)
    cc = prepared(ConnectedComponents(), 2)(res)
    nb = prepared(NearestBlob(), 2)(res)
    np.testing.assert_array_equal(cc.labels, nb.labels)
    truth = 1 + (res.volume.indices[:, 0] >= 10)
    assert np.mean(cc.labels == truth) < 1.0  # the lump around B's hand is lost to B
    gc = prepared(GraphCut(k=1.0), 2)(res)
    assert gc.energy <= independent_energy(res.volume, cc.labels, blobs, 1.0, 0.02, 6)[0]


def test_connected_components_blobless_component_goes_whole_to_nearest_blob() -> None:
    grid = boxes(((0, 5), (0, 6), (0, 6)), ((8, 13), (0, 6), (0, 6)), ((20, 22), (0, 2), (0, 2)))
    res = result_of(grid, far_end_blobs(1, 0) + far_end_blobs(2, 12))
    seg = prepared(ConnectedComponents(), 2)(res)
    x = res.volume.indices[:, 0]
    assert np.all(seg.labels[x >= 20] == 2)


def lone_face_scene() -> FrameResult:
    """Two separate boxes: person 1 with five blobs at the far end of box 1, person 2
    (box 2, tall) with only a face blob at his top."""
    grid = boxes(((0, 6), (0, 6), (0, 12)), ((14, 20), (0, 6), (0, 12)))
    blobs = far_end_blobs(1, 0) + [Blob3D(center(17, 2.5, 11), "face", {2})]
    return result_of(grid, blobs)


@pytest.mark.parametrize("kernels", ["numba", "numpy"])
def test_sole_owner_keeps_a_separate_component_with_its_only_blob(kernels: str) -> None:
    """The paper's term gives the lone face's legs to the person with five blobs far
    away; with ``sole_owner`` each component goes to the one person whose blobs it
    holds."""
    res = lone_face_scene()
    truth = 1 + (res.volume.indices[:, 0] >= 14)
    plain = prepared(GraphCut(k=1.0, kernels=kernels), 2)(res)
    assert np.mean(plain.labels[truth == 2] == 2) < 0.9  # the legs went to person 1
    seg = prepared(GraphCut(k=1.0, kernels=kernels, sole_owner=True), 2)(res)
    np.testing.assert_array_equal(seg.labels, truth)
    # the hard term is never paid: the energy is the paper's for these labels
    want = independent_energy(res.volume, seg.labels, res.blobs.blobs3d, 1.0, 0.02, 6)[0]
    assert seg.energy == pytest.approx(want, rel=1e-9)


def test_blob_components_kernel_equals_its_reference() -> None:
    """The (blob, component) pairs of ``sole_owner_term``: the compiled kernel and the
    numpy reference both equal a blob-by-blob search (the components of the voxels
    within ``near``, and of the nearest voxel within ``reach``), for blobs inside,
    beside and far outside the occupied voxels."""
    from plugins.reconstruction.components import volume_components
    from plugins.segmentation import kernels as K
    from plugins.segmentation.blob_term import blob_components

    rng = np.random.default_rng(3)
    for trial in range(20):
        occ = rng.random((14, 12, 16)) < rng.uniform(0.02, 0.3)
        idx = np.argwhere(occ).astype(np.int32) + np.array([5, 2, 0], np.int32)
        vol = VoxelVolume(np.array([-1.0, -0.5, 0.0]), 0.05, (32, 32, 32), idx)
        comp = volume_components(vol, 26)
        labels, c = comp.labels.astype(np.int64), vol.centers
        pos = rng.uniform(c.min(0) - 0.15, c.max(0) + 0.15, size=(12, 3))
        pos[0] = vol.origin + 10.0  # nowhere near
        near, reach, n = 2.0 * 0.05, 0.2, comp.count
        want = set()
        for s, p in enumerate(pos):
            d = np.linalg.norm(c - p, axis=1)
            want |= {s * (n + 1) + int(q) for q in labels[d <= near]}
            if d.min() <= reach:
                want.add(s * (n + 1) + int(labels[np.argmin(d)]))
        ref = blob_components(labels, c, pos, near, reach, n)
        np.testing.assert_array_equal(ref, sorted(want), err_msg=str(trial))
        np.testing.assert_array_equal(K.blob_components(labels, c, pos, near, reach, n),
                                      ref, err_msg=str(trial))


def test_sole_owner_leaves_shared_components_and_coasted_blobs_to_the_cut() -> None:
    # touching boxes: one component with both persons' blobs -> the same cut as without
    grid = boxes(((2, 10), (0, 6), (0, 6)), ((10, 18), (0, 6), (0, 6)))
    blobs = far_end_blobs(1, 2) + far_end_blobs(2, 17)
    blobs[5].position = center(7, 2.5, 2.5)  # B's hand pressed into A's box
    res = result_of(grid, blobs)
    a = prepared(GraphCut(k=1.0), 2)(res)
    b = prepared(GraphCut(k=1.0, sole_owner=True), 2)(res)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.energy == b.energy
    # the lone face only coasted (last frame's position): no owner, the plain cut
    res = lone_face_scene()
    res.blobs.blobs3d[-1].observed = False
    a = prepared(GraphCut(k=1.0), 2)(res)
    b = prepared(GraphCut(k=1.0, sole_owner=True), 2)(res)
    np.testing.assert_array_equal(a.labels, b.labels)
    # a merged blob (both persons) in box 2: shared, the plain cut there too
    res = lone_face_scene()
    res.blobs.blobs3d[-1].persons = {1, 2}
    a = prepared(GraphCut(k=1.0), 2)(res)
    b = prepared(GraphCut(k=1.0, sole_owner=True), 2)(res)
    np.testing.assert_array_equal(a.labels, b.labels)


# ------------------------------------------------------------------- temporal


def test_temporal_follows_a_box_moving_one_voxel_per_frame() -> None:
    registry = default_registry()
    stage = registry.build("segmentation", {"name": "temporal", "k": 1.0,
                                            "init": {"name": "graph_cut", "k": 1.0}})
    assert type(stage.init_stage).__name__ == "GraphCut"
    prepared(stage, 2)
    first_blobs = far_end_blobs(1, 0) + far_end_blobs(2, 19)
    for t in range(6):
        # box A slides +x one voxel per frame until it touches static box B
        grid = boxes(((t, t + 6), (0, 6), (0, 6)), ((12, 20), (0, 6), (0, 6)))
        res = result_of(grid, first_blobs if t == 0 else [])
        seg = stage(res)
        truth = 1 + (res.volume.indices[:, 0] >= 12)
        np.testing.assert_array_equal(seg.labels, truth)
    assert stage.frames_since_init == 5
    # zero voxels: empty result, the reference is kept
    assert stage(result_of(np.zeros((24, 12, 12), bool), [])).labels.shape == (0,)
    stage.reset()
    assert stage.frames_since_init == 0


def test_temporal_init_must_be_another_plugin() -> None:
    with pytest.raises(ConfigError):
        default_registry().build("segmentation", {"name": "temporal",
                                                  "init": {"name": "temporal"}})


# ------------------------------------------------------------------- metrics


def test_metrics_accuracy_iou_and_permutation() -> None:
    grid = boxes(((0, 5), (0, 6), (0, 6)), ((8, 13), (0, 6), (0, 6)))

    def label_points(p: np.ndarray) -> np.ndarray:
        x = (p[:, 0] - ORIGIN[0]) / VS
        return np.where(x < 6, 1, 2).astype(np.uint8)

    gt = GroundTruth(label_points=label_points, touching=False,
                     label_maps=np.array([[[1, 2], [0, 2]]], dtype=np.uint8))
    res = result_of(grid, [], gt)
    truth = label_points(res.volume.centers).astype(np.int16)
    res.segmentation = Segmentation(truth, (1, 2), energy=3.0)
    res.masks = {1: np.array([[[True, False], [False, False]]]),
                 2: np.array([[[False, True], [True, True]]])}
    m = mvmocap_evaluate(res)
    assert m["segmentation.voxel_accuracy"] == 1.0
    assert math.isnan(m["segmentation.voxel_accuracy_touching"])
    assert m["segmentation.voxel_iou"] == 1.0
    assert m["segmentation.mask_iou"] == pytest.approx((1.0 + 2 / 3) / 2)
    assert m["segmentation.energy"] == 3.0
    res.segmentation = Segmentation(3 - truth, (1, 2))  # identities swapped
    res.frame.gt.touching = True
    m = mvmocap_evaluate(res)
    assert m["segmentation.voxel_accuracy"] == 0.0
    assert m["segmentation.voxel_accuracy_touching"] == 0.0
    assert m["segmentation.voxel_accuracy_best_perm"] == 1.0
    res.frame.gt = None
    assert math.isnan(mvmocap_evaluate(res)["segmentation.voxel_accuracy"])
