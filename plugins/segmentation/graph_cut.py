"""The paper's segmentation: minimise E(X) = k*G(X) + H(X) over the occupied voxels.

G is the blob data term (``g_p(v)``: sum of inverse distances, metres, from voxel v to
the blobs of every *other* person, floored at ``eps``; a merged blob belongs to all its
owners and pulls toward none of them); H counts the 6- or 26-neighbour voxel pairs with
different labels (Potts; 26-neighbour pairs weighted 1/distance in voxel units). Two
people: one exact min cut; three or more: alpha-expansion (PyMaxflow). By default
(``graph: pairs``) the flow graph has one node per occupied voxel and its neighbour edges
are added in one vectorised ``add_edges`` call over the occupied pairs; ``graph: grid``
builds the same graph with PyMaxflow's grid functions over the occupied voxels' padded
bounding box, where the empty cells are isolated nodes. Both give the same cut.

Temporal support (``temporal_weight`` > 0): the data term also gets
``temporal_weight * sum over the other persons q of 1 / max(d_q(v), eps)``, with d_q(v)
the distance (metres) from voxel v to the nearest voxel labelled q in the previous frame
(``temporal.nearest_distance``): voxels near last frame's body of a person are favoured
for that person, which holds the labels where few cameras make the blobs ambiguous.
``temporal_weight: auto`` (the default) is ``AUTO_TEMPORAL_WEIGHT`` on rigs of at most
``AUTO_TEMPORAL_CAMERAS`` cameras and 0 (off) on larger ones: with 4 ring cameras the
shoulder touch's fat merged hull went to one person on five frames (voxel accuracy 0.79,
0.995 with the term), while 8 cameras separate the people without it
(``experiments/results/few_cameras_temporal.md``).

Sole owners (``sole_owner: true``): a 26-connected hull component whose observed blobs
all belong to one person goes to that person whole (``blob_term.sole_owner_term``, a
hard data term); components holding several persons' blobs, or none, are cut as above.
The paper's term gives a person with few blobs (a face, the rest unseen) the legs of a
far person with five blobs although nothing connects them. ``sole_owner: auto`` (the
default) is on for rigs of at least ``AUTO_SOLE_OWNER_CAMERAS`` cameras: fewer views
leave ghost components beside the people, which a blob within reach would hand whole to
one of them (the 4-camera ring's shoulder touch 46.9 -> 49.4 mm with it on).

Edge cases: no voxels -> empty Segmentation; a person without blobs gets no voxels; no
blobs at all -> every voxel to person 1 (energy 0).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from framework.data import Segmentation
from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.registry import hookimpl
from framework.stages import FrameResult, SequenceInfo
from plugins.segmentation.blob_term import (
    inverse_distance_term,
    secondary_near_merged,
    sole_owner_term,
)
from plugins.segmentation.inputs import blob_inputs
from plugins.segmentation.potts import PottsStage, VoxelGrid, minimise_potts, potts_energy
from plugins.segmentation.temporal import nearest_distance

AUTO_TEMPORAL_WEIGHT = 0.5
"""``temporal_weight: auto`` on small rigs (0.1 kept the shoulder touch's collapse)."""
AUTO_TEMPORAL_CAMERAS = 6
"""``temporal_weight: auto`` is on for rigs of at most this many cameras."""
AUTO_SOLE_OWNER_CAMERAS = 6
"""``sole_owner: auto`` is on for rigs of at least this many cameras."""


class GraphCut(PottsStage):
    """Blob-driven Potts graph cut (Egashira et al.).

    Args:
        use_unobserved: also use blobs not seen this frame (position from last frame).
        merged_radius: voxels within this distance (metres) of a merged blob also get the
            blob's other person as ``secondary`` label (0 disables).
        temporal_weight: weight of the previous frame's labels in the data term (0 =
            off); "auto": ``AUTO_TEMPORAL_WEIGHT`` on rigs of at most
            ``AUTO_TEMPORAL_CAMERAS`` cameras, else off (module doc).
        sole_owner: a component whose observed blobs are all one person's goes to him;
            "auto": on rigs of at least ``AUTO_SOLE_OWNER_CAMERAS`` cameras (module doc).
        k, eps, neighbourhood, max_sweeps, graph, kernels: the energy and its
            minimisation, see
            ``plugins.segmentation.potts.PottsStage``.
    """

    plugin = "graph_cut"

    def __init__(self, use_unobserved: bool = True, merged_radius: float = 0.0,
                 temporal_weight: float | str = "auto", sole_owner: bool | str = "auto",
                 **potts: Any) -> None:
        super().__init__(**potts)  # k, eps, neighbourhood, max_sweeps, graph
        self.auto_sole = str(sole_owner) == "auto"
        if not self.auto_sole and not isinstance(sole_owner, (bool, np.bool_)):
            raise ConfigError(f"segmentation.sole_owner must be true, false or auto, got "
                              f"{sole_owner!r}")
        self.sole_owner = False if self.auto_sole else bool(sole_owner)
        self.use_unobserved = bool(use_unobserved)
        self.merged_radius = float(merged_radius)
        self.auto_temporal = str(temporal_weight) == "auto"
        if not self.auto_temporal:
            try:
                weight = float(temporal_weight)
            except (TypeError, ValueError):
                weight = float("nan")
            if not weight >= 0:
                raise ConfigError(f"segmentation.temporal_weight must be auto or a number "
                                  f">= 0, got {temporal_weight!r}")
        self.temporal_weight = 0.0 if self.auto_temporal else weight
        self.info = None
        self.reset()

    def prepare(self, rig: CameraRig | None, info: SequenceInfo) -> None:
        super().prepare(rig, info)
        if self.auto_temporal:  # no rig (a bare test of the cut): off
            few = rig is not None and len(rig) <= AUTO_TEMPORAL_CAMERAS
            self.temporal_weight = AUTO_TEMPORAL_WEIGHT if few else 0.0
        if self.auto_sole:
            self.sole_owner = rig is not None and len(rig) >= AUTO_SOLE_OWNER_CAMERAS

    def reset(self) -> None:
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # centres [M',3], ids [M']

    def _temporal_term(self, centers: np.ndarray, persons) -> np.ndarray | None:
        """[M,P] temporal data term (see the module doc), None without a previous frame
        or when one of ``persons`` held no voxel in it (the previous split says nothing
        about where that person is, and the term would keep him out for good)."""
        if self._prev is None:
            return None
        pc, pl = self._prev
        if not all(np.any(pl == p) for p in persons):
            return None
        dist = np.stack([nearest_distance(pc[pl == p], centers) for p in persons], axis=1)
        inv = 1.0 / np.maximum(dist, self.eps)  # 0 for a person with no previous voxels
        return inv.sum(axis=1, keepdims=True) - inv

    def __call__(self, result: FrameResult) -> Segmentation:
        t0 = time.perf_counter()
        # no blobs: all voxels to person 1, which has E = 0 (no data term, no boundary)
        x = blob_inputs(result, getattr(self.info, "num_persons", None),
                        self.use_unobserved, no_blob_energy=0.0)
        if isinstance(x, Segmentation):
            return x
        volume, persons, pos, member, cols = x.volume, x.persons, x.pos, x.member, x.cols
        if self.kernels == "numba":
            from plugins.pose.kernels import voxel_centers

            centers = voxel_centers(volume.indices, volume.origin, float(volume.voxel_size))
        else:
            centers = volume.centers
        unary = inverse_distance_term(centers, pos, member, self.eps, self.kernels)
        if self.temporal_weight > 0:
            extra = self._temporal_term(centers, persons)
            if extra is not None:
                unary = unary + self.temporal_weight * extra
        if self.sole_owner:
            hard = sole_owner_term(volume, centers, result.blobs, persons,
                                   kernels=self.kernels)
            if hard is not None:
                unary = unary + hard
        t1 = time.perf_counter()
        grid = VoxelGrid.build(volume.indices, self.neighbourhood, self.kernels)
        t2 = time.perf_counter()
        lab = minimise_potts(grid, unary, self.k, cols, self.max_sweeps, self.graph,
                             self.kernels)
        t3 = time.perf_counter()
        energy = potts_energy(grid, unary, lab, self.k, self.kernels)
        labels = np.asarray(persons, dtype=np.int16)[lab]
        secondary = secondary_near_merged(centers, labels, result.blobs, self.merged_radius)
        t4 = time.perf_counter()
        if self.temporal_weight > 0:
            self._prev = (centers, labels.copy())
        self.timings = {"data": (t1 - t0) * 1e3, "grid": (t2 - t1) * 1e3,
                        "cut": (t3 - t2) * 1e3, "energy": (t4 - t3) * 1e3}
        return Segmentation(labels, persons, secondary, energy)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("segmentation", "graph_cut", GraphCut,
                 "blob data term + Potts smoothing, min cut / alpha-expansion (the paper)")
