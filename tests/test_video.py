"""VideoReader / write_video: ranges, strides, random access, errors, no frame caching."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from framework.errors import DataError
from framework.video import VideoReader, find_camera_video, open_camera_videos, write_video

N, W, H = 30, 64, 48


def _frame(i: int) -> np.ndarray:
    """A frame whose content identifies i: a red square moving right, a green one left."""
    f = np.full((H, W, 3), 40, np.uint8)
    f[8:24, 2 + i:18 + i] = (220, 60, 30)
    f[30:42, 44 - i:54 - i] = (30, 200, 90)
    return f


SRC = np.stack([_frame(i) for i in range(N)]).astype(np.int16)


def _which(img: np.ndarray) -> int:
    """Index of the source frame closest to a decoded image."""
    return int(np.argmin(np.abs(SRC - img.astype(np.int16)).mean(axis=(1, 2, 3))))


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("vid") / "cam0.mp4"
    assert write_video((_frame(i) for i in range(N)), path, fps=25) == N
    return path


def test_read_all(video):
    r = VideoReader(video)
    assert (len(r), r.width, r.height) == (N, W, H)
    assert r.fps == pytest.approx(25, abs=0.01)
    frames = list(r)
    for i, img in enumerate(frames):
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert np.abs(img.astype(np.int16) - SRC[i]).mean() < 8  # codec tolerance
        assert _which(img) == i


def test_range_stride_and_random_access(video):
    r = VideoReader(video, start=5, stop=25, stride=3)
    assert len(r) == 7 and [r.frame_number(i) for i in range(len(r))] == list(range(5, 25, 3))
    seq = [r[i] for i in range(len(r))]
    assert [_which(x) for x in seq] == list(range(5, 25, 3))
    order = np.random.default_rng(0).permutation(len(r))
    for i in [*order, 0, 6, 2, -1]:  # backwards, forwards, negative index
        img = r[int(i)]
        assert _which(img) == r.frame_number(int(i) % len(r))
        assert np.abs(img.astype(np.int16) - seq[int(i)]).mean() < 1.0  # seek == sequential
    with pytest.raises(IndexError):
        r[7]
    assert len(VideoReader(video, start=28)) == 2
    assert len(VideoReader(video, stop=100)) == N


def test_holds_no_frame_list(video):
    r = VideoReader(video)
    for _ in r:
        pass
    for value in vars(r).values():
        assert not isinstance(value, (list, tuple)) or len(value) <= 2
        assert not (isinstance(value, np.ndarray) and value.ndim == 4)
    r2 = pickle.loads(pickle.dumps(r))  # capture dropped and reopened lazily
    assert _which(r2[3]) == 3


def test_errors(tmp_path, video):
    with pytest.raises(DataError, match="not found"):
        VideoReader(tmp_path / "none.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_text("this is not a video")
    with pytest.raises(DataError, match=r"bad\.mp4"):
        VideoReader(bad)
    with pytest.raises(DataError, match="no frames in range"):
        VideoReader(video, start=40)
    with pytest.raises(DataError, match="stride"):
        VideoReader(video, stride=0)
    with pytest.raises(DataError, match="no frames"):
        write_video([], tmp_path / "empty.mp4")


def test_camera_videos(tmp_path):
    d = tmp_path / "videos"
    write_video((_frame(i) for i in range(12)), d / "a.mp4", fps=30)
    write_video((_frame(i) for i in range(10)), d / "b.avi", fps=30)
    assert find_camera_video(d, "b").name == "b.avi"
    with pytest.warns(UserWarning, match="differ in length"):
        readers = open_camera_videos(d, ["a", "b"], start=1, stride=2, sizes=[(W, H), (W, H)])
    assert [len(r) for r in readers] == [5, 5]
    assert _which(readers[1][4]) == 9
    with pytest.raises(DataError, match="calibration of camera 'a' says 32x32"):
        open_camera_videos(d, ["a"], sizes=[(32, 32)])
    with pytest.raises(DataError, match="no video for camera 'c'"):
        find_camera_video(d, "c")
