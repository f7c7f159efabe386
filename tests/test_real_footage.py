"""A studio take as it would come from a real studio: MP4 videos + EasyMocap calibration.

The same take as PNG images + TOML must give the same results within codec tolerance,
and lens distortion must not change the segmentation accuracy.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from framework.calibration import write_easymocap
from framework.dataset_io import write_dataset
from framework.pipeline import run_pipeline
from framework.registry import default_registry
from framework.video import write_video

SMALL = {"num_cameras": 6, "width": 320, "height": 240, "focal": 325.0, "noise_std": 1.0}


def pipeline_cfg(dataset: dict, silhouette: str = "given") -> dict:
    return {
        "seed": 0,
        "frames": {"start": 0, "stop": None, "step": 1},
        "dataset": dataset,
        "silhouette": {"name": silhouette},
        "reconstruction": {"name": "visual_hull", "resolution": 48},
        "blobs": {"name": "skin_color", "fusion": {"min_views": 2}},
        "segmentation": {"name": "graph_cut"},
        "projection": {"name": "visible"},
        "pose": {"name": "none"},
    }


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """The same 4 frames of the handshake as PNG+TOML and as MP4+EasyMocap."""
    root = tmp_path_factory.mktemp("takes")
    ds = default_registry().build(
        "dataset", {"name": "synthetic_handshake", "num_frames": 12, **SMALL})
    png = write_dataset(_Slice(ds, [0, 5, 7, 11]), root / "png", progress=False)
    vid = root / "video"
    for sub in ("masks", "background", "gt"):
        shutil.copytree(png / sub, vid / sub)
    shutil.copy(png / "dataset.toml", vid / "dataset.toml")
    write_easymocap(ds.rig, vid)
    from framework.dataset_io import read_png

    for cam in ds.rig.names:
        frames = sorted((png / "images" / cam).glob("*.png"))
        write_video((read_png(f) for f in frames), vid / "videos" / f"{cam}.mp4", fps=10)
    return png, vid


class _Slice:
    """Frames ``idx`` of a dataset, renumbered 0..n-1 (what a take on disk holds)."""

    def __init__(self, ds, idx):
        self.ds, self.idx = ds, idx
        self.rig, self.name, self.fps, self.num_persons = ds.rig, ds.name, ds.fps, ds.num_persons

    def __len__(self):
        return len(self.idx)

    def __getitem__(self, i):
        fr = self.ds[self.idx[i]]
        fr.index, fr.time = i, i / self.fps
        return fr

    def bounds(self):
        return self.ds.bounds()

    def background(self):
        return self.ds.background()


def test_video_take_matches_png_take(takes):
    png, vid = takes
    a = run_pipeline(pipeline_cfg({"name": "folder", "path": str(png)}), None, progress=False)
    b = run_pipeline(pipeline_cfg({"name": "folder", "path": str(vid)}), None, progress=False)
    ma, mb = a.metrics, b.metrics
    assert ma["frames"] == mb["frames"] == 4
    assert ma["silhouette.iou"] == mb["silhouette.iou"] == 1.0  # same masks
    assert mb["segmentation.mask_iou"] > 0.9
    assert abs(ma["segmentation.mask_iou"] - mb["segmentation.mask_iou"]) < 0.01
    assert mb["blobs.error_mm"] < 40
    assert abs(ma["blobs.error_mm"] - mb["blobs.error_mm"]) < 10
    # background subtraction on decoded video frames against the clean plates
    c = run_pipeline(pipeline_cfg({"name": "folder", "path": str(vid)}, "background"), None,
                     progress=False)
    assert c.metrics["silhouette.iou"] > 0.85
    assert c.metrics["segmentation.mask_iou"] > 0.85


def test_distortion_keeps_segmentation_accuracy():
    acc = []
    for dist in ([0, 0, 0, 0, 0], [-0.18, 0.04, 0.001, -0.001, 0.0]):
        ds = {"name": "synthetic_handshake", "num_frames": 12, "distortion": dist, **SMALL}
        cfg = pipeline_cfg(ds)
        cfg["frames"] = {"start": 3, "stop": 10, "step": 2}  # before, touching, after
        acc.append(run_pipeline(cfg, None, progress=False).metrics)
    a, b = (m["segmentation.voxel_accuracy"] for m in acc)
    assert a > 0.97 and b > 0.97
    assert abs(a - b) <= 0.01
    assert np.isfinite(acc[1]["reconstruction.completeness"])
