"""show-rig: rig plot and per-view overlay PNGs from calibration files and dataset folders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import ring_cameras

from framework.calibration import write_calibration_toml, write_easymocap
from framework.cli_tools import box_edges, project_polyline, show_rig_main
from framework.dataset_io import read_png, write_png
from framework.video import write_video
from plugins.dataset.bounds import auto_bounds

SIZE = (160, 120)


@pytest.fixture
def rig():
    return ring_cameras(4, radius=3.0, height=1.6, size=SIZE, focal=110.0,
                        dist=(-0.25, 0.06, 0.0, 0.0, 0.0))


def _image(v: int, k: int = 0) -> np.ndarray:
    rng = np.random.default_rng(10 * v + k)
    base = np.linspace(30, 200, SIZE[0], dtype=np.float64)[None, :, None]
    img = base + rng.normal(0, 12, (SIZE[1], SIZE[0], 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def test_box_edges_and_projection(rig):
    edges = box_edges(np.array([[0, 0, 0], [1, 2, 3]]))
    assert edges.shape == (12, 2, 3)
    lengths = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    assert sorted(np.round(lengths).tolist()) == [1] * 4 + [2] * 4 + [3] * 4
    # an edge sampled densely bends under barrel distortion (not a straight pixel line)
    cam = rig[0]
    s = np.linspace(0, 1, 50)[:, None]
    a, b = np.array([-1.0, -1.5, 0.0]), np.array([-1.0, 1.5, 0.0])
    uv = project_polyline(cam, a + s * (b - a))
    ok = np.isfinite(uv).all(1)
    assert ok.sum() > 10
    p = uv[ok]
    chord = p[-1] - p[0]
    d = p - p[0]
    off = np.abs(chord[0] * d[:, 1] - chord[1] * d[:, 0]) / np.linalg.norm(chord)
    assert off.max() > 0.5
    # points behind the camera break the line
    behind = cam.center + 2 * (cam.center - np.array([0, 0, 1.0]))
    assert np.isnan(project_polyline(cam, behind[None])).all()


def test_show_rig_calibration_only(rig, tmp_path, capsys):
    write_easymocap(rig, tmp_path / "calib")
    out = tmp_path / "rig.png"
    assert show_rig_main([str(tmp_path / "calib"), "--out", str(out)]) == 0
    assert out.stat().st_size > 20_000
    assert read_png(out).shape[2] == 3
    assert "auto_bounds" in capsys.readouterr().out
    assert not (tmp_path / "rig_views.png").exists()  # no images: no views PNG


def test_show_rig_image_dataset(rig, tmp_path, capsys):
    root = tmp_path / "ds"
    root.mkdir()
    write_calibration_toml(rig, root / "calibration.toml")
    for v, cam in enumerate(rig):
        for k in range(2):
            (root / "images" / cam.name).mkdir(parents=True, exist_ok=True)
            write_png(root / "images" / cam.name / f"{k:06d}.png", _image(v, k))
    out = tmp_path / "plots" / "rig.png"
    args = [str(root), "--out", str(out), "--frame", "1", "--bounds", "-1", "-1", "0", "1", "1",
            "2"]
    assert show_rig_main(args) == 0
    views = tmp_path / "plots" / "rig_views.png"
    assert out.stat().st_size > 20_000 and views.stat().st_size > 20_000
    img = read_png(views)
    # the volume outline is drawn in orange somewhere on the tiles
    orange = (img[..., 0] > 200) & (img[..., 1] > 120) & (img[..., 1] < 200) & (img[..., 2] < 80)
    assert orange.sum() > 200
    capsys.readouterr()
    assert show_rig_main([str(root), "--frame", "5", "--out", str(out)]) == 2
    assert "out of range" in capsys.readouterr().err
    assert show_rig_main([str(root), "--bounds", "1", "1", "1", "0", "0", "0"]) == 2


def test_show_rig_video_dataset(rig, tmp_path):
    root = tmp_path / "vds"
    write_easymocap(rig, root)
    for v, cam in enumerate(rig):
        write_video((_image(v, k) for k in range(3)), root / "videos" / f"{cam.name}.mp4", 10)
    out = tmp_path / "r.png"
    assert show_rig_main([str(root), "--out", str(out), "--frame", "2"]) == 0
    assert (tmp_path / "r_views.png").stat().st_size > 20_000
    assert np.all(np.isfinite(auto_bounds(rig)))


def test_show_rig_missing_input(tmp_path, capsys):
    assert show_rig_main([str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err


def test_show_rig_reads_the_take_as_a_run_does(tmp_path):
    """The Pose2Sim excerpt: Qualisys calibration in calibration/, JPEG frames two
    columns narrower than the calibration in cam01/cam02 (read as cropped and padded, as
    the folder dataset does in a run)."""
    take = Path(__file__).parent / "data" / "pose2sim_excerpt"
    out = tmp_path / "rig.png"
    with pytest.warns(UserWarning, match="cropped"):
        assert show_rig_main([str(take), "--frame", "2", "--out", str(out)]) == 0
    views = cv2.imread(str(tmp_path / "rig_views.png"))
    assert views is not None and views.shape[0] > 100
