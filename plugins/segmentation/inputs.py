"""What the segmenters read from a frame, and their answers for frames with nothing to split.

``require_volume`` / ``require_blobs`` fail with one line when an earlier stage is
missing; ``blob_inputs`` gathers the voxels and the blob data term's inputs, or returns
the documented segmentation of a trivial frame (no voxels, no blobs).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from framework.data import BlobDetections, Segmentation, VoxelVolume
from framework.errors import DataError
from framework.stages import FrameResult
from plugins.segmentation.blob_term import active_columns, blob_arrays, person_ids


def require_volume(result: FrameResult, plugin: str) -> VoxelVolume:
    """The frame's voxel volume, or a one-line DataError when no reconstruction ran."""
    if result.volume is None:
        raise DataError(
            f"segmentation {plugin!r} needs result.volume; configure a reconstruction stage "
            "(e.g. reconstruction=visual_hull)"
        )
    return result.volume


def require_blobs(result: FrameResult, plugin: str) -> BlobDetections:
    """The frame's blobs, or a one-line DataError when no blob stage ran."""
    if result.blobs is None:
        raise DataError(
            f"segmentation {plugin!r} needs result.blobs; configure a blob stage "
            "(e.g. blobs=skin_color)"
        )
    return result.blobs


@dataclass
class BlobInputs:
    """What the blob-driven segmenters read from a frame.

    Attributes:
        volume: the occupied voxels (M > 0).
        persons: person ids 1..P.
        pos: [S,3] blob positions, metres; member: [S,P] bool blob-to-person membership.
        cols: the persons (columns of ``member``) owning at least one blob.
    """

    volume: VoxelVolume
    persons: tuple[int, ...]
    pos: np.ndarray
    member: np.ndarray
    cols: np.ndarray


def blob_inputs(result: FrameResult, plugin: str, num_persons: int | None,
                use_unobserved: bool, no_blob_energy: float = float("nan")
                ) -> BlobInputs | Segmentation:
    """The frame's voxels and blobs, or the documented answer of a trivial frame:
    no voxels -> an empty segmentation; no blobs at all -> every voxel to person 1
    (nothing tells the people apart), with energy ``no_blob_energy``."""
    volume = require_volume(result, plugin)
    blobs = require_blobs(result, plugin)
    persons = person_ids(blobs, num_persons)
    if len(volume) == 0:
        return empty_segmentation(persons)
    pos, member = blob_arrays(blobs, persons, use_unobserved)
    cols = active_columns(member)
    if len(cols) == 0:
        return Segmentation(np.ones(len(volume), dtype=np.int16), persons or (1,), None,
                            no_blob_energy)
    return BlobInputs(volume, persons, pos, member, cols)


def empty_segmentation(persons: Sequence[int]) -> Segmentation:
    """The segmentation of a frame without occupied voxels."""
    return Segmentation(np.zeros(0, dtype=np.int16), tuple(persons), None, 0.0)
