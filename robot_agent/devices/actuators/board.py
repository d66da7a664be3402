"""ActuatorBoard: the host side of rosserial for DyRET's leg-length actuator board (Arduino Mega).

Speaks what rosserial_python's serial node would, so the original firmware works unchanged: it
requests the board's topics, checks their types and md5sums against the dyret_hardware messages,
answers the board's time requests, sends ActuatorBoardCommand and decodes ActuatorBoardState.
Call `poll()` often (it reads whatever arrived); when no state has come for `sync_timeout_s` (a board
reset, a cable glitch) it requests the topics again, and a vanished port is reopened by name.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import serial
import termios

from common.geometry import FEMUR_EXTENSION_MAX_MM, TIBIA_EXTENSION_MAX_MM

from robot_agent.devices.actuators import protocol as rs

DEFAULT_BAUDRATE = 57600  # rosserial's default; the DyRET launch file sets none


class ActuatorBoardError(RuntimeError):
    """The board is absent, speaks the wrong messages, or refused a command; the text says which."""


@dataclass
class ActuatorCounters:
    checksum_errors: int = 0
    skipped_bytes: int = 0
    resyncs: int = 0  # topic negotiations after the first
    time_requests: int = 0
    states: int = 0
    port_lost: int = 0
    reconnects: int = 0
    logs: int = 0


class ActuatorBoard:
    def __init__(self, port: str, baudrate: int = DEFAULT_BAUDRATE, sync_timeout_s: float = 1.0) -> None:
        self.port_name = port
        self.baudrate = baudrate
        self.sync_timeout_s = sync_timeout_s
        self.counters = ActuatorCounters()
        self.state: rs.ActuatorBoardState | None = None
        self.state_time: float | None = None  # monotonic s of the latest state
        self.log: list[tuple[int, str]] = []
        self._ser: serial.Serial | None = None
        self._reader = rs.FrameReader()
        self._command_id: int | None = None
        self._state_id: int | None = None
        self._last_request = -math.inf
        self._last_rx = -math.inf
        self._negotiations = 0

    # --- connection ---------------------------------------------------------------------------
    def open(self) -> None:
        try:
            self._ser = serial.Serial(self.port_name, self.baudrate, timeout=0)
        except (serial.SerialException, OSError, termios.error) as e:
            raise ActuatorBoardError(f"cannot open actuator board port {self.port_name}: {e}") from e
        self._reader = rs.FrameReader()
        self._command_id = self._state_id = None
        self._request_topics(time.monotonic())

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._write(rs.frame(rs.ID_TX_STOP))
            except ActuatorBoardError:
                pass
            self._ser.close()
            self._ser = None

    @property
    def connected(self) -> bool:
        """True once the board has described its topics (and not lost sync since)."""
        return self._command_id is not None and self._state_id is not None

    def _write(self, data: bytes) -> None:
        if self._ser is None:
            raise ActuatorBoardError(f"actuator board port {self.port_name} is not open")
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError, termios.error) as e:
            self._lost(e)

    def _lost(self, e: Exception) -> None:
        self.counters.port_lost += 1
        try:
            self._ser.close()
        except Exception:  # noqa: BLE001 - closing a dead port
            pass
        self._ser = None
        self._command_id = self._state_id = None
        raise ActuatorBoardError(f"actuator board port {self.port_name} lost: {e}") from e

    def _request_topics(self, now: float) -> None:
        self._last_request = now
        self._last_rx = now
        self._write(rs.frame(rs.ID_PUBLISHER))  # the empty topic request of rosserial_python

    # --- traffic ------------------------------------------------------------------------------
    def poll(self, now: float | None = None) -> rs.ActuatorBoardState | None:
        """Handle everything received; returns the newest state if one came in this call.

        Reopens a vanished port and renegotiates after `sync_timeout_s` without traffic.
        """
        now = time.monotonic() if now is None else now
        if self._ser is None:
            try:
                self.open()
                self.counters.reconnects += 1
            except ActuatorBoardError:
                return None
        try:
            data = self._ser.read(self._ser.in_waiting or 1)
        except (serial.SerialException, OSError, TypeError, termios.error) as e:
            try:
                self._lost(e)
            except ActuatorBoardError:
                return None
        newest = None
        if data:
            self._reader.feed(data)
            for topic, payload in self._reader.frames():
                newest = self._on_frame(topic, payload, now) or newest
            self.counters.checksum_errors = self._reader.checksum_errors
            self.counters.skipped_bytes = self._reader.skipped_bytes
        if now - self._last_rx > self.sync_timeout_s and now - self._last_request > self.sync_timeout_s:
            self._command_id = self._state_id = None  # lost sync: the board may have reset
            self._request_topics(now)
        return newest

    def _on_frame(self, topic: int, payload: bytes, now: float):
        self._last_rx = now
        try:
            if topic == rs.ID_PUBLISHER:
                info = rs.TopicInfo.decode(payload)
                self._check_topic(info, rs.STATE_TOPIC, rs.STATE_TYPE, rs.STATE_MD5)
                self._state_id = info.topic_id
                self._negotiated()
            elif topic == rs.ID_SUBSCRIBER:
                info = rs.TopicInfo.decode(payload)
                self._check_topic(info, rs.COMMAND_TOPIC, rs.COMMAND_TYPE, rs.COMMAND_MD5)
                self._command_id = info.topic_id
                self._negotiated()
            elif topic == rs.ID_TIME:
                self.counters.time_requests += 1
                t = time.time()
                self._write(rs.frame(rs.ID_TIME, rs.encode_time(int(t), int((t % 1) * 1e9))))
            elif topic == rs.ID_LOG:
                self.counters.logs += 1
                self.log = (self.log + [rs.decode_log(payload)])[-100:]
            elif topic == self._state_id:
                self.state = rs.ActuatorBoardState.decode(payload)
                self.state_time = now
                self.counters.states += 1
                return self.state
        except rs.RosserialError:
            self.counters.checksum_errors += 1  # well-framed but undecodable: count it, go on
        return None

    def _negotiated(self) -> None:
        if self.connected:
            self._negotiations += 1
            if self._negotiations > 1:
                self.counters.resyncs += 1

    @staticmethod
    def _check_topic(info: rs.TopicInfo, name: str, mtype: str, md5: str) -> None:
        if info.topic_name.lstrip("/") != name:
            raise ActuatorBoardError(f"board offers topic {info.topic_name!r}, expected {name!r}")
        if info.message_type != mtype or info.md5sum != md5:
            raise ActuatorBoardError(f"board's {name} is {info.message_type} (md5 {info.md5sum}), "
                                     f"expected {mtype} (md5 {md5}): firmware and host disagree on the message")

    def wait_connected(self, timeout_s: float = 3.0) -> None:
        """Poll until the topics are negotiated and a state has arrived; ActuatorBoardError if not."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll()
            if self.connected and self.state is not None:
                return
            time.sleep(0.005)
        raise ActuatorBoardError(f"actuator board on {self.port_name} did not negotiate within {timeout_s} s")

    def command_lengths(self, lengths_mm) -> None:
        """Send target lengths (mm): 1 value (all), 2 (femurs, tibias) or 8 (each); negative = home."""
        values = [float(v) for v in lengths_mm]
        if len(values) not in (1, 2, 8):
            raise ValueError(f"{len(values)} lengths given; the board takes 1, 2 or 8")
        for i, v in enumerate(values):
            limit = TIBIA_EXTENSION_MAX_MM if (len(values) == 2 and i == 1) or (len(values) == 8 and i % 2) \
                else (FEMUR_EXTENSION_MAX_MM if len(values) != 1 else TIBIA_EXTENSION_MAX_MM)
            if not math.isfinite(v) or v > limit:
                raise ValueError(f"length {i} = {v} mm is not finite or above {limit} mm")
        if not self.connected:
            raise ActuatorBoardError(f"actuator board on {self.port_name} is not negotiated yet")
        self._write(rs.frame(self._command_id, rs.encode_command(values)))

    def home(self) -> None:
        """Retract every actuator to its limit switch and zero it."""
        self.command_lengths([-100.0])

    def age_s(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        return math.inf if self.state_time is None else now - self.state_time
