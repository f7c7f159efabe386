"""On-disk dataset format: writer (``mvmocap generate``) and calibration TOML I/O.

Layout (read back by the ``folder`` dataset plugin)::

    DATASET/
      calibration.toml                 one table per camera (any table name; [metadata]
                                       ignored): name, size [w, h], matrix (3x3),
                                       distortions (4 or 5, OpenCV order k1 k2 p1 p2 [k3]),
                                       rotation (Rodrigues 3), translation (3, metres);
                                       world -> camera (x_cam = R x_world + t)
      images/<camera>/<frame:06d>.png  RGB images
      masks/<camera>/<frame:06d>.png   optional silhouettes (0 / 255)
      background/<camera>.png          optional clean background plate
      gt/labels/<camera>/<frame:06d>.png  optional person label maps (0 background, 1..P)
      gt/joints.npz                    optional: joints [F,P,15,3] metres, names [15],
                                       touching [F] bool, blobs [F,P,5,3], params [F,P,33],
                                       frames [F] frame numbers
      dataset.toml                     optional: name, fps, num_persons, bounds [2][3],
                                       num_frames

The calibration tables follow the anipose / Pose2Sim convention, so files from those
tools load directly. Plain plumbing: no algorithm lives here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from framework.errors import DataError
from framework.geometry import Camera, CameraRig

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = [
    "FRAME_FMT",
    "read_calibration_toml",
    "read_png",
    "read_toml",
    "write_calibration_toml",
    "write_dataset",
    "write_png",
]

FRAME_FMT = "{:06d}.png"
"""File name of frame number ``i`` inside a per-camera folder."""


# --------------------------------------------------------------------------- small I/O


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; DataError naming the file when missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid TOML ({exc})") from None


def _write_toml(data: dict[str, Any], path: Path) -> None:
    import tomli_w

    with open(path, "wb") as f:
        tomli_w.dump(data, f)


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an [H,W,3] RGB uint8 image or an [H,W] uint8 map as PNG (lossless)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # cv2 writes BGR
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise DataError(f"{path}: could not write PNG")


def read_png(path: Path, color: bool = True) -> np.ndarray:
    """Read a PNG: [H,W,3] uint8 RGB (``color``) or [H,W] uint8; DataError if unreadable."""
    flag = cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED
    img = cv2.imread(str(path), flag)
    if img is None:
        raise DataError(f"{path}: unreadable image (missing or not a PNG)")
    if color:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if img.ndim == 3:  # a colour-saved mask: take the first channel
        img = img[..., 0]
    return img


# --------------------------------------------------------------------------- calibration


def write_calibration_toml(rig: CameraRig, path: Path) -> None:
    """Write the rig as anipose / Pose2Sim style calibration TOML (one table per camera)."""
    data: dict[str, Any] = {}
    for i, cam in enumerate(rig):
        data[f"cam_{i}"] = {
            "name": cam.name,
            "size": [int(cam.width), int(cam.height)],
            "matrix": [[float(x) for x in row] for row in cam.K],
            "distortions": [float(x) for x in cam.dist],
            "rotation": [float(x) for x in cam.rvec],
            "translation": [float(x) for x in cam.t],
        }
    data["metadata"] = {"format": "mvmocap", "convention": "x_cam = R x_world + t, metres"}
    _write_toml(data, Path(path))


def _floats(path: Path, table: str, key: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{path}: [{table}] {key} is not numeric") from None
    if shape and arr.shape != shape:
        raise DataError(f"{path}: [{table}] {key} must have shape {list(shape)}, got "
                        f"{list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{path}: [{table}] {key} has non-finite values")
    return arr


def read_calibration_toml(path: Path) -> CameraRig:
    """Read an anipose / Pose2Sim calibration TOML into a ``CameraRig`` (file order).

    Every table holding a ``matrix`` is a camera; ``[metadata]`` and other tables are
    ignored. ``distortions`` may have 4 (k3 = 0) or 5 values; a camera without ``name``
    takes its table name.
    """
    path = Path(path)
    data = read_toml(path)
    cams = []
    for table, t in data.items():
        if table == "metadata" or not isinstance(t, dict) or "matrix" not in t:
            continue
        for key in ("size", "matrix", "rotation", "translation"):
            if key not in t:
                raise DataError(f"{path}: [{table}] has no {key!r}")
        size = _floats(path, table, "size", t["size"], (2,))
        K = _floats(path, table, "matrix", t["matrix"], (3, 3))
        dist = _floats(path, table, "distortions", t.get("distortions", []), ())
        if dist.size not in (0, 4, 5):
            raise DataError(f"{path}: [{table}] distortions needs 4 or 5 values, got {dist.size}")
        rot = _floats(path, table, "rotation", t["rotation"], ())
        if rot.size not in (3, 9):
            raise DataError(f"{path}: [{table}] rotation must be Rodrigues [3] or a 3x3 matrix")
        tr = _floats(path, table, "translation", t["translation"], (3,))
        cams.append(Camera(str(t.get("name", table)), K, dist.ravel(), rot.reshape(-1),
                           tr, int(size[0]), int(size[1])))
    if not cams:
        raise DataError(f"{path}: no camera tables (a table with 'matrix', 'size', ...)")
    try:
        return CameraRig(cams)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------- writer


def write_dataset(dataset, out_dir: Path, progress: bool = True) -> Path:
    """Write every frame of ``dataset`` (a ``framework.stages.Dataset``) to ``out_dir``.

    Writes images, the silhouettes the frames carry (masks/), background plates when the
    dataset has them, ground-truth label maps and joints when the frames carry them, the
    calibration and dataset.toml. Frames are rendered / decoded one at a time. Frame
    files are numbered by ``frame.index``.

    Returns:
        ``out_dir`` (created if missing).
    """
    from tqdm import tqdm

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: exists and is not a directory; choose another out=DIR")
    out.mkdir(parents=True, exist_ok=True)
    rig: CameraRig = dataset.rig
    write_calibration_toml(rig, out / "calibration.toml")
    names = rig.names
    for sub in ("images", "masks", "gt/labels"):
        for n in names:
            (out / sub / n).mkdir(parents=True, exist_ok=True)

    bg = dataset.background()
    if bg is not None:
        (out / "background").mkdir(exist_ok=True)
        for n, plate in zip(names, bg, strict=True):
            write_png(out / "background" / f"{n}.png", plate)

    joints, blobs, params, touching, frames, times = [], [], [], [], [], []
    any_masks = any_labels = False
    for i in tqdm(range(len(dataset)), desc=f"write {dataset.name}", disable=not progress):
        fr = dataset[i]
        fname = FRAME_FMT.format(int(fr.index))
        frames.append(int(fr.index))
        times.append(float(fr.time))
        for v, n in enumerate(names):
            write_png(out / "images" / n / fname, fr.images[v])
            if fr.silhouettes is not None:
                any_masks = True
                write_png(out / "masks" / n / fname, fr.silhouettes[v].astype(np.uint8) * 255)
            if fr.gt is not None and fr.gt.label_maps is not None:
                any_labels = True
                write_png(out / "gt" / "labels" / n / fname,
                          fr.gt.label_maps[v].astype(np.uint8))
        gt = fr.gt
        joints.append(None if gt is None else gt.joints)
        blobs.append(None if gt is None else gt.blobs)
        params.append(None if gt is None else gt.params)
        touching.append(None if gt is None else gt.touching)

    # drop the optional folders that stayed empty
    for sub, used in (("masks", any_masks), ("gt/labels", any_labels)):
        if not used:
            for n in names:
                (out / sub / n).rmdir()
            (out / sub).rmdir()
    if not any_labels and (out / "gt").is_dir() and not any((out / "gt").iterdir()):
        (out / "gt").rmdir()

    arrays: dict[str, np.ndarray] = {}
    for key, seq in (("joints", joints), ("blobs", blobs), ("params", params)):
        if seq and all(x is not None for x in seq):
            arrays[key] = np.stack([np.asarray(x, dtype=np.float64) for x in seq])
    if touching and all(x is not None for x in touching):
        arrays["touching"] = np.asarray(touching, dtype=bool)
    if arrays:
        (out / "gt").mkdir(exist_ok=True)
        arrays["frames"] = np.asarray(frames, dtype=np.int64)
        arrays["times"] = np.asarray(times, dtype=np.float64)
        arrays["names"] = np.asarray(_eval_joint_names(arrays.get("joints")))
        np.savez_compressed(out / "gt" / "joints.npz", **arrays)

    bounds = np.asarray(dataset.bounds(), dtype=np.float64).reshape(2, 3)
    meta = {
        "name": str(dataset.name),
        "fps": float(dataset.fps),
        "num_persons": int(dataset.num_persons),
        "num_frames": len(frames),
        "bounds": [[float(x) for x in row] for row in bounds],
    }
    if not all(math.isfinite(x) for row in meta["bounds"] for x in row):
        raise DataError(f"dataset {dataset.name!r}: bounds() has non-finite values")
    _write_toml(meta, out / "dataset.toml")
    return out


def _eval_joint_names(joints: np.ndarray | None) -> list[str]:
    """Names of the evaluation joints (``framework.skeleton.EVAL_JOINTS`` when importable)."""
    n = 15 if joints is None else int(joints.shape[2])
    try:
        from framework.skeleton import EVAL_JOINTS

        if len(EVAL_JOINTS) == n:
            return list(EVAL_JOINTS)
    except ImportError:
        pass
    return [f"joint_{j}" for j in range(n)]
