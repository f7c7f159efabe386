"""The compiled kernels of the Potts segmenters equal their numpy references, bit for
bit: the blob data term, the voxel neighbour graph, the energy (random inputs), and the
graph-cut and temporal segmentations of studio frames."""

from __future__ import annotations

import numpy as np
import pytest

from framework.data import VoxelVolume
from framework.registry import default_registry
from framework.stages import FrameResult
from plugins.pose import kernels as PK
from plugins.segmentation.blob_term import inverse_distance_term
from plugins.segmentation.potts import VoxelGrid, potts_energy


def _random_voxels(rng, m: int, span: int = 20) -> np.ndarray:
    """[M',3] int32 distinct voxel indices in a blob-like cloud (neighbours exist)."""
    idx = np.unique(rng.integers(0, span, (m, 3)) // np.array([1, 1, 2]), axis=0)
    return (idx + rng.integers(-5, 5, 3)).astype(np.int32)  # negative indices too


@pytest.mark.parametrize("seed", range(5))
def test_data_term_equals_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for s, p in ((1, 2), (7, 2), (12, 3), (25, 2), (40, 4)):
        centers = rng.uniform(-1, 2, (int(rng.integers(1, 3000)), 3))
        pos = rng.uniform(-1, 2, (s, 3))
        pos[0] = centers[0]  # a distance below eps
        member = rng.random((s, p)) > 0.5
        for eps in (0.02, 0.3):
            ref = inverse_distance_term(centers, pos, member, eps, "numpy")
            got = inverse_distance_term(centers, pos, member, eps, "numba")
            assert got.dtype == ref.dtype and got.shape == ref.shape
            assert got.tobytes() == ref.tobytes(), (s, p, eps)


def test_voxel_centres_equal_numpy() -> None:
    rng = np.random.default_rng(1)
    vol = VoxelVolume(rng.normal(size=3), 0.047, (64, 64, 64), _random_voxels(rng, 2000))
    got = PK.voxel_centers(vol.indices, vol.origin, float(vol.voxel_size))
    assert got.tobytes() == vol.centers.tobytes()


@pytest.mark.parametrize("neighbourhood", [6, 26])
def test_neighbour_graph_equals_numpy(neighbourhood: int) -> None:
    rng = np.random.default_rng(neighbourhood)
    for m in (1, 2, 50, 3000):
        idx = _random_voxels(rng, m)
        ref = VoxelGrid.build(idx, neighbourhood, "numpy")
        got = VoxelGrid.build(idx, neighbourhood, "numba")
        assert got.shape == ref.shape
        for f in ("keys", "offsets", "weights", "pairs_u", "pairs_v", "pairs_w", "blocks"):
            a, b = np.asarray(getattr(got, f)), np.asarray(getattr(ref, f))
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), (m, f)


def test_energy_equals_numpy() -> None:
    rng = np.random.default_rng(2)
    for m, p in ((5, 2), (130, 3), (4000, 2)):
        grid = VoxelGrid.build(_random_voxels(rng, m), 26)
        unary = rng.uniform(0, 50, (len(grid), p))
        labels = rng.integers(0, p, len(grid))
        for k in (0.05, 1.0):
            assert potts_energy(grid, unary, labels, k, "numba") == \
                potts_energy(grid, unary, labels, k, "numpy")


def _studio_chain(num_cameras: int = 4):
    """(dataset, [(frame, volume, blobs)] of frames 0, 8, 9) of the studio handshake."""
    reg = default_registry()
    if "synthetic_handshake" not in reg.names("dataset"):
        pytest.skip("synthetic studio not available")
    ds = reg.build("dataset", {"name": "synthetic_handshake", "num_cameras": num_cameras})
    hull = reg.build("reconstruction", {"name": "visual_hull"})
    blobs = reg.build("blobs", {"name": "skin_color"})
    for st in (hull, blobs):
        st.prepare(ds.rig, ds.info())
        st.reset()
    out = []
    for i in (0, 8, 9):
        frame = ds[i]
        res = FrameResult(frame=frame, silhouettes=frame.silhouettes)
        res.volume = hull(res)
        res.blobs = blobs(res)
        out.append((frame, res.volume, res.blobs))
    return ds, out


@pytest.mark.parametrize("plugin", [{"name": "graph_cut"},
                                    {"name": "graph_cut", "neighbourhood": 26},
                                    {"name": "temporal"}])
def test_segmentation_kernels_equal_numpy_on_studio_frames(plugin) -> None:
    ds, frames = _studio_chain()
    stages = {}
    for k in ("numba", "numpy"):
        stages[k] = default_registry().build("segmentation", {**plugin, "kernels": k})
        stages[k].prepare(ds.rig, ds.info())
        stages[k].reset()
    for frame, vol, blobs in frames:
        got = {}
        for k, st in stages.items():
            v = VoxelVolume(vol.origin, vol.voxel_size, vol.shape, vol.indices)
            got[k] = st(FrameResult(frame=frame, silhouettes=frame.silhouettes, volume=v,
                                    blobs=blobs))
        a, b = got["numba"], got["numpy"]
        assert a.labels.tobytes() == b.labels.tobytes()
        assert a.energy == b.energy
        assert set(np.unique(a.labels)) == {1, 2}
