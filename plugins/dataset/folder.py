"""Dataset plugin ``folder``: a sequence in mvmocap's on-disk format (see
``framework.dataset_io``), with its ground truth when present.

Frames come from ``images/<camera>/NNNNNN.png`` or, for real footage, from
``videos/<camera>.mp4|avi|...`` (decoded lazily, see ``framework.video``). The calibration
is ``calibration.toml`` or any format ``framework.calibration.read_calibration`` reads
(EasyMocap intri/extri.yml, JSON), found in the folder or given by ``calibration=``.

Ground truth read from disk: label maps (gt/labels), joints, blobs, params and touching
flags (gt/joints.npz). ``GroundTruth.label_points`` is *not* available from disk (it needs
the body model), so per-voxel ground truth is None for folder datasets.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from framework.calibration import read_calibration
from framework.data import GroundTruth, MultiViewFrame
from framework.dataset_io import FRAME_FMT, read_png
from framework.errors import DataError
from framework.registry import hookimpl
from framework.stages import Dataset
from framework.toml_io import read_toml
from framework.video import open_camera_videos
from plugins.dataset.bounds import auto_bounds


class FolderDataset(Dataset):
    """A calibrated multi-view sequence stored as PNG folders or one video per camera.

    Args:
        path: dataset folder (holds the calibration and images/<camera>/ or videos/).
        num_persons: number of people; default from dataset.toml, then gt/joints.npz,
            else 2.
        bounds: [[xmin, ymin, zmin], [xmax, ymax, zmax]] capture volume, metres; default
            from dataset.toml, else ``"auto"`` behaviour: the cameras' common field of view
            (``plugins.dataset.bounds.auto_bounds``). ``"auto"`` forces the latter.
        fps: frames per second; default from dataset.toml, else the videos', else 30.
        calibration: calibration file or folder (relative to ``path``); default: the
            first of calibration.toml, intri.yml + extri.yml, calibration.json in ``path``.
        start, stop, stride: which frames of the take to use (positions in the sorted
            image list / frame numbers of the videos), before the run's ``frames`` slice.
    """

    def __init__(
        self,
        path: str | Path,
        num_persons: int | None = None,
        bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
        | Literal["auto"] | None = None,
        fps: float | None = None,
        calibration: str | Path | None = None,
        start: int = 0,
        stop: int | None = None,
        stride: int = 1,
    ) -> None:
        root = Path(str(path)).expanduser()
        if not root.is_dir():
            raise DataError(f"dataset path {root} does not exist; set dataset.path=DIR")
        if int(stride) < 1 or int(start) < 0:
            raise DataError(f"dataset: need start >= 0 and stride >= 1, got start={start}, "
                            f"stride={stride}")
        self.root = root
        cal = root if calibration is None else root / Path(str(calibration)).expanduser()
        self.rig = read_calibration(cal)
        meta = read_toml(root / "dataset.toml") if (root / "dataset.toml").is_file() else {}
        self.name = str(meta.get("name", root.name))

        self._videos = None
        if not (root / "images").is_dir() and (root / "videos").is_dir():
            # real footage: one video per camera, frame numbers = file frame numbers
            self._videos = open_camera_videos(root / "videos", self.rig.names, int(start),
                                              stop, int(stride),
                                              sizes=[c.size for c in self.rig])
            n = len(self._videos[0])
            self._indices = [self._videos[0].frame_number(i) for i in range(n)]
            self._positions = list(self._indices)
            self._files = [FRAME_FMT.format(k) for k in self._indices]  # masks / labels
            self._num_all = self._videos[0].num_file_frames
            default_fps = self._videos[0].fps
        else:
            files = self._image_files(root)
            self._num_all = len(files)
            self._positions = list(range(len(files)))[int(start):stop:int(stride)]
            if not self._positions:
                raise DataError(f"{root / 'images'}: no frames in start={start} stop={stop} "
                                f"stride={stride} ({len(files)} frames)")
            self._files = [files[p] for p in self._positions]
            self._indices = [int(Path(f).stem) if Path(f).stem.isdigit() else p
                             for p, f in zip(self._positions, self._files, strict=True)]
            # image size against the calibration (first frame of every camera)
            for cam in self.rig:
                self._check_size(root / "images" / cam.name / self._files[0], cam, color=True)
            default_fps = 30.0
        self.fps = float(fps if fps is not None else meta.get("fps", default_fps))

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
                if k in self._gt and len(self._gt[k]) != self._num_all:
                    raise DataError(f"{jpath}: {k} has {len(self._gt[k])} frames, the "
                                    f"sequence {self._num_all}")

        if num_persons is not None:
            self.num_persons = int(num_persons)
        elif "num_persons" in meta:
            self.num_persons = int(meta["num_persons"])
        elif "joints" in self._gt:
            self.num_persons = int(self._gt["joints"].shape[1])
        else:
            self.num_persons = 2
        b = bounds if bounds is not None else meta.get("bounds", "auto")
        if isinstance(b, str):
            if b != "auto":
                raise DataError(f"{root}: bounds must be [[x,y,z],[x,y,z]] or 'auto', got {b!r}")
            self._bounds = auto_bounds(self.rig)
        else:
            arr = np.asarray(b, dtype=np.float64)
            if arr.shape != (2, 3) or not np.all(np.isfinite(arr)):
                raise DataError(f"{root}: bounds must be finite [[x,y,z],[x,y,z]], got {b}")
            self._bounds = arr

    def _image_files(self, root: Path) -> list[str]:
        """The PNG names shared by every images/<camera>/ folder (sorted)."""
        names = None
        for cam in self.rig:
            d = root / "images" / cam.name
            if not d.is_dir():
                raise DataError(f"{d}: camera folder missing (the calibration names "
                                f"camera {cam.name!r})")
            files = sorted(p.name for p in d.glob("*.png"))
            if names is None:
                names, first = files, cam.name
            elif len(files) != len(names):
                raise DataError(f"{d}: {len(files)} frames, but images/{first} has "
                                f"{len(names)}; every camera needs the same frames")
            elif files != names:
                raise DataError(f"{d}: frame file names differ from images/{first}")
        if not names:
            raise DataError(f"{root / 'images'}: no PNG frames")
        return names

    def _check_size(self, path: Path, cam, color: bool) -> np.ndarray:
        img = read_png(path, color=color)
        if img.shape[:2] != (cam.height, cam.width):
            raise DataError(f"{path}: image is {img.shape[1]}x{img.shape[0]}, calibration of "
                            f"camera {cam.name!r} says {cam.width}x{cam.height}")
        return img

    def __len__(self) -> int:
        return len(self._files)

    def bounds(self) -> np.ndarray:
        return self._bounds.copy()

    def background(self) -> np.ndarray | None:
        d = self.root / "background"
        if not d.is_dir():
            return None
        return np.stack([self._check_size(d / f"{c.name}.png", c, True) for c in self.rig])

    def __getitem__(self, i: int) -> MultiViewFrame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        f = self._files[i]
        if self._videos is not None:
            images = np.stack([r[i] for r in self._videos])
        else:
            images = np.stack(
                [self._check_size(self.root / "images" / c.name / f, c, True) for c in self.rig]
            )
        sil = None
        if self._has_masks:
            sil = np.stack([self._check_size(self.root / "masks" / c.name / f, c, False) > 127
                            for c in self.rig])
        gt = None
        pos = self._positions[i]
        if self._has_labels or self._gt:
            gt = GroundTruth()
            if self._has_labels:
                gt.label_maps = np.stack(
                    [self._check_size(self.root / "gt" / "labels" / c.name / f, c, False)
                     for c in self.rig]
                ).astype(np.uint8)
            for k in ("joints", "blobs", "params"):
                if k in self._gt:
                    setattr(gt, k, self._gt[k][pos])
            if "touching" in self._gt:
                gt.touching = bool(self._gt["touching"][pos])
        idx = self._indices[i]
        time = float(self._gt["times"][pos]) if "times" in self._gt else idx / self.fps
        return MultiViewFrame(index=idx, time=time, images=images, silhouettes=sil, gt=gt)


@hookimpl
def mvmocap_register(registry) -> None:
    registry.add("dataset", "folder", FolderDataset,
                 "multi-view PNG folders or videos + calibration (toml / EasyMocap / JSON), "
                 "GT when present")
