"""Base class of the pose plugins: the per-person cue options every estimator accepts.

Both estimators (``particle_filter``, ``voxel_fit``) derive from it, so it sits apart from
either of them rather than making one import the other.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from framework.errors import ConfigError
from framework.stages import FrameResult, PoseStage
from plugins.pose.body_calibration import SEGMENTS, calibrate_frames, standing_height
from plugins.pose.body_model import FACE_TARGETS
from plugins.pose.cues import PersonCues
from plugins.pose.kinematics import Skeleton

MASK_SOURCES = ("amodal", "projection")
# calibrate_joint_prior's default: the trunk and legs free to move (several frames show
# where the hips are), the arms near textbook (their lengths trade against the shoulder
# width: on the scripted studio they drift 5-7 % apart with a wide prior)
AUTO_JOINT_FRAMES, AUTO_JOINT_CAMERAS = 4, 6  # calibrate_frames: auto
JOINT_PRIOR = {"spine": 0.3, "thigh": 0.3, "shin": 0.3, "upper_arm": 0.1, "forearm": 0.1,
               "shoulder_width": 0.1}


def _joint_prior(value: Any) -> float | dict[str, float]:
    """``calibrate_joint_prior`` checked: a std > 0, or one per calibrated segment."""
    if isinstance(value, Mapping):
        if set(value) != set(SEGMENTS):
            raise ConfigError(f"pose.calibrate_joint_prior needs one std for each of "
                              f"{', '.join(SEGMENTS)}; got {', '.join(map(str, value))}")
        out = {str(k): float(v) for k, v in value.items()}
    else:
        out = float(value)
    if min(out.values() if isinstance(out, dict) else [out]) <= 0:
        raise ConfigError(f"pose.calibrate_joint_prior must be > 0, got {value}")
    return out


@dataclass
class JointSamples:
    """One person's frames kept for the joint proportion fit (``calibrate_frames``), from
    their first calibration until that fit is made."""

    frames: list[tuple[PersonCues, np.ndarray]] = field(default_factory=list)  # (cues, [33])
    since: int = 0  # fitted frames since the first calibration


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
        calibrate_frames: frames of the person in a second, joint fit of their
            proportions (``calibrate_frames`` of ``plugins.pose.body_calibration``: shared
            proportions, one pose per frame), made once that many frames are tracked,
            ``calibrate_spacing`` frames apart from the first; 1 = the first frame's fit
            only. ``auto``: ``AUTO_JOINT_FRAMES`` from ``AUTO_JOINT_CAMERAS`` cameras on,
            else 1 (a hull carved by four or five cameras is too fat to tell the
            proportions: the joint fit cost the 4-camera kick 40 -> 55 mm); 1 for a live
            source (the fit takes 4-7 s per person, which would stall the frame loop).
        calibrate_spacing: frames between two of those frames.
        calibrate_joint_prior: std of the log-scale prior of the joint fit (several
            frames say more than one, so it may be wider than ``calibrate_prior``): one
            number, or one per segment of ``plugins.pose.body_calibration.SEGMENTS``
            (None: ``JOINT_PRIOR``).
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
    # the body calibration's residual look-ups (``calibrate_frames``' ``kernels``); a
    # plugin with a ``kernels`` option sets its own
    kernels = "numba"

    def __init__(self, *, heights: Sequence[float | None] | None = None, field_margin: int = 3,
                 face_target: Literal["face", "head"] = "head", head_refine: bool = True,
                 calibrate: bool = True, calibrate_prior: float = 0.1,
                 calibrate_frames: int | Literal["auto"] = "auto", calibrate_spacing: int = 3,
                 calibrate_joint_prior: float | Mapping[str, float] | None = None,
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
        auto = calibrate_frames == "auto"
        if (not auto and int(calibrate_frames) < 1) or int(calibrate_spacing) < 1:
            raise ConfigError(f"pose.calibrate_frames (auto or >= 1) and "
                              f"pose.calibrate_spacing (>= 1) are {calibrate_frames} and "
                              f"{calibrate_spacing}")
        self.calibrate_frames_setting = calibrate_frames
        self.calibrate_frames = AUTO_JOINT_FRAMES if auto else int(calibrate_frames)
        self.calibrate_joint_prior = _joint_prior(
            JOINT_PRIOR if calibrate_joint_prior is None else calibrate_joint_prior)
        self.calibrate_spacing = int(calibrate_spacing)
        self.seed = int(seed)

    def prepare(self, rig, info) -> None:
        super().prepare(rig, info)
        if self.calibrate_frames_setting == "auto":
            # a live source (no look-ahead: ``info.frame`` None) would stall for the fit's
            # seconds and drop the frames that arrive meanwhile
            live = getattr(info, "frame", None) is None
            self.calibrate_frames = AUTO_JOINT_FRAMES \
                if len(rig) >= AUTO_JOINT_CAMERAS and not live else 1

    def _joint_start(self, cues: PersonCues, params: np.ndarray) -> JointSamples | None:
        """The joint fit's samples after a person's first calibration, its frame kept
        (None when ``calibrate_frames`` is 1: no joint fit)."""
        return JointSamples([(cues, params)]) if self.calibrate_frames > 1 else None

    def _joint_step(self, joint: JointSamples, sk: Skeleton, cues: PersonCues,
                    params: np.ndarray) -> tuple[Skeleton, np.ndarray] | None:
        """Count one more fitted frame (cues, pose [33] with skeleton ``sk``); keep every
        ``calibrate_spacing``-th; once ``calibrate_frames`` are kept, fit the proportions
        on all together (``calibrate_frames``, the stature kept) and return (the
        skeleton, this frame's pose [33] fitted with it); else None."""
        joint.since += 1
        if joint.since % self.calibrate_spacing:
            return None
        joint.frames.append((cues, params))
        if len(joint.frames) < self.calibrate_frames:
            return None
        frames, poses = zip(*joint.frames, strict=True)
        sk, fitted = calibrate_frames(sk, poses, frames, self.face_target,
                                      self.points_per_bone, self.blob_sigma,
                                      self.calibrate_joint_prior,
                                      stature=standing_height(sk),
                                      kernels=self.kernels)
        return sk, fitted[-1]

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
