"""Baseline: connected components of the occupied voxels, each given to the person whose
blobs it holds. It is right while people are apart and fails on contact, by design:
a component holding the blobs of several people (they touch) is split voxel by voxel by
the blob data term restricted to those people (argmin_p g_p, as in nearest_blob), with
no smoothing.

Rules: each blob goes to the component of its nearest occupied voxel (Open3D NN search);
a component holding no blob goes, whole, to the person of the blob nearest to any of its
voxels (a merged blob counts for its lowest id). No voxels -> empty Segmentation; a
person without blobs gets no voxels; no blobs at all -> every voxel to person 1.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from scipy.spatial.distance import cdist

from framework.data import Segmentation
from framework.errors import ConfigError
from framework.registry import hookimpl
from framework.stages import FrameResult, SegmentationStage
from plugins.reconstruction.components import CONNECTIVITY, volume_components
from plugins.segmentation.blob_term import inverse_distance_term
from plugins.segmentation.inputs import blob_inputs


class ConnectedComponents(SegmentationStage):
    """Connected components labelled by the blobs they contain.

    Args:
        connectivity: 6, 18 or 26 voxel neighbours that connect a component.
        eps: distance floor of the data term used to split multi-person components, m.
        use_unobserved: also use blobs not seen this frame.
    """

    requires = ("volume", "blobs")

    def __init__(
        self, connectivity: Literal[6, 18, 26] = 26, eps: float = 0.02,
        use_unobserved: bool = True
    ) -> None:
        super().__init__()
        if connectivity not in CONNECTIVITY:
            raise ConfigError(f"connected_components: connectivity must be 6, 18 or 26, "
                              f"got {connectivity!r}")
        if not eps > 0:
            raise ConfigError(f"connected_components: eps must be > 0 metres, got {eps}")
        self.connectivity = int(connectivity)
        self.eps = float(eps)
        self.use_unobserved = bool(use_unobserved)
        self.info = None

    def __call__(self, result: FrameResult) -> Segmentation:
        x = blob_inputs(result, getattr(self.info, "num_persons", None), self.use_unobserved)
        if isinstance(x, Segmentation):
            return x
        volume, persons, pos, member = x.volume, x.persons, x.pos, x.member
        t0 = time.perf_counter()
        # on the occupied box, shared with the blob stage's labelling of this volume
        comps = volume_components(volume, self.connectivity)
        comp, ncomp = comps.labels.astype(np.int64) - 1, comps.count  # [M] in 0..ncomp-1
        t1 = time.perf_counter()

        centers = volume.centers
        nearest_voxel, _ = volume.nearest(pos)
        present = np.zeros((ncomp, len(persons)), dtype=bool)  # persons held by each comp
        np.logical_or.at(present, comp[nearest_voxel], member)
        held = present[comp]  # [M,P]
        n_held = held.sum(axis=1)

        unary = inverse_distance_term(centers, pos, member, self.eps)
        lab = np.argmin(np.where(held, unary, np.inf), axis=1)  # 1 or several persons
        empty = n_held == 0
        if empty.any():
            # blob-less component: all of it to the person of the blob nearest to it
            d = cdist(centers[empty], pos)
            near_blob = np.argmin(d, axis=1)
            dmin = d[np.arange(len(d)), near_blob]
            c = comp[empty]
            order = np.lexsort((dmin, c))
            first = order[np.r_[True, c[order][1:] != c[order][:-1]]]
            owner = np.argmax(member[near_blob[first]], axis=1)  # lowest id of the blob
            comp_owner = np.zeros(ncomp, dtype=np.int64)
            comp_owner[c[first]] = owner
            lab[empty] = comp_owner[c]
        t2 = time.perf_counter()
        self.timings = {"label": (t1 - t0) * 1e3, "assign": (t2 - t1) * 1e3}
        return Segmentation(np.asarray(persons, dtype=np.int16)[lab], persons)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("segmentation", "connected_components", ConnectedComponents,
                 "connected components of voxels, by the blobs they hold (fails on contact)")
