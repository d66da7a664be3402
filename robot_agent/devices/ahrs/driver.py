"""Ahrs: the Xsens MTi-30 over Xbus with pyserial.

`open()` goes to Config (retrying GoToConfig, which the device accepts in any state), reads the
device id and product code, sets the output configuration (100 Hz quaternion, acceleration, rate of
turn, with packet counter, sample time and status word in every message) and goes to Measurement.
`read()` returns the MTData2 samples received since the last call. Checksum errors, bytes skipped
while resynchronising and packet-counter gaps are counted.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import serial
import termios

from robot_agent.devices.ahrs import protocol as xbus

DEFAULT_BAUDRATE = 115200


class AhrsError(RuntimeError):
    """The AHRS did not answer, refused a setting, or its port is gone; the text says which."""


@dataclass
class AhrsCounters:
    samples: int = 0
    checksum_errors: int = 0
    skipped_bytes: int = 0
    counter_gaps: int = 0  # times the packet counter jumped
    missed_packets: int = 0  # packets lost in those jumps
    decode_errors: int = 0
    port_lost: int = 0


def output_configuration(rate_hz: int) -> list[tuple[int, int]]:
    if not 1 <= rate_hz <= 400 or 400 % rate_hz:
        raise ValueError(f"AHRS rate {rate_hz} Hz must divide the 400 Hz internal rate")
    return [(x, rate_hz if f != xbus.EVERY_MESSAGE else f) for x, f in xbus.DYRET_OUTPUT_CONFIGURATION]


class Ahrs:
    def __init__(self, port: str, baudrate: int = DEFAULT_BAUDRATE, rate_hz: int = 100) -> None:
        self.port_name = port
        self.baudrate = baudrate
        self.configuration = output_configuration(rate_hz)
        self.rate_hz = rate_hz
        self.counters = AhrsCounters()
        self.device_id: int | None = None
        self.product_code: str | None = None
        self.latest: xbus.AhrsSample | None = None
        self.latest_time: float | None = None
        self._ser: serial.Serial | None = None
        self._reader = xbus.FrameReader()
        self._last_counter: int | None = None
        self._pending: list[tuple[int, bytes]] = []

    def open(self, timeout_s: float = 1.0) -> None:
        """Configure and start measuring; AhrsError names the step that failed."""
        try:
            self._ser = serial.Serial(self.port_name, self.baudrate, timeout=0)
        except (serial.SerialException, OSError, termios.error) as e:
            raise AhrsError(f"cannot open AHRS port {self.port_name}: {e}") from e
        self._reader = xbus.FrameReader()
        self._last_counter = None
        self._request(xbus.MID_GOTO_CONFIG, b"", xbus.MID_GOTO_CONFIG_ACK, timeout_s, attempts=3)
        self.device_id = int.from_bytes(self._request(xbus.MID_REQ_DID, b"", xbus.MID_DEVICE_ID, timeout_s), "big")
        self.product_code = self._request(xbus.MID_REQ_PRODUCT_CODE, b"", xbus.MID_PRODUCT_CODE, timeout_s).decode(
            errors="replace").strip()
        used = xbus.decode_output_configuration(self._request(
            xbus.MID_SET_OUTPUT_CONFIGURATION, xbus.encode_output_configuration(self.configuration),
            xbus.MID_OUTPUT_CONFIGURATION, timeout_s))
        if used != self.configuration:
            raise AhrsError(f"AHRS accepted output configuration {used}, asked for {self.configuration}")
        self._request(xbus.MID_GOTO_MEASUREMENT, b"", xbus.MID_GOTO_MEASUREMENT_ACK, timeout_s)

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.write(xbus.frame(xbus.MID_GOTO_CONFIG))
                self._ser.close()
            except (serial.SerialException, OSError):
                pass
            self._ser = None

    def reconnect(self) -> None:
        self.close()
        self.open()

    def _read_messages(self):
        if self._ser is None:
            raise AhrsError(f"AHRS port {self.port_name} is not open")
        try:
            data = self._ser.read(self._ser.in_waiting or 1)
        except (serial.SerialException, OSError, TypeError, termios.error) as e:
            self.counters.port_lost += 1
            self._ser = None
            raise AhrsError(f"AHRS port {self.port_name} lost: {e}") from e
        if data:
            self._reader.feed(data)
        out = list(self._reader.messages())
        self.counters.checksum_errors = self._reader.checksum_errors
        self.counters.skipped_bytes = self._reader.skipped_bytes
        return out

    def _request(self, mid: int, data: bytes, reply_mid: int, timeout_s: float, attempts: int = 1) -> bytes:
        for _ in range(attempts):
            try:
                self._ser.write(xbus.frame(mid, data))
            except (serial.SerialException, OSError, termios.error) as e:
                raise AhrsError(f"AHRS port {self.port_name}: write failed: {e}") from e
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                for got_mid, payload in self._read_messages():
                    if got_mid == reply_mid:
                        return payload
                    if got_mid == xbus.MID_ERROR:
                        code = payload[0] if payload else -1
                        raise AhrsError(f"AHRS refused message 0x{mid:02X} with error 0x{code:02X}")
                    if got_mid == xbus.MID_MTDATA2:
                        self._pending.append((got_mid, payload))
                time.sleep(0.001)
        raise AhrsError(f"AHRS on {self.port_name} did not answer message 0x{mid:02X} within {timeout_s} s")

    def read(self, now: float | None = None) -> list[xbus.AhrsSample]:
        """Samples received since the last call, oldest first (an empty list if none)."""
        now = time.monotonic() if now is None else now
        messages, self._pending = self._pending + self._read_messages(), []
        samples = []
        for mid, payload in messages:
            if mid != xbus.MID_MTDATA2:
                continue
            try:
                sample = xbus.decode_sample(payload)
            except xbus.XbusError:
                self.counters.decode_errors += 1
                continue
            if sample.packet_counter is not None:
                if self._last_counter is not None:
                    gap = (sample.packet_counter - self._last_counter - 1) & 0xFFFF
                    if gap:
                        self.counters.counter_gaps += 1
                        self.counters.missed_packets += gap
                self._last_counter = sample.packet_counter
            self.counters.samples += 1
            samples.append(sample)
        if samples:
            self.latest, self.latest_time = samples[-1], now
        return samples

    def age_s(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        return math.inf if self.latest_time is None else now - self.latest_time

    def measure_rate(self, duration_s: float = 0.5) -> float:
        """The device's output rate (Hz) over about `duration_s`, timed by its own SampleTimeFine.

        Using the device clock keeps the figure honest on a loaded host; falls back to the host
        clock when the sample time is not in the output.
        """
        self.read()
        t0 = time.monotonic()
        samples = []
        while time.monotonic() - t0 < duration_s:
            samples += self.read()
            time.sleep(0.002)
        stamped = [s.sample_time_fine for s in samples if s.sample_time_fine is not None]
        if len(stamped) >= 2:
            span = ((stamped[-1] - stamped[0]) & 0xFFFFFFFF) / xbus.SAMPLE_TIME_FINE_HZ
            if span > 0:
                return (len(stamped) - 1) / span
        return len(samples) / duration_s
