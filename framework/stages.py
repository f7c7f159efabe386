"""Stage base classes: what a plugin of each stage takes and returns.

Every per-frame stage has the same protocol::

    stage.prepare(rig, info)   # once per sequence: lookup tables, colour models
    stage.reset()              # clear temporal state for a new sequence
    out = stage(result)        # one frame: read earlier fields of ``result``, return output
    stage.finish(out_dir)      # after the last frame: write sequence artefacts (optional)

The runner stores ``out`` in the stage's field of ``FrameResult`` (``silhouettes``,
``volume``, ``blobs``, ``segmentation``, ``poses``). A stage may put sub-step timings in
``self.timings`` ({"step": ms}); the runner records them as ``"<stage>.<step>"``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from framework.data import (
    BlobDetections,
    FrameResult,
    MultiViewFrame,
    PersonPose,
    Segmentation,
    VoxelVolume,
)
from framework.geometry import CameraRig


@dataclass
class SequenceInfo:
    """What stages may know about the sequence before its first frame.

    Attributes:
        name: dataset / sequence name.
        num_persons: number of people P (person ids 1..P).
        fps: frames per second.
        bounds: [2,3] suggested capture volume (min corner, max corner), metres.
        background: optional [N,H,W,3] uint8 clean background plates.
        seed: the run's seed.
    """

    name: str
    num_persons: int
    fps: float
    bounds: np.ndarray
    background: np.ndarray | None = None
    seed: int = 0
    extra: dict = field(default_factory=dict)


class Dataset(ABC):
    """A multi-view sequence: a camera rig and frames with optional ground truth."""

    rig: CameraRig
    name: str = "dataset"
    fps: float = 30.0
    num_persons: int = 2

    @abstractmethod
    def __len__(self) -> int:
        """Number of frames."""

    @abstractmethod
    def __getitem__(self, i: int) -> MultiViewFrame:
        """Frame ``i`` (0-based), decoded on demand."""

    def __iter__(self) -> Iterator[MultiViewFrame]:
        for i in range(len(self)):
            yield self[i]

    def bounds(self) -> np.ndarray:
        """[2,3] capture volume (min, max corner), metres; override for your studio."""
        return np.array([[-1.5, -1.5, 0.0], [1.5, 1.5, 2.2]])

    def background(self) -> np.ndarray | None:
        """[N,H,W,3] uint8 clean plates, or None."""
        return None

    def info(self, seed: int = 0) -> SequenceInfo:
        return SequenceInfo(
            name=self.name,
            num_persons=self.num_persons,
            fps=self.fps,
            bounds=np.asarray(self.bounds(), dtype=np.float64),
            background=self.background(),
            seed=seed,
        )


class Stage(ABC):
    """Common protocol of the per-frame stages."""

    stage: ClassVar[str] = ""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    def prepare(self, rig: CameraRig, info: SequenceInfo) -> None:  # noqa: B027
        """Once per sequence, before ``reset``: precompute what depends on the cameras."""
        self.rig = rig
        self.info = info

    def reset(self) -> None:  # noqa: B027
        """Forget temporal state; called at every sequence start."""

    @abstractmethod
    def __call__(self, result: FrameResult):
        """Process one frame; return this stage's output."""

    def finish(self, out_dir: Path) -> None:  # noqa: B027
        """After the last frame: write sequence-level artefacts into ``out_dir``."""


class SilhouetteStage(Stage):
    """Foreground masks. Returns [N,H,W] bool (True = person)."""

    stage = "silhouette"

    @abstractmethod
    def __call__(self, result: FrameResult) -> np.ndarray: ...


class ReconstructionStage(Stage):
    """Shape from silhouettes. Reads ``result.silhouettes``; returns a ``VoxelVolume``."""

    stage = "reconstruction"

    @abstractmethod
    def __call__(self, result: FrameResult) -> VoxelVolume: ...


class BlobStage(Stage):
    """Colour blobs: reads images, silhouettes and the volume; returns ``BlobDetections``
    whose 3D blobs carry part names and person ids."""

    stage = "blobs"

    @abstractmethod
    def __call__(self, result: FrameResult) -> BlobDetections: ...


class SegmentationStage(Stage):
    """Person label per occupied voxel: reads ``result.volume`` and ``result.blobs``;
    returns a ``Segmentation`` aligned with ``result.volume.indices``."""

    stage = "segmentation"

    @abstractmethod
    def __call__(self, result: FrameResult) -> Segmentation: ...


class PoseStage(Stage):
    """One skeleton per person: reads masks, volume, segmentation and blobs; returns a
    list of ``PersonPose`` (one per person id)."""

    stage = "pose"

    @abstractmethod
    def __call__(self, result: FrameResult) -> list[PersonPose]: ...


STAGE_BASES: dict[str, type] = {
    "dataset": Dataset,
    "silhouette": SilhouetteStage,
    "reconstruction": ReconstructionStage,
    "blobs": BlobStage,
    "segmentation": SegmentationStage,
    "pose": PoseStage,
}

RESULT_FIELDS: dict[str, str] = {
    "silhouette": "silhouettes",
    "reconstruction": "volume",
    "blobs": "blobs",
    "segmentation": "segmentation",
    "pose": "poses",
}
"""Field of ``FrameResult`` that stores each per-frame stage's output."""
