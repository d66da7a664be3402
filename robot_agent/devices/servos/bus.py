"""ServoBus: DyRET's 12 Dynamixel servos over dynamixel-sdk, Protocol 2.0.

One object per bus. At start `open()` then `check_servos()` pings ids 0..11 and checks each model;
`configure()` sets operating mode, return delay, PID gains and profile velocity; each control tick
`write_goal_positions()` (one SyncWrite of Goal Position) and `read_states()` (one SyncRead of the
124..146 block, decoded to SI units); `poll_hardware_errors()` reads Hardware Error Status at most
every 0.1 s (common.hardware). Transient failures are retried and counted in `counters`; a lost port raises
`ServoPortLost` and `reconnect()` reopens it by name.

dynamixel-sdk 4.1 quirks handled here: it never stuffs transmitted packets (values whose bytes would
need stuffing are refused), it returns unsigned values (decoded with signs here), and a failed write
to the port leaves the PortHandler busy forever (the handler is recreated on reconnect).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import dynamixel_sdk as sdk
import serial
import termios

from common import hardware as hw
from common.hardware import SERVO_IDS

from robot_agent.devices.servos import control_table as ct

PROTOCOL_VERSION = 2.0
DEFAULT_BAUDRATE = 1_000_000
HARDWARE_ERROR_PERIOD_S = hw.HARDWARE_ERROR_PERIOD_S
POSITION_MODE = 3


SDK_LATENCY_TIMER_MS = 16  # what dynamixel-sdk assumes; its reply timeout is 2x this + 2 ms


class _PortHandler(sdk.PortHandler):
    """The SDK's PortHandler with the latency allowance as a parameter instead of a module constant.

    The SDK waits (bytes x 10 / baud) + 2 x 16 + 2 ms for a reply. A lower figure suits a U2D2 with
    latency_timer=1; a higher one keeps an emulated bus on a loaded machine from timing out.
    """

    def __init__(self, port_name: str, latency_timer_ms: float) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms

    def setPacketTimeout(self, packet_length):  # noqa: N802 - the SDK's name
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.latency_timer_ms * 2.0 + 2.0


class ServoBusError(RuntimeError):
    """A servo-bus failure; the text names the servo ids and what went wrong."""


class ServoTimeout(ServoBusError):
    """Servos did not answer (after retries)."""

    def __init__(self, message: str, ids: list[int]) -> None:
        super().__init__(message)
        self.ids = ids


class ServoPortLost(ServoBusError):
    """The serial port vanished or failed; call `reconnect()`."""


class ServoModelMismatch(ServoBusError):
    """A servo answered with a model other than the one expected at its id."""


@dataclass
class PidGains:
    """Position PID gains in the e-Manual's units (raw = P*128, I*65536, D*16)."""

    p: float
    i: float = 0.0
    d: float = 0.0

    def raw(self) -> tuple[int, int, int]:
        return int(self.p * 128), int(self.i * 65536), int(self.d * 16)


# The original DyRET values (hardware_manager setServoPIDs): coxa P 8.0, femur/tibia P 6.6.
DYRET_PID = {sid: PidGains(hw.JOINT_P_GAIN[hw.joint_of(sid)]) for sid in SERVO_IDS}


@dataclass
class ErrorCounters:
    """Bus health: every failed transaction, retry and resynchronisation is counted."""

    transactions: int = 0
    tx_failures: int = 0
    rx_timeouts: int = 0
    rx_corrupt: int = 0
    retries: int = 0
    status_errors: int = 0  # status packets with an error number
    port_lost: int = 0
    reconnects: int = 0
    consecutive_failed_reads: int = 0
    per_id_timeouts: dict[int, int] = field(default_factory=dict)


@dataclass
class ServoInfo:
    servo_id: int
    model: ct.ServoModel
    firmware: int


class ServoBus:
    """The servos on one Dynamixel bus (default DyRET's ids 0..11 with their expected models)."""

    def __init__(self, port: str, baudrate: int = DEFAULT_BAUDRATE, ids: Iterable[int] = SERVO_IDS,
                 models: Mapping[int, ct.ServoModel] | None = None, retries: int = 2,
                 latency_timer_ms: float = SDK_LATENCY_TIMER_MS) -> None:
        if not 0 < latency_timer_ms <= 1000:
            raise ValueError(f"latency_timer_ms {latency_timer_ms} must be in (0, 1000]")
        self.latency_timer_ms = latency_timer_ms
        self.port_name = port
        self.baudrate = baudrate
        self.ids = list(ids)
        self.models = {i: (models or {}).get(i) or ct.expected_model(i) for i in self.ids}
        self.retries = retries
        self.counters = ErrorCounters()
        self.hardware_errors: dict[int, ct.HardwareError] = {i: ct.HardwareError.NONE for i in self.ids}
        self._packet = sdk.PacketHandler(PROTOCOL_VERSION)
        self._port: sdk.PortHandler | None = None
        self._goal_writer = None
        self._state_reader = None
        self._error_reader = None
        self._last_error_poll = -math.inf

    # --- connection ---------------------------------------------------------------------------
    def open(self) -> None:
        """Open the port by name at the bus baud rate; ServoPortLost if it cannot be opened."""
        port = _PortHandler(self.port_name, self.latency_timer_ms)
        try:
            ok = port.setBaudRate(self.baudrate)
        except (serial.SerialException, OSError, termios.error) as e:
            raise ServoPortLost(f"cannot open servo port {self.port_name}: {e}") from e
        if not ok:
            raise ServoBusError(f"servo port {self.port_name}: baud rate {self.baudrate} is not supported by dynamixel-sdk")
        self._port = port
        self._goal_writer = sdk.GroupSyncWrite(port, self._packet, self.models[self.ids[0]].register("goal_position").address, 4)
        self._state_reader = sdk.GroupSyncRead(port, self._packet, ct.STATE_BLOCK_ADDRESS, ct.STATE_BLOCK_SIZE)
        self._error_reader = sdk.GroupSyncRead(port, self._packet, 70, 1)
        for i in self.ids:
            self._state_reader.addParam(i)
            self._error_reader.addParam(i)

    def close(self, torque_off: bool = True) -> None:
        """Torque off (best effort) and close the port."""
        if self._port is None:
            return
        if torque_off:
            try:
                self.set_torque(False)
            except ServoBusError:
                pass
        try:
            self._port.closePort()
        except (serial.SerialException, OSError):
            pass
        self._port = None

    def reconnect(self) -> None:
        """Recreate the port handler (a failed write leaves the old one busy) and reopen by name."""
        if self._port is not None:
            try:
                self._port.closePort()
            except (serial.SerialException, OSError):
                pass
            self._port = None
        self.open()
        self.counters.reconnects += 1

    @property
    def connected(self) -> bool:
        return self._port is not None

    def __enter__(self) -> "ServoBus":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- low level ----------------------------------------------------------------------------
    def _require_port(self) -> sdk.PortHandler:
        if self._port is None:
            raise ServoPortLost(f"servo port {self.port_name} is not open (call open() or reconnect())")
        return self._port

    def _call(self, fn, *args):
        """Run one SDK call; a vanished port becomes ServoPortLost."""
        port = self._require_port()
        try:
            return fn(port, *args)
        except (serial.SerialException, OSError, TypeError, termios.error) as e:
            # TypeError: pyserial's read on a closed fd inside the SDK's loop
            self.counters.port_lost += 1
            self._port = None
            raise ServoPortLost(f"servo port {self.port_name} lost: {e}") from e

    def _count(self, result: int, servo_id: int | None = None) -> None:
        if result == sdk.COMM_RX_TIMEOUT:
            self.counters.rx_timeouts += 1
            if servo_id is not None:
                self.counters.per_id_timeouts[servo_id] = self.counters.per_id_timeouts.get(servo_id, 0) + 1
        elif result == sdk.COMM_RX_CORRUPT:
            self.counters.rx_corrupt += 1
        elif result in (sdk.COMM_TX_FAIL, sdk.COMM_TX_ERROR, sdk.COMM_PORT_BUSY):
            self.counters.tx_failures += 1

    def _transaction(self, what: str, servo_id: int, fn, *args):
        """A unicast transaction with retries; returns the SDK result tuple minus (result, error)."""
        last = ""
        for attempt in range(self.retries + 1):
            if attempt:
                self.counters.retries += 1
            self.counters.transactions += 1
            out = self._call(fn, *args)
            result, error = out[-2], out[-1]
            if result == sdk.COMM_SUCCESS:
                self._note_status_error(servo_id, error)
                if error & 0x7F:
                    raise ServoBusError(f"servo {servo_id}: {what} refused: {self._packet.getRxPacketError(error)}")
                return out[:-2]
            self._count(result, servo_id)
            last = self._packet.getTxRxResult(result)
        raise ServoTimeout(f"servo {servo_id}: {what} failed after {self.retries + 1} attempts: {last}", [servo_id])

    def _note_status_error(self, servo_id: int, error: int) -> None:
        if error & 0x7F:
            self.counters.status_errors += 1

    def read_register(self, servo_id: int, name: str) -> int:
        """One register's value (signed where the table says so)."""
        r = self.models[servo_id].register(name)
        (data,) = self._transaction(f"read {name}", servo_id, self._packet.readTxRx, servo_id, r.address, r.size)
        return ct.decode_value(r, bytes(data))

    def write_register(self, servo_id: int, name: str, value: int) -> None:
        """Write one register by name; ValueError for values that do not fit or need byte stuffing."""
        r = self.models[servo_id].register(name)
        if not r.writable:
            raise ValueError(f"{name} is read-only")
        data = ct.encode_value(r, int(value))
        _check_no_stuffing(bytes([r.address & 0xFF, r.address >> 8]) + data, name)
        self._transaction(f"write {name}={value}", servo_id, self._packet.writeTxRx, servo_id, r.address, r.size, list(data))

    # --- start-up -----------------------------------------------------------------------------
    def ping(self, servo_id: int) -> int:
        """Model number of one servo (ServoTimeout if it does not answer)."""
        (model,) = self._transaction("ping", servo_id, self._packet.ping, servo_id)
        return model

    def scan(self) -> dict[int, int | None]:
        """Ping every expected id once: id -> model number, or None when it does not answer."""
        found: dict[int, int | None] = {}
        for i in self.ids:
            self.counters.transactions += 1
            model, result, _ = self._call(self._packet.ping, i)
            if result != sdk.COMM_SUCCESS:
                self._count(result, i)
            found[i] = model if result == sdk.COMM_SUCCESS else None
        return found

    def check_servos(self) -> dict[int, ServoInfo]:
        """Ping ids and check models; ServoTimeout lists the missing, ServoModelMismatch the wrong."""
        found: dict[int, ServoInfo] = {}
        missing, wrong = [], []
        for i in self.ids:
            try:
                model = self.ping(i)
            except ServoTimeout:
                missing.append(i)
                continue
            expected = self.models[i]
            if model != expected.number:
                name = ct.MODELS[model].name if model in ct.MODELS else f"model {model}"
                wrong.append(f"id {i} is {name}, expected {expected.name}")
                continue
            found[i] = ServoInfo(i, expected, self.read_register(i, "firmware_version"))
        if missing:
            raise ServoTimeout(f"servos {missing} do not answer on {self.port_name}", missing)
        if wrong:
            raise ServoModelMismatch("; ".join(wrong))
        return found

    def configure(self, pid: Mapping[int, PidGains] = DYRET_PID, profile_velocity_rad_s: float = 0.0,
                  return_delay_us: int = 0, operating_mode: int = POSITION_MODE) -> None:
        """Torque off, then EEPROM (operating mode, return delay), PID gains and profile velocity.

        profile_velocity_rad_s = 0 means no profile limit (full servo speed), as the original gait.
        """
        if not 0 <= return_delay_us <= 508:
            raise ValueError(f"return delay {return_delay_us} us out of range 0..508")
        self.set_torque(False)
        for i in self.ids:
            if self.read_register(i, "operating_mode") != operating_mode:
                self.write_register(i, "operating_mode", operating_mode)
            self.write_register(i, "return_delay_time", return_delay_us // 2)
            gains = pid.get(i)
            if gains is not None:
                p, ii, d = gains.raw()
                self.write_register(i, "position_p_gain", p)
                self.write_register(i, "position_i_gain", ii)
                self.write_register(i, "position_d_gain", d)
        self.set_profile_velocity(profile_velocity_rad_s)

    def set_torque(self, enabled: bool, ids: Iterable[int] | None = None) -> None:
        for i in (self.ids if ids is None else ids):
            self.write_register(i, "torque_enable", int(bool(enabled)))

    def set_profile_velocity(self, speed_rad_s: float, ids: Iterable[int] | None = None) -> None:
        """Profile velocity in rad/s (0 = unlimited), by SyncWrite."""
        if not (math.isfinite(speed_rad_s) and speed_rad_s >= 0):
            raise ValueError(f"profile velocity {speed_rad_s!r} rad/s must be finite and >= 0")
        units = ct.rad_s_to_velocity_units(speed_rad_s)
        self._sync_write(112, 4, {i: units for i in (self.ids if ids is None else ids)})

    def reboot(self, ids: Iterable[int] | None = None) -> None:
        """Reboot servos (clears latched hardware errors; torque comes back off)."""
        for i in (self.ids if ids is None else ids):
            self._transaction("reboot", i, self._packet.reboot, i)
            self.hardware_errors[i] = ct.HardwareError.NONE

    # --- per tick -----------------------------------------------------------------------------
    def _sync_write(self, address: int, size: int, values: Mapping[int, int]) -> None:
        group = sdk.GroupSyncWrite(self._require_port(), self._packet, address, size)
        for i, v in values.items():
            group.addParam(i, list(int(v).to_bytes(size, "little", signed=v < 0)))
        self._send(group)

    def _send(self, group) -> None:
        self.counters.transactions += 1
        result = self._call(lambda _port: group.txPacket())
        if result != sdk.COMM_SUCCESS:
            self._count(result)
            raise ServoBusError(f"sync write on {self.port_name} failed: {self._packet.getTxRxResult(result)}")

    def write_goal_positions(self, goals_rad: Mapping[int, float]) -> None:
        """One SyncWrite of Goal Position (rad, servo frame) to the given ids.

        Ticks are clamped to 0..4095 (the position-mode range), which also means the packet never
        needs byte stuffing (the SDK would send it unstuffed).
        """
        group = self._goal_writer
        if group is None:
            raise ServoPortLost(f"servo port {self.port_name} is not open")
        group.clearParam()
        for i, rad in goals_rad.items():
            if i not in self.models:
                raise ValueError(f"servo id {i} is not on this bus ({self.ids})")
            ticks = min(4095, max(0, ct.rad_to_ticks(rad)))
            group.addParam(i, list(ticks.to_bytes(4, "little")))
        self._send(group)

    def read_states(self) -> dict[int, ct.ServoState]:
        """One SyncRead of 124..146 from every servo, decoded; retried, ServoTimeout names the silent."""
        group = self._state_reader
        if group is None:
            raise ServoPortLost(f"servo port {self.port_name} is not open")
        return {i: ct.decode_state_block(block) for i, block in self._sync_read(group, ct.STATE_BLOCK_SIZE).items()}

    def read_hardware_errors(self) -> dict[int, ct.HardwareError]:
        """Hardware Error Status (70) of every servo, by SyncRead."""
        group = self._error_reader
        if group is None:
            raise ServoPortLost(f"servo port {self.port_name} is not open")
        errors = {i: ct.HardwareError(block[0]) for i, block in self._sync_read(group, 1).items()}
        self.hardware_errors.update(errors)
        return errors

    def poll_hardware_errors(self, now: float | None = None) -> dict[int, ct.HardwareError] | None:
        """`read_hardware_errors()` if 0.1 s have passed since the last poll, else None."""
        now = time.monotonic() if now is None else now
        if now - self._last_error_poll < HARDWARE_ERROR_PERIOD_S:
            return None
        self._last_error_poll = now
        return self.read_hardware_errors()

    def _sync_read(self, group, size: int) -> dict[int, bytes]:
        last = 0
        for attempt in range(self.retries + 1):
            if attempt:
                self.counters.retries += 1
            self.counters.transactions += 1
            result = self._call(lambda _port: group.txRxPacket())
            if result == sdk.COMM_SUCCESS:
                # data_dict holds each id's raw bytes; getData() would only give unsigned ints
                blocks = {i: bytes(group.data_dict[i][:size]) for i in self.ids}
                if all(len(b) == size for b in blocks.values()):
                    self.counters.consecutive_failed_reads = 0
                    return blocks
                # a reply of another length (the late answer to an earlier, shorter read that timed
                # out): the SDK checks only the id, so drop what is buffered and read again
                result = sdk.COMM_RX_CORRUPT
                self._call(lambda port: port.clearPort())
            self._count(result)
            last = result
        self.counters.consecutive_failed_reads += 1
        # The SDK reads the replies in order under one timeout and stops at the first failure: that
        # id's entry is left empty, the ones after it hold stale data and were not read.
        order = list(group.data_dict)
        first = next((i for i in order if len(group.data_dict[i]) < size), order[0])
        unread = order[order.index(first) + 1:]
        self.counters.per_id_timeouts[first] = self.counters.per_id_timeouts.get(first, 0) + 1
        raise ServoTimeout(
            f"sync read on {self.port_name} failed after {self.retries + 1} attempts "
            f"({self._packet.getTxRxResult(last)}): servo {first} did not answer"
            + (f", servos {unread} were not read" if unread else ""), [first])


def _check_no_stuffing(params: bytes, what: str) -> None:
    if b"\xff\xff\xfd" in params:
        raise ValueError(f"{what}: the bytes {params.hex(' ')} would need byte stuffing, which "
                         "dynamixel-sdk 4.1 does not apply on transmit; refusing to send a mis-framed packet")
