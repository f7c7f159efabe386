"""Qualisys ``.qca.txt`` calibrations, the real recording's size mismatch, and its excerpt.

The excerpt in ``tests/data/pose2sim_excerpt`` (6 frames of the Pose2Sim demo at 1/4 size,
made by ``experiments/make_pose2sim_excerpt.py``) is always there; the full recording in
``/work/shared/data/pose2sim_single`` is used when present.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from framework.calibration import (
    calibration_format,
    fit_to_image,
    pad_image,
    read_calibration,
)
from framework.errors import DataError
from framework.geometry import CameraRig
from plugins.dataset.folder import FolderDataset

ROOT = Path(__file__).resolve().parents[1]
EXCERPT = ROOT / "tests" / "data" / "pose2sim_excerpt"
EXCERPT_QCA = EXCERPT / "calibration" / "Calib.qca.txt"
REAL = Path(os.environ.get("MVMOCAP_POSE2SIM", "/work/shared/data/pose2sim_single"))
REAL_QCA = REAL / "calibration" / "Calib.qca.txt"
needs_real = pytest.mark.skipif(not REAL_QCA.is_file(),
                                reason=f"real recording not found at {REAL} "
                                       f"(set MVMOCAP_POSE2SIM)")

# the middle of the platform the man stands on (0.6 m square about the origin, z = 0)
PLATFORM = np.array([[x, y, 0.0] for x in np.linspace(-0.3, 0.3, 5)
                     for y in np.linspace(-0.3, 0.3, 5)])


def _check_rig(rig: CameraRig, scale: float) -> None:
    assert rig.names == ["cam01", "cam02", "cam03", "cam04"]
    f = np.array([[c.K[0, 0], c.K[1, 1]] for c in rig]) * scale
    assert f.min() == pytest.approx(1673.7, abs=0.1) and f.max() == pytest.approx(1681.6, abs=0.1)
    for cam in rig:
        # distortion as written (OpenCV units; a checkerboard calibration gives k1 ~ -0.05)
        assert -0.06 < cam.dist[0] < -0.04 and 0.1 < cam.dist[1] < 0.2
        c = cam.center
        assert 1.0 < c[2] < 3.0 and 2.0 < np.hypot(c[0], c[1]) < 5.0  # camera heights, m
        # OpenCV axes: looking at the platform (z forward), image down = world down
        to_origin = -c / np.linalg.norm(c)
        assert cam.R[2] @ to_origin > 0.85
        assert cam.R[1][2] < -0.7
        # the floor's origin and the platform land well inside every image
        uv = cam.project(PLATFORM)
        assert cam.in_image(uv).all()
        u0, v0 = cam.project(np.zeros((1, 3)))[0]
        assert 0.1 * cam.width < u0 < 0.9 * cam.width and 0.4 * cam.height < v0 < 0.9 * cam.height
    # one world: the platform centre is in front of every camera, at 3-5 m
    d = np.linalg.norm(rig.centers, axis=1)
    assert np.all((d > 2.5) & (d < 5.0))


@needs_real
def test_real_qca_reader():
    assert calibration_format(REAL_QCA) == "qualisys"
    rig = read_calibration(REAL_QCA)
    assert all(c.size == (1088, 1920) for c in rig)
    _check_rig(rig, 1.0)


def test_excerpt_qca_is_the_real_one_scaled():
    rig = read_calibration(EXCERPT_QCA)
    assert all(c.size == (272, 480) for c in rig)
    _check_rig(rig, 4.0)
    if REAL_QCA.is_file():  # same cameras: a world point lands at the scaled pixel
        full = read_calibration(REAL_QCA)
        for a, b in zip(full, rig, strict=True):
            np.testing.assert_allclose((a.project(PLATFORM) + 0.5) / 4 - 0.5,
                                       b.project(PLATFORM), atol=1e-6)
            np.testing.assert_allclose(a.t, b.t)


def test_qca_malformed_is_one_line(tmp_path):
    text = EXCERPT_QCA.read_text()
    bad = tmp_path / "bad.qca.txt"
    bad.write_text(text.replace('focalLengthU="', 'focalLengthU="-', 1))
    with pytest.raises(DataError) as exc:
        read_calibration(bad)
    msg = str(exc.value)
    assert "\n" not in msg and "bad.qca.txt" in msg and "'cam01'" in msg and "focal" in msg
    bad.write_text(text.replace(' r11="', ' r11="-', 1))  # a reflection
    with pytest.raises(DataError, match=r"cam01.*not a rotation"):
        read_calibration(bad)
    bad.write_text(text.replace("<transform", "<transfrm", 1))
    with pytest.raises(DataError, match=r"cam01.*no <transform>"):
        read_calibration(bad)
    bad.write_text("<calibration><cameras>")
    with pytest.raises(DataError, match="not a valid Qualisys XML"):
        read_calibration(bad)


def test_convert_qca_through_the_cli(tmp_path):
    out = tmp_path / "calibration.toml"
    r = subprocess.run([sys.executable, "-m", "framework.cli", "convert-calibration",
                        str(EXCERPT_QCA), str(out)], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert r.returncode == 0, r.stderr
    a, b = read_calibration(EXCERPT_QCA), read_calibration(out)
    assert a.names == b.names
    np.testing.assert_allclose(a.project(PLATFORM), b.project(PLATFORM), atol=1e-6)
    # read-only format: writing one is refused in one line
    r = subprocess.run([sys.executable, "-m", "framework.cli", "convert-calibration",
                        str(out), str(tmp_path / "x.qca.txt")], capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert r.returncode == 2 and "read-only" in r.stderr and len(r.stderr.splitlines()) == 1


# ------------------------------------------------------------------ size mismatch


def test_fit_to_image_pads_a_small_crop_back():
    cam = read_calibration(EXCERPT_QCA)[0]  # 272x480
    assert fit_to_image(cam, 272, 480, "v.mp4") == (None, None)
    img = np.full((480, 270, 3), 7, np.uint8)
    for crop, pad in (("end", (0, 2, 0, 0)), ("start", (2, 0, 0, 0)), ("centre", (1, 1, 0, 0))):
        got, msg = fit_to_image(cam, 270, 480, "v.mp4", crop)
        assert got == pad
        assert "'cam01'" in msg and "270x480" in msg and "272x480" in msg and "2 columns" in msg
        out = pad_image(img, got)
        assert out.shape == (480, 272, 3)
        # the image's pixel u lands at calibrated pixel u + left padding
        assert (out[:, got[0]:got[0] + 270] == 7).all() and out.sum() == img.sum()
    assert fit_to_image(cam, 272, 478, "v.mp4", "centre")[0] == (0, 0, 1, 1)
    with pytest.raises(DataError, match="only a crop of up to"):
        fit_to_image(cam, 200, 480, "v.mp4")          # far too small: another resolution
    with pytest.raises(DataError, match="272x480"):
        fit_to_image(cam, 280, 480, "v.mp4")          # larger than calibrated
    with pytest.raises(DataError, match="resize the images"):
        fit_to_image(cam, 270, 480, "v.mp4", "error")


def test_excerpt_loads_through_the_folder_dataset():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = FolderDataset(str(EXCERPT))
    msgs = [str(w.message) for w in caught]
    crops = [m for m in msgs if "treating it as cropped" in m]
    assert len(crops) == 2 and "'cam01'" in crops[0] and "'cam02'" in crops[1], msgs
    assert ds.rig.names == ["cam01", "cam02", "cam03", "cam04"]
    assert all(c.size == (272, 480) for c in ds.rig)
    assert len(ds) == 6 and ds.num_persons == 1 and ds.fps == 60.0
    assert [ds[i].index for i in range(6)] == [0, 19, 39, 59, 79, 99]
    fr = ds[3]
    assert fr.images.shape == (4, 480, 272, 3)
    assert not fr.images[0, :, -2:].any() and fr.images[0, :, -3].any()  # padded on the right
    assert fr.images[2, :, -2:].any()                                      # cam03: not padded
    for cam in ds.rig:
        assert cam.in_image(cam.project(PLATFORM)).all()
    b = ds.bounds()
    assert np.all(b[0, :2] < 0) and np.all(b[1, :2] > 0)  # the platform is in the volume
    with pytest.raises(DataError, match="resize the images"):
        FolderDataset(str(EXCERPT), crop="error")


@needs_real
def test_real_videos_load_with_their_crop(tmp_path):
    take = tmp_path / "take"
    (take / "calibration").mkdir(parents=True)
    (take / "videos").symlink_to(REAL / "videos")
    (take / "calibration" / "Calib.qca.txt").symlink_to(REAL_QCA)
    with pytest.warns(UserWarning, match=r"cam01.*1080x1920.*1088x1920.*8 columns"):
        ds = FolderDataset(str(take), stop=2)
    assert all(c.size == (1088, 1920) for c in ds.rig)
    assert ds[1].images.shape == (4, 1920, 1088, 3)
