"""Camera calibration files: read any supported format, write any, guess a capture volume.

Formats (chosen by file name / extension, see :func:`read_calibration`):

- ``calibration.toml`` (``*.toml``): mvmocap's own format, anipose / Pose2Sim style, one
  table per camera (delegated to ``framework.dataset_io``).
- EasyMocap ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage YAML): ``names`` (list of
  camera names), ``K_<cam>`` (3x3), ``dist_<cam>`` (1x4 / 1x5), optional ``H_<cam>`` /
  ``W_<cam>`` (image size), ``R_<cam>`` (Rodrigues 3x1) and / or ``Rot_<cam>`` (3x3; used
  when present), ``T_<cam>`` (3x1).
- JSON (``*.json``): ``{"cameras": [{"name", "K" 3x3, "dist" 4|5, "R" 3x3 or Rodrigues 3,
  "t" 3, "width", "height"}]}``.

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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from framework.dataset_io import read_calibration_toml, write_calibration_toml
from framework.errors import DataError
from framework.geometry import Camera, CameraRig

__all__ = [
    "auto_bounds",
    "calibration_format",
    "find_calibration",
    "read_calibration",
    "read_easymocap",
    "read_json",
    "write_calibration",
    "write_easymocap",
    "write_json",
]

MM_THRESHOLD = 100.0
"""A translation component above this (metres) means the file is probably in millimetres."""

CALIBRATION_NAMES = ("calibration.toml", "intri.yml", "intri.yaml", "calibration.json",
                     "cameras.json")
"""File names :func:`find_calibration` looks for in a folder, in this order."""


# --------------------------------------------------------------------------- dispatch


def find_calibration(folder: Path) -> Path:
    """The calibration file inside ``folder`` (first of ``CALIBRATION_NAMES``, then a single
    ``*.toml`` / ``*.json``); DataError listing what was looked for."""
    folder = Path(folder)
    for name in CALIBRATION_NAMES:
        if (folder / name).is_file():
            return folder / name
    if (folder / "extri.yml").is_file():
        return folder / "extri.yml"
    for ext in ("toml", "json"):
        found = [p for p in folder.glob(f"*.{ext}") if p.name != "dataset.toml"]
        if len(found) == 1:
            return found[0]
    raise DataError(f"{folder}: no calibration file (looked for {', '.join(CALIBRATION_NAMES)}"
                    f", extri.yml)")


def calibration_format(path: Path) -> str:
    """``"toml"``, ``"easymocap"`` or ``"json"`` for a calibration file / EasyMocap folder."""
    path = Path(path)
    name, ext = path.name.lower(), path.suffix.lower()
    if path.is_dir() or ext in (".yml", ".yaml") or name in ("intri", "extri"):
        return "easymocap"
    if ext == ".toml":
        return "toml"
    if ext == ".json":
        return "json"
    raise DataError(f"{path}: unknown calibration format (use .toml, .json, or an EasyMocap "
                    f"folder / intri.yml / extri.yml)")


def read_calibration(path: str | Path) -> CameraRig:
    """Read a camera rig from any supported calibration format.

    Args:
        path: a ``*.toml`` file, a ``*.json`` file, an EasyMocap ``intri.yml`` or
            ``extri.yml`` (the other one is taken from the same folder), or a folder
            holding one of these (see :func:`find_calibration`).

    Returns:
        The rig, cameras in file order; translations in the file's units (metres expected).
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise DataError(f"{path}: calibration file not found")
    if path.is_dir():
        path = find_calibration(path)
    fmt = calibration_format(path)
    if fmt == "toml":
        rig = read_calibration_toml(path)
    elif fmt == "json":
        rig = read_json(path)
    else:
        rig = read_easymocap(path)
    _warn_if_millimetres(rig, path)
    return rig


def write_calibration(rig: CameraRig, path: str | Path) -> list[Path]:
    """Write ``rig`` in the format ``path`` names (``.toml``, ``.json``, else EasyMocap:
    a folder or an ``intri.yml`` / ``extri.yml`` path). Returns the files written."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".toml":
        path.parent.mkdir(parents=True, exist_ok=True)
        write_calibration_toml(rig, path)
        return [path]
    if ext == ".json":
        write_json(rig, path)
        return [path]
    folder = path.parent if ext in (".yml", ".yaml") else path
    return list(write_easymocap(rig, folder))


def _warn_if_millimetres(rig: CameraRig, path: Path) -> None:
    tmax = max((float(np.abs(c.t).max()) for c in rig), default=0.0)
    if tmax > MM_THRESHOLD:
        warnings.warn(f"{path}: camera translations up to {tmax:.0f} look like millimetres; "
                      f"mvmocap expects metres (divide t by 1000)", UserWarning, stacklevel=3)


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


# --------------------------------------------------------------------------- capture volume


def _plane_extent(rig: CameraRig, z: float) -> np.ndarray | None:
    """[2,2] xy bounding box (min, max) of where the image borders' rays meet plane z."""
    pts = []
    for cam in rig:
        w, h = cam.width, cam.height
        s = np.linspace(0, 1, 9)
        border = np.concatenate([
            np.stack([s * (w - 1), np.zeros_like(s)], 1),
            np.stack([s * (w - 1), np.full_like(s, h - 1)], 1),
            np.stack([np.zeros_like(s), s * (h - 1)], 1),
            np.stack([np.full_like(s, w - 1), s * (h - 1)], 1),
            [[(w - 1) / 2, (h - 1) / 2]],
        ])
        o, d = cam.ray(border)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (z - o[2]) / d[:, 2]
        ok = np.isfinite(lam) & (lam > 0)
        pts.append(o[:2] + lam[ok, None] * d[ok, :2])
    allp = np.concatenate(pts) if pts else np.zeros((0, 2))
    if not len(allp):
        return None
    # rays nearly parallel to the plane land very far: clip to a generous radius
    c = rig.centers[:, :2].mean(0)
    reach = 10 * max(1.0, float(np.linalg.norm(rig.centers[:, :2] - c, axis=1).max()),
                     float(np.abs(rig.centers[:, 2] - z).max()))
    allp = np.clip(allp, c - reach, c + reach)
    return np.stack([allp.min(0), allp.max(0)])


def auto_bounds(rig: CameraRig, floor_z: float = 0.0, height: float = 2.2,
                margin: float = 0.1, min_views: int | None = None,
                samples: int = 100) -> np.ndarray:
    """Capture volume [2,3] (min corner, max corner), metres, from the cameras' common view.

    Samples the floor (``floor_z``) and a plane at ``floor_z + height`` on a ``samples`` x
    ``samples`` grid (refined once around what was found) and counts, per grid column
    (x, y), the cameras that see the point. The xy extent is the bounding box of the columns
    whose floor *and* top points are both seen by at least ``min_views`` cameras (default:
    all of them; ``len(rig) - 1`` gives a more generous volume) - where a standing person
    is fully visible. When no column qualifies (cameras too low or too narrow to see a whole
    person), the floor points alone decide, then either plane. The box is grown by
    ``margin`` (metres) in x and y; z runs from ``floor_z`` to ``floor_z + height``.
    A starting point: users override ``dataset.bounds`` in config.

    Returns:
        [2,3] float64 ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``, metres.
    """
    n = len(rig)
    if n == 0:
        raise DataError("auto_bounds: the rig has no cameras")
    need = int(min_views) if min_views is not None else n
    need = max(1, min(need, n))
    zs = (float(floor_z), float(floor_z + height))

    boxes = [b for b in (_plane_extent(rig, z) for z in zs) if b is not None]
    if not boxes:
        raise DataError("auto_bounds: no camera sees the floor; give dataset.bounds")
    box = np.stack([np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0)])

    kept = None
    for _ in range(2):  # coarse pass over every camera's footprint, then a fine one
        gx = np.linspace(box[0, 0], box[1, 0], samples)
        gy = np.linspace(box[0, 1], box[1, 1], samples)
        xy = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
        seen = []
        for z in zs:
            pts = np.concatenate([xy, np.full((len(xy), 1), z)], 1)
            count = np.zeros(len(xy), dtype=np.int32)
            for cam in rig:
                count += cam.visible(pts)
            seen.append(count >= need)
        floor, top = seen
        for ok in (floor & top, floor, floor | top):  # whole person, feet, anything
            if ok.any():
                break
        if not ok.any():
            break
        kept = xy[ok]
        cell = (box[1] - box[0]) / (samples - 1)
        box = np.stack([kept.min(0) - cell, kept.max(0) + cell])
    if kept is None:
        raise DataError(f"auto_bounds: no point of the floor or of z={zs[1]:g} m is seen by "
                        f"{need} of {n} cameras; give dataset.bounds explicitly")
    lo = np.append(kept.min(0) - margin, floor_z)
    hi = np.append(kept.max(0) + margin, floor_z + height)
    return np.stack([lo, hi])
