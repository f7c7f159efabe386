"""A minimal third-party segmentation plugin for mvmocap.

It labels each voxel with the person whose blob centroid lies on its side of the
plane halfway between the two people's blob centroids (shifted by ``offset`` metres).
Crude, but complete: registered through the entry-point group ``mvmocap``.
"""

from __future__ import annotations

import numpy as np

from framework.data import Segmentation
from framework.registry import hookimpl
from framework.stages import FrameResult, SegmentationStage


class PlaneSplit(SegmentationStage):
    """Two people split by the bisecting plane of their blob centroids."""

    def __init__(self, offset: float = 0.0) -> None:
        super().__init__()
        self.offset = float(offset)

    def __call__(self, result: FrameResult) -> Segmentation:
        persons = tuple(range(1, self.info.num_persons + 1))
        centers = result.volume.centers
        cents = []
        for p in persons[:2]:
            pts = [b.position for b in result.blobs.blobs3d if b.persons == {p}]
            cents.append(np.mean(pts, axis=0) if pts else None)
        labels = np.full(len(centers), persons[0], dtype=np.int16)
        if len(persons) >= 2 and cents[0] is not None and cents[1] is not None:
            normal = cents[1] - cents[0]
            normal /= np.linalg.norm(normal) + 1e-12
            mid = 0.5 * (cents[0] + cents[1]) + self.offset * normal
            labels[(centers - mid) @ normal > 0] = persons[1]
        return Segmentation(labels=labels, persons=persons)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("segmentation", "plane_split", PlaneSplit,
                 "third-party example: bisecting plane between blob centroids")
