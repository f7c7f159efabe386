"""Base class of the pose plugins: the per-person cue options every estimator accepts.

Both estimators (``particle_filter``, ``voxel_fit``) derive from it, so it sits apart from
either of them rather than making one import the other.
"""

from __future__ import annotations

from framework.errors import ConfigError
from framework.stages import PoseStage
from plugins.pose.body_model import FACE_TARGETS


class PersonPoseStage(PoseStage):
    """Base of the pose plugins: the cue parameters every estimator takes (declared once;
    a plugin forwards them with ``**cues``).

    Args:
        heights: [P] statures in metres; None (or None entries) = estimate from the voxels.
        field_margin: empty voxels around a person's box in the distance field.
        face_target: what the face blob marks: "head" (the head centre) or "face".
        head_refine: refine the head centre by a Hough-circle search around the face blob.
        calibrate: fit the person's segment proportions to their voxels on their first
            frame (``plugins.pose.body_calibration``); False = textbook proportions.
        calibrate_prior: std of the log-scale prior of that fit (small = stay textbook).
        seed: run seed (injected); ``reset()`` reseeds.
    """

    def __init__(self, *, heights: list | None = None, field_margin: int = 3,
                 face_target: str = "head", head_refine: bool = True, calibrate: bool = True,
                 calibrate_prior: float = 0.1, seed: int = 0) -> None:
        super().__init__()
        if face_target not in FACE_TARGETS:
            raise ConfigError(f"pose.face_target must be one of {FACE_TARGETS}, "
                              f"got {face_target!r}")
        self.heights = None if heights is None else list(heights)
        self.field_margin = int(field_margin)
        self.face_target = face_target
        self.head_refine = bool(head_refine)
        self.calibrate = bool(calibrate)
        self.calibrate_prior = float(calibrate_prior)
        if self.calibrate_prior <= 0:
            raise ConfigError(f"pose.calibrate_prior must be > 0, got {calibrate_prior}")
        self.seed = int(seed)
