"""Camera model against OpenCV."""

import cv2
import numpy as np
import pytest

from framework.geometry import Camera
from tests.conftest import ring_cameras


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), (-0.21, 0.05, 0.001, -0.002, 0.01)])
def test_project_matches_cv2(dist):
    rig = ring_cameras(n=3, size=(640, 480), focal=500.0, dist=dist)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1, -1, 0], [1, 1, 2], size=(500, 3))
    for cam in rig:
        ours = cam.project(pts)
        ref, _ = cv2.projectPoints(pts, cam.rvec, cam.t, cam.K, cam.dist)
        np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6)


def test_center_ray_and_visibility():
    cam = ring_cameras(n=1, dist=(-0.1, 0.01, 0, 0, 0))[0]
    pts = np.array([[0, 0, 1.0], [0.3, -0.2, 1.2], [10, 0, 1.5]])  # last is behind the camera
    uv = cam.project(pts)
    assert np.isnan(uv[2]).all()
    assert cam.visible(pts).tolist() == [True, True, False]
    origin, d = cam.ray(uv[:2])
    np.testing.assert_allclose(origin, cam.center)
    # the points lie on their back-projected rays
    v = pts[:2] - origin
    off = v - (v * d).sum(1, keepdims=True) * d
    assert np.abs(off).max() < 1e-6


def test_camera_rejects_bad_values():
    K = np.eye(3)
    with pytest.raises(ValueError, match="non-finite"):
        Camera("c", K, np.zeros(5), np.eye(3), [0, np.nan, 0], 10, 10)
    with pytest.raises(ValueError, match="distortion"):
        Camera("c", K, np.zeros(3), np.eye(3), [0, 0, 0], 10, 10)
    # Rodrigues rotation accepted
    c = Camera("c", K, np.zeros(4), np.array([0, 0, np.pi / 2]), [0, 0, 0], 10, 10)
    np.testing.assert_allclose(c.R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), (-0.21, 0.05, 0.001, -0.002, 0.01)])
def test_rig_projection_in_one_batch_equals_each_camera(dist):
    """CameraRig.project_with_depth (all cameras in one batch) gives each camera's own
    projection bit for bit, NaN behind a camera included."""
    from framework.geometry import CameraRig

    rig = CameraRig(list(ring_cameras(n=4, size=(640, 480), focal=500.0, dist=dist)))
    rng = np.random.default_rng(1)
    pts = np.vstack([rng.uniform([-1, -1, 0], [1, 1, 2], size=(20, 3)), [[10.0, 0, 1.5]]])
    uv, z = rig.project_with_depth(pts)
    assert uv.shape == (4, 21, 2) and z.shape == (4, 21)
    for v, cam in enumerate(rig):
        ref_uv, ref_z = cam.project_with_depth(pts)
        np.testing.assert_array_equal(uv[v], ref_uv)
        np.testing.assert_array_equal(z[v], ref_z)
    assert np.isnan(uv[:, -1]).any()  # behind at least one camera
