"""Reading a take from disk: bad calibrations, missing cameras, 0/1 masks, unpadded frame
names, a file as the dataset path and a short video each end in one clear line (issue 15,
items 5-9, 12, 16)."""

from __future__ import annotations

import json
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import mvmocap as _mvmocap
from conftest import one_error_line, ring_cameras, snapshot

from framework.calibration import (
    read_calibration,
    write_calibration_toml,
    write_easymocap,
    write_json,
)
from framework.dataset_io import write_png
from framework.errors import DataError
from framework.geometry import CameraRig
from framework.toml_io import read_toml, write_toml
from framework.video import write_video
from plugins.dataset.folder import FolderDataset

W, H = 64, 48


def mvmocap(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return _mvmocap(*args, cwd=cwd, timeout=120)


def one_line(exc: pytest.ExceptionInfo, *words: str) -> None:
    msg = str(exc.value)
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.fixture
def rig() -> CameraRig:
    return ring_cameras(3, size=(W, H), focal=60.0)


def _img(v: int, k: int) -> np.ndarray:
    f = np.full((H, W, 3), 40, np.uint8)
    f[8:24, 2 + k:18 + k] = (220, 60 + 20 * v, 30)
    return f


def _take(root: Path, rig: CameraRig, names: list[str]) -> Path:
    write_calibration_toml(rig, root / "calibration.toml")
    for v, c in enumerate(rig):
        (root / "images" / c.name).mkdir(parents=True)
        for k, n in enumerate(names):
            write_png(root / "images" / c.name / n, _img(v, k))
    return root


# ------------------------------------------------------------------ 5. one set of checks

BAD_CAMERA = {
    "zero rotation": ({"rotation": [[0.0] * 3] * 3}, "not a rotation"),
    "rank-2 rotation": ({"rotation": [[1.0, 0, 0], [0, 1, 0], [0, 0, 0]]}, "not a rotation"),
    "reflection": ({"rotation": [[1.0, 0, 0], [0, 1, 0], [0, 0, -1]]}, "det +1"),
    "negative focal": ({"matrix": [[-60.0, 0, 31.5], [0, 60, 23.5], [0, 0, 1]]},
                       "positive focal"),
    "principal point": ({"matrix": [[60.0, 0, 960], [0, 60, 23.5], [0, 0, 1]]},
                        "principal point"),
    "non-finite": ({"translation": [0.0, float("nan"), 3.0]}, "non-finite"),
    "bad size": ({"size": [64, 0]}, "positive integers"),
}


def _toml_with(rig: CameraRig, path: Path, **fields) -> Path:
    write_calibration_toml(rig, path)
    data = read_toml(path)
    data["cam_1"].update(fields)
    write_toml(data, path)
    return path


@pytest.mark.parametrize("case", sorted(BAD_CAMERA))
def test_toml_reader_applies_the_camera_checks(rig, tmp_path, case):
    fields, words = BAD_CAMERA[case]
    path = _toml_with(rig, tmp_path / "calibration.toml", **fields)
    with pytest.raises(DataError) as exc:
        read_calibration(path)
    field = {"rotation": "rotation", "matrix": "matrix", "translation": "translation",
             "size": "size"}[next(iter(fields))]
    one_line(exc, "calibration.toml", "[cam_1]", "'cam1'", field, words)


def _as_json(rig: CameraRig, path: Path, key: str, value) -> Path:
    write_json(rig, path)
    doc = json.loads(path.read_text())
    doc["cameras"][1][key] = value
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("case", ["zero rotation", "reflection", "negative focal",
                                  "principal point"])
def test_json_and_easymocap_apply_the_same_checks(rig, tmp_path, case):
    fields, words = BAD_CAMERA[case]
    key, value = next(iter(fields.items()))
    jkey = {"rotation": "R", "matrix": "K"}[key]
    path = _as_json(rig, tmp_path / "c.json", jkey, value)
    with pytest.raises(DataError) as exc:
        read_calibration(path)
    one_line(exc, "c.json", "'cam1'", jkey, words)
    # EasyMocap: the same camera written, then the field replaced in its file
    em = tmp_path / "em"
    write_easymocap(rig, em)
    ykey = {"rotation": f"Rot_{rig[1].name}", "matrix": f"K_{rig[1].name}"}[key]
    yfile = em / ("extri.yml" if key == "rotation" else "intri.yml")
    text = yfile.read_text()
    start = text.index(f"{ykey}:")
    data_at = text.index("data:", start)
    end = text.index("]", data_at) + 1
    flat = ", ".join(f"{x:.6f}" for x in np.asarray(value, float).ravel())
    yfile.write_text(text[:data_at] + f"data: [ {flat} ]" + text[end:])  # Rot_ wins over R_
    with pytest.raises(DataError) as exc:
        read_calibration(em)
    one_line(exc, yfile.name, "'cam1'", ykey, words)


def test_bad_calibration_through_the_cli_changes_nothing(rig, tmp_path):
    path = _toml_with(rig, tmp_path / "calibration.toml",
                      rotation=[[1.0, 0, 0], [0, 1, 0], [0, 0, -1]])
    before = snapshot(tmp_path)
    r = mvmocap("convert-calibration", str(path), str(tmp_path / "out.json"), cwd=tmp_path)
    one_error_line(r, "calibration.toml", "[cam_1]", "rotation", "not a rotation")
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------------ 6. millimetres


def test_millimetres_are_an_error_naming_the_fix(rig, tmp_path):
    mm = CameraRig([type(c)(c.name, c.K, c.dist, c.R, c.t * 1000, c.width, c.height)
                    for c in rig])
    path = tmp_path / "calibration.toml"
    write_calibration_toml(mm, path)
    before = snapshot(tmp_path)
    r = mvmocap("convert-calibration", str(path), str(tmp_path / "out.toml"), cwd=tmp_path)
    one_error_line(r, "millimetres", "divide the translations by 1000", 'units = "mm"')
    assert snapshot(tmp_path) == before
    # declared on the command line
    r = mvmocap("convert-calibration", str(path), str(tmp_path / "out.toml"), "--units", "mm",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = read_calibration(tmp_path / "out.toml")
    np.testing.assert_allclose(out.centers, rig.centers, atol=1e-9)
    # declared in the file's [metadata] table
    data = read_toml(path)
    data["metadata"]["units"] = "mm"
    write_toml(data, path)
    np.testing.assert_allclose(read_calibration(path).centers, rig.centers, atol=1e-9)
    data["metadata"]["units"] = "inch"
    write_toml(data, path)
    with pytest.raises(DataError) as exc:
        read_calibration(path)
    one_line(exc, "units", "m, cm, mm", "'inch'")


def test_folder_dataset_takes_the_calibration_units(rig, tmp_path):
    mm = CameraRig([type(c)(c.name, c.K, c.dist, c.R, c.t * 1000, c.width, c.height)
                    for c in rig])
    _take(tmp_path, mm, [f"{k:06d}.png" for k in range(2)])
    with pytest.raises(DataError, match="millimetres"):
        FolderDataset(str(tmp_path))
    ds = FolderDataset(str(tmp_path), calibration_units="mm")
    np.testing.assert_allclose(ds.rig.centers, rig.centers, atol=1e-9)


# ------------------------------------------------------------------ 7. fisheye


def test_fisheye_is_refused(rig, tmp_path):
    path = _toml_with(rig, tmp_path / "calibration.toml", fisheye=True,
                      distortions=[0.1, 0.01, 0.0, 0.0])
    with pytest.raises(DataError) as exc:
        read_calibration(path)
    one_line(exc, "calibration.toml", "[cam_1]", "fisheye", "not support", "pinhole")
    path = _as_json(rig, tmp_path / "c.json", "model", "fisheye")
    with pytest.raises(DataError, match="fisheye"):
        read_calibration(path)
    path = _toml_with(rig, tmp_path / "ok.toml", fisheye=False)
    assert read_calibration(path).names == rig.names  # fisheye = false is the pinhole


# ------------------------------------------------------------------ 8. uncalibrated camera


def test_camera_missing_from_the_calibration_is_named(rig, tmp_path):
    _take(tmp_path, rig, [f"{k:06d}.png" for k in range(2)])
    (tmp_path / "images" / "cam9").mkdir()
    write_png(tmp_path / "images" / "cam9" / "000000.png", _img(0, 0))
    with pytest.warns(UserWarning, match=r"'cam9' not in the calibration"):
        ds = FolderDataset(str(tmp_path))
    assert ds.rig.names == rig.names and len(ds) == 2
    # the same for a video
    vid = tmp_path / "v"
    vid.mkdir()
    write_calibration_toml(rig, vid / "calibration.toml")
    for v, name in enumerate([*rig.names, "extra"]):
        write_video((_img(v, k) for k in range(3)), vid / "videos" / f"{name}.mp4", 25)
    with pytest.warns(UserWarning, match=r"'extra' not in the calibration"):
        FolderDataset(str(vid))


# ------------------------------------------------------------------ 9. 0/1 masks


def test_masks_stored_as_zero_one_are_foreground(rig, tmp_path):
    _take(tmp_path, rig, ["000000.png"])
    for c in rig:
        m = np.zeros((H, W), np.uint8)
        m[10:20, 10:30] = 1
        (tmp_path / "masks" / c.name).mkdir(parents=True)
        write_png(tmp_path / "masks" / c.name / "000000.png", m)
    sil = FolderDataset(str(tmp_path))[0].silhouettes
    assert sil.shape == (3, H, W) and sil.sum() == 3 * 10 * 20


# ------------------------------------------------------------------ 12. unpadded names


def test_unpadded_frame_names_are_ordered_by_number(rig, tmp_path):
    names = [f"{k}.png" for k in range(12)]
    _take(tmp_path, rig, names)
    ds = FolderDataset(str(tmp_path))
    assert [ds[i].index for i in range(len(ds))] == list(range(12))
    np.testing.assert_array_equal(ds[2].images[0], _img(0, 2))   # not 10.png
    np.testing.assert_array_equal(ds[10].images[1], _img(1, 10))


def test_jpeg_frames_are_read(rig, tmp_path):
    import cv2

    write_calibration_toml(rig, tmp_path / "calibration.toml")
    for v, c in enumerate(rig):
        (tmp_path / "images" / c.name).mkdir(parents=True)
        for k in range(3):
            cv2.imwrite(str(tmp_path / "images" / c.name / f"{k:06d}.jpg"),
                        _img(v, k)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    ds = FolderDataset(str(tmp_path))
    assert len(ds) == 3
    assert np.abs(ds[1].images[0].astype(int) - _img(0, 1)).mean() < 4


# ------------------------------------------------------------------ 16. path, short video


def test_dataset_path_that_is_a_file(rig, tmp_path):
    _take(tmp_path, rig, ["000000.png"])
    r = mvmocap("run", "dataset=folder", f"dataset.path={tmp_path / 'calibration.toml'}",
                "pose=none", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    one_error_line(r, "calibration.toml", "is a file, not a folder", "dataset.path")
    assert not (tmp_path / "run" / "metrics.json").exists()


def test_short_video_names_the_camera_not_the_ground_truth(rig, tmp_path):
    write_calibration_toml(rig, tmp_path / "calibration.toml")
    lengths = {"cam0": 4, "cam1": 6, "cam2": 6}  # the first camera is the short one
    for v, c in enumerate(rig):
        write_video((_img(v, k) for k in range(lengths[c.name])),
                    tmp_path / "videos" / f"{c.name}.mp4", 25)
    (tmp_path / "gt").mkdir()
    np.savez(tmp_path / "gt" / "joints.npz", joints=np.zeros((6, 1, 15, 3)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = FolderDataset(str(tmp_path))
    msgs = [str(w.message) for w in caught]
    assert any("cam0 has 4 frames" in m and "up to 6" in m for m in msgs), msgs
    assert not any("joints" in m for m in msgs)
    assert len(ds) == 4 and ds[3].gt.joints.shape == (1, 15, 3)
