"""The stage table and the stage contracts: which stages exist, in which order, what
each one reads and returns.

``STAGE_TABLE`` is the one declaration of the stages. The registry's stage names, the
runner's loop, the config check and the fields of ``FrameResult`` are all derived from
it. Every per-frame stage has the same protocol::

    stage.prepare(rig, info)   # once per sequence: lookup tables, colour models
    stage.reset()              # clear temporal state for a new sequence
    out = stage(result)        # one frame: read earlier fields of ``result``, return output
    stage.finish(out_dir)      # after the last frame: write sequence artefacts (optional)

The runner stores ``out`` in the stage's field of ``FrameResult``. A stage declares the
``FrameResult`` fields it reads in ``requires`` (a class attribute, or an instance
attribute set in ``__init__`` when it depends on the parameters); the pipeline checks,
when it is built, that an enabled earlier stage fills each of them, so ``__call__`` may
rely on them being set. A stage may put sub-step timings in ``self.timings``
({"step": ms}); the runner records them as ``"<stage>.<step>"``.

On a frame whose hull is absurd (``framework.diagnostics``: over
``diagnostics.max_hull_fraction`` of the grid) the runner skips the blobs, segmentation
and projection stages, and calls the pose stage with a result in which nobody is seen
(empty silhouettes, volume, blobs, segmentation and masks), so a pose plugin must treat
an empty volume like a frame its people have left.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, make_dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from framework.data import (
    BlobDetections,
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
        plugins: {stage: plugin name} of the enabled stages (set by the runner), so a
            stage can tell what an earlier one computes.
        num_frames: frames in the whole take (not only the processed range).
        frame: ``frame(i)`` decodes frame ``i`` of the whole take (0-based), so that a
            stage can learn from the take at ``prepare`` (background plates from frames
            spread over the take, colour models from frames where people stand apart).
            Offline only: a live source sets it to None, and a stage that uses it must
            then fall back to an online variant with no look-ahead.
    """

    name: str
    num_persons: int
    fps: float
    bounds: np.ndarray
    background: np.ndarray | None = None
    seed: int = 0
    extra: dict = field(default_factory=dict)
    plugins: dict[str, str] = field(default_factory=dict)
    num_frames: int = 0
    frame: Callable[[int], MultiViewFrame] | None = None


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
            num_frames=len(self),
            frame=self.__getitem__,
        )


class Stage(ABC):
    """Common protocol of the per-frame stages.

    Attributes:
        stage: the stage's name in ``STAGE_TABLE``.
        requires: ``FrameResult`` fields this plugin reads (checked when the pipeline is
            built); a plugin overrides its base's default where it needs more or less.
        reads_images: whether the plugin reads ``frame.images``. With
            ``runner.overlap=process`` the images go to the main process only when one
            of its stages does (or the caller keeps the results); a plugin that never
            looks at them sets False and saves the copy (about 7 MB a frame at 8 x
            640x480).
    """

    stage: ClassVar[str] = ""
    requires: tuple[str, ...] = ()
    reads_images: ClassVar[bool] = True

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
    requires = ("silhouettes",)

    @abstractmethod
    def __call__(self, result: FrameResult) -> VoxelVolume: ...


class BlobStage(Stage):
    """Blobs of faces, hands and feet: reads the images (and what ``requires`` names);
    returns ``BlobDetections`` whose 3D blobs carry part names and person ids."""

    stage = "blobs"
    requires = ("silhouettes", "volume")

    @abstractmethod
    def __call__(self, result: FrameResult) -> BlobDetections: ...


class SegmentationStage(Stage):
    """Person label per occupied voxel: reads ``result.volume`` (and ``result.blobs``
    where the plugin requires them); returns a ``Segmentation`` aligned with
    ``result.volume.indices``."""

    stage = "segmentation"
    requires = ("volume",)

    @abstractmethod
    def __call__(self, result: FrameResult) -> Segmentation: ...


class ProjectionStage(Stage):
    """Per-person masks in every view: reads ``result.volume`` and
    ``result.segmentation`` (and ``result.silhouettes`` when set, to clip to); returns
    {person id: [N,H,W] bool}, one entry per id of ``segmentation.persons``."""

    stage = "projection"
    requires = ("volume", "segmentation")

    @abstractmethod
    def __call__(self, result: FrameResult) -> dict[int, np.ndarray]: ...


class PoseStage(Stage):
    """One skeleton per person: reads what ``requires`` names (volume, segmentation,
    blobs, masks); returns a list of ``PersonPose`` (one per person id)."""

    stage = "pose"
    requires = ("volume", "segmentation")

    @abstractmethod
    def __call__(self, result: FrameResult) -> list[PersonPose]: ...

    def person_skeletons(self) -> dict[int, Any]:
        """{person: skeleton} after the last frame, for the post-processing of the
        trajectories (``framework.trajectory``): objects with ``eval_joints`` (params
        [F,33] -> joints [F,15,3]) and joint limits ``lower`` / ``upper`` [33]. {} when
        the plugin has none (the joints are then processed as positions)."""
        return {}


@dataclass(frozen=True)
class StageSpec:
    """One row of ``STAGE_TABLE``.

    Attributes:
        name: the stage's name (config group, registry key, ``time_ms.<name>``).
        base: the class every plugin of the stage derives from.
        field: the ``FrameResult`` field the stage's output is stored in.
        type: the output's type (the field's annotation).
        doc: one line on what the field holds.
        example: a plugin to name in messages that ask to switch the stage on.
    """

    name: str
    base: type
    field: str
    type: Any
    doc: str
    example: str


STAGE_TABLE: tuple[StageSpec, ...] = (
    StageSpec("dataset", Dataset, "frame", MultiViewFrame,
              "the input: images, optional silhouettes and ground truth", "synthetic_handshake"),
    StageSpec("silhouette", SilhouetteStage, "silhouettes", np.ndarray,
              "[N,H,W] bool foreground masks", "given"),
    StageSpec("reconstruction", ReconstructionStage, "volume", VoxelVolume,
              "occupied voxels of the visual hull", "visual_hull"),
    StageSpec("blobs", BlobStage, "blobs", BlobDetections,
              "2D blobs per view and the fused 3D blobs with part and person ids",
              "skin_color"),
    StageSpec("segmentation", SegmentationStage, "segmentation", Segmentation,
              "person label per occupied voxel", "graph_cut"),
    StageSpec("projection", ProjectionStage, "masks", dict[int, np.ndarray],
              "{person: [N,H,W] bool} per-person masks", "visible"),
    StageSpec("pose", PoseStage, "poses", list[PersonPose],
              "one skeleton state per person", "particle_filter"),
)
"""The stages in pipeline order; the first row is the data source."""

STAGES: tuple[str, ...] = tuple(s.name for s in STAGE_TABLE)
"""Stage names in pipeline order."""

STAGE_SPECS: dict[str, StageSpec] = {s.name: s for s in STAGE_TABLE}
"""Stage name -> its row of ``STAGE_TABLE``."""

PRODUCERS: dict[str, str] = {s.field: s.name for s in STAGE_TABLE}
"""``FrameResult`` field -> the stage that fills it."""

POST_STAGES: tuple[str, ...] = ("smoothing",)
"""Post-processing stages: not per frame, run on the whole trajectories after the last
frame (``framework.trajectory``; contract ``framework.trajectory.SmoothingStage``).
Registered and configured like the stages (``registry.add("smoothing", ...)``,
``conf/smoothing/``); ``none`` switches one off."""


def _frame_result_doc() -> str:
    rows = "\n".join(f"        {s.field}: {s.doc} ({s.name} stage)." for s in STAGE_TABLE)
    return (
        "Everything known about one frame, filled stage by stage.\n\n"
        "    A stage reads the fields of earlier stages and never writes another stage's\n"
        "    field; the runner stores each stage's output in its field (``STAGE_TABLE``) and\n"
        "    its wall time in ``times_ms``.\n\n"
        "    Attributes:\n" + rows + "\n"
        "        times_ms: wall time per stage, milliseconds; sub-steps as \"stage.step\".\n"
        "        metrics: per-frame metrics, flat {\"stage.metric\": float}.\n"
        "        extra: free-form per-stage diagnostics keyed by stage name.\n"
    )


FrameResult = make_dataclass(
    "FrameResult",
    [(STAGE_TABLE[0].field, STAGE_TABLE[0].type)]
    + [(s.field, s.type | None, field(default=None)) for s in STAGE_TABLE[1:]]
    + [("times_ms", dict[str, float], field(default_factory=dict)),
       ("metrics", dict[str, float], field(default_factory=dict)),
       ("extra", dict[str, Any], field(default_factory=dict))],
    namespace={"__doc__": _frame_result_doc(), "__module__": __name__},
)
