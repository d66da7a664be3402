"""A Qualisys QTM real-time (RT protocol 1.x, little endian) server on loopback, streaming 6DOF bodies.

Speaks the TCP protocol as `qtm-rt` and QTM expect it, with the codec of
robot_agent.devices.mocap.qualisys.protocol (framing, the 6D data packet). On connect the server
sends the command packet "QTM RT Interface connected"; it answers `Version [1.x]`, `QTMVersion`, `ByteOrder`, `GetState` (an event packet),
`GetParameters General|6D|All` (XML with the 6DOF body names), `GetCurrentFrame 6D` and
`StreamFrames AllFrames|Frequency:n|FrequencyDivisor:n 6D` (data packets until `StreamFrames
Stop`, which gets no answer). Anything else gets an error packet. Commands are case-insensitive.

A data packet holds one 6D component: per body the position (3 float32, mm) and the rotation matrix
(9 float32, column-major: r11 r21 r31 r12 ...); a body not seen is all NaN. The body named `robot`
follows `state.body_pose(now)`; every other body stands still at x = its index (m), level.
Only 127.0.0.1 is bound; `port=0` picks a free port (see `port` / `endpoint`).

Faults (`inject`): "hide" (the robot body not seen), "dropout" (no data for `duration_s`),
"drop" (close every connection; with `duration_s`, also close new ones at once for that long),
"garbage" (a data packet no decoder can parse), "truncated_6d" (a 6D component shorter than its
body count), "clear".
"""

from __future__ import annotations

import select
import socket
import threading
import time
from xml.sax.saxutils import escape

from robot_agent.devices.mocap.qualisys.protocol import (EVENT_CONNECTED, HEADER, MAX_VERSION, MIN_VERSION,
                                                        PACKET_COMMAND, PACKET_DATA, PACKET_ERROR, PACKET_EVENT,
                                                        PACKET_XML, WELCOME, data_packet, matrix_from_quaternion,
                                                        packet, text_packet)

from testbed.physical_state import PhysicalState, StillRobot
from testbed.served import Served, unknown_fault

LOOPBACK = "127.0.0.1"
FAULTS = ("hide", "dropout", "drop", "garbage", "truncated_6d", "clear")
QTM_VERSION = "QTM Version is 2023.3 (build 9999, emulated)"


class _Client:
    def __init__(self, sock: socket.socket, addr) -> None:
        self.sock, self.addr = sock, addr
        self.lock = threading.Lock()
        self.version = MAX_VERSION
        self.period_s: float | None = None  # streaming period, None = not streaming
        self.next_send = 0.0
        self.last_frame = -1  # the last frame number streamed to this client
        self.closed = False

    def send(self, data: bytes) -> bool:
        with self.lock:
            if self.closed:
                return False
            try:
                self.sock.sendall(data)
                return True
            except OSError:
                self.close_locked()
                return False

    def close_locked(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.sock.close()

    def close(self) -> None:
        with self.lock:
            self.close_locked()


class QtmEmulator(Served):
    def __init__(self, state: PhysicalState | None = None, body_names=("dyret",), robot: str = "dyret",
                 rate_hz: float = 100.0, port: int = 0) -> None:
        if robot not in body_names:
            raise ValueError(f"robot body {robot!r} is not one of the bodies {list(body_names)}")
        super().__init__("qtm-emulator", target=self._accept)
        self.state = state or StillRobot()
        self.body_names = list(body_names)
        self.robot_index = self.body_names.index(robot)
        self.rate_hz = rate_hz
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((LOOPBACK, port))
        self.sock.listen(8)
        self.sock.settimeout(0.05)
        self.t0 = time.monotonic()
        self.hidden = False
        self.dropout_until = 0.0
        self.refuse_until = 0.0
        self.connections = 0  # accepted and served
        self.commands: list[str] = []  # every command received, in order (for tests)
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def endpoint(self) -> str:
        return f"tcp/{LOOPBACK}:{self.port}"

    def close(self) -> None:
        self.sock.close()
        for c in self.clients():
            c.close()
        for t in list(self._threads):
            t.join(timeout=2)

    def clients(self) -> list[_Client]:
        with self._lock:
            self._clients = [c for c in self._clients if not c.closed]
            return list(self._clients)

    def inject(self, fault: str, **kw) -> dict:
        if fault == "hide":
            self.hidden = True
        elif fault == "dropout":
            self.dropout_until = time.monotonic() + float(kw.get("duration_s", 1.0))
        elif fault == "drop":
            self.refuse_until = time.monotonic() + float(kw.get("duration_s", 0.0))
            dropped = self.clients()
            for c in dropped:
                c.close()
            return {"fault": fault, "dropped": len(dropped)}
        elif fault in ("garbage", "truncated_6d"):
            if fault == "garbage":  # well framed, but its first component has type 0x1e1d1c1b
                payload = packet(PACKET_DATA, bytes(range(7, 7 + int(kw.get("n_bytes", 40)))))
            else:
                payload = data_packet(self._timestamp_us(time.monotonic()), self._frame(time.monotonic()),
                                      self.bodies(time.monotonic()), truncate=True)
            sent = sum(c.send(payload) for c in self.clients() if c.period_s is not None)
            return {"fault": fault, "sent": sent}
        elif fault == "clear":
            self.hidden, self.dropout_until, self.refuse_until = False, 0.0, 0.0
        else:
            raise unknown_fault("motion-capture", fault, FAULTS)
        return {"fault": fault}

    # what QTM measures

    def bodies(self, now: float) -> list:
        out = []
        for i in range(len(self.body_names)):
            if i == self.robot_index:
                if self.hidden:
                    out.append(None)
                    continue
                pose = self.state.body_pose(now)
                out.append((tuple(v * 1000.0 for v in pose.position_m), matrix_from_quaternion(pose.quaternion)))
            else:
                out.append(((1000.0 * i, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)))
        return out

    def _frame(self, now: float) -> int:
        return int((now - self.t0) * self.rate_hz) & 0xFFFFFFFF

    def _timestamp_us(self, now: float) -> int:
        return int((now - self.t0) * 1e6)

    def frame_packet(self, now: float) -> bytes:
        return data_packet(self._timestamp_us(now), self._frame(now), self.bodies(now))

    def parameters_xml(self, which: list[str], version: tuple[int, int]) -> str:
        parts = [f"<QTM_Parameters_Ver_{version[0]}.{version[1]}>"]
        if "all" in which or "general" in which:
            parts.append(f"<General><Frequency>{self.rate_hz:g}</Frequency><Capture_Time>0</Capture_Time>"
                         "<Start_On_External_Trigger>False</Start_On_External_Trigger></General>")
        if "all" in which or "6d" in which:
            parts.append("<The_6D>")
            for name in self.body_names:
                parts.append(f"<Body><Name>{escape(name)}</Name><Enabled>true</Enabled>"
                             '<Color R="255" G="0" B="0"/><MaximumResidual>10</MaximumResidual>'
                             "<MinimumMarkersInBody>3</MinimumMarkersInBody>"
                             "<BoneLengthTolerance>5</BoneLengthTolerance><Filter Preset=\"No filter\"/>"
                             "<Points>"
                             + "".join(f'<Point X="{x}" Y="{y}" Z="0" Virtual="0" PhysicalId="0" Name="{escape(name)} - {k + 1}"/>'
                                       for k, (x, y) in enumerate(((0, 0), (100, 0), (0, 100))))
                             + "</Points>"
                             '<Data_origin X="0" Y="0" Z="0" Relative_body="-1">0</Data_origin>'
                             '<Data_orientation R11="1" R12="0" R13="0" R21="0" R22="1" R23="0" R31="0" R32="0" '
                             'R33="1" Relative_body="-1">0</Data_orientation></Body>')
            parts.append("</The_6D>")
        parts.append(parts[0].replace("<", "</", 1))
        return "".join(parts)

    # serving

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                sock, addr = self.sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            if addr[0] != LOOPBACK or time.monotonic() < self.refuse_until:
                sock.close()
                continue
            client = _Client(sock, addr)
            with self._lock:
                self._clients.append(client)
                self.connections += 1
            t = threading.Thread(target=self._serve, args=(client,), name="qtm-emulator-client", daemon=True)
            self._threads = [x for x in self._threads if x.is_alive()] + [t]
            t.start()

    def _serve(self, client: _Client) -> None:
        client.send(text_packet(PACKET_COMMAND, WELCOME))
        buf = b""
        while not self._stop.is_set() and not client.closed:
            wait = 0.05 if client.period_s is None else min(0.05, max(0.0, client.next_send - time.monotonic()))
            try:
                readable, _, _ = select.select([client.sock], [], [], wait)
                if readable:
                    data = client.sock.recv(65536)
                    if not data:
                        break
                    buf += data
            except (OSError, ValueError):  # closed by a "drop" on another thread
                break
            while len(buf) >= HEADER.size:
                size, kind = HEADER.unpack_from(buf)
                if size < HEADER.size:  # not a QTM client: nothing after this can be framed
                    client.close()
                    return
                if len(buf) < size:
                    break
                body, buf = buf[HEADER.size:size], buf[size:]
                self._handle(client, kind, body)
            self._stream(client, time.monotonic())
        client.close()

    def _stream(self, client: _Client, now: float) -> None:
        if client.period_s is None or now < client.next_send:
            return
        client.next_send = max(client.next_send + client.period_s, now)
        # a loop that catches up after a stall (a loaded machine) would stream one camera frame
        # twice: QTM streams each frame once, in order
        frame = self._frame(now)
        if frame <= client.last_frame:
            return
        client.last_frame = frame
        if now >= self.dropout_until:
            client.send(self.frame_packet(now))

    def _handle(self, client: _Client, kind: int, body: bytes) -> None:
        text = body.rstrip(b"\0").decode("latin-1").strip()
        if kind == PACKET_XML:
            client.send(text_packet(PACKET_ERROR, "Setting parameters is not emulated"))
            return
        if kind != PACKET_COMMAND:
            client.send(text_packet(PACKET_ERROR, f"Unexpected packet type {kind}"))
            return
        self.commands.append(text)
        words = text.split()
        cmd, args = (words[0].lower(), [w.lower() for w in words[1:]]) if words else ("", [])
        if cmd == "version":
            self._version(client, args)
        elif cmd == "qtmversion":
            client.send(text_packet(PACKET_COMMAND, QTM_VERSION))
        elif cmd == "byteorder":
            client.send(text_packet(PACKET_COMMAND, "Byte order is little endian"))
        elif cmd == "getstate":
            client.send(packet(PACKET_EVENT, bytes([EVENT_CONNECTED])))
        elif cmd == "getparameters":
            known = {"all", "general", "6d"}
            if not args or set(args) - known:
                client.send(text_packet(PACKET_ERROR, f"Parse error: parameters {' '.join(sorted(set(args) - known)) or '(none)'} "
                                                      "are not emulated (General, 6D, All)"))
            else:
                client.send(text_packet(PACKET_XML, self.parameters_xml(args, client.version)))
        elif cmd == "getcurrentframe":
            if args != ["6d"]:
                client.send(text_packet(PACKET_ERROR, "Parse error: only the 6D component is emulated"))
            else:
                client.send(self.frame_packet(time.monotonic()))
        elif cmd == "streamframes":
            self._stream_frames(client, args)
        else:
            client.send(text_packet(PACKET_ERROR, "Parse error"))

    def _version(self, client: _Client, args: list[str]) -> None:
        if not args:
            client.send(text_packet(PACKET_COMMAND, f"Version is {client.version[0]}.{client.version[1]}"))
            return
        try:
            major, minor = (int(p) for p in args[0].split("."))
        except ValueError:
            major, minor = 0, 0
        if not MIN_VERSION <= (major, minor) <= MAX_VERSION:
            client.send(text_packet(PACKET_ERROR, "Version NOT supported"))
            return
        client.version = (major, minor)
        client.send(text_packet(PACKET_COMMAND, f"Version set to {major}.{minor}"))

    def _stream_frames(self, client: _Client, args: list[str]) -> None:
        if args == ["stop"]:
            client.period_s = None  # QTM sends no answer to StreamFrames Stop
            return
        if len(args) < 2:
            client.send(text_packet(PACKET_ERROR, "Parse error: StreamFrames FRAMES COMPONENTS"))
            return
        frames, components = args[0], args[1:]
        base = 1.0 / self.rate_hz
        try:
            if frames == "allframes":
                period = base
            elif frames.startswith("frequency:"):
                period = max(base, 1.0 / float(frames.split(":", 1)[1]))
            elif frames.startswith("frequencydivisor:"):
                period = base * max(1, int(frames.split(":", 1)[1]))
            else:
                raise ValueError(frames)
        except (ValueError, ZeroDivisionError):
            client.send(text_packet(PACKET_ERROR, f"Parse error: frames {frames!r}"))
            return
        if any(c.startswith("udp") for c in components):
            client.send(text_packet(PACKET_ERROR, "UDP streaming is not emulated"))
            return
        if components != ["6d"]:
            client.send(text_packet(PACKET_ERROR, "Parse error: only the 6D component is emulated"))
            return
        client.period_s, client.next_send = period, time.monotonic()
