"""Voxel connected components: cc3d labelling against scipy, cached per volume."""

import numpy as np
import pytest

from framework.data import VoxelVolume
from plugins.reconstruction.components import label_grid, volume_components


@pytest.mark.parametrize("connectivity, rank", [(6, 1), (18, 2), (26, 3)])
def test_label_grid_numbers_components_as_scipy(connectivity, rank):
    from scipy import ndimage

    rng = np.random.default_rng(connectivity)
    occ = rng.random((17, 9, 13)) < 0.12  # many small components, some touch diagonally
    lab, n = label_grid(occ, connectivity)
    ref, m = ndimage.label(occ, structure=ndimage.generate_binary_structure(3, rank))
    assert lab.dtype == np.int32 and n == m > 5
    np.testing.assert_array_equal(lab, ref)
    with pytest.raises(ValueError, match="connectivity"):
        label_grid(occ, 8)


def test_volume_components_on_the_occupied_box():
    from scipy import ndimage

    rng = np.random.default_rng(5)
    grid = np.zeros((20, 20, 20), dtype=bool)
    grid[3:15, 5:12, 2:18] = rng.random((12, 7, 16)) < 0.35
    vol = VoxelVolume.from_dense(grid, np.zeros(3), 0.1)
    comp = volume_components(vol, 26)
    ref, n = ndimage.label(grid, structure=np.ones((3, 3, 3)))
    assert comp.count == n
    np.testing.assert_array_equal(comp.lo, vol.box()[0])
    np.testing.assert_array_equal(comp.labels, ref[tuple(vol.indices.T)])
    assert volume_components(vol, 26) is comp  # computed once
    # from a dense grid at hand: the same labels; another connectivity: its own entry
    vol2 = VoxelVolume.from_dense(grid, np.zeros(3), 0.1)
    np.testing.assert_array_equal(volume_components(vol2, 26, grid).labels, comp.labels)
    ref6, n6 = ndimage.label(grid)
    assert volume_components(vol, 6).count == n6
    np.testing.assert_array_equal(volume_components(vol, 6).labels, ref6[tuple(vol.indices.T)])
