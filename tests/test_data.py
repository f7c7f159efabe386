"""VoxelVolume: index/centre conversion, Open3D VoxelGrid and nearest-neighbour access."""

import numpy as np
import pytest

from framework.data import Blob3D, Segmentation, VoxelVolume


def test_voxel_volume_round_trips_and_open3d():
    grid = np.zeros((5, 6, 7), bool)
    grid[1:3, 2:5, 0:7] = True
    vol = VoxelVolume.from_dense(grid, origin=[-1.0, 0.5, 0.0], voxel_size=0.05)
    assert len(vol) == grid.sum()
    np.testing.assert_array_equal(vol.dense(), grid)
    np.testing.assert_allclose(vol.centers[0], [-1 + 1.5 * 0.05, 0.5 + 2.5 * 0.05, 0.025])
    vg = vol.to_open3d()
    assert len(vg.get_voxels()) == len(vol)
    np.testing.assert_allclose(vg.voxel_size, 0.05)
    # KD-tree and tensor NN search agree on the nearest occupied voxel
    q = np.array([[-0.913, 0.634, 0.117], [0.0, 0.0, 1.0]])
    idx, d = vol.nearest(q)
    brute = np.linalg.norm(vol.centers[None] - q[:, None], axis=2)
    np.testing.assert_array_equal(idx, brute.argmin(1))
    np.testing.assert_allclose(d, brute.min(1), atol=1e-9)
    _, nn, _ = vol.kdtree().search_knn_vector_3d(q[1], 1)
    assert nn[0] == idx[1]


def test_empty_volume_and_members():
    vol = VoxelVolume(np.zeros(3), 0.1, (4, 4, 4), np.zeros((0, 3), int))
    assert len(vol) == 0 and vol.centers.shape == (0, 3)
    idx, d = vol.nearest(np.zeros((2, 3)))
    assert (idx == -1).all() and np.isinf(d).all()
    seg = Segmentation(np.array([1, 2, 1]), (1, 2), secondary=np.array([0, 1, 2]))
    assert seg.members(1).tolist() == [True, True, True]
    assert seg.members(2).tolist() == [False, True, True]
    assert Blob3D(np.zeros(3), "right_hand", {1, 2}).merged


def test_index_box_and_cached_volume_box():
    from framework.data import index_box

    rng = np.random.default_rng(3)
    idx = rng.integers(0, 50, size=(200, 3)).astype(np.int32)
    lo, hi = index_box(idx)
    np.testing.assert_array_equal(lo, idx.min(0))
    np.testing.assert_array_equal(hi, idx.max(0) + 1)
    vol = VoxelVolume(np.zeros(3), 0.05, (50, 50, 50), idx)
    assert vol.box() is vol.box()  # computed once
    with pytest.raises(ValueError, match="empty"):
        index_box(np.zeros((0, 3), dtype=np.int32))
