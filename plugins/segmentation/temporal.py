"""The paper's temporal variant: the data term comes from the previous frame's
segmentation instead of the blobs.

``g_p(v) = sum over the other persons q of 1 / max(d_q(v), eps)``, with d_q(v) the
distance (metres, Open3D KD-tree) from voxel v to the nearest voxel labelled q in the
previous frame; the same Potts smoothing and min cut / alpha-expansion as graph_cut.
The first frame (and the first non-empty frame after a reset) is segmented by another
plugin built from config through the registry (``init``, default graph_cut). Errors
accumulate from frame to frame (drift): nothing pulls a wrong label back.

Edge cases: no voxels -> empty Segmentation and the previous reference is kept; a person
with no voxels in the previous frame gets none from then on.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from framework.data import Segmentation
from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, SequenceInfo
from plugins.segmentation.inputs import empty_segmentation
from plugins.segmentation.potts import PottsStage, VoxelGrid, minimise_potts, potts_energy

DEFAULT_INIT: dict[str, Any] = {"name": "graph_cut"}


def nearest_distance(reference: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Distance [Q] from each query point [Q,3] to the nearest reference point [R,3],
    metres, by Open3D's KD-tree NN search (inf when there is no reference point)."""
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    ref = np.ascontiguousarray(reference, dtype=np.float64).reshape(-1, 3)
    if len(ref) == 0:
        return np.full(len(q), np.inf)
    if len(q) == 0:
        return np.zeros(0)
    import open3d as o3d

    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(ref))
    nns.knn_index()
    _, d2 = nns.knn_search(o3d.core.Tensor(q), 1)
    return np.sqrt(d2.numpy()[:, 0])


class Temporal(PottsStage):
    """Graph cut whose data term is the distance to the previous frame's labels.

    Args:
        init: config of the segmentation plugin for the first frame
            (None = ``{name: graph_cut}`` with its defaults).
        registry: injected by the registry, used to build ``init``.
        k, eps, neighbourhood, max_sweeps, graph: the energy and its minimisation, see
            ``plugins.segmentation.potts.PottsStage``.
    """

    plugin = "temporal"

    def __init__(self, init: Mapping[str, Any] | None = None, registry=None,
                 **potts: Any) -> None:
        super().__init__(**potts)  # k, eps, neighbourhood, max_sweeps, graph
        init = dict(DEFAULT_INIT if init is None else init)
        if init.get("name") in (None, "temporal", "none"):
            raise ConfigError("temporal: init must name another segmentation plugin, "
                              "e.g. init={name: graph_cut}")
        if registry is None:
            from framework.registry import default_registry

            registry = default_registry()
        self.init_stage = registry.build("segmentation", init)
        self.info = None
        self.reset()

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        self.init_stage.prepare(rig, info)

    def reset(self) -> None:
        self.init_stage.reset()
        self._prev_centers: np.ndarray | None = None  # [M',3] previous voxel centres
        self._prev_labels: np.ndarray | None = None  # [M'] previous person ids
        self._persons: tuple[int, ...] = ()
        self.frames_since_init = 0

    def __call__(self, result: FrameResult) -> Segmentation:
        volume = result.volume
        n_info = getattr(self.info, "num_persons", None)
        if len(volume) == 0:
            persons = self._persons or tuple(range(1, (n_info or 0) + 1))
            return empty_segmentation(persons)
        if self._prev_centers is None or not np.isin(self._prev_labels, self._persons).any():
            self.init_stage.timings = {}
            seg = self.init_stage(result)
            self.timings = {f"init.{k}": v for k, v in self.init_stage.timings.items()}
            self._remember(volume.centers, seg)
            self.frames_since_init = 0
            return seg
        t0 = time.perf_counter()
        centers = volume.centers
        persons = self._persons
        # distance to each person's previous voxels (inf for a person who had none)
        dist = np.stack(
            [nearest_distance(self._prev_centers[self._prev_labels == p], centers)
             for p in persons], axis=1)  # [M,P]
        inv = 1.0 / np.maximum(dist, self.eps)
        unary = inv.sum(axis=1, keepdims=True) - inv  # sum over the *other* persons
        cols = np.flatnonzero(np.isfinite(dist).all(axis=0))
        t1 = time.perf_counter()
        grid = VoxelGrid.build(volume.indices, self.neighbourhood, self.kernels)
        lab = minimise_potts(grid, unary, self.k, cols, self.max_sweeps, self.graph,
                             self.kernels)
        energy = potts_energy(grid, unary, lab, self.k, self.kernels)
        t2 = time.perf_counter()
        seg = Segmentation(np.asarray(persons, dtype=np.int16)[lab], persons, None, energy)
        self._remember(centers, seg)
        self.frames_since_init += 1
        self.timings = {"data": (t1 - t0) * 1e3, "cut": (t2 - t1) * 1e3}
        return seg

    def _remember(self, centers: np.ndarray, seg: Segmentation) -> None:
        self._prev_centers = centers
        self._prev_labels = seg.labels.copy()
        self._persons = tuple(seg.persons)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("segmentation", "temporal", Temporal,
                 "graph cut with the previous frame's labels as data term (drifts)")
