"""2D keypoint files of pose detectors: skeleton formats, readers and writers (plumbing).

Formats (named point lists, in the detectors' own order; ``FORMATS``):

* ``coco17``: COCO keypoints (nose, eyes, ears, shoulders, elbows, wrists, hips, knees,
  ankles; left before right).
* ``halpe26``: COCO-17 + head, neck, hip (mid-hip), big toes, small toes, heels
  (AlphaPose's Halpe, RTMPose's default in Pose2Sim).
* ``body25``: OpenPose BODY_25 (nose, neck, right arm, left arm, mid-hip, right leg,
  left leg, eyes, ears, left foot, right foot).
* ``wholebody133``: COCO-WholeBody: COCO-17, 6 foot points, 68 face points, 21 left-hand,
  21 right-hand points (rtmlib / Pose2Sim ``COCO_133``).
* ``body25_hands``: BODY_25 followed by OpenPose's ``hand_left_keypoints_2d`` and
  ``hand_right_keypoints_2d`` (21 each), what an OpenPose file with ``--hand`` holds.

Hand points are named ``<side>_hand_<i>`` (i = 0 wrist, 1-4 thumb, 5-8 index, 9-12
middle, 13-16 ring, 17-20 little finger; OpenPose's and COCO-WholeBody's common order),
face points ``face_<i>``.

File layout (OpenPose JSON, one file per camera and frame)::

    {"version": 1.3, "people": [{"person_id": [-1],
      "pose_keypoints_2d": [x0, y0, c0, x1, y1, c1, ...],
      "hand_left_keypoints_2d": [...], "hand_right_keypoints_2d": [...],
      "face_keypoints_2d": [...]}]}

x, y in pixels of the frame image, c the detector's confidence in 0..1; a point not
found is (0, 0, 0). Folder layouts read by ``KeypointFolder`` (found automatically):

* ``TAKE/keypoints/<camera>/<stem>_keypoints.json``, ``<stem>`` the stem of the frame's
  image file (``000012`` for ``images/cam0/000012.png``): what ``mvmocap generate`` writes;
* OpenPose: ``TAKE/keypoints/<camera>/<name>_<frame:012d>_keypoints.json``;
* Pose2Sim 0.10: ``TAKE/pose/<video>_json/<video>_<frame:06d>.json`` (the camera's
  folder is the one whose name, less ``_json``, is or contains the camera name).

Errors are ``framework.errors.DataError`` with one line naming the file and the fix.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import orjson

from framework.data import Keypoints2D
from framework.errors import DataError

__all__ = [
    "FORMATS",
    "KeypointFolder",
    "detect_format",
    "find_keypoint_folder",
    "format_index",
    "read_openpose_json",
    "write_openpose_json",
]

COCO17: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
HALPE26: tuple[str, ...] = COCO17 + (
    "head", "neck", "mid_hip", "left_big_toe", "right_big_toe",
    "left_small_toe", "right_small_toe", "left_heel", "right_heel",
)
BODY25: tuple[str, ...] = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist", "mid_hip",
    "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
    "right_eye", "left_eye", "right_ear", "left_ear",
    "left_big_toe", "left_small_toe", "left_heel",
    "right_big_toe", "right_small_toe", "right_heel",
)
HAND21 = tuple(range(21))
LEFT_HAND = tuple(f"left_hand_{i}" for i in HAND21)
RIGHT_HAND = tuple(f"right_hand_{i}" for i in HAND21)
WHOLEBODY133: tuple[str, ...] = COCO17 + (
    "left_big_toe", "left_small_toe", "left_heel",
    "right_big_toe", "right_small_toe", "right_heel",
) + tuple(f"face_{i}" for i in range(68)) + LEFT_HAND + RIGHT_HAND

FORMATS: dict[str, tuple[str, ...]] = {
    "coco17": COCO17,
    "halpe26": HALPE26,
    "body25": BODY25,
    "wholebody133": WHOLEBODY133,
    "body25_hands": BODY25 + LEFT_HAND + RIGHT_HAND,
}
"""Keypoint names of each format, in the order of the detector's output."""

_BY_COUNT = {17: "coco17", 26: "halpe26", 25: "body25", 133: "wholebody133"}
_HAND_KEYS = ("hand_left_keypoints_2d", "hand_right_keypoints_2d")


@functools.cache
def format_index(fmt: str) -> dict[str, int]:
    """{point name: index} of format ``fmt`` (one shared dict per format: do not modify);
    DataError for an unknown format."""
    if fmt not in FORMATS:
        raise DataError(f"keypoint format {fmt!r} unknown; use one of {sorted(FORMATS)}")
    return {n: i for i, n in enumerate(FORMATS[fmt])}


def detect_format(count: int, given: str | None = None, where: str = "keypoints") -> str:
    """The format of a body array of ``count`` points: ``given`` (checked against the
    count) or the format with that many points (17, 25, 26, 133)."""
    if given is not None:
        format_index(given)
        body = 25 if given == "body25_hands" else len(FORMATS[given])
        if count != body:
            raise DataError(f"{where}: {count} body keypoints, but format {given!r} has "
                            f"{body}; set the right format or leave it unset (detected)")
        return given
    if count not in _BY_COUNT:
        raise DataError(f"{where}: {count} keypoints per person matches no known format "
                        f"(17 coco17, 25 body25, 26 halpe26, 133 wholebody133)")
    return _BY_COUNT[count]


def _points(values, key: str, path: Path) -> np.ndarray:
    arr = np.asarray(values if values is not None else [], dtype=np.float64).ravel()
    if arr.size % 3:
        raise DataError(f"{path}: {key} has {arr.size} numbers, not x, y, c triples")
    return arr.reshape(-1, 3)


def read_openpose_json(path: str | Path, fmt: str | None = None
                       ) -> tuple[list[np.ndarray], str | None]:
    """The people of one OpenPose-layout JSON file.

    Args:
        path: the file.
        fmt: the format (None: detected from the number of body points).

    Returns:
        (people, format): one [K,3] float64 array per person (x, y px, confidence; a
        point not found is 0, 0, 0), the body points followed by the 2 x 21 hand points
        when the file has hands for a BODY_25 body (format ``body25_hands``); the format
        is None when the file holds nobody and ``fmt`` is None.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = orjson.loads(fh.read())
    except FileNotFoundError:
        raise DataError(f"{path}: keypoint file missing (every camera needs one file per "
                        f"frame; an empty frame is {{\"people\": []}})") from None
    except (OSError, orjson.JSONDecodeError) as exc:
        raise DataError(f"{path}: not a keypoint JSON file "
                        f"({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict) or not isinstance(data.get("people"), list):
        raise DataError(f"{path}: no \"people\" list (expected OpenPose JSON: "
                        f"{{\"people\": [{{\"pose_keypoints_2d\": [x, y, c, ...]}}]}})")
    people: list[np.ndarray] = []
    out_fmt = fmt
    for i, person in enumerate(data["people"]):
        if not isinstance(person, dict) or "pose_keypoints_2d" not in person:
            raise DataError(f"{path}: person {i} has no pose_keypoints_2d")
        body = _points(person["pose_keypoints_2d"], "pose_keypoints_2d", path)
        hands = [_points(person.get(k), k, path) for k in _HAND_KEYS]
        has_hands = all(len(h) == 21 for h in hands)
        base = None if fmt is None else ("body25" if fmt == "body25_hands" else fmt)
        got = detect_format(len(body), base, f"{path}: person {i}")
        if got == "body25" and (has_hands or out_fmt == "body25_hands"):
            if not has_hands:
                hands = [np.zeros((21, 3)), np.zeros((21, 3))]
            body = np.concatenate([body, *hands])
            got = "body25_hands"
        if out_fmt is not None and got != out_fmt:
            raise DataError(f"{path}: person {i} is {got}, the others {out_fmt}")
        out_fmt = got
        people.append(body)
    return people, out_fmt


def write_openpose_json(path: str | Path, people: list[np.ndarray], fmt: str) -> None:
    """Write people ([K,3] arrays of format ``fmt``) as one OpenPose-layout JSON file
    (``body25_hands`` split into body and hand arrays; other formats whole in
    ``pose_keypoints_2d``, as rtmlib / Pose2Sim write them). Floats are written exactly
    (``repr``), so ``read_openpose_json`` gives the same arrays back."""
    names = FORMATS[fmt]
    out = []
    for person in people:
        p = np.asarray(person, dtype=np.float64).reshape(-1, 3)
        if len(p) != len(names):
            raise DataError(f"{path}: a person has {len(p)} points, format {fmt} {len(names)}")
        rec: dict = {"person_id": [-1]}
        if fmt == "body25_hands":
            rec["pose_keypoints_2d"] = p[:25].ravel().tolist()
            rec["hand_left_keypoints_2d"] = p[25:46].ravel().tolist()
            rec["hand_right_keypoints_2d"] = p[46:].ravel().tolist()
        else:
            rec["pose_keypoints_2d"] = p.ravel().tolist()
        rec.setdefault("face_keypoints_2d", [])
        out.append(rec)
    Path(path).write_text(json.dumps({"version": 1.3, "people": out}))


_DIGITS = re.compile(r"(\d+)(?!.*\d)")


def _frame_number(stem: str) -> int | None:
    """The frame number of a keypoint file stem: its last group of digits."""
    m = _DIGITS.search(stem.removesuffix("_keypoints"))
    return int(m.group(1)) if m else None


def find_keypoint_folder(root: Path) -> Path | None:
    """The take's keypoint folder: ``keypoints/`` or Pose2Sim's ``pose/`` (None: none)."""
    for name in ("keypoints", "pose"):
        if (root / name).is_dir():
            return root / name
    return None


class KeypointFolder:
    """The keypoint files of a take, one folder per camera (module doc, layouts).

    Args:
        folder: ``TAKE/keypoints`` or ``TAKE/pose``.
        cameras: camera names (the calibration's order).
        fmt: the format (None: detected from the first file with a person).
    """

    def __init__(self, folder: Path, cameras: list[str], fmt: str | None = None) -> None:
        self.folder = Path(folder)
        self.format = fmt
        if fmt is not None:
            format_index(fmt)
        subdirs = [p for p in self.folder.iterdir() if p.is_dir()]
        self.dirs: list[Path] = []
        for cam in cameras:
            self.dirs.append(self._camera_dir(cam, subdirs))
        # per camera: {frame number: file}, for the numbered layouts
        self._numbered: list[dict[int, Path]] = []
        for d in self.dirs:
            table: dict[int, Path] = {}
            for f in d.iterdir():
                if f.suffix.lower() == ".json":
                    n = _frame_number(f.stem)
                    if n is not None:
                        table.setdefault(n, f)
            self._numbered.append(table)

    def _camera_dir(self, cam: str, subdirs: list[Path]) -> Path:
        exact = [d for d in subdirs if d.name in (cam, f"{cam}_json")]
        if exact:
            return exact[0]
        near = [d for d in subdirs if cam in d.name.removesuffix("_json")]
        if len(near) == 1:
            return near[0]
        found = ", ".join(sorted(d.name for d in subdirs)) or "none"
        raise DataError(f"{self.folder}: no keypoint folder for camera {cam!r} "
                        f"({'several match' if near else 'found: ' + found}); name it "
                        f"{cam}/ (or {cam}_json/ as Pose2Sim does)")

    def path(self, view: int, stem: str, number: int) -> Path:
        """The file of camera ``view`` for the frame whose image stem is ``stem`` and
        frame number ``number``."""
        d = self.dirs[view]
        exact = d / f"{stem}_keypoints.json"
        if exact.is_file():
            return exact
        f = self._numbered[view].get(int(number))
        if f is None:
            raise DataError(f"{d}: no keypoint file for frame {number} (expected "
                            f"{exact.name}, or a *_{number:012d}_keypoints.json / "
                            f"*_{number:06d}.json file)")
        return f

    def read(self, stems: Sequence[str], numbers: Sequence[int]) -> Keypoints2D:
        """The frame's keypoints in every view (``Keypoints2D``), from each view's image
        stem and frame number (they differ between views shifted by sync offsets)."""
        views = []
        fmt = self.format
        for v in range(len(self.dirs)):
            people, got = read_openpose_json(self.path(v, stems[v], numbers[v]), fmt)
            if got is not None:
                fmt = got
            views.append(people)
        if fmt is None:  # nobody anywhere: any format will do
            fmt = "halpe26"
        self.format = fmt
        return Keypoints2D(format=fmt, views=views)
