"""Calibration formats: round trips, malformed files, units, automatic capture volume, CLI."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from conftest import ring_cameras

from framework.calibration import (
    read_calibration,
    write_calibration,
    write_calibration_toml,
    write_easymocap,
    write_json,
)
from framework.cli_tools import convert_calibration_main
from framework.errors import DataError
from framework.geometry import CameraRig
from plugins.dataset.bounds import auto_bounds

DIST = (-0.21, 0.04, 0.0012, -0.0008, 0.006)


@pytest.fixture
def drig() -> CameraRig:
    return ring_cameras(5, radius=3.2, height=1.6, size=(640, 480), focal=520.0, dist=DIST)


def _points(n: int = 200) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.uniform([-1, -1, 0], [1, 1, 2], (n, 3))


def _same(a: CameraRig, b: CameraRig, tol: float = 1e-6) -> None:
    assert a.names == b.names
    assert [c.size for c in a] == [c.size for c in b]
    pa, pb = a.project(_points()), b.project(_points())
    assert np.isfinite(pa).all()
    assert np.max(np.abs(pa - pb)) < tol


def test_round_trip_all_formats(drig, tmp_path):
    write_calibration_toml(drig, tmp_path / "calibration.toml")
    r1 = read_calibration(tmp_path / "calibration.toml")
    write_easymocap(r1, tmp_path / "em")
    r2 = read_calibration(tmp_path / "em")                    # the folder
    _same(drig, r2)
    _same(drig, read_calibration(tmp_path / "em" / "intri.yml"))  # either file
    _same(drig, read_calibration(tmp_path / "em" / "extri.yml"))
    write_json(r2, tmp_path / "cams.json")
    r3 = read_calibration(tmp_path / "cams.json")
    write_calibration(r3, tmp_path / "back.toml")
    r4 = read_calibration(tmp_path / "back.toml")
    _same(drig, r3)
    _same(drig, r4)
    assert np.allclose(r4[0].dist, DIST)
    # a dataset-like folder holding calibration.toml dispatches to it
    _same(drig, read_calibration(tmp_path))


def test_easymocap_handwritten_rot_only_4_dist(tmp_path):
    """A minimal EasyMocap file (YAML:1.0, Rot_ only, 4 distortion values, no H/W)."""
    (tmp_path / "intri.yml").write_text(
        "%YAML:1.0\n---\nnames:\n  - \"01\"\nK_01: !!opencv-matrix\n  rows: 3\n  cols: 3\n"
        "  dt: d\n  data: [ 800., 0., 639.5, 0., 800., 359.5, 0., 0., 1. ]\n"
        "dist_01: !!opencv-matrix\n  rows: 1\n  cols: 4\n  dt: d\n  data: [ -0.1, 0.01, 0., 0. ]\n")
    (tmp_path / "extri.yml").write_text(
        "%YAML:1.0\n---\nnames:\n  - \"01\"\nRot_01: !!opencv-matrix\n  rows: 3\n  cols: 3\n"
        "  dt: d\n  data: [ 1., 0., 0., 0., 0., -1., 0., 1., 0. ]\n"
        "T_01: !!opencv-matrix\n  rows: 3\n  cols: 1\n  dt: d\n  data: [ 0., 1., 4. ]\n")
    with pytest.warns(UserWarning, match="image size"):
        rig = read_calibration(tmp_path)
    cam = rig[0]
    assert cam.name == "01" and cam.size == (1280, 720)
    assert np.allclose(cam.dist, [-0.1, 0.01, 0, 0, 0])
    # world point straight ahead of the camera lands on the principal point
    assert np.allclose(cam.project(cam.center[None] + 3 * cam.R[2][None]), [[639.5, 359.5]])


def _json_doc(rig: CameraRig) -> dict:
    return {"cameras": [{"name": c.name, "K": c.K.tolist(), "dist": c.dist.tolist(),
                         "R": c.rvec.tolist(), "t": c.t.tolist(), "width": c.width,
                         "height": c.height} for c in rig]}


@pytest.mark.parametrize("break_it, field", [
    (lambda d: d["cameras"][1].pop("K"), "'K'"),
    (lambda d: d["cameras"][0].__setitem__("K", [[1, 0], [0, 1]]), "K must have 9"),
    (lambda d: d["cameras"][0].__setitem__("dist", [0.1, 0.2, 0.3]), "dist"),
    (lambda d: d["cameras"][0].__setitem__("t", [0, float("nan"), 1]), "t has non-finite"),
    (lambda d: d["cameras"][0].__setitem__("R", [[1, 0, 0], [0, 2, 0], [0, 0, 1]]),
     "not a rotation"),
    (lambda d: d["cameras"][0].pop("width"), "width"),
    (lambda d: d.pop("cameras"), "cameras"),
])
def test_malformed_json(drig, tmp_path, break_it, field):
    doc = _json_doc(drig)
    break_it(doc)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="bad.json") as exc:
        read_calibration(p)
    assert field in str(exc.value)
    assert "\n" not in str(exc.value)


def test_malformed_easymocap(drig, tmp_path):
    intri, _ = write_easymocap(drig, tmp_path)
    text = intri.read_text()
    intri.write_text(text.replace("K_cam2:", "Kx_cam2:"))
    with pytest.raises(DataError, match=r"intri\.yml: missing K_cam2"):
        read_calibration(tmp_path)
    intri.write_text("%YAML:1.0\n---\nfoo: [1, 2\n")
    with pytest.raises(DataError, match=r"intri\.yml"):
        read_calibration(tmp_path)
    (tmp_path / "extri.yml").unlink()
    with pytest.raises(DataError, match=r"extri\.yml"):
        read_calibration(tmp_path / "intri.yml")


def test_malformed_toml_and_unknown(tmp_path):
    (tmp_path / "c.toml").write_text('[cam_0]\nname = "a"\nmatrix = [[1, 0, 0], [0, 1, 0]]\n')
    with pytest.raises(DataError, match=r"c\.toml"):
        read_calibration(tmp_path / "c.toml")
    (tmp_path / "c.txt").write_text("x")
    with pytest.raises(DataError, match=r"c\.txt: unknown calibration format"):
        read_calibration(tmp_path / "c.txt")
    with pytest.raises(DataError, match="not found"):
        read_calibration(tmp_path / "missing.toml")


def test_millimetres_refused_unless_declared(drig, tmp_path):
    doc = _json_doc(drig)
    for c in doc["cameras"]:
        c["t"] = [1000 * x for x in c["t"]]
    (tmp_path / "mm.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="millimetres.*divide the translations by 1000"):
        read_calibration(tmp_path / "mm.json")
    _same(drig, read_calibration(tmp_path / "mm.json", units="mm"))  # declared by the caller
    doc["units"] = "mm"
    (tmp_path / "mm.json").write_text(json.dumps(doc))
    _same(drig, read_calibration(tmp_path / "mm.json"))              # declared by the file
    with pytest.raises(DataError, match="units"):
        read_calibration(tmp_path / "mm.json", units="m")            # contradicting it
    write_json(drig, tmp_path / "m.json")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_calibration(tmp_path / "m.json")  # metres: no warning


def test_auto_bounds_ring():
    rig = ring_cameras(6, radius=3.0, height=1.5, size=(320, 240), focal=230.0,
                       dist=(-0.1, 0.01, 0, 0, 0))
    b = auto_bounds(rig)
    assert b.shape == (2, 3)
    assert b[0, 2] == 0.0 and b[1, 2] == pytest.approx(2.2)
    centre = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert all(rig[i].visible(centre).all() for i in range(len(rig)))  # seen by all
    assert np.all((centre >= b[0]) & (centre <= b[1]))
    # a point outside the ring (behind cameras) is not inside the volume
    outside = np.array([3.5, 0.0, 1.0])
    assert not np.all((outside >= b[0]) & (outside <= b[1]))
    assert np.all(np.abs(b[:, :2]) < 3.0)
    # all-but-one cameras gives a volume no smaller; margin grows it
    b_5 = auto_bounds(rig, min_views=5)
    assert np.all(b_5[0] <= b[0] + 1e-9) and np.all(b_5[1] >= b[1] - 1e-9)
    b_m = auto_bounds(rig, margin=0.5)
    assert np.allclose(b_m[:, :2], b[:, :2] + [[-0.4], [0.4]])


def test_auto_bounds_no_common_view():
    rig = ring_cameras(4, radius=3.0, height=1.5, target=(0, 0, 5.0))  # all look up
    with pytest.raises(DataError, match="bounds"):
        auto_bounds(rig, height=0.1, min_views=4)


def test_convert_calibration_cli(drig, tmp_path, capsys):
    src = tmp_path / "calibration.toml"
    write_calibration_toml(drig, src)
    assert convert_calibration_main([str(src), str(tmp_path / "em")]) == 0
    assert (tmp_path / "em" / "intri.yml").is_file() and (tmp_path / "em" / "extri.yml").is_file()
    assert convert_calibration_main([str(tmp_path / "em" / "intri.yml"),
                                     str(tmp_path / "out.json")]) == 0
    assert convert_calibration_main([str(tmp_path / "out.json"), str(tmp_path / "out.toml")]) == 0
    _same(drig, read_calibration(tmp_path / "out.toml"))
    capsys.readouterr()
    # existing output without --force: exit 2, one line
    assert convert_calibration_main([str(src), str(tmp_path / "out.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "--force" in err and "\n" not in err
    assert convert_calibration_main([str(src), str(tmp_path / "em")]) == 2
    capsys.readouterr()
    assert convert_calibration_main([str(src), str(tmp_path / "out.toml"), "--force"]) == 0
    # missing input
    capsys.readouterr()
    assert convert_calibration_main([str(tmp_path / "nope.toml"), str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nope.toml" in err and "\n" not in err
    # usage error is one line too
    assert convert_calibration_main([]) == 2
    assert "\n" not in capsys.readouterr().err.strip()


def test_format_table_dispatch_and_extension(drig, tmp_path, monkeypatch):
    from framework import calibration as cal

    assert cal.CALIBRATION_NAMES == ("calibration.toml", "intri.yml", "intri.yaml",
                                     "calibration.json", "cameras.json")
    assert cal.calibration_format(tmp_path) == "easymocap"  # a folder
    assert cal.calibration_format(tmp_path / "x.TOML") == "toml"
    assert cal.calibration_files(tmp_path / "em" / "intri.yml") == [
        tmp_path / "em" / "intri.yml", tmp_path / "em" / "extri.yml"]
    assert cal.calibration_files(tmp_path / "c.json") == [tmp_path / "c.json"]
    # a new format is one table entry: read by suffix (several dots), found alone in a
    # folder, and refused for writing when it has no writer
    write_json(drig, tmp_path / "src.json")
    fmt = cal.CalibrationFormat((".cams.txt",), (), lambda p: cal.read_json(tmp_path / "src.json"),
                                None, hint=".cams.txt")
    monkeypatch.setitem(cal.FORMATS, "cams", fmt)
    (tmp_path / "take").mkdir()
    (tmp_path / "take" / "rig.cams.txt").write_text("x")
    _same(drig, read_calibration(tmp_path / "take" / "rig.cams.txt"))
    _same(drig, read_calibration(tmp_path / "take"))
    with pytest.raises(DataError, match="read-only"):
        write_calibration(drig, tmp_path / "out.cams.txt")
