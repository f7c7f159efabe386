"""Optional 2D pose detector of the ``keypoints`` blob plugin: a top-down SimCC model
(RTMPose / RTMW as rtmlib and MMPose export them to ONNX) run with ONNX Runtime on the
CPU, on person boxes this pipeline already has (``blobs.detector``).

Nothing is downloaded: the user brings the ``.onnx`` file and installs the runtime
(``pip install -e '.[detector]'``); ``onnxruntime`` is imported only when a detector is
configured.

Per person box (x1, y1, x2, y2 pixels of a view, pixel (0, 0) the centre of the top-left
pixel, as ``framework.geometry`` and OpenCV):

1. *Box to crop* (MMPose ``GetBBoxCenterScale`` + ``TopdownAffine``, rtmlib
   ``bbox_xyxy2cs`` + ``top_down_affine``): centre c = box centre, scale s = box size x
   1.25, then s widened (or heightened) to the model's aspect ratio w/h; the crop is the
   affine map x_crop = (x - c) w / s_w + (w/2, h/2), no rotation, bilinear, black outside
   the image.
2. *Normalise*: (RGB - ImageNet mean) / std, channels first, float32 ``[B,3,h,w]``.
   RTMPose is trained on RGB (MMPose's ``PoseDataPreprocessor(bgr_to_rgb=True)``);
   ``MultiViewFrame.images`` are RGB, so they go in as they are (rtmlib feeds OpenCV's BGR
   unchanged, its issue #48: ``channels="bgr"`` reproduces that).
3. *Decode* (MMPose ``SimCCLabel.decode``): per keypoint the argmax bin of simcc_x
   ``[B,K,w r]`` and simcc_y ``[B,K,h r]`` divided by the split ratio r (the output length
   over the input size, 2 for RTMPose) is the point in crop pixels, mapped back by
   x = x_crop s_w / w + c - s/2. The confidence is the mean of the two peak values
   (rtmlib, so Pose2Sim's thresholds apply; MMPose takes the smaller: ``score="min"``),
   clipped to 0..1; a point whose confidence is <= 0 is not found, (0, 0, 0).

The model's input size, keypoint count K and so the format (17 coco17, 26 halpe26, 133
wholebody133) are read from the file (one run on a black crop at load); ``blobs.format``
names another format of the same count.

Person boxes (``boxes``): ``hull`` (default) projects each connected component of the
visual hull (``result.volume``, components of at least ``MIN_COMPONENT_VOLUME``) into
every view and takes the projected voxels' extent, so two people apart in 3D get two
boxes even where one hides the other in a view; ``silhouette`` takes each view's
connected silhouette regions (``result.silhouettes``) of at least ``MIN_BOX_FRACTION``
of the image. People who touch in 3D (or in a view's silhouette) share one box and the
top-down model then finds one of them there.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from framework.data import Keypoints2D, MultiViewFrame, VoxelVolume
from framework.errors import ConfigError, DataError
from framework.geometry import CameraRig
from framework.keypoints import FORMATS

INSTALL = "pip install -e '.[detector]'"
IMAGENET_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
"""RGB mean of ImageNet, 0..255 (MMPose's RTMPose configs; rtmlib)."""
IMAGENET_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
BOX_PADDING = 1.25  # box size x this = the crop (MMPose / rtmlib top-down default)
FORMAT_BY_COUNT = {17: "coco17", 26: "halpe26", 133: "wholebody133"}
MIN_COMPONENT_VOLUME = 0.005  # m^3: smaller hull components are not people (a child ~0.02)
MIN_BOX_FRACTION = 5e-4  # of the image area: smaller silhouette regions are noise
MIN_BOX_PIXELS = 16.0  # a box narrower or lower than this (after clipping) is dropped
BoxSource = Literal["hull", "silhouette"]


def import_onnxruntime():
    """The ``onnxruntime`` module, or a one-line ConfigError naming the extra."""
    try:
        import onnxruntime
    except ImportError:
        raise ConfigError(f"blobs.detector needs onnxruntime, which is not installed: "
                          f"{INSTALL} (or set blobs.detector=null)") from None
    return onnxruntime


# --------------------------------------------------------------------------- geometry


def crop_center_scale(boxes: np.ndarray, input_size: tuple[int, int],
                      padding: float = BOX_PADDING) -> tuple[np.ndarray, np.ndarray]:
    """Crop centre [B,2] and scale [B,2] (w, h pixels of the view) of boxes [B,4]
    (x1, y1, x2, y2): the box padded by ``padding`` and grown to the model's aspect ratio
    ``input_size`` (w, h)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    center = 0.5 * (boxes[:, :2] + boxes[:, 2:])
    size = (boxes[:, 2:] - boxes[:, :2]) * padding
    aspect = input_size[0] / input_size[1]
    wide = size[:, 0] > size[:, 1] * aspect
    scale = np.where(wide[:, None],
                     np.stack([size[:, 0], size[:, 0] / aspect], 1),
                     np.stack([size[:, 1] * aspect, size[:, 1]], 1))
    return center, scale


def crop_affines(center: np.ndarray, scale: np.ndarray, input_size: tuple[int, int]
                 ) -> np.ndarray:
    """[B,2,3] view-to-crop affine maps: c -> the crop's centre, s_w -> its width (the
    same map MMPose's ``get_warp_matrix`` builds from three points with rotation 0)."""
    w, h = input_size
    k = w / scale[:, 0]  # one factor for x and y: the scale has the crop's aspect ratio
    M = np.zeros((len(center), 2, 3))
    M[:, 0, 0] = M[:, 1, 1] = k
    M[:, 0, 2] = 0.5 * w - k * center[:, 0]
    M[:, 1, 2] = 0.5 * h - k * center[:, 1]
    return M


def decode_simcc(simcc_x: np.ndarray, simcc_y: np.ndarray, center: np.ndarray,
                 scale: np.ndarray, input_size: tuple[int, int],
                 score: Literal["mean", "min"] = "mean") -> np.ndarray:
    """Keypoints [B,K,3] (x, y view pixels, confidence 0..1; (0, 0, 0) not found) of the
    SimCC outputs simcc_x [B,K,Wx], simcc_y [B,K,Wy] of crops (``center``, ``scale``
    [B,2])."""
    w, h = input_size
    ratio = simcc_x.shape[-1] / w  # the split ratio: bins per crop pixel
    ix, iy = simcc_x.argmax(-1), simcc_y.argmax(-1)  # [B,K]
    vx, vy = simcc_x.max(-1), simcc_y.max(-1)
    conf = 0.5 * (vx + vy) if score == "mean" else np.minimum(vx, vy)
    crop = np.stack([ix, iy], -1) / ratio  # [B,K,2] crop pixels
    xy = crop / np.array([w, h]) * scale[:, None] + (center - 0.5 * scale)[:, None]
    found = conf > 0
    out = np.zeros(crop.shape[:2] + (3,))
    out[..., :2] = np.where(found[..., None], xy, 0.0)
    out[..., 2] = np.where(found, np.clip(conf, 0.0, 1.0), 0.0)
    return out


def silhouette_boxes(silhouettes: np.ndarray, min_fraction: float = MIN_BOX_FRACTION
                     ) -> list[np.ndarray]:
    """Per view, boxes [n,4] (x1, y1, x2, y2, the pixels' outer edges) of the connected
    regions (8-neighbours) of silhouettes [V,H,W] bool covering at least ``min_fraction``
    of the image, largest first."""
    out = []
    for sil in silhouettes:
        n, _, stats, _ = cv2.connectedComponentsWithStats(sil.astype(np.uint8), connectivity=8)
        st = stats[1:n]
        st = st[st[:, cv2.CC_STAT_AREA] >= min_fraction * sil.size]
        st = st[np.argsort(-st[:, cv2.CC_STAT_AREA], kind="stable")]
        x, y = st[:, cv2.CC_STAT_LEFT], st[:, cv2.CC_STAT_TOP]
        bw, bh = st[:, cv2.CC_STAT_WIDTH], st[:, cv2.CC_STAT_HEIGHT]
        out.append(np.stack([x, y, x + bw, y + bh], 1).astype(np.float64) - 0.5)
    return out


def hull_boxes(volume: VoxelVolume | None, rig: CameraRig,
               min_volume: float = MIN_COMPONENT_VOLUME) -> list[np.ndarray]:
    """Per view, boxes [n,4] (x1, y1, x2, y2 pixels, clipped to the image) of the
    connected components of the hull's voxels (26-neighbours, at least ``min_volume``
    m^3) projected into the view, largest component first; a component seen in no pixel
    of a view has no box there."""
    from plugins.reconstruction.components import volume_components

    empty = [np.zeros((0, 4)) for _ in rig]
    if volume is None or len(volume) == 0:
        return empty
    comp = volume_components(volume)
    sizes = np.bincount(comp.labels, minlength=comp.count + 1)
    keep = np.flatnonzero(sizes * volume.voxel_size ** 3 >= min_volume)
    keep = keep[keep > 0]
    if not len(keep):
        return empty
    keep = keep[np.argsort(-sizes[keep], kind="stable")]
    rank = np.full(comp.count + 1, -1)
    rank[keep] = np.arange(len(keep))
    r = rank[comp.labels]
    sel = np.flatnonzero(r >= 0)
    order = sel[np.argsort(r[sel], kind="stable")]  # voxels grouped by component rank
    starts = np.searchsorted(r[order], np.arange(len(keep)))
    px, depth = rig.project_with_depth(volume.centers[order])  # [V,m,2], [V,m]
    fx = np.array([c.K[0, 0] for c in rig])[:, None]
    half = 0.5 * volume.voxel_size * fx / np.where(depth > 0, depth, np.nan)  # [V,m] px
    lo = np.stack([np.fmin.reduceat(px[..., a] - half, starts, axis=1) for a in (0, 1)], -1)
    hi = np.stack([np.fmax.reduceat(px[..., a] + half, starts, axis=1) for a in (0, 1)], -1)
    out = []
    for v, cam in enumerate(rig):  # clip to the image; drop what is (nearly) outside
        edge = np.array([cam.width, cam.height]) - 0.5
        a, b = np.clip(lo[v], -0.5, edge), np.clip(hi[v], -0.5, edge)
        ok = np.all(np.isfinite(a) & np.isfinite(b) & (b - a >= MIN_BOX_PIXELS), axis=1)
        out.append(np.concatenate([a, b], 1)[ok])
    return out


# --------------------------------------------------------------------------- the model


class PoseDetector:
    """A top-down SimCC pose model (module doc) on ONNX Runtime's CPU provider.

    Args:
        model: path of the ``.onnx`` file.
        threads: ONNX Runtime intra-op threads (0: its default, all cores).
        boxes: where the person boxes come from: ``hull`` or ``silhouette``.
        format: the keypoints' format (None: from the model's keypoint count).
        score: a keypoint's confidence from its two peaks: ``mean`` (rtmlib) or ``min``
            (MMPose).
        channels: ``rgb`` (what RTMPose is trained on) or ``bgr`` (what rtmlib feeds).

    Raises:
        ConfigError: onnxruntime missing, a bad option, or a format the count does not
            fit.
        DataError: the file is missing or not a SimCC pose model.
    """

    def __init__(self, model: str | Path, threads: int = 0, boxes: BoxSource = "hull",
                 format: str | None = None, score: Literal["mean", "min"] = "mean",
                 channels: Literal["rgb", "bgr"] = "rgb") -> None:
        if boxes not in ("hull", "silhouette"):
            raise ConfigError(f"blobs.detector_boxes must be hull or silhouette, got {boxes!r}")
        if score not in ("mean", "min") or channels not in ("rgb", "bgr"):
            raise ConfigError(f"detector: score must be mean or min, channels rgb or bgr; "
                              f"got {score!r}, {channels!r}")
        if int(threads) < 0:
            raise ConfigError(f"blobs.detector_threads must be >= 0, got {threads}")
        path = Path(model).expanduser()
        if not path.is_file():
            raise DataError(f"blobs.detector: no model file {path}; give the path of an "
                            f"RTMPose .onnx file you have (nothing is downloaded) or "
                            f"blobs.detector=null")
        ort = import_onnxruntime()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3  # errors only: no optimiser chatter on stderr
        try:
            self.session = ort.InferenceSession(str(path), sess_options=opts,
                                                providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own types for bad files
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DataError(f"blobs.detector: {path} is not a readable ONNX model "
                            f"({msg[:160]})") from None
        self.path, self.boxes = path, boxes
        self.score, self.channels = score, channels
        self._read_model(format)

    def _read_model(self, format: str | None) -> None:
        """Input name and size, batch mode, output order, K, split ratio and format."""
        where = f"blobs.detector: {self.path}"
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        shape = inputs[0].shape if len(inputs) == 1 else []
        if len(shape) != 4 or shape[1] != 3 or not all(isinstance(d, int) for d in shape[2:]):
            raise DataError(f"{where} takes {[i.shape for i in inputs]}, not one image "
                            f"[N,3,H,W] of a fixed size: not a top-down pose model")
        if inputs[0].type != "tensor(float)":
            raise DataError(f"{where} takes {inputs[0].type}, not float32 images")
        if len(outputs) != 2:
            raise DataError(f"{where} has {len(outputs)} outputs, not SimCC's simcc_x and "
                            f"simcc_y: not an RTMPose-style model")
        self.input_name = inputs[0].name
        self.input_size = (int(shape[3]), int(shape[2]))  # (w, h)
        self.batched = not isinstance(shape[0], int) or shape[0] != 1
        names = [o.name for o in outputs]
        # simcc_x first (rtmlib's and MMPose's order), unless the names say otherwise
        self.output_names = names[::-1] if names[0].endswith("y") and names[1].endswith("x") \
            else names
        w, h = self.input_size
        blank = np.zeros((1, 3, h, w), dtype=np.float32)
        try:
            sx, sy = self.session.run(self.output_names, {self.input_name: blank})
        except Exception as exc:
            raise DataError(f"{where} fails on a {w}x{h} crop "
                            f"({str(exc).splitlines()[0][:160]})") from None
        if sx.ndim != 3 or sy.ndim != 3 or sx.shape[:2] != sy.shape[:2]:
            raise DataError(f"{where} outputs {sx.shape} and {sy.shape}, not SimCC "
                            f"[1,K,W*r] and [1,K,H*r]")
        self.K = int(sx.shape[1])
        self.split_ratio = sx.shape[2] / w
        if not np.isclose(sy.shape[2] / h, self.split_ratio) or self.split_ratio <= 0:
            raise DataError(f"{where} outputs {sx.shape[2]} x bins and {sy.shape[2]} y bins "
                            f"for a {w}x{h} input: not one SimCC split ratio")
        if format is None:
            if self.K not in FORMAT_BY_COUNT:
                raise ConfigError(f"{where} gives {self.K} keypoints, no known format; set "
                                  f"blobs.format to one of {sorted(FORMATS)} with {self.K}")
            format = FORMAT_BY_COUNT[self.K]
        elif format not in FORMATS or len(FORMATS[format]) != self.K:
            raise ConfigError(f"blobs.format={format} does not fit {where}, which gives "
                              f"{self.K} keypoints; set blobs.format=null")
        self.format = format

    # -- running

    def crops(self, image: np.ndarray, center: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """Normalised model inputs [B,3,h,w] float32 of the crops (``center``, ``scale``
        [B,2]) of one image [H,W,3] uint8 RGB."""
        w, h = self.input_size
        M = crop_affines(center, scale, self.input_size)
        img = image[..., ::-1] if self.channels == "bgr" else image
        img = np.ascontiguousarray(img)
        batch = np.stack([cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                          for m in M]) if len(M) else np.zeros((0, h, w, 3), np.uint8)
        # the RGB statistics also on BGR pixels: what rtmlib does
        x = (batch.astype(np.float32) - IMAGENET_MEAN) / IMAGENET_STD
        return np.ascontiguousarray(x.transpose(0, 3, 1, 2))

    def infer(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """simcc_x [B,K,Wx] and simcc_y [B,K,Wy] of model inputs x [B,3,h,w]: one run
        when the model takes a batch, else one per crop."""
        if self.batched:
            sx, sy = self.session.run(self.output_names, {self.input_name: x})
            return sx, sy
        runs = [self.session.run(self.output_names, {self.input_name: x[i:i + 1]})
                for i in range(len(x))]
        return (np.concatenate([r[0] for r in runs]), np.concatenate([r[1] for r in runs]))

    def detect(self, image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """Keypoints [B,K,3] (x, y pixels of ``image``, confidence) of the person in each
        box [B,4] (x1, y1, x2, y2) of one image [H,W,3] uint8 RGB."""
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        if not len(boxes):
            return np.zeros((0, self.K, 3))
        center, scale = crop_center_scale(boxes, self.input_size)
        sx, sy = self.infer(self.crops(image, center, scale))
        return decode_simcc(sx, sy, center, scale, self.input_size, self.score)

    def person_boxes(self, silhouettes: np.ndarray | None, volume: VoxelVolume | None,
                     rig: CameraRig) -> list[np.ndarray]:
        """Per view, the person boxes [n,4] of the frame (``boxes``)."""
        if self.boxes == "hull":
            return hull_boxes(volume, rig)
        if silhouettes is None:
            return [np.zeros((0, 4)) for _ in rig]
        return silhouette_boxes(np.asarray(silhouettes, dtype=bool))

    def __call__(self, frame: MultiViewFrame, silhouettes: np.ndarray | None,
                 volume: VoxelVolume | None, rig: CameraRig) -> Keypoints2D:
        """The frame's keypoints: every person box of every valid view through the model
        (a view whose image is missing has nobody)."""
        boxes = self.person_boxes(silhouettes, volume, rig)
        views = []
        for v, b in enumerate(boxes):
            if frame.valid_views is not None and not frame.valid_views[v]:
                b = b[:0]
            views.append(list(self.detect(frame.images[v], b)))
        return Keypoints2D(self.format, views)
