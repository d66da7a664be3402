"""Motion-capture pose sources behind one small interface, each reporting staleness.

A PoseSource has `start()`, `stop()`, `latest() -> PoseSample | None` and `age_s(now)`; `is_stale`
applies the robot's 0.2 s rule. Sources: OptiTrack NatNet over UDP (unicast to a server address, or
the lab's multicast group), Qualisys through `qtm-rt`, and PoseTelemetry messages that any bridge
publishes on a Zenoh key.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Protocol

from robot_agent.protocols import natnet

STALE_AFTER_S = 0.2


@dataclass(frozen=True)
class PoseSample:
    """The robot body's pose: position in m, orientation (w, x, y, z), at monotonic time `t`."""

    t: float
    position_m: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    valid: bool = True
    frame: int = 0


class PoseSource(Protocol):
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def latest(self) -> PoseSample | None: ...
    def age_s(self, now: float | None = None) -> float: ...


class _Latest:
    """Thread-safe holder of the newest valid pose, with counters shared by every source."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sample: PoseSample | None = None
        self.frames = 0
        self.invalid_frames = 0
        self.decode_errors = 0

    def put(self, sample: PoseSample) -> None:
        with self._lock:
            self.frames += 1
            if not sample.valid:
                self.invalid_frames += 1
                return  # an occluded body is no pose: staleness grows
            self._sample = sample

    def latest(self) -> PoseSample | None:
        with self._lock:
            return self._sample

    def age_s(self, now: float | None = None) -> float:
        s = self.latest()
        now = time.monotonic() if now is None else now
        return math.inf if s is None else now - s.t

    def is_stale(self, now: float | None = None, max_age_s: float = STALE_AFTER_S) -> bool:
        return self.age_s(now) > max_age_s


class NatNetSource(_Latest):
    """OptiTrack NatNet rigid body `rigid_body_id`.

    Unicast (default): sends NAT_CONNECT to `server` (host, command port) and receives frames on the
    same socket, with a keep-alive every second. Multicast: joins `multicast_group` on `data_port`.
    """

    def __init__(self, server: tuple[str, int], rigid_body_id: int = 1, multicast_group: str | None = None,
                 data_port: int = natnet.DATA_PORT, local_ip: str = "127.0.0.1") -> None:
        super().__init__()
        self.server = server
        self.rigid_body_id = rigid_body_id
        self.multicast_group = multicast_group
        self.server_name: str | None = None
        self.natnet_version: tuple[int, ...] | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if multicast_group:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind(("", data_port))
            mreq = struct.pack("4s4s", socket.inet_aton(multicast_group), socket.inet_aton(local_ip))
            self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        else:
            self._sock.bind((local_ip, 0))
        self._sock.settimeout(0.05)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="natnet-source", daemon=True)

    @classmethod
    def from_endpoint(cls, endpoint: str, rigid_body_id: int = 1) -> "NatNetSource":
        """From "udp/HOST:PORT" (as `dyret emulate` prints) or "HOST:PORT"."""
        hostport = endpoint.split("/", 1)[-1]
        host, _, port = hostport.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"NatNet endpoint {endpoint!r} is not udp/HOST:PORT")
        return cls((host, int(port)), rigid_body_id)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1)
        self._sock.close()

    def _run(self) -> None:
        last_hello = -math.inf
        while not self._stop.is_set():
            now = time.monotonic()
            if not self.multicast_group and now - last_hello > 1.0:
                kind = natnet.NAT_CONNECT if self.server_name is None else natnet.NAT_KEEPALIVE
                try:
                    self._sock.sendto(natnet.connect_request() if kind == natnet.NAT_CONNECT
                                      else natnet.message(natnet.NAT_KEEPALIVE), self.server)
                except OSError:
                    pass
                last_hello = now
            try:
                data, _ = self._sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            self.handle_datagram(data, time.monotonic())

    def handle_datagram(self, data: bytes, now: float) -> None:
        try:
            message_id, payload = natnet.split_message(data)
            if message_id == natnet.NAT_SERVERINFO:
                self.server_name, self.natnet_version = natnet.decode_server_info(payload)
            elif message_id == natnet.NAT_FRAMEOFDATA:
                frame = natnet.decode_frame(payload)
                for rb in frame.rigid_bodies:
                    if rb.body_id == self.rigid_body_id:
                        x, y, z, w = rb.quaternion_xyzw
                        self.put(PoseSample(now, rb.position_m, (w, x, y, z), rb.tracking_valid, frame.frame_number))
        except natnet.NatNetError:
            self.decode_errors += 1


class ZenohPoseSource(_Latest):
    """PoseTelemetry messages published on `key` by any external bridge (VRPN, ROS, a GPS, ...)."""

    def __init__(self, session, key: str) -> None:
        super().__init__()
        self.session = session
        self.key = key
        self._sub = None

    def start(self) -> None:
        self._sub = self.session.declare_subscriber(self.key, self._on_sample)

    def stop(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None

    def _on_sample(self, sample) -> None:
        from common import messages

        try:
            encoding = str(sample.encoding) if sample.encoding is not None else None
            msg = messages.decode(messages.PoseTelemetry, sample.payload.to_bytes(), encoding)
        except messages.MessageError:
            self.decode_errors += 1
            return
        self.put(PoseSample(time.monotonic(), tuple(msg.position), tuple(msg.quaternion), msg.valid))


class QualisysSource(_Latest):
    """A Qualisys 6DOF body through the `qtm-rt` SDK (asyncio, run on its own thread).

    Not exercised against an emulator here (no QTM RT-protocol server in the project); the packet
    conversion is `pose_from_6d`.
    """

    def __init__(self, host: str, body_index: int = 0, port: int = 22223) -> None:
        super().__init__()
        self.host, self.port, self.body_index = host, port, body_index
        self._loop = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        try:
            import qtm_rt  # noqa: F401
        except ImportError as e:
            raise RuntimeError("QualisysSource needs the qtm-rt package: pip install 'dyret[robot]'") from e
        import asyncio

        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="qualisys-source", daemon=True)
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._stream(), self._loop)

    async def _stream(self) -> None:
        import qtm_rt

        connection = await qtm_rt.connect(self.host, port=self.port)
        if connection is None:
            self.decode_errors += 1
            return
        await connection.stream_frames(components=["6d"], on_packet=self._on_packet)

    def _on_packet(self, packet) -> None:
        _, bodies = packet.get_6d()
        if self.body_index < len(bodies):
            position, rotation = bodies[self.body_index]
            self.put(pose_from_6d(time.monotonic(), position, rotation.matrix, packet.framenumber))

    def stop(self) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=1)


def pose_from_6d(t: float, position_mm, matrix, frame: int = 0) -> PoseSample:
    """A PoseSample from a QTM 6D body: position in mm, 3x3 rotation column-major (NaN = not seen)."""
    if any(math.isnan(v) for v in position_mm):
        return PoseSample(t, (math.nan,) * 3, (1.0, 0.0, 0.0, 0.0), False, frame)
    m = [[matrix[c * 3 + r] for c in range(3)] for r in range(3)]
    w = math.sqrt(max(0.0, 1 + m[0][0] + m[1][1] + m[2][2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + m[0][0] - m[1][1] - m[2][2])) / 2, m[2][1] - m[1][2])
    y = math.copysign(math.sqrt(max(0.0, 1 - m[0][0] + m[1][1] - m[2][2])) / 2, m[0][2] - m[2][0])
    z = math.copysign(math.sqrt(max(0.0, 1 - m[0][0] - m[1][1] + m[2][2])) / 2, m[1][0] - m[0][1])
    return PoseSample(t, tuple(v / 1000 for v in position_mm), (w, x, y, z), True, frame)
