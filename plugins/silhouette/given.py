"""Silhouettes supplied by the dataset (``frame.silhouettes``), checked against the rig."""

from __future__ import annotations

import numpy as np

from framework.errors import DataError
from framework.registry import hookimpl
from framework.stages import FrameResult, SilhouetteStage


class GivenSilhouettes(SilhouetteStage):
    """Pass the dataset's masks through as [N,H,W] bool."""

    def __call__(self, result: FrameResult) -> np.ndarray:
        sil = result.frame.silhouettes
        if sil is None:
            name = getattr(getattr(self, "info", None), "name", "?")
            raise DataError(
                f"dataset {name} provides no silhouettes; use silhouette=background"
            )
        sil = np.asarray(sil)
        rig = self.rig
        if sil.ndim != 3 or sil.shape[0] != len(rig):
            raise DataError(
                f"dataset silhouettes have shape {sil.shape}, expected [{len(rig)},H,W] "
                f"for cameras {', '.join(rig.names)}"
            )
        for cam in rig:
            if (cam.height, cam.width) != sil.shape[1:]:
                raise DataError(
                    f"camera {cam.name!r}: silhouette is {sil.shape[2]}x{sil.shape[1]} but "
                    f"the calibration says {cam.width}x{cam.height}"
                )
        return sil.astype(bool, copy=False)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("silhouette", "given", GivenSilhouettes, "the dataset's own masks")
