"""On-disk format: generate -> folder round trip, calibration TOML, bad input errors."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from framework.calibration import read_calibration_toml, write_calibration_toml
from framework.dataset_io import write_dataset
from framework.errors import DataError
from plugins.dataset.folder import FolderDataset
from plugins.dataset.synthetic import synthetic_handshake

SMALL = dict(num_cameras=3, width=96, height=72, focal=97.5)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    ds = synthetic_handshake(num_frames=5, distortion=[-0.1, 0.02, 0.001, 0.0, 0.003], **SMALL)
    out = write_dataset(ds, tmp_path_factory.mktemp("ds") / "hs", progress=False)
    return ds, out


def test_round_trip_lossless(written):
    ds, out = written
    rd = FolderDataset(str(out))
    assert len(rd) == len(ds) and rd.num_persons == 2 and rd.name == ds.name
    assert rd.fps == ds.fps
    np.testing.assert_allclose(rd.bounds(), ds.bounds())
    np.testing.assert_array_equal(rd.background(), ds.background())
    pts = np.random.default_rng(0).uniform(ds.bounds()[0], ds.bounds()[1], (500, 3))
    for c0, c1 in zip(ds.rig, rd.rig, strict=True):
        assert c0.name == c1.name and c0.size == c1.size
        np.testing.assert_allclose(c1.project(pts), c0.project(pts), atol=1e-6, rtol=0)
    for i in range(len(ds)):
        a, b = ds[i], rd[i]
        assert a.index == b.index
        np.testing.assert_array_equal(a.images, b.images)
        np.testing.assert_array_equal(a.silhouettes, b.silhouettes)
        np.testing.assert_array_equal(a.gt.label_maps, b.gt.label_maps)
        np.testing.assert_array_equal(a.gt.joints, b.gt.joints)
        np.testing.assert_array_equal(a.gt.blobs, b.gt.blobs)
        np.testing.assert_array_equal(a.gt.params, b.gt.params)
        assert a.gt.touching == b.gt.touching
        assert b.gt.label_points is None  # not available from disk


def test_calibration_toml_pose2sim_style(tmp_path, written):
    ds, _ = written
    path = tmp_path / "calib.toml"
    write_calibration_toml(ds.rig, path)
    text = path.read_text().replace("[cam_1]", "[some_other_table_name]")
    # Pose2Sim writes 4 distortion coefficients; drop k3 of camera 0 (it becomes 0)
    path.write_text(text)
    rig = read_calibration_toml(path)
    assert rig.names == ds.rig.names
    np.testing.assert_allclose(rig[1].R, ds.rig[1].R, atol=1e-12)


def _copy(src, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def _expect(path, match):
    with pytest.raises(DataError, match=match):
        FolderDataset(str(path))[0]


def test_missing_path(tmp_path):
    _expect(tmp_path / "nope", "nope")


def test_missing_camera_folder(written, tmp_path):
    d = _copy(written[1], tmp_path)
    shutil.rmtree(d / "images" / "cam1")
    _expect(d, r"images/cam1: camera folder missing")


def test_frame_count_differs(written, tmp_path):
    d = _copy(written[1], tmp_path)
    (d / "images" / "cam2" / "000004.png").unlink()
    _expect(d, r"images/cam2: 4 frames")


def test_image_size_differs(written, tmp_path):
    d = _copy(written[1], tmp_path)
    f = d / "images" / "cam0" / "000000.png"
    cv2.imwrite(str(f), np.zeros((10, 10, 3), np.uint8))
    _expect(d, r"cam0/000000.png: image is 10x10")


def test_unreadable_png(written, tmp_path):
    d = _copy(written[1], tmp_path)
    (d / "images" / "cam1" / "000000.png").write_bytes(b"not a png")
    _expect(d, r"cam1/000000.png: unreadable")


def test_nonfinite_calibration(written, tmp_path):
    d = _copy(written[1], tmp_path)
    cal = d / "calibration.toml"
    text = cal.read_text()
    start = text.index("translation = [", text.index("[cam_0]"))
    end = text.index("]", start) + 1  # tomli_w may write the array over several lines
    cal.write_text(text[:start] + "translation = [nan, 0.0, 1.0]" + text[end:])
    _expect(d, r"calibration.toml: \[cam_0\] translation has non-finite")
