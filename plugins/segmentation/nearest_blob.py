"""Ablation baseline: the blob data term alone, no smoothing (the k -> infinity limit).

Each voxel takes the person whose label costs least, argmin_p g_p(v), with g_p(v) the
sum of inverse distances (floored at ``eps`` metres) to the blobs of every other person;
for two people this is "closer to my blobs than to yours" in the inverse-distance sense.
Same edge cases as graph_cut: no voxels -> empty; a person without blobs gets no voxels;
no blobs at all -> every voxel to person 1.
"""

from __future__ import annotations

import numpy as np

from framework.data import Segmentation
from framework.errors import ConfigError
from framework.registry import hookimpl
from framework.stages import FrameResult, SegmentationStage
from plugins.segmentation.blob_term import inverse_distance_term
from plugins.segmentation.inputs import blob_inputs


class NearestBlob(SegmentationStage):
    """Per-voxel argmin of the blob data term.

    Args:
        eps: distance floor of the inverse-distance data term, metres (> 0).
        use_unobserved: also use blobs not seen this frame.
    """

    requires = ("volume", "blobs")

    def __init__(self, eps: float = 0.02, use_unobserved: bool = True) -> None:
        super().__init__()
        if not eps > 0:
            raise ConfigError(f"nearest_blob: eps must be > 0 metres, got {eps}")
        self.eps = float(eps)
        self.use_unobserved = bool(use_unobserved)
        self.info = None

    def __call__(self, result: FrameResult) -> Segmentation:
        x = blob_inputs(result, getattr(self.info, "num_persons", None),
                        self.use_unobserved)
        if isinstance(x, Segmentation):
            return x
        unary = inverse_distance_term(x.volume.centers, x.pos, x.member, self.eps)
        lab = x.cols[np.argmin(unary[:, x.cols], axis=1)]
        return Segmentation(np.asarray(x.persons, dtype=np.int16)[lab], x.persons)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("segmentation", "nearest_blob", NearestBlob,
                 "blob data term alone, no smoothing (k -> infinity ablation)")
