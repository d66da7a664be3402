"""The device side of a Dynamixel Protocol 2.0 bus of MX-64(2.0)/MX-106(2.0) servos.

Byte-exact: ping (also broadcast), read, write, reg write/action, factory reset, reboot, sync
read/write, bulk read/write; Status Return Level; the Alert bit while Hardware Error Status is
non-zero; Access Error on EEPROM writes with torque on; CRC checked, status packets stuffed,
unstuffed instruction packets from dynamixel-sdk 4.1 tolerated; Fast Sync/Bulk Read ignored as on
MX firmware. Present values come from a PhysicalState; temperature rises with current.
"""

from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass, field

from common import energy
from common import hardware as hw
from robot_agent.devices.servos import control_table as ct
from robot_agent.devices.servos import protocol as p2

from testbed.physical_state import PhysicalState, StillRobot
from testbed.pty import PtyPort
from testbed.served import Served, unknown_fault

MEMORY_SIZE = 662
AMBIENT_C = 25.0
THERMAL_TAU_S = 600.0
HEAT_C_PER_A2_S = 0.004  # at stall current (~5 A) the steady rise is ~60 C


class EmulatedServo:
    """One servo: its control-table memory, thermal state and injected faults."""

    def __init__(self, servo_id: int, model: ct.ServoModel, supply_v: float = hw.SUPPLY_V) -> None:
        self.id = servo_id
        self.model = model
        self.memory = bytearray(MEMORY_SIZE)
        self.temperature_c = AMBIENT_C + 5.0
        self.supply_v = supply_v
        self.spec = next(s for s in hw.SERVO_SPECS if s.model_number == model.number)  # its motor model
        self.forced_temperature_c: float | None = None
        self.injected_errors = 0
        self.registered: tuple[int, bytes] | None = None
        self.factory_reset()

    # memory access by name
    def get(self, name: str) -> int:
        r = self.model.register(name)
        return ct.decode_value(r, bytes(self.memory[r.address:r.address + r.size]))

    def set(self, name: str, value: int) -> None:
        r = self.model.register(name)
        value = max(-(1 << (8 * r.size - 1)), min(value, (1 << (8 * r.size - 1)) - 1)) if r.signed \
            else max(0, min(value, (1 << (8 * r.size)) - 1))
        self.memory[r.address:r.address + r.size] = ct.encode_value(r, value)

    def factory_reset(self, keep_id: bool = True) -> None:
        servo_id = self.id
        self.memory[:] = bytes(MEMORY_SIZE)
        for name, value in self.model.defaults.items():
            self.set(name, value)
        self.set("id", servo_id if keep_id else 1)
        self.set("present_position", ct.CENTER_TICKS)
        self.reboot()

    def reboot(self) -> None:
        """RAM back to defaults (torque off, errors cleared); EEPROM kept; goal = present."""
        present = self.get("present_position")
        for r in self.model.registers:
            if not r.eeprom:
                self.set(r.name, self.model.defaults.get(r.name, 0))
        self.set("present_position", present)
        self.set("goal_position", present)
        self.injected_errors = 0
        self.update_errors()

    @property
    def hardware_error(self) -> int:
        return self.get("hardware_error_status")

    @property
    def status_error(self) -> int:
        return p2.ALERT_BIT if self.hardware_error else 0

    def update_errors(self) -> None:
        """Latch error bits from temperature, voltage and injected faults; shut down as configured."""
        bits = self.get("hardware_error_status") | self.injected_errors
        if self.temperature_c > self.get("temperature_limit"):
            bits |= ct.HardwareError.OVERHEATING
        v10 = self.supply_v * 10
        if not self.get("min_voltage_limit") <= v10 <= self.get("max_voltage_limit"):
            bits |= ct.HardwareError.INPUT_VOLTAGE
        self.set("hardware_error_status", bits)
        if bits & self.get("shutdown"):
            self.set("torque_enable", 0)

    def speed_cap_rad_s(self) -> float:
        profile = self.get("profile_velocity") * ct.RAD_S_PER_VELOCITY_UNIT
        return min(self.model.no_load_speed_rad_s, profile) if profile > 0 else self.model.no_load_speed_rad_s

    def goal_rad(self) -> float | None:
        return ct.ticks_to_rad(self.get("goal_position")) if self.get("torque_enable") else None

    def update_present(self, position_rad: float, velocity_rad_s: float, load_nm: float, dt: float,
                       drive_nm: float | None = None) -> None:
        """Present values from the physical state; with drive_nm (the servo's drive torque, N m, from
        the physics) PWM and current are the motor model's (common.energy.drive), else estimated
        from the position error."""
        goal = self.get("goal_position")
        ticks = ct.rad_to_ticks(position_rad)
        torque_on = bool(self.get("torque_enable"))
        if drive_nm is not None:
            pwm, current = energy.drive(drive_nm if torque_on else 0.0, velocity_rad_s, self.spec, self.supply_v)
            effort, current = float(pwm), float(current)
        else:
            effort = 0.0
            if torque_on:
                err = goal - ticks
                effort = max(-1.0, min(1.0, err * self.get("position_p_gain") / 128 / 885))
            current = effort * self.model.stall_current_a + load_nm / self.model.stall_torque_nm * self.model.stall_current_a
        amps = abs(current) + (hw.SERVO_IDLE_CURRENT_A if torque_on else 0.0)
        if self.forced_temperature_c is not None:
            self.temperature_c = self.forced_temperature_c
        else:
            self.temperature_c += dt * (HEAT_C_PER_A2_S * amps * amps - (self.temperature_c - AMBIENT_C) / THERMAL_TAU_S)
        self.set("present_position", ticks)
        self.set("present_velocity", int(round(velocity_rad_s / ct.RAD_S_PER_VELOCITY_UNIT)))
        self.set("present_current", int(round(current / ct.AMPS_PER_CURRENT_UNIT)))
        self.set("present_pwm", int(round(effort * 885)))
        self.set("velocity_trajectory", self.get("present_velocity"))
        self.set("position_trajectory", goal if torque_on else ticks)
        self.set("present_input_voltage", int(round(self.supply_v * 10)))
        self.set("present_temperature", int(round(self.temperature_c)))
        moving = abs(velocity_rad_s) > self.get("moving_threshold") * ct.RAD_S_PER_VELOCITY_UNIT
        self.set("moving", int(moving))
        self.set("realtime_tick", int(time.monotonic() * 1000) % 32768)
        self.update_errors()

    def check_write(self, address: int, data: bytes) -> int:
        """0 if writing `data` at `address` is allowed, else the Protocol 2.0 error number."""
        end = address + len(data)
        a = address
        while a < end:
            r = self.model.register_at(a)
            if r is None:
                return p2.ERR_ACCESS
            if not r.writable:
                return p2.ERR_ACCESS
            if a + r.size > end:
                return p2.ERR_DATA_LENGTH
            if r.eeprom and self.get("torque_enable"):
                return p2.ERR_ACCESS
            if r.name == "torque_enable" and data[a - address] and self.hardware_error & self.get("shutdown"):
                return p2.ERR_RESULT_FAIL  # only a reboot re-enables torque after a shutdown
            if r.name == "goal_position" and self.get("operating_mode") == 3:
                value = int.from_bytes(data[a - address:a - address + 4], "little", signed=True)
                if not self.get("min_position_limit") <= value <= self.get("max_position_limit"):
                    return p2.ERR_DATA_LIMIT
            a += r.size
        return 0

    def write(self, address: int, data: bytes) -> None:
        self.memory[address:address + len(data)] = data


@dataclass
class ServoFaults:
    """Faults injected on command; counts of -1 mean "until cleared"."""

    drop: dict[int, int] = field(default_factory=dict)  # id -> replies to drop
    corrupt: dict[int, int] = field(default_factory=dict)  # id -> replies to corrupt
    garbage_bytes: int = 0  # noise written before the next reply


class ServoBusEmulator:
    """A bus of emulated servos (default: DyRET's 12, ids 0..11) fed by a PhysicalState."""

    def __init__(self, state: PhysicalState | None = None, ids=range(12), models: dict[int, ct.ServoModel] | None = None,
                 seed: int = 0) -> None:
        self.state = state or StillRobot()
        self.servos: dict[int, EmulatedServo] = {
            i: EmulatedServo(i, (models or {}).get(i) or ct.expected_model(i)) for i in ids
        }
        self.faults = ServoFaults()
        self.crc_errors = 0
        self._rng = random.Random(seed)
        self._last_update: float | None = None
        self._lock = threading.Lock()
        self._push_goals(time.monotonic())

    # --- physics ------------------------------------------------------------------------------
    def _ordered(self):
        return [self.servos.get(i) for i in range(12)]

    def _push_goals(self, now: float) -> None:
        servos = self._ordered()
        self.state.command_joints(now, [s.goal_rad() if s else None for s in servos],
                                  [s.speed_cap_rad_s() if s else 0.0 for s in servos])

    def update(self, now: float | None = None) -> None:
        """Refresh every servo's present values from the physical state."""
        now = time.monotonic() if now is None else now
        dt = 0.0 if self._last_update is None else max(0.0, now - self._last_update)
        self._last_update = now
        sample = self.state.joints(now)
        for i, s in self.servos.items():
            if i < 12:
                s.update_present(sample.position_rad[i], sample.velocity_rad_s[i], sample.load_nm[i], dt,
                                 None if sample.drive_nm is None else sample.drive_nm[i])
        self._push_goals(now)  # a shutdown may have just turned torque off

    # --- protocol -----------------------------------------------------------------------------
    def handle(self, raw: bytes, now: float | None = None) -> bytes:
        """Bytes the bus answers to one raw instruction packet (b"" when nobody answers)."""
        with self._lock:
            try:
                packet = p2.parse_packet(raw)
            except p2.PacketError:
                self.crc_errors += 1
                dxl_id = raw[4] if len(raw) > 4 else 0xFF
                s = self.servos.get(dxl_id)
                return self._status(s, p2.ERR_CRC) if s else b""
            self.update(now)
            replies = self._dispatch(packet)
            if any(name in ("torque_enable", "goal_position", "profile_velocity") for name in self._touched):
                self._push_goals(time.monotonic() if now is None else now)
            if replies and self.faults.garbage_bytes:
                noise = bytes(self._rng.randrange(256) for _ in range(self.faults.garbage_bytes))
                self.faults.garbage_bytes = 0
                replies.insert(0, (None, noise))
            return b"".join(self._faulted(dxl_id, data) for dxl_id, data in replies)

    def _faulted(self, dxl_id: int | None, data: bytes) -> bytes:
        if dxl_id is None:
            return data
        for table, action in ((self.faults.drop, "drop"), (self.faults.corrupt, "corrupt")):
            n = table.get(dxl_id, table.get(-1, 0))
            if n:
                key = dxl_id if dxl_id in table else -1
                if n > 0:
                    table[key] = n - 1
                if action == "drop":
                    return b""
                return data[:-1] + bytes([data[-1] ^ 0x5A])
        return data

    def _status(self, servo: EmulatedServo, error: int = 0, params: bytes = b"") -> bytes:
        return p2.build_status(servo.id, error | servo.status_error, params)

    def _dispatch(self, pk: p2.Packet) -> list[tuple[int, bytes]]:
        self._touched: set[str] = set()
        inst, prm = pk.instruction, pk.params
        broadcast = pk.dxl_id == p2.BROADCAST_ID
        targets = list(self.servos.values()) if broadcast else [s for s in [self.servos.get(pk.dxl_id)] if s]
        out: list[tuple[int, bytes]] = []

        def reply(s: EmulatedServo, error: int = 0, params: bytes = b"", level: int = 2) -> None:
            if not broadcast and s.get("status_return_level") >= level:
                out.append((s.id, self._status(s, error, params)))

        if inst == p2.INST_PING:
            for s in sorted(targets, key=lambda s: s.id):
                info = s.get("model_number").to_bytes(2, "little") + bytes([s.get("firmware_version")])
                out.append((s.id, self._status(s, 0, info)))
        elif inst == p2.INST_READ:
            for s in targets:
                if len(prm) != 4:
                    reply(s, p2.ERR_DATA_LENGTH, level=1)
                    continue
                addr, n = int.from_bytes(prm[0:2], "little"), int.from_bytes(prm[2:4], "little")
                if addr + n > MEMORY_SIZE:
                    reply(s, p2.ERR_DATA_RANGE, level=1)
                else:
                    reply(s, 0, bytes(s.memory[addr:addr + n]), level=1)
        elif inst in (p2.INST_WRITE, p2.INST_REG_WRITE):
            for s in targets:
                if len(prm) < 3:
                    reply(s, p2.ERR_DATA_LENGTH)
                    continue
                addr, data = int.from_bytes(prm[0:2], "little"), prm[2:]
                err = s.check_write(addr, data)
                if not err:
                    if inst == p2.INST_WRITE:
                        self._apply(s, addr, data)
                    else:
                        s.registered = (addr, data)
                        s.set("registered_instruction", 1)
                reply(s, err)
        elif inst == p2.INST_ACTION:
            for s in targets:
                if s.registered is None:
                    reply(s, p2.ERR_INSTRUCTION)
                    continue
                self._apply(s, *s.registered)
                s.registered = None
                s.set("registered_instruction", 0)
                reply(s)
        elif inst == p2.INST_REBOOT:
            for s in targets:
                reply(s)  # the servo answers, then restarts
                s.reboot()
                self._touched.add("torque_enable")
        elif inst == p2.INST_FACTORY_RESET:
            for s in targets:
                reply(s)
                s.factory_reset(keep_id=bool(prm) and prm[0] in (0x01, 0x02))
                self._touched.add("torque_enable")
        elif inst == p2.INST_SYNC_READ and broadcast and len(prm) >= 5:
            addr, n = int.from_bytes(prm[0:2], "little"), int.from_bytes(prm[2:4], "little")
            for i in prm[4:]:
                s = self.servos.get(i)
                if s and s.get("status_return_level") >= 1 and addr + n <= MEMORY_SIZE:
                    out.append((i, self._status(s, 0, bytes(s.memory[addr:addr + n]))))
        elif inst == p2.INST_SYNC_WRITE and broadcast and len(prm) >= 4:
            addr, n = int.from_bytes(prm[0:2], "little"), int.from_bytes(prm[2:4], "little")
            body = prm[4:]
            for k in range(0, len(body) - n, n + 1):
                s = self.servos.get(body[k])
                data = body[k + 1:k + 1 + n]
                if s and len(data) == n and not s.check_write(addr, data):
                    self._apply(s, addr, data)
        elif inst == p2.INST_BULK_READ and broadcast:
            seen = set()
            for k in range(0, len(prm) - 4, 5):
                i = prm[k]
                addr, n = int.from_bytes(prm[k + 1:k + 3], "little"), int.from_bytes(prm[k + 3:k + 5], "little")
                s = self.servos.get(i)
                if s and i not in seen and s.get("status_return_level") >= 1 and addr + n <= MEMORY_SIZE:
                    seen.add(i)
                    out.append((i, self._status(s, 0, bytes(s.memory[addr:addr + n]))))
        elif inst == p2.INST_BULK_WRITE and broadcast:
            k = 0
            while k + 5 <= len(prm):
                i = prm[k]
                addr, n = int.from_bytes(prm[k + 1:k + 3], "little"), int.from_bytes(prm[k + 3:k + 5], "little")
                data = prm[k + 5:k + 5 + n]
                s = self.servos.get(i)
                if s and len(data) == n and not s.check_write(addr, data):
                    self._apply(s, addr, data)
                k += 5 + n
        elif inst in (p2.INST_FAST_SYNC_READ, p2.INST_FAST_BULK_READ):
            pass  # MX(2.0) firmware does not implement them: no answer
        elif not broadcast:
            for s in targets:
                out.append((s.id, self._status(s, p2.ERR_INSTRUCTION)))
        return out

    def _apply(self, s: EmulatedServo, address: int, data: bytes) -> None:
        mode_before = s.get("operating_mode")
        s.write(address, data)
        end = address + len(data)
        for r in s.model.registers:
            if address <= r.address < end:
                self._touched.add(r.name)
        if "operating_mode" in self._touched and s.get("operating_mode") != mode_before:
            s.set("profile_velocity", 0)  # changing mode resets profiles (e-Manual)
            s.set("profile_acceleration", 0)

    # --- fault injection ----------------------------------------------------------------------
    def inject(self, fault: str, ids: list[int] | None = None, **kw) -> dict:
        """Inject one fault; see `FAULTS`. Returns a short description of what was done."""
        with self._lock:
            chosen = list(self.servos) if ids is None else [int(i) for i in ids]
            unknown = [i for i in chosen if i not in self.servos]
            if unknown:
                raise ValueError(f"no emulated servo with id {unknown}")
            count = int(kw.get("count", -1))
            if fault == "overheat" or fault == "temperature":
                t = float(kw.get("temperature_c", 85.0))
                for i in chosen:
                    self.servos[i].forced_temperature_c = t
            elif fault == "hardware_error":
                bits = int(kw.get("bits", int(ct.HardwareError.OVERLOAD)))
                for i in chosen:
                    self.servos[i].injected_errors |= bits
                    self.servos[i].update_errors()
            elif fault == "drop_replies":
                for i in (chosen if ids is not None else [-1]):
                    self.faults.drop[i] = count
            elif fault == "corrupt_replies":
                for i in (chosen if ids is not None else [-1]):
                    self.faults.corrupt[i] = count
            elif fault == "garbage":
                self.faults.garbage_bytes = int(kw.get("n_bytes", 16))
            elif fault == "voltage":
                for i in chosen:
                    self.servos[i].supply_v = float(kw["volts"])
            elif fault == "clear":
                self.faults = ServoFaults()
                for i in chosen:
                    if self.servos[i].forced_temperature_c is not None:
                        self.servos[i].temperature_c = AMBIENT_C + 5.0  # injected heat gone at once
                    self.servos[i].forced_temperature_c = None
                    self.servos[i].injected_errors = 0
                    self.servos[i].supply_v = hw.SUPPLY_V
            else:
                raise unknown_fault("servo", fault, FAULTS)
            return {"fault": fault, "ids": chosen}


FAULTS = ("overheat", "temperature", "hardware_error", "drop_replies", "corrupt_replies", "garbage",
          "voltage", "clear", "vanish", "reappear", "late_replies")


class ServoEmulatorServer(Served):
    """Serves a ServoBusEmulator on a PtyPort from a thread until `stop()`."""

    def __init__(self, emulator: ServoBusEmulator, port: PtyPort) -> None:
        super().__init__("servo-emulator")
        self.emulator = emulator
        self.port = port
        self.reader = p2.PacketReader()
        self._late_count, self._late_delay_s = 0, 0.0

    def close(self) -> None:
        self.port.close()

    def inject(self, fault: str, **kw) -> dict:
        if fault == "vanish":
            self.port.vanish()
            self.reader = p2.PacketReader()
            return {"fault": fault}
        if fault == "reappear":
            self.port.reappear()
            return {"fault": fault, "path": self.port.path}
        if fault == "late_replies":  # the next `count` answers arrive after `delay_s` (s)
            self._late_count, self._late_delay_s = int(kw.get("count", 1)), float(kw.get("delay_s", 0.3))
            return {"fault": fault, "count": self._late_count, "delay_s": self._late_delay_s}
        if fault == "clear":
            self._late_count = 0
        return self.emulator.inject(fault, **kw)

    def _serve(self) -> None:
        while not self._stop.is_set():
            if not self.port.present:
                time.sleep(0.01)
                continue
            data = self.port.read(0.05)
            if not data:
                continue
            self.reader.feed(data)
            for raw in self.reader.packets():
                reply = self.emulator.handle(raw)
                if reply and self._late_count:
                    self._late_count -= 1
                    threading.Timer(self._late_delay_s, self.port.write, (reply,)).start()
                else:
                    self.port.write(reply)
