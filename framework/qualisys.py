"""Qualisys Track Manager calibrations (``*.qca.txt``, XML), read into mvmocap's conventions.

One ``<camera serial=NAME>`` element per camera (file order kept), holding:

- ``<fov_video left top right bottom>``: the video's pixel window on the sensor
  (inclusive), so the image is ``right - left + 1`` x ``bottom - top + 1`` pixels.
- ``<intrinsic focalLengthU/V centerPointU/V ...>``: focal length and principal point in
  sensor units of 1/64 pixel (the principal point relative to the sensor, so the window's
  ``left`` / ``top`` are subtracted); ``radialDistortion1..3`` and
  ``tangentalDistortion1..2`` are OpenCV's k1 k2 k3 p1 p2 **as written** (not divided by
  64: an OpenCV checkerboard calibration of the same cameras gives k1 about -0.05 and k2
  about 0.15 where the file says -0.047 and 0.14; divided by 64 the lens would be almost
  distortion-free).
- ``<transform x y z r11..r33>``: the camera's position in the world, millimetres, and
  its orientation: the rows of ``[[r11 r12 r13] [r21 r22 r23] [r31 r32 r33]]`` are the
  Qualisys camera axes in world coordinates. Qualisys cameras look along their -z axis
  with y up; OpenCV's look along +z with y down, a half turn about the camera's x axis:
  ``R = diag(1, -1, -1) @ r``, ``t = -R @ position / 1000``.

The world frame is kept (Qualisys calibrations are Z up with the floor at z = 0, as
mvmocap expects). Only video cameras (``model`` naming video or ``none``, or no model)
are read; marker-only cameras are skipped.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from framework.errors import DataError
from framework.geometry import CameraRig

__all__ = ["SUBPIXEL", "read_qualisys"]

SUBPIXEL = 64.0
"""Qualisys sensor units per pixel (focal length and principal point)."""

QUALISYS_TO_OPENCV = np.diag([1.0, -1.0, -1.0])
"""A half turn about the camera x axis: Qualisys camera axes (y up, looking along -z) to
OpenCV's (y down, looking along +z)."""


def _number(path: Path, who: str, elem: ET.Element, key: str) -> float:
    value = elem.get(key)
    if value is None:
        raise DataError(f"{path}: {who}: <{elem.tag}> has no {key!r}")
    try:
        x = float(value)
    except ValueError:
        raise DataError(f"{path}: {who}: <{elem.tag} {key}={value!r}> is not a number") from None
    if not np.isfinite(x):
        raise DataError(f"{path}: {who}: <{elem.tag} {key}> is not finite")
    return x


def _child(path: Path, who: str, cam: ET.Element, tag: str) -> ET.Element:
    elem = cam.find(tag)
    if elem is None:
        raise DataError(f"{path}: {who}: no <{tag}> element")
    return elem


def read_qualisys(path: str | Path) -> CameraRig:
    """Read a Qualisys ``.qca.txt`` calibration (see the module docstring for the maths).

    Args:
        path: the ``.qca.txt`` file.

    Returns:
        The video cameras in file order, named by their ``serial``; translations in
        metres (the file's millimetres divided by 1000).
    """
    from framework.calibration import _rig, validate_camera  # calibration imports us lazily

    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise DataError(f"{path}: not a valid Qualisys XML file ({exc})") from None
    except OSError as exc:
        raise DataError(f"{path}: unreadable ({exc.strerror})") from None
    elems = root.findall("cameras/camera")
    if not elems:
        raise DataError(f"{path}: no <cameras><camera> elements (not a Qualisys .qca.txt?)")
    cams = []
    for i, cam in enumerate(elems):
        model = cam.get("model", "none").lower()
        if not any(m in model for m in ("video", "none")):
            continue  # a marker camera: no images to read
        name = cam.get("serial") or f"cam{i + 1:02d}"
        who = f"camera {name!r}"
        fov = _child(path, who, cam, "fov_video")
        left, top, right, bottom = (_number(path, who, fov, k)
                                    for k in ("left", "top", "right", "bottom"))
        intr = _child(path, who, cam, "intrinsic")
        fu, fv, cu, cv = (_number(path, who, intr, k) / SUBPIXEL for k in
                          ("focalLengthU", "focalLengthV", "centerPointU", "centerPointV"))
        k1, k2 = (_number(path, who, intr, f"radialDistortion{j}") for j in (1, 2))
        k3 = _number(path, who, intr, "radialDistortion3") if intr.get("radialDistortion3") \
            is not None else 0.0
        p1, p2 = (_number(path, who, intr, f"tangentalDistortion{j}") for j in (1, 2))
        skew = _number(path, who, intr, "skew") if intr.get("skew") is not None else 0.0
        K = np.array([[fu, skew, cu - left], [0.0, fv, cv - top], [0.0, 0.0, 1.0]])
        tr = _child(path, who, cam, "transform")
        pos = np.array([_number(path, who, tr, k) for k in "xyz"]) / 1000.0
        orient = np.array([[_number(path, who, tr, f"r{a}{b}") for b in "123"] for a in "123"])
        R = QUALISYS_TO_OPENCV @ orient
        cams.append(validate_camera(
            path, name, K, [k1, k2, p1, p2, k3], R, -R @ pos,
            (right - left + 1, bottom - top + 1),
            fields={"K": "<intrinsic>", "dist": "<intrinsic> distortion",
                    "R": "<transform> r11..r33", "t": "<transform> x y z",
                    "size": "<fov_video>"}))
    if not cams:
        raise DataError(f"{path}: no video cameras (every <camera> has a marker model)")
    return _rig(path, cams)
