"""The live mode (``framework.live``): two tiny video files replayed in real time give
poses for every frame set; a slow stage makes sets drop and the drops are counted; the
messages parse against their schema; OSC decodes; the assembler on a simulated clock."""

from __future__ import annotations

import json
import math
import socket
import struct
import time

import cv2
import numpy as np
import pytest

from framework.cli import compose
from framework.live import FrameAssembler, LiveCounters, LiveRunner, TimedFrame, main
from framework.live_publish import (
    Publisher,
    encode_osc_message,
    message_schema,
    osc_packet,
)
from framework.registry import Registry, default_registry
from plugins.silhouette.background import BackgroundSubtraction

FRAMES, FPS = 6, 10.0
FAST = ["reconstruction.resolution=32", "pose.calibrate=false", "pose.particles=50",
        "pose.init_rounds=1", "smoothing=one_euro", "silhouette=background",
        "silhouette.method=plate", "output.progress=false"]


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """Two 96x72 MJPG videos of the studio, their rig, plates and bounds."""
    folder = tmp_path_factory.mktemp("live_take")
    ds = default_registry().build("dataset", {
        "name": "synthetic_handshake", "num_frames": FRAMES, "num_cameras": 2,
        "width": 96, "height": 72, "focal": 98.0, "fps": FPS}, seed=0)
    files = [folder / f"{n}.avi" for n in ds.rig.names]
    writers = [cv2.VideoWriter(str(f), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (96, 72))
               for f in files]
    for i in range(len(ds)):
        for w, img in zip(writers, ds[i].images, strict=True):
            w.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    for w in writers:
        w.release()
    return {"rig": ds.rig, "files": [str(f) for f in files], "plates": ds.background(),
            "bounds": ds.bounds()}


def _cfg(extra=()):
    from omegaconf import OmegaConf

    return OmegaConf.to_container(compose([*FAST, *extra]), resolve=True)


def _udp_listener():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def _receive(sock):
    out = []
    while True:
        try:
            out.append(sock.recv(65536))
        except TimeoutError:
            return out


def _validate(msg, schema):
    import jsonschema

    jsonschema.Draft202012Validator(schema).validate(msg)


def _decode_osc(data):
    """A small independent OSC 1.0 reader: bundle -> [(address, args)]."""
    def string(pos):
        end = data.index(b"\0", pos)
        return data[pos:end].decode(), (end // 4 + 1) * 4

    assert data[:8] == b"#bundle\0"
    pos, out = 16, []
    while pos < len(data):
        size = struct.unpack(">i", data[pos:pos + 4])[0]
        body, pos = data[pos + 4:pos + 4 + size], pos + 4 + size
        sub, p = body, 0
        end = sub.index(b"\0")
        address, p = sub[:end].decode(), (end // 4 + 1) * 4
        end = sub.index(b"\0", p)
        tags, p = sub[p:end].decode(), (end // 4 + 1) * 4
        args = []
        for t in tags[1:]:
            args.append(struct.unpack(">i" if t == "i" else ">f", sub[p:p + 4])[0])
            p += 4
        out.append((address, args))
    return out


def test_replay_gives_poses_for_every_frame_set_and_publishes_them(take):
    """Every frame of the two files makes a set; with on_busy=queue every set is
    processed; UDP, TCP and OSC carry one message each, valid against the schema."""
    udp, osc = _udp_listener(), _udp_listener()
    pub = Publisher(udp=f"127.0.0.1:{udp.getsockname()[1]}", tcp="127.0.0.1:0",
                    osc=f"127.0.0.1:{osc.getsockname()[1]}")
    client = socket.create_connection(pub.tcp_address, timeout=5.0)
    deadline = time.monotonic() + 5.0
    while not pub.tcp.clients and time.monotonic() < deadline:
        time.sleep(0.01)
    try:
        stats = LiveRunner(_cfg(), take["rig"], take["files"], take["bounds"],
                           plates=take["plates"], on_busy="queue", publisher=pub,
                           keep_messages=True, silence=5.0).run()
    finally:
        pub.close()
    c = stats.counts
    assert c["frames_captured"] == 2 * FRAMES
    assert c["sets_assembled"] == FRAMES and c["sets_incomplete"] == 0
    assert c["sets_processed"] == FRAMES and c["sets_dropped_busy"] == 0
    schema = message_schema()
    assert [m["frame_set"] for m in stats.messages] == list(range(FRAMES))
    for m in stats.messages:
        _validate(m, schema)
        assert [p["id"] for p in m["persons"]] == [1, 2]
        assert m["smoothed"] and m["latency_ms"] >= 0 and m["spread_ms"] == 0
        assert any(p["present"] and p["joints"][0][0] is not None for p in m["persons"])
    datagrams = [json.loads(d) for d in _receive(udp)]
    assert [d["frame_set"] for d in datagrams] == list(range(FRAMES))
    for d in datagrams:
        _validate(d, schema)
    client.settimeout(1.0)
    lines = b""
    try:
        while True:
            chunk = client.recv(1 << 20)
            if not chunk:
                break
            lines += chunk
    except TimeoutError:
        pass
    client.close()
    tcp = [json.loads(x) for x in lines.decode().splitlines()]
    assert tcp == datagrams
    packets = [_decode_osc(p) for p in _receive(osc)]
    assert len(packets) == FRAMES
    address, args = packets[0][0]
    assert address == "/mvmocap/frame" and args[0] == 0 and args[3] == 2
    person = dict(packets[-1])["/mvmocap/person/1"]
    assert len(person) == 46
    joints = stats.messages[-1]["persons"][0]["joints"]
    assert np.allclose(person[1:4], joints[0], atol=1e-5)
    summary = stats.summary()
    assert summary["dropped_share"] == 0 and summary["latency_ms"]["median"] > 0


class SlowPlate(BackgroundSubtraction):
    """Test-only silhouette plugin: the plate test, then a pause of ``delay_s``."""

    def __init__(self, delay_s: float = 0.4, **kwargs) -> None:
        super().__init__(**kwargs)
        self.delay_s = float(delay_s)

    def __call__(self, result):
        time.sleep(self.delay_s)
        return super().__call__(result)


def test_a_slow_pipeline_drops_frame_sets_and_counts_them(take):
    """A stage 4 frame periods slow (registered through the registry): sets completed
    while the pipeline is busy are replaced by newer ones and counted."""
    registry = Registry()
    registry.add("silhouette", "slow_plate", SlowPlate, "test: slow plate subtraction")
    cfg = _cfg()
    cfg["silhouette"] = {"name": "slow_plate", "method": "plate", "delay_s": 0.4}
    stats = LiveRunner(cfg, take["rig"], take["files"], take["bounds"],
                       plates=take["plates"], registry=registry, keep_messages=True,
                       silence=5.0).run()
    c = stats.counts
    assert c["sets_assembled"] == FRAMES
    assert c["sets_dropped_busy"] >= 2  # 6 sets in 0.5 s, one set per >= 0.4 s
    assert c["sets_processed"] + c["sets_dropped_busy"] == c["sets_assembled"]
    assert len(stats.messages) == c["sets_processed"] >= 1
    numbers = [m["frame_set"] for m in stats.messages]
    assert numbers[0] == 0 and numbers == sorted(numbers)
    assert stats.summary()["busy_share"] == pytest.approx(c["sets_dropped_busy"] / FRAMES,
                                                     abs=1e-4)


def test_assembler_on_a_simulated_clock():
    """Nearest timestamps within the tolerance; late, passed-over and missing frames."""
    now = [0.0]
    sets, counters = [], LiveCounters()
    asm = FrameAssembler(3, tolerance=0.01, emit=sets.append, counters=counters,
                         silence=0.1, now=lambda: now[0])
    img = np.zeros((2, 2, 3), np.uint8)

    def push(cam, seq, t):
        asm.push(TimedFrame(cam, seq, t, img))

    push(0, 0, 0.000)
    push(1, 0, 0.004)
    assert not sets  # camera 2 has nothing yet, and the clock has not run out
    push(2, 0, 0.030)  # too far from 0.000 -> set 0 is incomplete
    assert counters.sets_incomplete == 1 and not sets
    push(0, 1, 0.033)
    push(1, 1, 0.031)
    assert not sets  # camera 1 may still deliver a nearer frame after 0.033
    push(1, 2, 0.040)  # it did not: 0.031 is the nearest; 0.004 can match nothing
    assert not sets  # ... and camera 2 may still deliver one nearer than 0.030
    push(2, 1, 0.045)
    assert len(sets) == 1 and [f.t for f in sets[0]] == [0.033, 0.031, 0.030]
    assert counters.frames_late == 1
    push(1, 3, 0.020)  # older than the set just emitted: late
    assert counters.frames_late == 2
    push(0, 2, 0.066)
    push(1, 4, 0.067)  # 0.040 is passed over for it
    assert len(sets) == 1 and counters.frames_late == 3  # camera 2: nothing after 0.066
    now[0] = 0.2  # ... past the silence: the set goes without it
    asm.poll()
    assert counters.sets_incomplete == 2 and len(sets) == 1
    assert counters.sets_assembled == 1 and counters.frames_captured == 10


def test_osc_encoding_follows_the_specification():
    """The OSC 1.0 specification's example message, and a bundle of a pose message."""
    expected = (b"/oscillator/4/frequency\0" b",f\0\0" + struct.pack(">f", 440.0))
    assert encode_osc_message("/oscillator/4/frequency", [440.0]) == expected
    msg = {"frame_set": 3, "capture_time": 1.5, "latency_ms": 20.0,
           "persons": [{"id": 2, "present": False,
                        "joints": [[None, None, None]] + [[0.0, 1.0, 2.0]] * 14}]}
    (frame, person) = _decode_osc(osc_packet(msg))
    assert frame == ("/mvmocap/frame", [3, 1.5, 20.0, 1])
    assert person[0] == "/mvmocap/person/2" and person[1][0] == 0
    assert all(math.isnan(v) for v in person[1][1:4]) and person[1][4:7] == [0.0, 1.0, 2.0]


def test_the_schema_rejects_a_wrong_message():
    import jsonschema

    schema = message_schema()
    with pytest.raises(jsonschema.ValidationError):
        _validate({"type": "mvmocap.live.poses", "version": 1}, schema)


def test_cli_help_lists_the_options(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--source" in out and "--on-busy" in out and "--workers" in out


def test_silhouettes_in_a_worker_process_equal_the_in_process_ones(take):
    """``workers=1``: the masks computed in a worker process (shared-memory ring) are the
    ones the silhouette stage computes in this process on the same frames."""
    got = {}
    cfg = _cfg()
    stats = LiveRunner(cfg, take["rig"], take["files"], take["bounds"],
                       plates=take["plates"], on_busy="queue", silence=5.0, workers=1,
                       on_message=lambda m, r: got.__setitem__(m["frame_set"],
                                                               r.silhouettes.copy())).run()
    assert stats.counts["sets_processed"] == FRAMES and sorted(got) == list(range(FRAMES))
    stage = default_registry().build("silhouette", cfg["silhouette"])
    from framework.data import MultiViewFrame
    from framework.stages import FrameResult, SequenceInfo

    stage.prepare(take["rig"], SequenceInfo("t", 2, FPS, np.asarray(take["bounds"]),
                                            background=take["plates"]))
    caps = [cv2.VideoCapture(f) for f in take["files"]]
    for k in range(FRAMES):
        images = np.stack([cv2.cvtColor(c.read()[1], cv2.COLOR_BGR2RGB) for c in caps])
        expected = stage(FrameResult(frame=MultiViewFrame(k, 0.0, images)))
        assert np.array_equal(got[k], expected)
        assert expected.any()
    assert all("silhouette.worker" in row for row in stats.stage_ms)


def test_online_background_needs_no_future_frames(take):
    """``method=online``: plates from the frames seen so far (the take's frame accessor
    is never called), MOG2 before the first estimate; live (no accessor) the estimate
    runs in a thread and its plates are used once it is done."""
    from framework.data import MultiViewFrame
    from framework.stages import FrameResult, SequenceInfo

    caps = [cv2.VideoCapture(f) for f in take["files"]]
    frames = [np.stack([cv2.cvtColor(c.read()[1], cv2.COLOR_BGR2RGB) for c in caps])
              for _ in range(FRAMES)]

    def no_look_ahead(i):
        raise AssertionError(f"the online model read frame {i} of the take")

    for accessor in (no_look_ahead, None):
        stage = BackgroundSubtraction(method="online", online_every=1,
                                      online_min_samples=3, plate_samples=4)
        info = SequenceInfo("t", 2, FPS, np.asarray(take["bounds"]), num_frames=FRAMES,
                            frame=accessor)
        stage.prepare(take["rig"], info)
        for k, images in enumerate(frames):
            if k == 3 and stage._job is not None:
                stage._job.join()  # live: let the thread finish before the next frame
            masks = stage(FrameResult(frame=MultiViewFrame(k, k / FPS, images)))
            assert masks.shape == (2, 72, 96)
            assert (stage.plate is None) == (k < 2 if accessor else k < 3)
        assert stage.estimates is not None and masks.any()
        assert stage._spacing == 2 and len(stage._samples) <= 4


def test_online_smoothing_equals_the_offline_one_euro():
    """Per frame, at the frames' times, ``OnlineSmoother`` gives what the offline
    post-processing (``framework.trajectory.smooth_runs`` with ``OneEuro``) gives on the
    whole run, a root yaw wrapping at +-pi included."""
    from framework.data import PersonPose
    from framework.live import OnlineSmoother
    from framework.trajectory import UNWRAP_DOFS, smooth_runs
    from plugins.pose.kinematics import Skeleton
    from plugins.smoothing.one_euro import OneEuro

    sk = Skeleton(height=1.7)
    rng = np.random.default_rng(0)
    n = 40
    x = np.tile(sk.rest_params((0.0, 0.0), 0.0), (n, 1))
    x += rng.normal(0.0, 0.02, x.shape)
    x[:, UNWRAP_DOFS[0]] = np.angle(np.exp(1j * np.linspace(2.8, 3.6, n)))  # wraps
    offline = smooth_runs(x, np.ones(n, bool), _prepared(OneEuro(), 30.0), UNWRAP_DOFS,
                          np.asarray(sk.lower), np.asarray(sk.upper))
    online = OnlineSmoother(OneEuro(), 30.0)
    got = np.stack([online([PersonPose(1, row, np.zeros((15, 3)))], k / 30.0, {1: sk})[0]
                    .params for k, row in enumerate(x)])
    assert np.isinf(np.asarray(sk.lower)[UNWRAP_DOFS]).all()  # the yaw has no limits
    assert np.allclose(got, offline, atol=1e-9)


def _prepared(plugin, fps):
    plugin.prepare(fps)
    return plugin


def test_cli_runs_a_replay_and_writes_its_statistics(take, tmp_path, capsys):
    """``mvmocap live`` end to end: calibration file, plates folder, replayed files,
    UDP output, ``--stats`` JSON."""
    from framework.calibration import write_calibration_toml
    from framework.dataset_io import write_png

    write_calibration_toml(take["rig"], tmp_path / "calibration.toml")
    (tmp_path / "plates").mkdir()
    for name, plate in zip(take["rig"].names, take["plates"], strict=True):
        write_png(tmp_path / "plates" / f"{name}.png", plate)
    udp = _udp_listener()
    b = np.asarray(take["bounds"]).ravel()
    argv = [*sum((["--source", f] for f in take["files"]), []),
            "--calibration", str(tmp_path / "calibration.toml"),
            "--plates", str(tmp_path / "plates"), "--bounds", *map(str, b),
            "--on-busy", "queue", "--udp", f"127.0.0.1:{udp.getsockname()[1]}",
            "--stats", str(tmp_path / "stats.json"), *FAST]
    assert main(argv) == 0
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["counts"]["sets_processed"] == FRAMES and stats["dropped_share"] == 0
    assert len(_receive(udp)) == FRAMES
    assert "frame sets processed" in capsys.readouterr().out
