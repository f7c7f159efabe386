"""Camera calibration files: every supported format behind one read / write dispatch.

Formats (chosen by file name, see :data:`FORMATS` and :func:`read_calibration`):

- ``calibration.toml`` (``*.toml``): mvmocap's own format, anipose / Pose2Sim style (files
  from those tools load directly). One table per camera (any table name; ``[metadata]``
  ignored): ``name``, ``size`` [w, h], ``matrix`` (3x3), ``distortions`` (4 or 5, OpenCV
  order k1 k2 p1 p2 [k3]), ``rotation`` (Rodrigues 3), ``translation`` (3, metres).
- EasyMocap ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage YAML): ``names`` (list of
  camera names), ``K_<cam>`` (3x3), ``dist_<cam>`` (1x4 / 1x5), optional ``H_<cam>`` /
  ``W_<cam>`` (image size), ``R_<cam>`` (Rodrigues 3x1) and / or ``Rot_<cam>`` (3x3; used
  when present), ``T_<cam>`` (3x1).
- JSON (``*.json``): ``{"cameras": [{"name", "K" 3x3, "dist" 4|5, "R" 3x3 or Rodrigues 3,
  "t" 3, "width", "height"}]}``.

A new format is a reader (path -> ``CameraRig``), optionally a writer, and one
``CalibrationFormat`` entry in :data:`FORMATS`.

Conventions, the same everywhere in mvmocap:

- World -> camera: ``x_cam = R @ x_world + t``; **t in metres**. A file whose translations
  look like millimetres (any ``|t| > 100``) is read as-is but triggers a ``UserWarning``.
- Lens distortion lives in the projection: ``Camera.project`` applies OpenCV's 5-parameter
  model (k1, k2, p1, p2, k3). Images, masks and 2D blobs stay in *distorted* image
  coordinates (nobody undistorts images); triangulation / back-projection undistorts
  points (``Camera.ray`` uses ``cv2.undistortPoints``).

A malformed file raises ``DataError`` with one line naming the file and the field.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from framework.errors import DataError
from framework.geometry import Camera, CameraRig
from framework.toml_io import read_toml, write_toml

__all__ = [
    "CALIBRATION_NAMES",
    "FORMATS",
    "CalibrationFormat",
    "calibration_files",
    "calibration_format",
    "find_calibration",
    "read_calibration",
    "read_calibration_toml",
    "read_easymocap",
    "read_json",
    "write_calibration",
    "write_calibration_toml",
    "write_easymocap",
    "write_json",
]

MM_THRESHOLD = 100.0
"""A translation component above this (metres) means the file is probably in millimetres."""


# --------------------------------------------------------------------------- validation


def _array(path: Path, field: str, value: Any, sizes: Sequence[int]) -> np.ndarray:
    """``value`` as a finite float array whose size is one of ``sizes`` (DataError if not)."""
    if value is None:
        raise DataError(f"{path}: missing {field}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{path}: {field} is not numeric") from None
    if arr.size not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise DataError(f"{path}: {field} must have {want} values, got shape {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{path}: {field} has non-finite values")
    return arr


def _rotation(path: Path, field: str, value: Any) -> np.ndarray:
    """[3,3] rotation from a 3x3 matrix or a Rodrigues 3-vector; checks orthonormality."""
    arr = _array(path, field, value, (3, 9))
    R = cv2.Rodrigues(arr.reshape(3))[0] if arr.size == 3 else arr.reshape(3, 3)
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise DataError(f"{path}: {field} is not a rotation (R R^T != I or det < 0)")
    return R


def _camera(path: Path, prefix: str, name: str, K: Any, dist: Any, R: Any, t: Any,
            width: Any, height: Any) -> Camera:
    K = _array(path, f"{prefix}K", K, (9,)).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-9:
        raise DataError(f"{path}: {prefix}K is not an intrinsic matrix (fx, fy > 0, K[2,2]=1)")
    d = _array(path, f"{prefix}dist", [] if dist is None else dist, (0, 4, 5, 8, 12, 14))
    if d.size > 5:
        if np.any(d.ravel()[5:] != 0):
            raise DataError(f"{path}: {prefix}dist has {d.size} values; only OpenCV's "
                            f"5-parameter model (k1 k2 p1 p2 k3) is supported")
        d = d.ravel()[:5]
    R = _rotation(path, f"{prefix}R", R)
    t = _array(path, f"{prefix}t", t, (3,))
    size = []
    for key, v in (("width", width), ("height", height)):
        if v is None or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not math.isfinite(v) or int(v) <= 0 or int(v) != v:
            raise DataError(f"{path}: {prefix}{key} must be a positive integer, got {v!r}")
        size.append(int(v))
    try:
        return Camera(str(name), K, d.ravel(), R, t.ravel(), size[0], size[1])
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from None


def _rig(path: Path, cams: list[Camera]) -> CameraRig:
    if not cams:
        raise DataError(f"{path}: no cameras")
    try:
        return CameraRig(cams)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------- TOML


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
    write_toml(data, Path(path))


def _floats(path: Path, table: str, key: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` of ``[table] key`` as a finite float array of ``shape`` (any shape for ``()``)."""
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
    return _rig(path, cams)


# --------------------------------------------------------------------------- JSON


def read_json(path: str | Path) -> CameraRig:
    """Read ``{"cameras": [{"name", "K", "dist", "R", "t", "width", "height"}, ...]}``.

    ``R`` is a 3x3 matrix or a Rodrigues 3-vector; ``dist`` 0, 4 or 5 values; ``size``
    ``[w, h]`` is accepted instead of width / height.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("cameras"), list) \
            or not data["cameras"]:
        raise DataError(f"{path}: needs a non-empty list 'cameras' "
                        f"([{{name, K, dist, R, t, width, height}}, ...])")
    cams = []
    for i, c in enumerate(data["cameras"]):
        if not isinstance(c, dict):
            raise DataError(f"{path}: cameras[{i}] is not an object")
        name = c.get("name", f"cam{i}")
        w, h = c.get("width"), c.get("height")
        if (w is None or h is None) and isinstance(c.get("size"), list) and len(c["size"]) == 2:
            w, h = c["size"]
        p = f"cameras[{i}] ({name}) "
        for key in ("K", "R", "t"):
            if key not in c:
                raise DataError(f"{path}: {p}has no {key!r}")
        cams.append(_camera(path, p, name, c["K"], c.get("dist"), c["R"], c["t"], w, h))
    return _rig(path, cams)


def write_json(rig: CameraRig, path: str | Path) -> Path:
    """Write ``rig`` as JSON (R as a 3x3 matrix, full float precision)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cams = [{
        "name": c.name,
        "width": int(c.width),
        "height": int(c.height),
        "K": c.K.tolist(),
        "dist": c.dist.tolist(),
        "R": c.R.tolist(),
        "t": c.t.tolist(),
    } for c in rig]
    doc = {"convention": "x_cam = R x_world + t; t in metres; dist = OpenCV k1 k2 p1 p2 k3",
           "cameras": cams}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


# --------------------------------------------------------------------------- EasyMocap


def _easymocap_pair(path: Path) -> tuple[Path, Path]:
    folder = path if path.is_dir() else path.parent
    pair = []
    for stem in ("intri", "extri"):
        for ext in (".yml", ".yaml"):
            if (folder / f"{stem}{ext}").is_file():
                pair.append(folder / f"{stem}{ext}")
                break
        else:
            raise DataError(f"{folder / (stem + '.yml')}: file not found (EasyMocap "
                            f"calibration needs intri.yml and extri.yml in one folder)")
    return pair[0], pair[1]


def _open_storage(path: Path) -> cv2.FileStorage:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # cv2 may wrap its parse error in SystemError
        cause = exc.__cause__ or exc.__context__ or exc
        lines = [ln for ln in str(cause).strip().splitlines() if ln.strip()]
        msg = lines[-1].strip() if lines else "parse error"
        raise DataError(f"{path}: not a valid OpenCV YAML file ({msg})") from None
    if not fs.isOpened():
        raise DataError(f"{path}: cannot open as OpenCV YAML")
    return fs


def _names(fs: cv2.FileStorage, path: Path) -> list[str]:
    node = fs.getNode("names")
    if node.empty() or not node.isSeq() or node.size() == 0:
        raise DataError(f"{path}: missing 'names' (the list of camera names)")
    out = []
    for i in range(node.size()):
        n = node.at(i)
        out.append(n.string() if n.isString() else str(int(n.real())))
    return out


def _mat(fs: cv2.FileStorage, key: str) -> np.ndarray | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    if node.isInt() or node.isReal():
        return np.array([node.real()])
    m = node.mat()
    if m is None and node.isSeq():  # a plain YAML list instead of !!opencv-matrix
        m = np.array([node.at(i).real() for i in range(node.size())])
    return m


def read_easymocap(path: str | Path) -> CameraRig:
    """Read EasyMocap's ``intri.yml`` + ``extri.yml`` (``path``: either file or their folder).

    Image size comes from ``H_<cam>`` / ``W_<cam>`` when present; otherwise it is guessed
    as ``2 * principal point + 1`` with a warning (the folder dataset checks it against
    the images).
    """
    intri_path, extri_path = _easymocap_pair(Path(path))
    intri, extri = _open_storage(intri_path), _open_storage(extri_path)
    try:
        names = _names(intri, intri_path)
        cams = []
        guessed = []
        for n in names:
            K = _mat(intri, f"K_{n}")
            if K is None:
                raise DataError(f"{intri_path}: missing K_{n}")
            dist = _mat(intri, f"dist_{n}")
            rot = _mat(extri, f"Rot_{n}")
            rot_key = f"Rot_{n}"
            if rot is None:
                rot, rot_key = _mat(extri, f"R_{n}"), f"R_{n}"
            if rot is None:
                raise DataError(f"{extri_path}: missing R_{n} / Rot_{n}")
            T = _mat(extri, f"T_{n}")
            if T is None:
                raise DataError(f"{extri_path}: missing T_{n}")
            # validate fields against the file that holds them
            K = _array(intri_path, f"K_{n}", K, (9,)).reshape(3, 3)
            if dist is not None:
                dist = _array(intri_path, f"dist_{n}", dist, (0, 4, 5, 8, 12, 14))
            R = _rotation(extri_path, rot_key, rot)
            T = _array(extri_path, f"T_{n}", T, (3,))
            H, W = _mat(intri, f"H_{n}"), _mat(intri, f"W_{n}")
            if H is None or W is None:
                W = np.array([round(2 * K[0, 2] + 1)])
                H = np.array([round(2 * K[1, 2] + 1)])
                guessed.append(n)
            w = _array(intri_path, f"W_{n}", W, (1,)).item()
            h = _array(intri_path, f"H_{n}", H, (1,)).item()
            cams.append(_camera(intri_path, f"camera {n}: ", n, K, dist, R, T, w, h))
        if guessed:
            warnings.warn(f"{intri_path}: no H_/W_ image size for {', '.join(guessed)}; "
                          f"guessed 2*principal point+1", UserWarning, stacklevel=2)
        return _rig(intri_path, cams)
    finally:
        intri.release()
        extri.release()


def write_easymocap(rig: CameraRig, folder: str | Path) -> tuple[Path, Path]:
    """Write ``folder/intri.yml`` and ``folder/extri.yml`` (EasyMocap layout, plus
    ``H_<cam>`` / ``W_<cam>``). Returns the two paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = folder / "intri.yml", folder / "extri.yml"
    fs_i = cv2.FileStorage(str(paths[0]), cv2.FILE_STORAGE_WRITE)
    fs_e = cv2.FileStorage(str(paths[1]), cv2.FILE_STORAGE_WRITE)
    if not fs_i.isOpened() or not fs_e.isOpened():
        raise DataError(f"{folder}: cannot write intri.yml / extri.yml")
    for fs in (fs_i, fs_e):
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for c in rig:
            fs.write("", c.name)
        fs.endWriteStruct()
    for c in rig:
        fs_i.write(f"K_{c.name}", c.K)
        fs_i.write(f"dist_{c.name}", c.dist.reshape(1, 5))
        fs_i.write(f"H_{c.name}", int(c.height))
        fs_i.write(f"W_{c.name}", int(c.width))
        fs_e.write(f"R_{c.name}", c.rvec.reshape(3, 1))
        fs_e.write(f"Rot_{c.name}", c.R)
        fs_e.write(f"T_{c.name}", c.t.reshape(3, 1))
    fs_i.release()
    fs_e.release()
    return paths


# --------------------------------------------------------------------------- format table


@dataclass(frozen=True)
class CalibrationFormat:
    """How one calibration format is recognised, found in a folder, read and written.

    Attributes:
        suffixes: lower-case file-name endings that name the format (e.g. ``.toml``;
            several dots are fine, e.g. ``.qca.txt``).
        files: file names :func:`find_calibration` looks for in a folder, in order.
        read: path -> rig (cameras in file order).
        write: (rig, path) -> the files written; None for a read-only format.
        outputs: path -> the files ``write`` writes for that path (None: ``[path]``).
        names: extension-less file names that also name the format.
        lone: a folder holding exactly one ``*<suffix>`` file (``dataset.toml`` aside)
            is read from that file.
        hint: how to name such a file, for error messages.
    """

    suffixes: tuple[str, ...]
    files: tuple[str, ...]
    read: Callable[[Path], CameraRig]
    write: Callable[[CameraRig, Path], list[Path]] | None
    outputs: Callable[[Path], list[Path]] | None = None
    names: tuple[str, ...] = ()
    lone: bool = True
    hint: str = ""

    def matches(self, path: Path) -> bool:
        """Does ``path``'s file name name this format?"""
        name = Path(path).name.lower()
        return name in self.names or name.endswith(self.suffixes)


def _write_toml_file(rig: CameraRig, path: Path) -> list[Path]:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_calibration_toml(rig, path)
    return [path]


def _write_json_file(rig: CameraRig, path: Path) -> list[Path]:
    return [write_json(rig, path)]


def _easymocap_folder(path: Path) -> Path:
    """The folder an EasyMocap calibration goes to: ``path`` or the folder of its yml."""
    return path.parent if path.suffix.lower() in (".yml", ".yaml") else path


def _write_easymocap_files(rig: CameraRig, path: Path) -> list[Path]:
    return list(write_easymocap(rig, _easymocap_folder(path)))


def _easymocap_outputs(path: Path) -> list[Path]:
    folder = _easymocap_folder(path)
    return [folder / "intri.yml", folder / "extri.yml"]


FORMATS: dict[str, CalibrationFormat] = {
    "toml": CalibrationFormat((".toml",), ("calibration.toml",), read_calibration_toml,
                              _write_toml_file, hint=".toml"),
    "easymocap": CalibrationFormat((".yml", ".yaml"), ("intri.yml", "intri.yaml"),
                                   read_easymocap, _write_easymocap_files,
                                   outputs=_easymocap_outputs, names=("intri", "extri"),
                                   lone=False, hint="an EasyMocap folder / intri.yml / extri.yml"),
    "json": CalibrationFormat((".json",), ("calibration.json", "cameras.json"), read_json,
                              _write_json_file, hint=".json"),
}
"""The calibration formats by name; their order is the order of :data:`CALIBRATION_NAMES`
and of the lone-file search in :func:`find_calibration`."""

FOLDER_FORMAT = "easymocap"
"""The format of a folder path, and of a path no format's name matches when writing."""

CALIBRATION_NAMES: tuple[str, ...] = tuple(n for f in FORMATS.values() for n in f.files)
"""File names :func:`find_calibration` looks for in a folder, in this order."""


# --------------------------------------------------------------------------- dispatch


def find_calibration(folder: Path) -> Path:
    """The calibration file inside ``folder`` (first of ``CALIBRATION_NAMES``, then a single
    ``*.toml`` / ``*.json``); DataError listing what was looked for."""
    folder = Path(folder)
    for name in CALIBRATION_NAMES:
        if (folder / name).is_file():
            return folder / name
    if (folder / "extri.yml").is_file():  # either EasyMocap file names the pair
        return folder / "extri.yml"
    for fmt in FORMATS.values():
        if not fmt.lone:
            continue
        for suffix in fmt.suffixes:
            found = [p for p in folder.glob(f"*{suffix}") if p.name != "dataset.toml"]
            if len(found) == 1:
                return found[0]
    raise DataError(f"{folder}: no calibration file (looked for {', '.join(CALIBRATION_NAMES)}"
                    f", extri.yml)")


def _named_format(path: Path) -> str | None:
    """The format whose file names match ``path``'s name, else None."""
    for key, fmt in FORMATS.items():
        if fmt.matches(path):
            return key
    return None


def calibration_format(path: Path) -> str:
    """The :data:`FORMATS` key of a calibration file or folder (e.g. ``"toml"``)."""
    path = Path(path)
    key = FOLDER_FORMAT if path.is_dir() else _named_format(path)
    if key is None:
        hints = ", ".join(f.hint for f in FORMATS.values() if f.hint)
        raise DataError(f"{path}: unknown calibration format (use {hints})")
    return key


def read_calibration(path: str | Path) -> CameraRig:
    """Read a camera rig from any supported calibration format.

    Args:
        path: a calibration file of one of :data:`FORMATS` (for EasyMocap either
            ``intri.yml`` or ``extri.yml``; the other one is taken from the same folder),
            or a folder holding one (see :func:`find_calibration`).

    Returns:
        The rig, cameras in file order; translations in the file's units (metres expected).
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise DataError(f"{path}: calibration file not found")
    if path.is_dir():
        path = find_calibration(path)
    rig = FORMATS[calibration_format(path)].read(path)
    _warn_if_millimetres(rig, path)
    return rig


def _writer_format(path: Path) -> tuple[str, CalibrationFormat]:
    key = _named_format(path) or FOLDER_FORMAT
    return key, FORMATS[key]


def write_calibration(rig: CameraRig, path: str | Path) -> list[Path]:
    """Write ``rig`` in the format ``path`` names (``.toml``, ``.json``, else EasyMocap:
    a folder or an ``intri.yml`` / ``extri.yml`` path). Returns the files written."""
    path = Path(path)
    key, fmt = _writer_format(path)
    if fmt.write is None:
        raise DataError(f"{path}: the {key} calibration format is read-only")
    return fmt.write(rig, path)


def calibration_files(path: str | Path) -> list[Path]:
    """The files :func:`write_calibration` writes for ``path`` (nothing is written)."""
    path = Path(path)
    fmt = _writer_format(path)[1]
    return fmt.outputs(path) if fmt.outputs is not None else [path]


def _warn_if_millimetres(rig: CameraRig, path: Path) -> None:
    tmax = max((float(np.abs(c.t).max()) for c in rig), default=0.0)
    if tmax > MM_THRESHOLD:
        warnings.warn(f"{path}: camera translations up to {tmax:.0f} look like millimetres; "
                      f"mvmocap expects metres (divide t by 1000)", UserWarning, stacklevel=3)
