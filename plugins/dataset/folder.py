"""Dataset plugin ``folder``: a sequence in mvmocap's on-disk format (see
``framework.dataset_io``), with its ground truth when present.

Ground truth read from disk: label maps (gt/labels), joints, blobs, params and touching
flags (gt/joints.npz). ``GroundTruth.label_points`` is *not* available from disk (it needs
the body model), so per-voxel ground truth is None for folder datasets.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from framework.data import GroundTruth, MultiViewFrame
from framework.dataset_io import read_calibration_toml, read_png, read_toml
from framework.errors import DataError
from framework.registry import hookimpl
from framework.stages import Dataset


class FolderDataset(Dataset):
    """A calibrated multi-view sequence stored as PNG folders.

    Args:
        path: dataset folder (holds calibration.toml and images/<camera>/).
        num_persons: number of people; default from dataset.toml, then gt/joints.npz,
            else 2.
        bounds: [[xmin, ymin, zmin], [xmax, ymax, zmax]] capture volume, metres; default
            from dataset.toml, else the base class default.
        fps: frames per second; default from dataset.toml, else 30.
    """

    def __init__(
        self,
        path: str,
        num_persons: int | None = None,
        bounds: list | None = None,
        fps: float | None = None,
    ) -> None:
        root = Path(str(path)).expanduser()
        if not root.is_dir():
            raise DataError(f"dataset path {root} does not exist; set dataset.path=DIR")
        self.root = root
        self.rig = read_calibration_toml(root / "calibration.toml")
        meta = read_toml(root / "dataset.toml") if (root / "dataset.toml").is_file() else {}
        self.name = str(meta.get("name", root.name))
        self.fps = float(fps if fps is not None else meta.get("fps", 30.0))

        # frames: the same PNG names in every camera folder
        names = None
        for cam in self.rig:
            d = root / "images" / cam.name
            if not d.is_dir():
                raise DataError(f"{d}: camera folder missing (calibration.toml names "
                                f"camera {cam.name!r})")
            files = sorted(p.name for p in d.glob("*.png"))
            if names is None:
                names, first = files, cam.name
            elif len(files) != len(names):
                raise DataError(f"{d}: {len(files)} frames, but images/{first} has "
                                f"{len(names)}; every camera needs the same frames")
            elif files != names:
                raise DataError(f"{d}: frame file names differ from images/{first}")
        self._files = names or []
        if not self._files:
            raise DataError(f"{root / 'images'}: no PNG frames")
        self._indices = [int(Path(f).stem) if Path(f).stem.isdigit() else i
                         for i, f in enumerate(self._files)]
        # image size against the calibration (first frame of every camera)
        for cam in self.rig:
            self._check_size(root / "images" / cam.name / self._files[0], cam, color=True)

        self._has_masks = (root / "masks").is_dir()
        self._has_labels = (root / "gt" / "labels").is_dir()
        self._gt: dict[str, np.ndarray] = {}
        jpath = root / "gt" / "joints.npz"
        if jpath.is_file():
            try:
                with np.load(jpath) as z:
                    self._gt = {k: z[k] for k in z.files}
            except (OSError, ValueError) as exc:
                raise DataError(f"{jpath}: unreadable ({exc})") from None
            for k in ("joints", "blobs", "params", "touching"):
                if k in self._gt and len(self._gt[k]) != len(self._files):
                    raise DataError(f"{jpath}: {k} has {len(self._gt[k])} frames, the images "
                                    f"{len(self._files)}")

        if num_persons is not None:
            self.num_persons = int(num_persons)
        elif "num_persons" in meta:
            self.num_persons = int(meta["num_persons"])
        elif "joints" in self._gt:
            self.num_persons = int(self._gt["joints"].shape[1])
        else:
            self.num_persons = 2
        b = bounds if bounds is not None else meta.get("bounds")
        self._bounds = None
        if b is not None:
            arr = np.asarray(b, dtype=np.float64)
            if arr.shape != (2, 3) or not np.all(np.isfinite(arr)):
                raise DataError(f"{root}: bounds must be finite [[x,y,z],[x,y,z]], got {b}")
            self._bounds = arr

    def _check_size(self, path: Path, cam, color: bool) -> np.ndarray:
        img = read_png(path, color=color)
        if img.shape[:2] != (cam.height, cam.width):
            raise DataError(f"{path}: image is {img.shape[1]}x{img.shape[0]}, calibration of "
                            f"camera {cam.name!r} says {cam.width}x{cam.height}")
        return img

    def __len__(self) -> int:
        return len(self._files)

    def bounds(self) -> np.ndarray:
        return self._bounds.copy() if self._bounds is not None else super().bounds()

    def background(self) -> np.ndarray | None:
        d = self.root / "background"
        if not d.is_dir():
            return None
        return np.stack([self._check_size(d / f"{c.name}.png", c, True) for c in self.rig])

    def __getitem__(self, i: int) -> MultiViewFrame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        f = self._files[i]
        images = np.stack(
            [self._check_size(self.root / "images" / c.name / f, c, True) for c in self.rig]
        )
        sil = None
        if self._has_masks:
            sil = np.stack([self._check_size(self.root / "masks" / c.name / f, c, False) > 127
                            for c in self.rig])
        gt = None
        if self._has_labels or self._gt:
            gt = GroundTruth()
            if self._has_labels:
                gt.label_maps = np.stack(
                    [self._check_size(self.root / "gt" / "labels" / c.name / f, c, False)
                     for c in self.rig]
                ).astype(np.uint8)
            for k in ("joints", "blobs", "params"):
                if k in self._gt:
                    setattr(gt, k, self._gt[k][i])
            if "touching" in self._gt:
                gt.touching = bool(self._gt["touching"][i])
        idx = self._indices[i]
        time = float(self._gt["times"][i]) if "times" in self._gt else idx / self.fps
        return MultiViewFrame(index=idx, time=time, images=images, silhouettes=sil, gt=gt)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("dataset", "folder", FolderDataset,
                 "multi-view PNG folders + calibration.toml (anipose style), GT when present")
