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
- Qualisys Track Manager ``*.qca.txt`` (XML, read-only): see :mod:`framework.qualisys`.

A new format is a reader (path -> ``CameraRig``), optionally a writer, and one
``CalibrationFormat`` entry in :data:`FORMATS`.

Conventions, the same everywhere in mvmocap:

- World -> camera: ``x_cam = R @ x_world + t``; **t in metres**. A file may declare
  another unit (TOML ``[metadata] units = "mm"``, JSON ``"units": "mm"``; ``m``, ``cm``,
  ``mm``) or the caller may (``read_calibration(path, units="mm")``); undeclared
  translations that look like millimetres (any ``|t| > 100``) are a ``DataError``.
- Every reader checks every camera with :func:`validate_camera`: finite numbers, positive
  focal lengths, principal point inside the image, rotation orthonormal with det +1,
  pinhole model (``fisheye = true`` is refused).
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
from collections.abc import Callable, Mapping, Sequence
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
    "apply_units",
    "fit_to_image",
    "pad_image",
    "calibration_files",
    "calibration_format",
    "find_calibration",
    "read_calibration",
    "read_calibration_toml",
    "read_easymocap",
    "read_json",
    "validate_camera",
    "write_calibration",
    "write_calibration_toml",
    "write_easymocap",
    "write_json",
]

MM_THRESHOLD = 100.0
"""A translation component above this (metres) means the file is probably in millimetres."""


# --------------------------------------------------------------------------- validation

UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Length units a calibration may declare for its translations, and their size in metres."""

FIELDS = {"K": "K", "dist": "dist", "R": "R", "t": "t", "size": "size"}
"""Default labels of the camera fields in error messages (readers pass their own keys)."""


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


def validate_camera(path: Path, name: str, K: Any, dist: Any, R: Any, t: Any, size: Any, *,
                    fields: Mapping[str, str] | None = None,
                    files: Mapping[str, Path] | None = None,
                    where: str | None = None, fisheye: bool = False) -> Camera:
    """The checks every calibration reader applies to every camera, in one place.

    Args:
        path: the calibration file (named in every message).
        name: the camera's name.
        K: 3x3 intrinsics (9 values), pixels: fx, fy > 0, last row (0, 0, 1), principal
            point inside the image.
        dist: 0, 4 or 5 OpenCV coefficients k1 k2 p1 p2 [k3] (8 / 12 / 14 accepted when
            the extra ones are zero); None: no distortion.
        R: world -> camera rotation, a 3x3 matrix or a Rodrigues 3-vector: orthonormal
            with det +1.
        t: world -> camera translation (3 values), in the file's units.
        size: (width, height), positive integers, pixels.
        fields: label of each field (keys ``K dist R t size``) as the file names it.
        files: the file holding a field when not ``path`` (EasyMocap: intri / extri).
        where: how to name the camera (default ``camera 'NAME'``).
        fisheye: the file declares the fisheye lens model, which is refused.

    Returns:
        The camera. Any failure is a one-line DataError naming file, camera and field.
    """
    labels = {**FIELDS, **(fields or {})}
    who = where or f"camera {name!r}"

    def fail(key: str, problem: str) -> DataError:
        src = (files or {}).get(key, path)
        named = "" if repr(str(name)) in who else f" (camera {str(name)!r})"
        return DataError(f"{src}: {who} {labels[key]} {problem}{named}")

    def arr(key: str, value: Any, sizes: Sequence[int]) -> np.ndarray:
        if value is None:
            raise fail(key, "is missing")
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise fail(key, "is not numeric") from None
        if a.size not in sizes:
            want = " or ".join(str(s) for s in sizes)
            raise fail(key, f"must have {want} values, got shape {list(a.shape)}")
        if not np.all(np.isfinite(a)):
            raise fail(key, "has non-finite values")
        return a

    if fisheye:
        raise fail("dist", "is for the fisheye lens model (fisheye = true), which mvmocap "
                           "does not support: recalibrate with the pinhole model (OpenCV "
                           "k1 k2 p1 p2 [k3], e.g. anipose with fisheye = false)")
    Km = arr("K", K, (9,)).reshape(3, 3)
    if Km[0, 0] <= 0 or Km[1, 1] <= 0:
        raise fail("K", f"needs positive focal lengths, got fx={Km[0, 0]:g} fy={Km[1, 1]:g}")
    if np.any(np.abs(Km[2] - [0, 0, 1]) > 1e-9) or Km[1, 0] != 0:
        raise fail("K", "is not an intrinsic matrix ([[fx, s, cx], [0, fy, cy], [0, 0, 1]])")
    d = arr("dist", [] if dist is None else dist, (0, 4, 5, 8, 12, 14)).ravel()
    if d.size > 5:
        if np.any(d[5:] != 0):
            raise fail("dist", f"has {d.size} values; only OpenCV's 5-parameter model "
                               f"(k1 k2 p1 p2 k3) is supported")
        d = d[:5]
    r = arr("R", R, (3, 9))
    Rm = cv2.Rodrigues(r.reshape(3))[0] if r.size == 3 else r.reshape(3, 3)
    if not np.allclose(Rm @ Rm.T, np.eye(3), atol=1e-4) or np.linalg.det(Rm) < 0:
        raise fail("R", "is not a rotation (needs R R^T = I and det +1; got det "
                        f"{np.linalg.det(Rm):.3g})")
    tv = arr("t", t, (3,)).ravel()
    try:
        w, h = (v.item() if isinstance(v, np.generic) else v for v in size)
    except (TypeError, ValueError):
        raise fail("size", f"must be [width, height], got {size!r}") from None
    for v in (w, h):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v <= 0 or int(v) != v:
            raise fail("size", f"must be positive integers [width, height], got {[w, h]}")
    w, h = int(w), int(h)
    cx, cy = Km[0, 2], Km[1, 2]
    if not (0 <= cx <= w and 0 <= cy <= h):
        raise fail("K", f"principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} image "
                        f"(intrinsics of another resolution?)")
    try:
        return Camera(str(name), Km, d, Rm, tv, w, h)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from None


def _rig(path: Path, cams: list[Camera]) -> CameraRig:
    if not cams:
        raise DataError(f"{path}: no cameras")
    try:
        return CameraRig(cams)
    except ValueError as exc:
        raise DataError(f"{path}: {exc}") from None


def _units(path: Path, value: Any, key: str = "units") -> str | None:
    """A declared length unit (``m``, ``cm``, ``mm``) or None; DataError for others."""
    if value is None:
        return None
    if not isinstance(value, str) or value.strip().lower() not in UNITS:
        raise DataError(f"{path}: {key} must be one of {', '.join(UNITS)}, got {value!r}")
    return value.strip().lower()


def apply_units(rig: CameraRig, path: Path, units: str | None) -> CameraRig:
    """The rig with translations in metres.

    ``units`` declared (``m`` / ``cm`` / ``mm``): translations are scaled to metres.
    Undeclared: translations are taken as metres, and a rig whose camera distances look
    like millimetres (any ``|t| > MM_THRESHOLD``) is refused with the fix.
    """
    if units is None:
        tmax = max((float(np.abs(c.t).max()) for c in rig), default=0.0)
        if tmax > MM_THRESHOLD:
            raise DataError(
                f"{path}: camera translations up to {tmax:.0f} look like millimetres; "
                f"mvmocap expects metres: divide the translations by 1000, or declare the "
                f"units (units = \"mm\" in the file's [metadata] table / JSON top level, "
                f"convert-calibration --units mm, dataset.calibration_units=mm)")
        return rig
    scale = UNITS[units]
    if scale == 1.0:
        return rig
    return CameraRig([Camera(c.name, c.K, c.dist, c.R, c.t * scale, c.width, c.height)
                      for c in rig])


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


TOML_FIELDS = {"K": "matrix", "dist": "distortions", "R": "rotation", "t": "translation",
               "size": "size"}


def read_calibration_toml(path: Path) -> CameraRig:
    """Read an anipose / Pose2Sim calibration TOML into a ``CameraRig`` (file order).

    Every table holding a ``matrix`` is a camera; ``[metadata]`` and other tables are
    ignored. ``distortions`` may have 4 (k3 = 0) or 5 values; a camera without ``name``
    takes its table name. A camera with ``fisheye = true`` is refused (pinhole only).
    Translations are returned in the file's units (see :func:`read_calibration`).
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
        name = str(t.get("name", table))
        cams.append(validate_camera(
            path, name, t["matrix"], t.get("distortions"), t["rotation"], t["translation"],
            t["size"], fields=TOML_FIELDS, where=f"[{table}]",
            fisheye=bool(t.get("fisheye", False))))
    if not cams:
        raise DataError(f"{path}: no camera tables (a table with 'matrix', 'size', ...)")
    return _rig(path, cams)


def _toml_units(path: Path) -> str | None:
    """``units`` of the TOML's ``[metadata]`` table (or top level), None if undeclared."""
    data = read_toml(path)
    meta = data.get("metadata") if isinstance(data.get("metadata"), dict) else {}
    return _units(path, meta.get("units", data.get("units")))


# --------------------------------------------------------------------------- JSON


def read_json(path: str | Path) -> CameraRig:
    """Read ``{"cameras": [{"name", "K", "dist", "R", "t", "width", "height"}, ...]}``.

    ``R`` is a 3x3 matrix or a Rodrigues 3-vector; ``dist`` 0, 4 or 5 values; ``size``
    ``[w, h]`` is accepted instead of width / height. A camera with ``"fisheye": true`` or
    ``"model": "fisheye"`` is refused. An optional top-level ``"units"`` (m, cm, mm)
    declares the translations' unit.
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
        where = f"cameras[{i}] {name!r}"
        for key in ("K", "R", "t"):
            if key not in c:
                raise DataError(f"{path}: {where} has no {key!r}")
        fisheye = bool(c.get("fisheye", False)) or str(c.get("model", "")).lower() == "fisheye"
        cams.append(validate_camera(path, name, c["K"], c.get("dist"), c["R"], c["t"], (w, h),
                                    fields={"size": "width/height"}, where=where,
                                    fisheye=fisheye))
    return _rig(path, cams)


def _json_units(path: Path) -> str | None:
    """Top-level ``units`` of a calibration JSON, None if undeclared."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None  # the reader reports it
    return _units(path, data.get("units")) if isinstance(data, dict) else None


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
            H, W = _mat(intri, f"H_{n}"), _mat(intri, f"W_{n}")
            if H is None or W is None:
                K0 = _array(intri_path, f"K_{n}", K, (9,)).reshape(3, 3)
                W = np.array([round(2 * K0[0, 2] + 1)])
                H = np.array([round(2 * K0[1, 2] + 1)])
                guessed.append(n)
            w = _array(intri_path, f"W_{n}", W, (1,)).item()
            h = _array(intri_path, f"H_{n}", H, (1,)).item()
            # every field is named as the file that holds it names it
            cams.append(validate_camera(
                intri_path, n, K, dist, rot, T, (w, h),
                fields={"K": f"K_{n}", "dist": f"dist_{n}", "R": rot_key, "t": f"T_{n}",
                        "size": f"W_{n}/H_{n}"},
                files={"R": extri_path, "t": extri_path}, where=f"camera {n!r}"))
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
        units: path -> the length unit the file declares for its translations (``m``,
            ``cm``, ``mm``) or None when it declares none (None: never declared).
    """

    suffixes: tuple[str, ...]
    files: tuple[str, ...]
    read: Callable[[Path], CameraRig]
    write: Callable[[CameraRig, Path], list[Path]] | None
    outputs: Callable[[Path], list[Path]] | None = None
    names: tuple[str, ...] = ()
    lone: bool = True
    hint: str = ""
    units: Callable[[Path], str | None] | None = None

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


def _read_qualisys(path: Path) -> CameraRig:
    from framework.qualisys import read_qualisys  # it uses this module's validation

    return read_qualisys(path)


FORMATS: dict[str, CalibrationFormat] = {
    "toml": CalibrationFormat((".toml",), ("calibration.toml",), read_calibration_toml,
                              _write_toml_file, hint=".toml", units=_toml_units),
    "easymocap": CalibrationFormat((".yml", ".yaml"), ("intri.yml", "intri.yaml"),
                                   read_easymocap, _write_easymocap_files,
                                   outputs=_easymocap_outputs, names=("intri", "extri"),
                                   lone=False, hint="an EasyMocap folder / intri.yml / extri.yml"),
    "json": CalibrationFormat((".json",), ("calibration.json", "cameras.json"), read_json,
                              _write_json_file, hint=".json", units=_json_units),
    "qualisys": CalibrationFormat((".qca.txt",), (), _read_qualisys, None,
                                  hint="Qualisys .qca.txt", units=lambda p: "m"),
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
    ``*.toml`` / ``*.json`` / ``*.qca.txt``), else inside ``folder/calibration/`` (the
    Pose2Sim layout); DataError listing what was looked for."""
    folder = Path(folder)
    found = _find_in(folder)
    if found is None and (folder / "calibration").is_dir():
        found = _find_in(folder / "calibration")
    if found is None:
        raise DataError(f"{folder}: no calibration file (looked for "
                        f"{', '.join(CALIBRATION_NAMES)}, extri.yml, a single *.toml / "
                        f"*.json / *.qca.txt, here and in calibration/)")
    return found


def _find_in(folder: Path) -> Path | None:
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
    return None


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


def read_calibration(path: str | Path, units: str | None = None) -> CameraRig:
    """Read a camera rig from any supported calibration format.

    Args:
        path: a calibration file of one of :data:`FORMATS` (for EasyMocap either
            ``intri.yml`` or ``extri.yml``; the other one is taken from the same folder),
            or a folder holding one (see :func:`find_calibration`).
        units: the unit of the file's translations (``m``, ``cm``, ``mm``) when the file
            does not declare it (TOML ``[metadata] units``, JSON ``"units"``; Qualisys
            files are always millimetres and converted by their reader).

    Returns:
        The rig, cameras in file order, translations in metres. With no unit declared,
        translations are metres, and a file that looks like millimetres (a camera more
        than ``MM_THRESHOLD`` from the origin) is a DataError naming the fix.
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise DataError(f"{path}: calibration file not found")
    if path.is_dir():
        path = find_calibration(path)
    fmt = FORMATS[calibration_format(path)]
    rig = fmt.read(path)
    given = _units(path, units, "units argument")
    declared = fmt.units(path) if fmt.units is not None else None
    if given is not None and declared is not None and given != declared:
        raise DataError(f"{path}: the file's translations are in {declared}, but units="
                        f"{given} was given; drop the units option")
    # a reader that converts itself (Qualisys) declares metres: nothing more to scale
    return apply_units(rig, path, declared or given)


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


# --------------------------------------------------------------------------- image size


CROPS = ("end", "start", "centre")
"""Where the pixels a video lacks were cut off: ``end`` right / bottom (the principal
point stays), ``start`` left / top (it moves by the difference), ``centre`` half each."""

SIZE_TOLERANCE_PX = 16
"""Largest size difference (pixels, per dimension) read as a crop of the calibrated image;"""
SIZE_TOLERANCE_FRACTION = 0.02
"""... and as a fraction of the calibrated size. Larger differences are a DataError."""


def fit_to_image(cam: Camera, width: int, height: int, source: str | Path,
                 crop: str = "end") -> tuple[tuple[int, int, int, int] | None, str | None]:
    """How to bring images of ``width`` x ``height`` pixels back to the size ``cam`` was
    calibrated at, when they are a few pixels smaller (an encoder that dropped columns or
    rows): the padding that puts every pixel back where the calibration sees it.

    Args:
        cam: the calibrated camera.
        width, height: the size the images really have.
        source: the images' file (for the messages).
        crop: which side lost the pixels (:data:`CROPS`); ``"error"`` refuses any
            difference.

    Returns:
        (padding, message): ``(None, None)`` when the sizes agree; else the pixels to add
        ``(left, right, top, bottom)`` (black, see :func:`pad_image`) and a one-line
        message saying what was done. The camera is unchanged, so every view keeps one
        image size and the calibration holds as it is. A larger image, a difference
        beyond :data:`SIZE_TOLERANCE_PX` / :data:`SIZE_TOLERANCE_FRACTION`, or
        ``crop="error"`` is a DataError.
    """
    w, h = int(width), int(height)
    if (w, h) == cam.size:
        return None, None
    said = (f"{source}: image is {w}x{h}, calibration of camera {cam.name!r} says "
            f"{cam.width}x{cam.height}")
    if crop not in CROPS:
        raise DataError(f"{said}; resize the images or fix the calibration's image size "
                        f"(or accept a small crop with crop=end|start|centre)")
    dw, dh = cam.width - w, cam.height - h
    tol = [min(SIZE_TOLERANCE_PX, int(SIZE_TOLERANCE_FRACTION * s)) for s in cam.size]
    if dw < 0 or dh < 0 or dw > tol[0] or dh > tol[1]:
        raise DataError(f"{said}; only a crop of up to {tol[0]}x{tol[1]} pixels is accepted: "
                        f"the calibration is for other images (resize them, or calibrate "
                        f"at {w}x{h})")
    before = {"end": (0, 0), "start": (dw, dh), "centre": (dw // 2, dh // 2)}[crop]
    pad = (before[0], dw - before[0], before[1], dh - before[1])
    sides = {"end": ("right", "bottom"), "start": ("left", "top"),
             "centre": ("left and right", "top and bottom")}[crop]
    cut = " and ".join(f"{n} {what} on the {side}" for n, what, side in
                       ((dw, "columns", sides[0]), (dh, "rows", sides[1])) if n)
    msg = (f"{said}; treating it as cropped by {cut}: padded back to {cam.width}x"
           f"{cam.height} with black (crop=end|start|centre|error chooses)")
    return pad, msg


def pad_image(image: np.ndarray, pad: tuple[int, int, int, int] | None) -> np.ndarray:
    """``image`` [H,W(,C)] with ``pad`` = (left, right, top, bottom) zero pixels added."""
    if pad is None:
        return image
    left, right, top, bottom = pad
    widths = [(top, bottom), (left, right)] + [(0, 0)] * (image.ndim - 2)
    return np.pad(image, widths)
