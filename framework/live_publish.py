"""Where the live mode's poses go: the JSON message, UDP / TCP / OSC senders.

One message per processed frame set (``pose_message``), documented by the JSON Schema
``framework/live_message.schema.json`` (``message_schema``):

- **UDP**: one JSON object per datagram (UTF-8, no newline), sent to ``host:port``.
- **TCP**: a server on ``host:port``; every connected client receives the same JSON
  objects, one per line (``\\n``-terminated). A client that cannot keep up (its send
  buffer is full for ``timeout`` s) is disconnected rather than slowing the pipeline.
- **OSC** (UDP, OSC 1.0, encoded here with ``struct``): one bundle per frame set holding
  ``/mvmocap/frame ,iffi`` (frame set number, capture time s, latency ms, persons) and per
  person ``/mvmocap/person/<id> ,i`` + 45 ``f`` (present 1/0, then the 15 joints' x y z in
  metres, world frame Z up, in ``joint_names`` order; NaN where unknown).

Plain plumbing: no algorithm lives here.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
from collections.abc import Mapping, Sequence
from importlib import resources
from typing import Any

import numpy as np

from framework.errors import ConfigError

__all__ = ["MESSAGE_TYPE", "Publisher", "decode_osc", "encode_osc_bundle",
           "encode_osc_message", "message_schema", "osc_packet", "parse_address",
           "pose_message"]

MESSAGE_TYPE = "mvmocap.live.poses"
MESSAGE_VERSION = 1


def message_schema() -> dict[str, Any]:
    """The JSON Schema of ``pose_message`` (``framework/live_message.schema.json``)."""
    text = (resources.files("framework") / "live_message.schema.json").read_text()
    return json.loads(text)


def _num(x: float) -> float | None:
    """A finite float, else None (JSON has no NaN)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _rows(a: np.ndarray, digits: int = 5) -> list:
    return [[None if not math.isfinite(v) else round(float(v), digits) for v in row]
            for row in np.asarray(a, dtype=float).reshape(len(a), -1)]


def pose_message(frame_set: int, capture_time: float, publish_time: float,
                 cameras: Sequence[str], poses: Sequence[Any], joint_names: Sequence[str],
                 counts: Mapping[str, int], stage_ms: Mapping[str, float],
                 spread_ms: float = 0.0, raw: bool = False) -> dict[str, Any]:
    """The JSON message of one processed frame set (schema: ``message_schema``).

    Args:
        frame_set: number of the frame set (0, 1, ... in assembly order; dropped sets
            leave gaps).
        capture_time: the set's capture time, seconds on the live clock (the oldest of
            its frames' timestamps).
        publish_time: when the poses were ready, seconds on the same clock.
        cameras: camera names in view order.
        poses: ``PersonPose`` per person after smoothing (params [33], joints [15,3]).
        joint_names: names of the 15 joints.
        counts: running totals (``LiveCounters.as_dict``).
        stage_ms: this set's per-stage wall times, milliseconds.
        spread_ms: largest minus smallest timestamp of the set's frames, milliseconds.
        raw: True when the poses are not smoothed.
    """
    return {
        "type": MESSAGE_TYPE,
        "version": MESSAGE_VERSION,
        "frame_set": int(frame_set),
        "capture_time": float(capture_time),
        "publish_time": float(publish_time),
        "latency_ms": round(1e3 * (publish_time - capture_time), 3),
        "spread_ms": round(float(spread_ms), 3),
        "cameras": list(cameras),
        "units": "m",
        "up": "z",
        "smoothed": not raw,
        "joint_names": list(joint_names),
        "persons": [{"id": int(p.person), "present": bool(p.present),
                     "score": _num(p.score),
                     "joints": _rows(p.joints),
                     "params": _rows(np.asarray(p.params).reshape(1, -1))[0]}
                    for p in poses],
        "counts": {k: int(v) for k, v in counts.items()},
        "stage_ms": {k: round(float(v), 3) for k, v in stage_ms.items()},
    }


# --------------------------------------------------------------------------- OSC 1.0


def _osc_string(s: str | bytes) -> bytes:
    b = s.encode() if isinstance(s, str) else s
    return b + b"\0" * (4 - len(b) % 4)  # null-terminated, padded to 4 bytes


def encode_osc_message(address: str, args: Sequence[Any]) -> bytes:
    """One OSC message: ``address`` and int (``i``), float (``f``, float32) or string
    (``s``) arguments, big-endian as OSC 1.0 says."""
    tags, data = ",", b""
    for a in args:
        if isinstance(a, bool | int | np.integer):
            tags += "i"
            data += struct.pack(">i", int(a))
        elif isinstance(a, float | np.floating):
            tags += "f"
            data += struct.pack(">f", float(a))
        elif isinstance(a, str):
            tags += "s"
            data += _osc_string(a)
        else:
            raise TypeError(f"OSC argument {a!r}: only int, float and str are encoded")
    return _osc_string(address) + _osc_string(tags) + data


def encode_osc_bundle(messages: Sequence[bytes], timetag: int = 1) -> bytes:
    """An OSC bundle of encoded messages (timetag 1 = immediately)."""
    out = _osc_string("#bundle") + struct.pack(">Q", timetag)
    for m in messages:
        out += struct.pack(">i", len(m)) + m
    return out


def osc_packet(message: Mapping[str, Any]) -> bytes:
    """The OSC bundle of one ``pose_message`` (module docstring)."""
    persons = message["persons"]
    msgs = [encode_osc_message("/mvmocap/frame", [
        int(message["frame_set"]), float(message["capture_time"]),
        float(message["latency_ms"]), len(persons)])]
    for p in persons:
        xyz = [math.nan if v is None else float(v) for j in p["joints"] for v in j]
        msgs.append(encode_osc_message(f"/mvmocap/person/{p['id']}",
                                       [int(p["present"]), *xyz]))
    return encode_osc_bundle(msgs)


def _read_string(data: bytes, pos: int) -> tuple[str, int]:
    end = data.index(b"\0", pos)
    return data[pos:end].decode(), (end // 4 + 1) * 4


def decode_osc(data: bytes) -> list[tuple[str, list[Any]]]:
    """[(address, args)] of an OSC message or bundle (nested bundles flattened)."""
    if data.startswith(b"#bundle\0"):
        out, pos = [], 16
        while pos < len(data):
            (size,) = struct.unpack_from(">i", data, pos)
            out += decode_osc(data[pos + 4:pos + 4 + size])
            pos += 4 + size
        return out
    address, pos = _read_string(data, 0)
    tags, pos = _read_string(data, pos)
    args: list[Any] = []
    for t in tags[1:]:
        if t == "i":
            args.append(struct.unpack_from(">i", data, pos)[0])
            pos += 4
        elif t == "f":
            args.append(struct.unpack_from(">f", data, pos)[0])
            pos += 4
        elif t == "s":
            s, pos = _read_string(data, pos)
            args.append(s)
        else:
            raise ValueError(f"OSC type tag {t!r} is not decoded")
    return [(address, args)]


# --------------------------------------------------------------------------- senders


def parse_address(text: str, what: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` -> (host, port); ConfigError naming ``what`` otherwise."""
    host, _, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number < 65536:
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT or PORT, e.g. 127.0.0.1:9870")
    return host or default_host, number


class _TcpServer:
    """Line-delimited JSON to every connected client (accepted on a daemon thread)."""

    def __init__(self, host: str, port: int, timeout: float = 0.05) -> None:
        self.sock = socket.create_server((host, port), reuse_port=False)
        self.sock.settimeout(0.2)
        self.address = self.sock.getsockname()[:2]
        self.timeout = float(timeout)
        self.clients: list[socket.socket] = []
        self.lock = threading.Lock()
        self.closed = False
        self.dropped_clients = 0
        self.thread = threading.Thread(target=self._accept, name="live-tcp", daemon=True)
        self.thread.start()

    def _accept(self) -> None:
        while not self.closed:
            try:
                conn, _ = self.sock.accept()
            except (TimeoutError, OSError):
                continue
            conn.settimeout(self.timeout)
            with self.lock:
                self.clients.append(conn)

    def send(self, line: bytes) -> None:
        with self.lock:
            keep = []
            for c in self.clients:
                try:
                    c.sendall(line)
                    keep.append(c)
                except OSError:  # gone, or too slow: drop it, never stall the pipeline
                    self.dropped_clients += 1
                    c.close()
            self.clients = keep

    def close(self) -> None:
        self.closed = True
        self.thread.join(timeout=1.0)
        with self.lock:
            for c in self.clients:
                c.close()
            self.clients = []
        self.sock.close()


class Publisher:
    """Sends each message to the configured outputs (any of UDP, TCP, OSC; none = only
    the caller's callback)."""

    def __init__(self, udp: str | None = None, tcp: str | None = None,
                 osc: str | None = None) -> None:
        self.udp = parse_address(udp, "--udp") if udp else None
        self.osc = parse_address(osc, "--osc") if osc else None
        self.tcp = _TcpServer(*parse_address(tcp, "--tcp")) if tcp else None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) \
            if (self.udp or self.osc) else None
        self.sent = 0
        self.errors = 0

    @property
    def tcp_address(self) -> tuple[str, int] | None:
        """(host, port) the TCP server listens on (port 0 asks the system for one)."""
        return None if self.tcp is None else tuple(self.tcp.address)  # type: ignore[return-value]

    def send(self, message: Mapping[str, Any]) -> None:
        text = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        try:
            if self.udp is not None and self.sock is not None:
                self.sock.sendto(text, self.udp)
            if self.osc is not None and self.sock is not None:
                self.sock.sendto(osc_packet(message), self.osc)
        except OSError:  # nobody listening (ICMP refused) must not stop the capture
            self.errors += 1
        if self.tcp is not None:
            self.tcp.send(text + b"\n")
        self.sent += 1

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        if self.tcp is not None:
            self.tcp.close()
