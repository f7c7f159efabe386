import numpy as np
import pytest

from framework.calibration import write_easymocap, write_json
from framework.dataset_io import write_png
from framework.errors import DataError
from framework.video import write_video
from plugins.dataset.folder import FolderDataset
from tests.conftest import ring_cameras


def _img(v, k):
    f = np.full((48, 64, 3), 40, np.uint8)
    f[8:24, 2 + k:18 + k] = (220, 60 + 20 * v, 30)
    return f


def test_video_folder(tmp_path):
    rig = ring_cameras(3, size=(64, 48), focal=60.0, dist=(-0.1, 0, 0, 0, 0))
    write_easymocap(rig, tmp_path)
    for v, c in enumerate(rig):
        write_video((_img(v, k) for k in range(20)), tmp_path / "videos" / f"{c.name}.mp4", 25)
    ds = FolderDataset(str(tmp_path), start=2, stop=15, stride=4)
    assert len(ds) == 4 and ds.fps == pytest.approx(25)
    fr = ds[2]
    assert fr.index == 10 and fr.time == pytest.approx(10 / 25)
    assert fr.images.shape == (3, 48, 64, 3)
    src = np.stack([_img(v, 10) for v in range(3)]).astype(int)
    assert np.abs(fr.images.astype(int) - src).mean() < 8
    b = ds.bounds()
    assert b.shape == (2, 3) and np.all(b[0] < b[1])
    ds2 = FolderDataset(str(tmp_path), bounds=[[-1, -1, 0], [1, 1, 2]])
    assert len(ds2) == 20 and ds2.bounds()[1, 2] == 2


def test_image_folder_json_calibration_and_range(tmp_path):
    rig = ring_cameras(2, size=(64, 48), focal=60.0)
    write_json(rig, tmp_path / "calib" / "cams.json")
    for v, c in enumerate(rig):
        (tmp_path / "images" / c.name).mkdir(parents=True)
        for k in range(6):
            write_png(tmp_path / "images" / c.name / f"{k + 100:06d}.png", _img(v, k))
    ds = FolderDataset(str(tmp_path), calibration="calib/cams.json", start=1, stride=2)
    assert len(ds) == 3 and [ds[i].index for i in range(3)] == [101, 103, 105]
    np.testing.assert_array_equal(ds[1].images[0], _img(0, 3))
    with pytest.raises(DataError, match="no video for camera 'cam1'"):
        import shutil
        shutil.rmtree(tmp_path / "images")
        (tmp_path / "videos").mkdir()
        write_video((_img(0, k) for k in range(3)), tmp_path / "videos" / "cam0.mp4", 25)
        FolderDataset(str(tmp_path), calibration="calib/cams.json")
