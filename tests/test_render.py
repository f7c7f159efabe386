"""``mvmocap render``: overlays, videos and PLY files from a tiny real run."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from framework.cli import compose
from framework.errors import ConfigError, DataError
from framework.pipeline import load_frame_artefacts, run_pipeline
from framework.render import main, render_run
from plugins.visualisation.overlay import BONES, overlay, person_rgb, splat_voxels

TINY = ["dataset=synthetic_handshake", "dataset.num_cameras=4", "dataset.width=160",
        "dataset.height=120", "dataset.focal=162", "dataset.num_frames=4", "frames.start=1",
        "frames.stop=3", "pose=voxel_fit", "output.progress=false"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    run_pipeline(compose(TINY), out, progress=False, save_artefacts=True)
    return out


def test_render_writes_pngs_video_and_ply(run_dir: Path, tmp_path: Path) -> None:
    import open3d as o3d

    out = render_run(run_dir, "all", video=True, ply=True, gt=True, out=tmp_path / "r",
                     progress=False)
    frames = sorted((run_dir / "frames").glob("*.npz"))
    assert [f.stem for f in frames] == ["000001", "000002"]
    for cam in ("cam0", "cam1", "cam2", "cam3"):
        pngs = sorted((out / cam).glob("*.png"))
        assert [p.stem for p in pngs] == ["000001", "000002"]
        img = cv2.imread(str(pngs[0]))
        assert img.shape == (120, 160, 3)
        cap = cv2.VideoCapture(str(out / f"{cam}.mp4"))
        assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
        cap.release()
    art = load_frame_artefacts(frames[0])
    pcd = o3d.io.read_point_cloud(str(out / "ply" / "voxels_000001.ply"))
    assert len(pcd.points) == len(art["voxel_indices"])
    # every voxel of person 1 is red, of person 2 blue (labels survive the round trip)
    cols = np.rint(np.asarray(pcd.colors) * 255).astype(int)
    for pid in (1, 2):
        assert np.all(cols[art["labels"] == pid] == person_rgb([pid])[0])
    ls = o3d.io.read_line_set(str(out / "ply" / "skeleton_000001.ply"))
    assert len(ls.lines) == len(BONES) * len(art["pose_joints"])
    np.testing.assert_allclose(np.asarray(ls.points), art["pose_joints"].reshape(-1, 3),
                               atol=1e-6)


def test_overlay_colours_each_person_where_its_voxels_project(run_dir: Path) -> None:
    from framework.registry import default_registry

    cfg = compose(TINY)
    ds = default_registry().build("dataset", cfg.dataset, seed=0)
    art = load_frame_artefacts(run_dir / "frames" / "000001.npz")
    frame, cam = ds[1], ds.rig[0]
    img = overlay(frame.images[0], cam, art, skeleton=False, alpha=1.0)
    centers = art["voxel_origin"] + (art["voxel_indices"] + 0.5) * float(art["voxel_size"])
    uv = np.rint(cam.project(centers)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < 160) & (uv[:, 1] >= 0) & (uv[:, 1] < 120)
    # at alpha 1 the drawn pixel of a voxel is its nearest voxel's colour: mostly its own
    for pid in (1, 2):
        sel = inside & (art["labels"] == pid)
        got = img[uv[sel, 1], uv[sel, 0]].astype(int)
        match = np.all(got == person_rgb([pid])[0], axis=1).mean()
        assert match > 0.8
    # outside every splat the image is untouched
    mask = np.zeros((120, 160), bool)
    mask[np.clip(uv[inside, 1], 0, 119), np.clip(uv[inside, 0], 0, 159)] = True
    mask = cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    assert np.array_equal(img[~mask], frame.images[0][~mask])


def test_splat_prefers_the_nearer_voxel(run_dir: Path) -> None:
    from framework.registry import default_registry

    ds = default_registry().build("dataset", compose(TINY).dataset, seed=0)
    cam = ds.rig[0]
    # two voxels on one ray from the camera: the near one (red) must hide the far one
    far = np.zeros(3)
    ray = (far - cam.center) / np.linalg.norm(far - cam.center)
    near = cam.center + 2.0 * ray
    img = np.zeros((120, 160, 3), np.uint8)
    out = splat_voxels(img, cam, np.stack([far, near]),
                       np.array([[0.0, 0, 1], [1.0, 0, 0]]), 0.05, alpha=1.0)
    u, v = np.rint(cam.project(near[None])[0]).astype(int)
    assert tuple(out[v, u]) == (255, 0, 0)


def test_render_errors_name_the_problem(run_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="config.yaml"):
        main([str(tmp_path)])
    with pytest.raises(ConfigError, match="4 cameras"):
        main([str(run_dir), "--camera", "9", "--out", str(tmp_path / "x"), "--no-progress"])
