"""The optional detector backend of the ``keypoints`` blob plugin (plugins/blobs/detector.py):
tiny SimCC models built here with the ``onnx`` helper API and run with ONNX Runtime, so the
crop, the affine map, the split ratio and the confidence are checked against known pixels;
the person boxes from silhouettes and from the visual hull; the one-line errors.

The model (``simcc_model``): the crop's channel mean, its maximum over rows (x profile)
and over columns (y profile), each repeated ``ratio`` times (the SimCC bins), times a
per-keypoint gain plus a bias. So every keypoint's peak is at the crop's brightest pixel
(x bin = ratio x its column), with value gain x (that pixel's normalised value) + bias.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from framework.data import Keypoints2D, VoxelVolume
from framework.errors import ConfigError, DataError
from framework.registry import default_registry
from framework.stages import FrameResult, SequenceInfo
from tests.conftest import cli_env, ring_cameras

W, H = 48, 64  # the model's input: 3:4 as RTMPose's 192x256
MEAN = np.array([123.675, 116.28, 103.53])
STD = np.array([58.395, 57.12, 57.375])
WHITE = float(np.mean((255 - MEAN) / STD))  # a white pixel after normalisation
BLACK = float(np.mean(-MEAN / STD))


def need_runtime():
    pytest.importorskip("onnxruntime", reason="the detector extra is not installed "
                        "(pip install -e '.[detector]')")
    return pytest.importorskip("onnx", reason="building test models needs onnx "
                               "(pip install onnx)")


def simcc_model(path, gains, biases=None, ratio: int = 2, batch: int | str = 1,
                size=(W, H), y_first: bool = False, ratio_y: int | None = None):
    """Write the module doc's model with K = len(gains) keypoints to ``path`` (y bins
    ``ratio_y`` per pixel, default ``ratio``; the outputs simcc_x, simcc_y in that order
    unless ``y_first``)."""
    onnx = need_runtime()
    from onnx import TensorProto, helper, numpy_helper

    w, h = size
    K = len(gains)
    ratio_y = ratio if ratio_y is None else ratio_y
    biases = np.zeros(K) if biases is None else np.asarray(biases, float)
    init = [numpy_helper.from_array(np.asarray(gains, np.float32).reshape(1, K, 1), "gain"),
            numpy_helper.from_array(biases.astype(np.float32).reshape(1, K, 1), "bias"),
            numpy_helper.from_array(np.array([3], np.int64), "ax3"),
            numpy_helper.from_array(np.array([1, 1, w, ratio], np.int64), "rep_x"),
            numpy_helper.from_array(np.array([1, 1, h, ratio_y], np.int64), "rep_y"),
            numpy_helper.from_array(np.array([0, 1, -1], np.int64), "flat")]
    nodes = [helper.make_node("ReduceMean", ["img"], ["gray"], axes=[1], keepdims=1)]
    for a, axis, rep in (("x", 2, "rep_x"), ("y", 3, "rep_y")):
        nodes += [
            helper.make_node("ReduceMax", ["gray"], [f"p{a}"], axes=[axis], keepdims=0),
            helper.make_node("Unsqueeze", [f"p{a}", "ax3"], [f"u{a}"]),
            helper.make_node("Expand", [f"u{a}", rep], [f"e{a}"]),
            helper.make_node("Reshape", [f"e{a}", "flat"], [f"r{a}"]),
            helper.make_node("Mul", [f"r{a}", "gain"], [f"m{a}"]),
            helper.make_node("Add", [f"m{a}", "bias"], [f"simcc_{a}"]),
        ]
    outs = [helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [batch, K, w * ratio]),
            helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT,
                                          [batch, K, h * ratio_y])]
    graph = helper.make_graph(
        nodes, "simcc", [helper.make_tensor_value_info("img", TensorProto.FLOAT,
                                                       [batch, 3, h, w])],
        outs[::-1] if y_first else outs, init)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8  # readable by onnxruntime >= 1.16
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def detector(tmp_path, gains=(0.3,) * 17, **kw):
    from plugins.blobs.detector import PoseDetector

    mk = {k: kw.pop(k) for k in ("biases", "ratio", "batch", "size", "y_first") if k in kw}
    return PoseDetector(simcc_model(tmp_path / "m.onnx", gains, **mk), **kw)


# ------------------------------------------------------------------ crop, affine, decode


def test_keypoint_lands_on_the_spot_through_crop_affine_and_split_ratio(tmp_path):
    """A 1:1 crop (box 38.4 x 51.2 px, x 1.25 = the 48 x 64 input) and a 2:1 crop of a
    wide box (its height set by the aspect ratio): the bright pixel is found exactly, and
    the confidences are gain x its value + bias (mean of the x and y peaks, clipped)."""
    gains = [0.3, 0.1, 0.02, 0.0, 1.0] + [0.3] * 12
    biases = [0.0, 0.0, 0.0, -1.0, 0.0] + [0.0] * 12
    det = detector(tmp_path, gains, biases=biases)
    assert (det.input_size, det.K, det.split_ratio, det.format) == ((W, H), 17, 2.0, "coco17")
    assert not det.batched
    img = np.zeros((120, 160, 3), np.uint8)
    img[50, 70] = 255
    box = [60 - 19.2, 40 - 25.6, 60 + 19.2, 40 + 25.6]  # centre (60, 40), scale 48 x 64
    kp = det.detect(img, np.array([box]))
    assert kp.shape == (1, 17, 3)
    assert np.allclose(kp[0, [0, 1, 2, 4], :2], [70, 50])
    assert np.allclose(kp[0, :3, 2], [0.3 * WHITE, 0.1 * WHITE, 0.02 * WHITE], atol=1e-5)
    assert kp[0, 2, 2] < 0.3  # a low peak: below the plugin's min_confidence
    assert np.array_equal(kp[0, 3], [0, 0, 0])  # a peak <= 0: not found
    assert kp[0, 4, 2] == 1.0  # clipped to 0..1
    # 2:1 wide box: width 76.8 x 1.25 = 96 = 2 x 48, the height follows: 128 = 2 x 64
    # (crop pixel i samples x = cx + 2 (i - 24), so the spot at cx + 2 * 7 is sampled alone)
    img = np.zeros((200, 240, 3), np.uint8)
    cx, cy = 120, 100
    img[cy - 2 * 11, cx + 2 * 7] = 255
    kp = det.detect(img, np.array([[cx - 38.4, cy - 10, cx + 38.4, cy + 10]]))
    assert np.allclose(kp[0, 0, :2], [cx + 14, cy - 22])
    # the crop outside the image is black: a box at the image's corner still decodes there
    img = np.zeros((120, 160, 3), np.uint8)
    img[3, 2] = 255
    kp = det.detect(img, np.array([[-10.0, -10.0, 20.0, 30.0]]))
    assert np.allclose(kp[0, 0, :2], [2, 3], atol=1.0)


def test_batched_model_equals_one_crop_at_a_time_and_split_ratio_3(tmp_path):
    img = np.zeros((120, 160, 3), np.uint8)
    spots = [(30, 40), (90, 60), (130, 95)]
    for x, y in spots:
        img[y, x] = 255
    boxes = np.array([[x - 15.0, y - 20.0, x + 15.0, y + 20.0] for x, y in spots])
    one = detector(tmp_path, ratio=3).detect(img, boxes)
    (tmp_path / "b").mkdir()
    det = detector(tmp_path / "b", ratio=3, batch="N")
    assert det.batched and det.split_ratio == 3.0
    many = det.detect(img, boxes)
    assert np.array_equal(one, many)
    assert np.allclose(many[:, 0, :2], spots)
    assert det.detect(img, np.zeros((0, 4))).shape == (0, 17, 3)


def test_crops_are_rgb_normalised_and_mapped_like_mmpose(tmp_path):
    """The model input of a crop equals (RGB - mean) / std of the image pixels the affine
    map samples; channels=bgr (rtmlib's input) reverses the channels first."""
    from plugins.blobs.detector import crop_affines, crop_center_scale

    det = detector(tmp_path)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    c, s = crop_center_scale(np.array([[40.0, 20.0, 78.4, 71.2]]), (W, H))
    assert np.allclose(c, [[59.2, 45.6]]) and np.allclose(s, [[48, 64]])
    M = crop_affines(c, s, (W, H))
    # the crop centre and the scale's corners: MMPose's three points, rotation 0
    assert np.allclose(M[0] @ [59.2, 45.6, 1], [W / 2, H / 2])
    assert np.allclose(M[0] @ [59.2 - 24, 45.6 - 32, 1], [0, 0])
    x = det.crops(img, np.array([[60.0, 40.0]]), np.array([[48.0, 64.0]]))
    assert x.shape == (1, 3, H, W) and x.dtype == np.float32
    ref = (img[8:72, 36:84].astype(float) - MEAN) / STD  # integer shift: exact pixels
    assert np.allclose(x[0].transpose(1, 2, 0), ref, atol=1e-5)
    (tmp_path / "b").mkdir()
    bgr = detector(tmp_path / "b", channels="bgr")
    xb = bgr.crops(img, np.array([[60.0, 40.0]]), np.array([[48.0, 64.0]]))
    assert np.allclose(xb[0].transpose(1, 2, 0), (img[8:72, 36:84, ::-1] - MEAN) / STD,
                       atol=1e-5)


def test_format_from_the_keypoint_count_or_given(tmp_path):
    assert detector(tmp_path, (0.3,) * 26).format == "halpe26"
    with pytest.raises(ConfigError, match="5 keypoints") as e:
        detector(tmp_path, (0.3,) * 5)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="blobs.format=halpe26 does not fit"):
        detector(tmp_path, (0.3,) * 17, format="halpe26")
    # outputs listed y first are still taken by their names
    det = detector(tmp_path, y_first=True)
    assert det.output_names == ["simcc_x", "simcc_y"]
    img = np.zeros((120, 160, 3), np.uint8)
    img[50, 70] = 255
    assert np.allclose(det.detect(img, np.array([[50.0, 20, 70, 60]]))[0, 0, :2], [70, 50],
                       atol=1)


# ------------------------------------------------------------------ person boxes


def test_silhouette_boxes_are_the_regions_pixel_edges():
    from plugins.blobs.detector import silhouette_boxes

    sil = np.zeros((2, 120, 160), bool)
    sil[0, 10:60, 20:40] = True
    sil[0, 30:100, 100:150] = True
    sil[0, 5, 5] = True  # noise: below the minimum area
    got = silhouette_boxes(sil)
    assert len(got) == 2 and got[1].shape == (0, 4)
    assert np.allclose(got[0], [[99.5, 29.5, 149.5, 99.5], [19.5, 9.5, 39.5, 59.5]])


def _two_people(voxel=0.05, xs=(-0.5, 0.5)):
    """Two 0.4 x 0.3 x 1.6 m boxes of voxels at x = xs (y = 0) and a 2-voxel speck."""
    shape = (60, 40, 40)
    origin = np.array([-1.5, -1.0, 0.0])
    ix = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    centre = origin + (ix + 0.5) * voxel
    occ = np.zeros(shape, bool)
    for x in xs:
        occ |= ((np.abs(centre[..., 0] - x) < 0.2) & (np.abs(centre[..., 1]) < 0.15)
                & (centre[..., 2] < 1.6))
    occ[59, 39, 0:2] = True
    return VoxelVolume.from_dense(occ, origin, voxel)


def test_hull_boxes_separate_people_one_hides_in_a_view():
    """Camera 0 looks along x: the two people overlap there (one silhouette region) but
    get a box each from the hull; every box holds its component's projected voxels."""
    from plugins.blobs.detector import hull_boxes, silhouette_boxes
    from plugins.reconstruction.components import volume_components

    rig = ring_cameras(6, size=(320, 240), focal=250.0)
    vol = _two_people()
    boxes = hull_boxes(vol, rig)
    assert [len(b) for b in boxes] == [2] * 6  # the speck is dropped
    comp = volume_components(vol)
    for v, cam in enumerate(rig):
        for lab in np.unique(comp.labels):
            pts = vol.centers[comp.labels == lab]
            if len(pts) < 10:
                continue
            uv = cam.project(pts)
            inside = [np.all((uv >= b[:2] - 1e-6) & (uv <= b[2:] + 1e-6)) for b in boxes[v]]
            assert any(inside), (v, lab)
    # in view 0 one person stands behind the other: their silhouettes make one region
    uv = rig[0].project(vol.centers)
    sil = np.zeros((1, 240, 320), bool)
    q = np.round(uv).astype(int)
    ok = (q[:, 0] >= 0) & (q[:, 0] < 320) & (q[:, 1] >= 0) & (q[:, 1] < 240)
    sil[0, q[ok, 1], q[ok, 0]] = True
    import cv2

    sil[0] = cv2.dilate(sil[0].astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert len(silhouette_boxes(sil)[0]) == 1
    a, b = boxes[0]
    assert a[0] < b[2] and b[0] < a[2]  # the two hull boxes overlap in that view
    assert hull_boxes(None, rig)[0].shape == (0, 4)


# ------------------------------------------------------------------ the plugin


def _studio(reg, cameras=4):
    return reg.build("dataset", {"name": "synthetic_handshake", "num_frames": 4,
                                 "num_cameras": cameras, "width": 320, "height": 240,
                                 "focal": 325.0})


def test_plugin_runs_the_detector_on_frames_without_keypoints(tmp_path):
    """The studio without keypoints, darkened, with a white 9 x 9 square on person 1's
    head in view 0: blobs.detector finds it there (the model's brightest pixel), fills
    frame.keypoints (coco17, one person per hull box) and the plugin fuses them; a frame
    that has keypoints is not run through the model."""
    path = simcc_model(tmp_path / "m.onnx", [0.3] * 17)
    reg = default_registry()
    ds = _studio(reg)
    info = SequenceInfo(name=ds.name, num_persons=ds.num_persons, fps=ds.fps,
                        bounds=ds.bounds())
    recon = reg.build("reconstruction", {"name": "visual_hull"})
    recon.prepare(ds.rig, info)
    results = {}
    for boxes in ("hull", "silhouette"):
        blobs = reg.build("blobs", {"name": "keypoints", "detector": str(path),
                                    "detector_threads": 1, "detector_boxes": boxes})
        assert blobs.requires == (("volume",) if boxes == "hull" else
                                  ("silhouettes", "volume"))
        blobs.prepare(ds.rig, info)
        fr = ds[0]
        assert fr.keypoints is None
        head = fr.gt.blobs[0, 0]  # person 1's face blob, metres
        u, v = np.round(ds.rig[0].project(head[None])[0]).astype(int)
        fr.images //= 2
        fr.images[0, v - 4:v + 5, u - 4:u + 5] = 255
        res = FrameResult(frame=fr, silhouettes=fr.silhouettes)
        res.volume = recon(res)
        out = blobs(res)
        kp = fr.keypoints
        assert isinstance(kp, Keypoints2D) and kp.format == "coco17"
        assert len(kp.views) == 4 and all(len(p) >= 1 for p in kp.views)
        near = [p[0, :2] for p in kp.views[0] if np.all(np.abs(p[0, :2] - (u, v)) <= 4.5)]
        assert near, (u, v, [p[0] for p in kp.views[0]])
        assert "detector" in blobs.timings and len(out.blobs2d) == 4
        results[boxes] = kp
    # file keypoints win: the detector is not run
    fr = ds[1]
    fr.keypoints = given = Keypoints2D("coco17", [[] for _ in range(4)])
    res = FrameResult(frame=fr, silhouettes=fr.silhouettes)
    res.volume = recon(res)
    blobs(res)
    assert fr.keypoints is given


def test_errors_are_one_line(tmp_path, monkeypatch):
    from plugins.blobs.detector import PoseDetector

    reg = default_registry()
    with pytest.raises(DataError, match="no model file") as e:
        reg.build("blobs", {"name": "keypoints", "detector": str(tmp_path / "none.onnx")})
    assert "\n" not in str(e.value) and "none.onnx" in str(e.value)
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ConfigError, match="detector_boxes"):
        PoseDetector(bad, boxes="people")
    # the runtime missing: the fix is named
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[detector\]'") as e:
        PoseDetector(bad)
    assert "\n" not in str(e.value)
    monkeypatch.undo()
    need_runtime()
    with pytest.raises(DataError, match="bad.onnx is not a readable ONNX model") as e:
        PoseDetector(bad)
    assert "\n" not in str(e.value)
    # not a SimCC model: its two outputs disagree on the split ratio
    m = simcc_model(tmp_path / "odd.onnx", [0.3] * 17, ratio=2, ratio_y=3)
    with pytest.raises(DataError, match="odd.onnx .*not one SimCC split ratio") as e:
        PoseDetector(m)
    assert "\n" not in str(e.value)


def test_mvmocap_does_not_import_onnxruntime_unless_configured():
    code = ("import sys\n"
            "from framework.registry import default_registry\n"
            "reg = default_registry()\n"
            "reg.build('blobs', {'name': 'keypoints'})\n"
            "assert 'onnxruntime' not in sys.modules, 'onnxruntime imported'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=cli_env(), timeout=300)
    assert r.returncode == 0, r.stderr
