"""What the blob-driven segmenters read from a frame, and their answers for frames with
nothing to split.

``blob_inputs`` gathers the voxels and the blob data term's inputs, or returns the
documented segmentation of a trivial frame (no voxels, no blobs). The volume and the
blobs are there: the segmenters declare ``requires = ("volume", "blobs")`` and the
pipeline checks it when it is built.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from framework.data import Segmentation, VoxelVolume
from framework.stages import FrameResult
from plugins.segmentation.blob_term import active_columns, blob_arrays, person_ids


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


def blob_inputs(result: FrameResult, num_persons: int | None, use_unobserved: bool,
                no_blob_energy: float = float("nan")) -> BlobInputs | Segmentation:
    """The frame's voxels and blobs, or the documented answer of a trivial frame:
    no voxels -> an empty segmentation; no blobs at all -> every voxel to person 1
    (nothing tells the people apart), with energy ``no_blob_energy``."""
    volume, blobs = result.volume, result.blobs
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
