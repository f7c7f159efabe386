"""Base class of the pose plugins: the per-person cue options every estimator accepts.

Both estimators (``particle_filter``, ``voxel_fit``) derive from it, so it sits apart from
either of them rather than making one import the other.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from framework.errors import ConfigError
from framework.stages import FrameResult, PoseStage
from plugins.pose.body_model import FACE_TARGETS

MASK_SOURCES = ("amodal", "projection")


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
        masks: the per-person masks the head refinement and the silhouette likelihood
            read: "amodal" (each person's whole projection, built here by the registry's
            ``amodal`` projection plugin, whatever the projection stage makes: these
            cues want a person's full outline, also where someone stands in front) or
            "projection" (the projection stage's masks).
        seed: run seed (injected); ``reset()`` reseeds.
        registry: the plugin registry (injected), to build the amodal projection.

    ``requires``: the volume, the segmentation and the blobs, and the projection stage's
    masks when ``masks="projection"`` and a cue reads masks. The estimators never read
    ``frame.images`` (``reads_images``: their cues are voxels, masks, blobs, keypoints).
    """

    reads_images = False

    def __init__(self, *, heights: Sequence[float | None] | None = None, field_margin: int = 3,
                 face_target: Literal["face", "head"] = "head", head_refine: bool = True,
                 calibrate: bool = True, calibrate_prior: float = 0.1,
                 masks: Literal["amodal", "projection"] = "amodal", seed: int = 0,
                 registry: Any = None) -> None:
        super().__init__()
        if masks not in MASK_SOURCES:
            raise ConfigError(f"pose.masks must be one of {', '.join(MASK_SOURCES)}, "
                              f"got {masks!r}")
        self.masks = masks
        self._registry = registry
        self._amodal = None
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

    def set_requires(self, reads_masks: bool) -> None:
        """Declare what the plugin reads (``reads_masks``: a cue of its config reads
        per-person masks)."""
        needs = ("volume", "segmentation", "blobs")
        if reads_masks and self.masks == "projection":
            needs += ("masks",)
        self.requires = needs

    @staticmethod
    def present(result: FrameResult, person: int, has_voxels: bool) -> bool:
        """Whether ``person`` is in the capture volume this frame: they have voxels
        (``has_voxels``) and, when the blob stage gives person ids, a blob carries theirs
        (the identity tracker outputs none for an absent person, ``plugins.blobs.identity``,
        *Presence*). A frame whose blobs carry no id at all leaves it to the voxels."""
        if not has_voxels:
            return False
        blobs = result.blobs.blobs3d if result.blobs is not None else []
        ids = {q for b in blobs for q in b.persons}
        return not ids or person in ids

    def person_masks(self, result: FrameResult) -> dict[int, np.ndarray] | None:
        """{person: [N,H,W] bool} masks the cues read (``masks``); call once a frame.
        With ``masks="amodal"`` these are the projection stage's own when that stage is
        the amodal plugin, else computed here."""
        if self.masks == "projection" or self.info.plugins.get("projection") == "amodal":
            return result.masks
        if self._amodal is None:
            from framework.registry import default_registry

            registry = self._registry or default_registry()
            self._amodal = registry.build("projection", {"name": "amodal"})
            self._amodal.prepare(self.rig, self.info)
        return self._amodal(result)
