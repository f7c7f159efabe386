"""Likelihood terms of the particle filter's shape cost, composed as a weighted list.

The shape cost of a particle is the mean over its bone sample points of a per-point cost;
that per-point cost is ``sum_i weight_i * term_i(points)`` over :class:`ShapeTerms`'
entries, so a new cue (for example a keypoint term) is one more entry, not a rewrite of
the search. Terms:

* :class:`VoxelTerm`: ``max(sdf, -cap) / voxel`` of the person's voxel distance field
  (``cap`` = the capsule radius for limb bones, unbounded for the torso and head);
* :class:`SilhouetteTerm`: ``-scale`` times the mean over views of the normalised mask
  distance transform at the projected point (``-outside_penalty`` outside the mask), the
  paper's cue. With few cameras the visual hull is fat (87 % excess volume with 4 ring
  cameras): the hull's distance field has its medial axis in the middle of the fat
  volume, while each view's mask still has its own medial axis where the body is.

``silhouette_weight`` (``auto`` or a number) is the weight of the silhouette term next to
the voxel term (weight 1). ``auto`` depends on the camera count (:func:`auto_weight`):
``AUTO_WEIGHTS``, at present 0 for every camera count (measured: no consistent gain on
the studio), so the default computes exactly what the voxel likelihood alone did.

All terms are vectorised over particles and points (one loop over the views).

Also here: :func:`gate_face_blob` (a face blob far below the top of the person is a hand
the blob stage mislabelled) and the ``pose.reinit`` metric hook (persons re-initialised
this frame, read from ``FrameResult.extra``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from framework.errors import ConfigError
from framework.geometry import CameraRig
from framework.registry import hookimpl
from plugins.pose.cues import PersonCues

#: ``auto`` silhouette weight by camera count (linear in between, the end values beyond).
#: Studio, seed 0, 4 ring cameras, MPJPE (mm) voxel alone -> with weight 1: handshake
#: 277 -> 215, kick 336 -> 358, shoulder touch 429 -> 449; with the face gate 0.5:
#: handshake 223 -> 202, kick 196 -> 275; 6 cameras handshake 25.5 -> 26.4 (weight 0.5).
#: No consistent gain, so ``auto`` is 0 for now (the voxel cost alone, bit for bit).
AUTO_WEIGHTS: dict[int, float] = {4: 0.0, 6: 0.0}
REINIT_KEY = "pose.reinit"  # FrameResult.extra: {person: 1} re-initialised this frame


class ShapeTerm(Protocol):
    """One per-point cost: ``points`` [n,K,3] metres, ``depth_cap`` [K] metres -> [n,K]."""

    needs_field: bool
    needs_silhouette: bool

    def __call__(self, cues: PersonCues, rig: CameraRig, points: np.ndarray,
                 depth_cap: np.ndarray) -> np.ndarray: ...


@dataclass
class VoxelTerm:
    """Voxel distance field cost (module docstring), in voxels."""

    needs_field: bool = True
    needs_silhouette: bool = False

    def __call__(self, cues: PersonCues, rig: CameraRig, points: np.ndarray,
                 depth_cap: np.ndarray) -> np.ndarray:
        d = cues.field(points)
        return np.maximum(d, -depth_cap) / cues.field.voxel_size


@dataclass
class SilhouetteTerm:
    """Mask distance transform cost (module docstring); ``scale`` puts it on the voxel
    cost's scale."""

    scale: float = 3.0
    outside_penalty: float = 1.0
    needs_field: bool = False
    needs_silhouette: bool = True

    def __call__(self, cues: PersonCues, rig: CameraRig, points: np.ndarray,
                 depth_cap: np.ndarray) -> np.ndarray:
        return -self.scale * cues.silhouette.score(rig, points, self.outside_penalty)


@dataclass
class ShapeTerms:
    """Weighted list of per-point terms; :meth:`__call__` sums them."""

    terms: list[tuple[float, ShapeTerm]] = field(default_factory=list)

    @property
    def needs_field(self) -> bool:
        return any(t.needs_field for w, t in self.terms if w)

    @property
    def needs_silhouette(self) -> bool:
        return any(t.needs_silhouette for w, t in self.terms if w)

    def __call__(self, cues: PersonCues, rig: CameraRig, points: np.ndarray,
                 depth_cap: np.ndarray) -> np.ndarray:
        """Per-point cost [n,K] of points [n,K,3]."""
        out = None
        for w, term in self.terms:
            if not w:
                continue
            c = term(cues, rig, points, depth_cap)
            # weight 1 exactly: no multiplication, so a single term keeps its bits
            c = c if w == 1.0 else w * c
            out = c if out is None else out + c
        if out is None:
            raise ConfigError("the pose likelihood has no term with a non-zero weight")
        return out


def auto_weight(num_cameras: int) -> float:
    """``auto`` silhouette weight for ``num_cameras`` (``AUTO_WEIGHTS``, linear between
    its entries, its end values beyond them)."""
    ks = sorted(AUTO_WEIGHTS)
    return float(np.interp(num_cameras, ks, [AUTO_WEIGHTS[k] for k in ks]))


def weight_number(value: str | float, key: str) -> float:
    """A term weight given as a number (>= 0); else one ``ConfigError`` line naming
    ``pose.<key>``."""
    try:
        w = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"pose.{key} must be auto or a number >= 0, "
                          f"got {value!r}") from None
    if not w >= 0:
        raise ConfigError(f"pose.{key} must be auto or a number >= 0, got {value}")
    return w


def silhouette_weight(value: str | float | None, num_cameras: int) -> float:
    """The silhouette term's weight from the config value (``auto`` or a number >= 0)."""
    if value is None or value == "auto":
        return auto_weight(num_cameras)
    return weight_number(value, "silhouette_weight")


def build_terms(likelihood: str, weight: float, scale: float, outside_penalty: float
                ) -> ShapeTerms:
    """The terms of ``likelihood`` (``voxel``: the voxel term plus the silhouette term at
    ``weight``; ``silhouette``: the silhouette term alone)."""
    sil = SilhouetteTerm(scale, outside_penalty)
    if likelihood == "silhouette":
        return ShapeTerms([(1.0, sil)])
    return ShapeTerms([(1.0, VoxelTerm()), (weight, sil)])


def gate_face_blob(cues: PersonCues, gate: float) -> None:
    """Drop the face blob when it lies more than ``gate`` metres below the top of the
    person's voxels: a hand labelled as the face (seen with few cameras) would otherwise
    pull the head down to the hand and fold the body over. ``gate`` <= 0: off."""
    face = cues.blobs.get("face")
    if gate > 0 and face is not None and face[2] < cues.top - gate:
        del cues.blobs["face"]


@hookimpl
def mvmocap_evaluate(result) -> dict[str, float] | None:
    """``pose.reinit``: persons re-initialised this frame (the mean over frames in
    metrics.json times ``frames`` is the run's count)."""
    if REINIT_KEY not in result.extra:
        return None
    return {REINIT_KEY: float(sum(result.extra[REINIT_KEY].values()))}
