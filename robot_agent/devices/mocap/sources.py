"""Motion-capture pose sources behind one small interface, each reporting staleness.

A PoseSource has `start()`, `stop()`, `latest() -> PoseSample | None` and `age_s(now)`; `is_stale`
applies the robot's 0.2 s rule. Sources: OptiTrack NatNet over UDP (unicast to a server address, or
the lab's multicast group), Qualisys through `qtm-rt`, and PoseTelemetry messages that any bridge
publishes on a Zenoh key.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Protocol

from common import hardware as hw
from robot_agent.devices.mocap import natnet

STALE_AFTER_S = hw.MOCAP_STALE_S
log = logging.getLogger(__name__)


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

    def counters(self) -> dict[str, int]:
        """What health telemetry and the probe report about this source."""
        return {"frames": self.frames, "invalid_frames": self.invalid_frames, "decode_errors": self.decode_errors}


def bind_address(server_ip: str, local_address: str = "") -> str:
    """The local address a NatNet client binds to reach `server_ip`: `local_address` if given, else
    the wildcard of the server's family (the OS then sends from the interface that routes there).

    ValueError, naming mocap.local_address, for a local address that cannot reach the server: not an
    IP address, the other IP family, or loopback while the server is not (the kernel refuses such
    sends with EINVAL).
    """
    server = ipaddress.ip_address(server_ip)
    if not local_address:
        return "0.0.0.0" if server.version == 4 else "::"
    try:
        local = ipaddress.ip_address(local_address)
    except ValueError:
        raise ValueError(f"mocap.local_address {local_address!r} is not an IP address: give this machine's "
                         f"address on the network of the NatNet server {server_ip}, or remove it") from None
    if local.version != server.version:
        raise ValueError(f"mocap.local_address {local_address!r} is IPv{local.version} and the NatNet server "
                         f"{server_ip} is IPv{server.version}: give an address of the same family, or remove it")
    if local.is_loopback and not server.is_loopback:
        raise ValueError(f"mocap.local_address {local_address!r} is a loopback address and cannot reach the NatNet "
                         f"server {server_ip}: give this machine's address on that network, or remove it")
    return local_address


def parse_natnet_endpoint(endpoint: str) -> tuple[str, int]:
    """(host, port) from "udp/HOST:PORT" (as `dyret emulate` prints) or "HOST:PORT"."""
    scheme, sep, rest = endpoint.partition("/")
    hostport = rest if sep else endpoint
    host, _, port = hostport.rpartition(":")
    if (sep and scheme != "udp") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"NatNet endpoint {endpoint!r} is not udp/HOST:PORT")
    return host.strip("[]"), int(port)


class NatNetSource(_Latest):
    """OptiTrack NatNet rigid body `rigid_body_id`.

    Unicast (default): sends NAT_CONNECT to `server` (host, command port) and receives frames on the
    same socket, with a keep-alive every second. Multicast: joins `multicast_group` on `data_port`.
    The socket binds `bind_address(server, local_address)`, never loopback for a remote server.
    Only datagrams from the server's address are read (data and command replies alike); others are
    dropped and counted in `foreign_frames`. Failed sends are logged and counted in `send_errors`,
    with the last one's text in `last_error`.
    """

    def __init__(self, server: tuple[str, int], rigid_body_id: int = 1, multicast_group: str | None = None,
                 data_port: int = natnet.DATA_PORT, local_address: str = "") -> None:
        super().__init__()
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(server[0], server[1], type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as e:
            raise ValueError(f"NatNet server {server[0]!r} has no address ({e.strerror}): set mocap.server to "
                             "udp/ADDRESS:1510 of the Motive computer") from None
        self.server = sockaddr[:2]
        self.rigid_body_id = rigid_body_id
        self.multicast_group = multicast_group
        self.server_name: str | None = None
        self.natnet_version: tuple[int, ...] | None = None
        self.send_errors = self.foreign_frames = 0
        self.last_error: str | None = None
        self._server_ip = ipaddress.ip_address(self.server[0].split("%", 1)[0])  # without an IPv6 scope
        self._foreign_seen: set[str] = set()
        local = bind_address(self.server[0], local_address)
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            if multicast_group:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind(("", data_port))
                interface = local if family == socket.AF_INET else "0.0.0.0"
                mreq = struct.pack("4s4s", socket.inet_aton(multicast_group), socket.inet_aton(interface))
                self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            else:
                self._sock.bind((local, 0))
        except OSError:
            self._sock.close()
            raise
        self._sock.settimeout(0.05)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="natnet-source", daemon=True)

    @classmethod
    def from_endpoint(cls, endpoint: str, rigid_body_id: int = 1, local_address: str = "") -> "NatNetSource":
        """From "udp/HOST:PORT" (as `dyret emulate` prints) or "HOST:PORT"."""
        return cls(parse_natnet_endpoint(endpoint), rigid_body_id, local_address=local_address)

    @property
    def local_endpoint(self) -> tuple[str, int]:
        """(address, port) the source's socket is bound to."""
        return self._sock.getsockname()[:2]

    def counters(self) -> dict[str, int]:
        return {**super().counters(), "send_errors": self.send_errors, "foreign_frames": self.foreign_frames}

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:  # started
            self._thread.join(timeout=1)
        self._sock.close()

    def _run(self) -> None:
        last_hello = -math.inf
        while not self._stop.is_set():
            now = time.monotonic()
            if not self.multicast_group and now - last_hello > 1.0:
                kind = natnet.NAT_CONNECT if self.server_name is None else natnet.NAT_KEEPALIVE
                self._send(natnet.connect_request() if kind == natnet.NAT_CONNECT
                           else natnet.message(natnet.NAT_KEEPALIVE))
                last_hello = now
            try:
                data, addr = self._sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue  # e.g. ICMP port unreachable from the server, reported as ECONNREFUSED
            if self._from_server(addr[0]):
                self.handle_datagram(data, time.monotonic())

    def _send(self, datagram: bytes) -> None:
        try:
            self._sock.sendto(datagram, self.server)
        except OSError as e:
            self.send_errors += 1
            error = f"cannot send to the NatNet server {self.server[0]}:{self.server[1]}: {e.strerror or e}"
            if error != self.last_error:  # once per distinct error, not every second
                log.warning("natnet: %s (error %d so far)", error, self.send_errors)
            self.last_error = error

    def _from_server(self, host: str) -> bool:
        try:
            ok = ipaddress.ip_address(host.split("%", 1)[0]) == self._server_ip
        except ValueError:
            ok = False
        if not ok:
            self.foreign_frames += 1
            if host not in self._foreign_seen and len(self._foreign_seen) < 16:
                self._foreign_seen.add(host)
                log.warning("natnet: dropping datagrams from %s, which is not the NatNet server %s",
                            host, self.server[0])
        return ok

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


class QualisysError(RuntimeError):
    """A Qualisys configuration QTM cannot serve (e.g. no 6DOF body of that name); the text says what to do."""


def body_names_from_xml(xml: str | bytes) -> list[str]:
    """The 6DOF body names of a `GetParameters 6D` answer, in QTM's order (the data packets' order)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    return [(n.text or "").strip() for n in root.findall("./The_6D/Body/Name")]


QTM_RT_PORT = 22223  # QTM's little-endian RT protocol port


def parse_qtm_endpoint(endpoint: str) -> tuple[str, int]:
    """(host, port) from "tcp/HOST:PORT", "HOST:PORT" or "HOST" (QTM's RT port 22223)."""
    scheme, sep, rest = endpoint.partition("/")
    if sep and scheme != "tcp":
        raise ValueError(f"QTM endpoint {endpoint!r} is not tcp/HOST:PORT (QTM's RT protocol runs over TCP, port 22223)")
    hostport = rest if sep else endpoint
    host, colon, port = hostport.rpartition(":")
    if not colon:
        host, port = hostport, str(QTM_RT_PORT)
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"QTM endpoint {endpoint!r} is not tcp/HOST:PORT")
    return host, int(port)


class QualisysSource(_Latest):
    """A Qualisys QTM 6DOF body over the RT protocol, through the `qtm-rt` SDK on its own asyncio thread.

    The body is `body_name` (looked up in QTM's 6D parameters at every connection) or, with no name,
    the 0-based `body_index`. A body QTM does not see (NaN) is an invalid pose, so staleness grows.
    The connection is re-made after it drops, after an error, or after `silence_s` without data,
    waiting 0.1 s doubling to `max_backoff_s` between failed attempts. Counters: `connects`,
    `reconnects`, `connect_failures`, `silences`, plus `frames`/`invalid_frames`/`decode_errors`.
    """

    def __init__(self, host: str, port: int = QTM_RT_PORT, body_name: str = "", body_index: int = 0,
                 version: str = "1.25", timeout_s: float = 2.0, silence_s: float = 1.0,
                 max_backoff_s: float = 2.0) -> None:
        super().__init__()
        if body_index < 0:
            raise ValueError(f"body_index {body_index} must be >= 0")
        self.host, self.port, self.body_name, self.body_index = host, port, body_name, body_index
        self.version, self.timeout_s, self.silence_s, self.max_backoff_s = version, timeout_s, silence_s, max_backoff_s
        self.connects = self.connect_failures = self.silences = 0
        self.connected = False
        self.qtm_version: str | None = None
        self.body_names: list[str] = []
        self.last_error: str | None = None
        self.last_packet_t = -math.inf
        self._index: int | None = None
        self._loop = None
        self._task = None
        self._thread: threading.Thread | None = None
        self._first_attempt = threading.Event()
        self._fatal: QualisysError | None = None
        self._stopping = False

    @classmethod
    def from_endpoint(cls, endpoint: str, body_name: str = "", body_index: int = 0, **kw) -> "QualisysSource":
        """From "tcp/HOST:PORT" (as the QTM emulator prints), "HOST:PORT" or "HOST"."""
        host, port = parse_qtm_endpoint(endpoint)
        return cls(host, port, body_name, body_index, **kw)

    def start(self) -> None:
        """Start the source's thread and wait (up to `timeout_s` + 1 s) for the first connection.

        Raises QualisysError if that connection finds no such body; an unreachable QTM does not raise
        (the source keeps trying and the pose stays stale).
        """
        try:
            import qtm_rt  # noqa: F401
        except ImportError as e:
            raise RuntimeError("QualisysSource needs the qtm-rt package: pip install 'dyret[robot]'") from e
        import asyncio

        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._thread_main, name="qualisys-source", daemon=True)
        self._thread.start()
        self._first_attempt.wait(self.timeout_s + 1.0)
        if self._fatal is not None:
            self.stop()
            raise self._fatal

    def stop(self) -> None:
        """Stop streaming, close the connection and end the thread."""
        self._stopping = True
        if self._thread is None:
            return
        try:
            self._loop.call_soon_threadsafe(self._cancel)
        except RuntimeError:  # the loop has ended already
            pass
        self._thread.join(timeout=2)

    def _cancel(self) -> None:
        if self._task is not None:
            self._task.cancel()

    def _thread_main(self) -> None:
        import asyncio

        loop = self._loop
        asyncio.set_event_loop(loop)
        loop.set_exception_handler(self._on_loop_exception)
        self._task = loop.create_task(self._run())
        try:
            loop.run_until_complete(self._task)
        except asyncio.CancelledError:
            pass
        finally:
            loop.run_until_complete(asyncio.sleep(0))  # let closed transports call connection_lost
            loop.close()
            self._first_attempt.set()

    def _on_loop_exception(self, loop, context) -> None:
        # the SDK's decoder raising in data_received: asyncio closes the transport and calls
        # on_disconnect with the exception, where it is counted; keep it out of the log's error level
        if "data_received" in context.get("message", ""):
            log.debug("qualisys: %s: %r", context["message"], context.get("exception"))
        else:
            loop.default_exception_handler(context)

    async def _run(self) -> None:
        import asyncio

        delay, first = 0.1, True
        while not self._stopping:
            streamed = await self._session(first)
            first = False
            self._first_attempt.set()
            if self._fatal is not None:
                return  # a configuration error at start: start() raises it
            delay = 0.1 if streamed else min(delay * 2, self.max_backoff_s)
            await asyncio.sleep(delay)

    async def _session(self, first: bool) -> bool:
        """One connection: connect, find the body, stream until it ends; True if any pose arrived."""
        import asyncio

        from qtm_rt.protocol import QRTCommandException, QTMProtocol
        from qtm_rt.qrt import QRTConnection

        loop = asyncio.get_running_loop()
        lost = asyncio.Event()
        frames0 = self.frames

        def on_disconnect(exc) -> None:
            if exc is not None and not isinstance(exc, OSError):
                self.decode_errors += 1  # the SDK's decoder failed on what QTM sent
                self.last_error = f"undecodable data from QTM: {exc!r}"
            lost.set()

        transport = connection = None
        try:
            transport, protocol = await asyncio.wait_for(loop.create_connection(
                lambda: QTMProtocol(loop=loop, on_disconnect=on_disconnect), self.host, self.port), self.timeout_s)
            connection = QRTConnection(protocol, timeout=self.timeout_s)
            await self._answer(protocol.set_version(self.version), lost)
            self.qtm_version = (await self._answer(connection.qtm_version(), lost)).decode(errors="replace")
            self.body_names = body_names_from_xml(await self._answer(connection.get_parameters(["6d"]), lost))
            self._index = self._resolve(self.body_names)
            self.last_packet_t = time.monotonic()
            await self._answer(connection.stream_frames(components=["6d"], on_packet=self._on_packet), lost)
        except QualisysError as e:
            self.connect_failures += 1
            self.last_error = str(e)
            log.error("qualisys: %s", e)
            if first:
                self._fatal = e
            await self._close(transport, connection)
            return False
        except (OSError, ConnectionError, QRTCommandException, SyntaxError) as e:  # SyntaxError: bad XML
            self.connect_failures += 1
            if isinstance(e, SyntaxError):
                self.decode_errors += 1
            self.last_error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            log.info("qualisys: %s:%d: %s", self.host, self.port, self.last_error)
            await self._close(transport, connection)
            return False
        except BaseException:
            await self._close(transport, connection)
            raise
        self.connects += 1
        self.connected, self.last_error = True, None
        self._first_attempt.set()
        try:
            while not lost.is_set():
                try:
                    await asyncio.wait_for(lost.wait(), 0.05)
                except asyncio.TimeoutError:
                    pass
                if time.monotonic() - self.last_packet_t > self.silence_s:
                    self.silences += 1
                    self.last_error = f"no data from QTM for {self.silence_s:g} s"
                    log.info("qualisys: %s; reconnecting", self.last_error)
                    break
        finally:
            self.connected = False
            await self._close(transport, connection)
        return self.frames > frames0

    @property
    def reconnects(self) -> int:
        """Connections that streamed, after the first."""
        return max(0, self.connects - 1)

    @staticmethod
    async def _close(transport, connection) -> None:
        if transport is None or transport.is_closing():
            return
        if connection is not None:
            try:
                await connection.stream_frames_stop()  # sent, never answered
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        transport.close()

    async def _answer(self, awaitable, lost):
        """The answer to a command; ConnectionError if QTM closes first, TimeoutError after `timeout_s`."""
        import asyncio

        task = asyncio.ensure_future(awaitable)
        lost_wait = asyncio.ensure_future(lost.wait())
        try:
            done, _ = await asyncio.wait({task, lost_wait}, timeout=self.timeout_s,
                                         return_when=asyncio.FIRST_COMPLETED)
        finally:
            lost_wait.cancel()
        if task in done:
            return task.result()
        task.cancel()
        if lost.is_set():
            raise ConnectionError("QTM closed the connection")
        raise TimeoutError(f"no answer from QTM within {self.timeout_s:g} s")

    def _resolve(self, names: list[str]) -> int:
        if self.body_name:
            if self.body_name not in names:
                raise QualisysError(
                    f"QTM at {self.host}:{self.port} has no 6DOF body named {self.body_name!r} (it has: "
                    f"{', '.join(map(repr, names)) or 'none'}); set [mocap] body_name to one of them "
                    "or define the rigid body in QTM's project")
            return names.index(self.body_name)
        if self.body_index >= len(names):
            raise QualisysError(
                f"QTM at {self.host}:{self.port} has {len(names)} 6DOF bodies, no body index {self.body_index} "
                f"({', '.join(map(repr, names)) or 'none'}); set [mocap] body_name or a body_index below {len(names)}")
        return self.body_index

    def _on_packet(self, packet) -> None:
        """Called by the SDK for every data packet; never raises (that would drop the connection)."""
        now = time.monotonic()
        self.last_packet_t = now
        try:
            got = packet.get_6d()
            if got is None:
                raise ValueError("a data packet without the 6D component")
            _, bodies = got
            if self._index is None or self._index >= len(bodies):
                sample = PoseSample(now, (math.nan,) * 3, (1.0, 0.0, 0.0, 0.0), False, packet.framenumber)
            else:
                position, rotation = bodies[self._index]
                sample = pose_from_6d(now, tuple(position), rotation.matrix, packet.framenumber)
        except Exception as e:  # noqa: BLE001 - struct.error, ValueError, ... from a malformed packet
            self.decode_errors += 1
            self.last_error = f"undecodable 6D data: {e!r}"
            return
        self.put(sample)


def pose_from_6d(t: float, position_mm, matrix, frame: int = 0) -> PoseSample:
    """A PoseSample from a QTM 6D body: position in mm, 3x3 rotation column-major (NaN = not seen).

    The quaternion (w, x, y, z) is normalized with w >= 0 (Shepperd's method: stable near 180 degrees).
    """
    values = tuple(position_mm) + tuple(matrix)
    if len(values) != 12 or not all(math.isfinite(v) for v in values):
        return PoseSample(t, (math.nan,) * 3, (1.0, 0.0, 0.0, 0.0), False, frame)
    m = [[matrix[c * 3 + r] for c in range(3)] for r in range(3)]  # m[row][col]
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0:
        s = 2 * math.sqrt(1 + trace)
        w, x, y, z = s / 4, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif m[0][0] >= m[1][1] and m[0][0] >= m[2][2]:
        s = 2 * math.sqrt(max(1e-300, 1 + m[0][0] - m[1][1] - m[2][2]))
        w, x, y, z = (m[2][1] - m[1][2]) / s, s / 4, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s
    elif m[1][1] >= m[2][2]:
        s = 2 * math.sqrt(max(1e-300, 1 - m[0][0] + m[1][1] - m[2][2]))
        w, x, y, z = (m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, s / 4, (m[1][2] + m[2][1]) / s
    else:
        s = 2 * math.sqrt(max(1e-300, 1 - m[0][0] - m[1][1] + m[2][2]))
        w, x, y, z = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, s / 4
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return PoseSample(t, tuple(v / 1000 for v in position_mm), (w / n, x / n, y / n, z / n), True, frame)
