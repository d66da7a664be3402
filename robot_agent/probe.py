"""Probe each configured device once and report what answered (used by `dyret robot probe`)."""

from __future__ import annotations

import time

from .config import DeviceConfig


def probe_servos(cfg) -> dict:
    from robot_agent.devices.servos.bus import ServoBus, ServoBusError
    from robot_agent.devices.servos import control_table as ct

    bus = ServoBus(cfg.port, cfg.baudrate, retries=1, latency_timer_ms=cfg.latency_timer_ms)
    try:
        bus.open()
        found = bus.scan()
        servos = {}
        for i, model in found.items():
            if model is None:
                servos[i] = {"answered": False}
                continue
            entry = {"answered": True, "model": ct.MODELS[model].name if model in ct.MODELS else f"model {model}",
                     "expected": bus.models[i].name}
            entry["model_ok"] = model == bus.models[i].number
            try:
                entry["temperature_c"] = bus.read_register(i, "present_temperature")
                entry["voltage_v"] = bus.read_register(i, "present_input_voltage") / 10
                entry["hardware_error"] = ct.HardwareError(bus.read_register(i, "hardware_error_status")).describe()
            except ServoBusError as e:
                entry["error"] = str(e)
            servos[i] = entry
        ok = all(s.get("answered") and s.get("model_ok") for s in servos.values())
        return {"ok": ok, "port": cfg.port, "servos": servos}
    except ServoBusError as e:
        return {"ok": False, "port": cfg.port, "error": str(e)}
    finally:
        bus.close(torque_off=False)


def probe_actuators(cfg) -> dict:
    from robot_agent.devices.actuators.board import ActuatorBoard, ActuatorBoardError

    board = ActuatorBoard(cfg.port, cfg.baudrate)
    try:
        board.open()
        board.wait_connected(3.0)
        s = board.state
        return {"ok": True, "port": cfg.port, "lengths_mm": [round(v, 2) for v in s.position_mm], "status": list(s.status)}
    except ActuatorBoardError as e:
        return {"ok": False, "port": cfg.port, "error": str(e)}
    finally:
        board.close()


def probe_ahrs(cfg) -> dict:
    from robot_agent.devices.ahrs.driver import Ahrs, AhrsError

    ahrs = Ahrs(cfg.port, cfg.baudrate, cfg.rate_hz)
    try:
        ahrs.open()
        rate = ahrs.measure_rate(0.5)
        ok = rate >= 0.8 * cfg.rate_hz
        return {"ok": ok, "port": cfg.port, "device_id": f"{ahrs.device_id:08X}", "product": ahrs.product_code,
                "rate_hz": round(rate, 1), "expected_hz": cfg.rate_hz}
    except AhrsError as e:
        return {"ok": False, "port": cfg.port, "error": str(e)}
    finally:
        ahrs.close()


def probe_mocap(cfg) -> dict:
    if cfg.source == "none":
        return {"ok": True, "source": "none"}
    if cfg.source not in ("natnet", "qualisys"):
        return {"ok": False, "source": cfg.source,
                "error": f"probe reads natnet and qualisys servers, not {cfg.source} (check that one with `dyret view`)"}
    from robot_agent.devices.mocap.sources import NatNetSource, QualisysError, QualisysSource

    try:
        if cfg.source == "natnet":
            src = NatNetSource.from_endpoint(cfg.server, cfg.rigid_body_id, cfg.local_address)
        else:
            src = QualisysSource.from_endpoint(cfg.server, cfg.body_name, cfg.body_index)
    except ValueError as e:  # an address that cannot be resolved or reached
        return {"ok": False, "source": cfg.source, "server": cfg.server, "error": str(e)}
    try:
        src.start()
    except QualisysError as e:  # QTM answered but has no such body
        return {"ok": False, "source": cfg.source, "server": cfg.server, "error": str(e)}
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0 and src.frames < 20:
            time.sleep(0.01)
        rate = src.frames / (time.monotonic() - t0)
        pose = src.latest()
        out = {"ok": pose is not None, "source": cfg.source, "server": cfg.server,
               "rate_hz": round(rate, 1), "position_m": list(pose.position_m) if pose else None}
        if cfg.source == "natnet":
            out.update(server_name=src.server_name, local_endpoint="%s:%d" % src.local_endpoint,
                       send_errors=src.send_errors, foreign_frames=src.foreign_frames)
        if pose is None:
            out["error"] = "no pose within 1 s: is the server streaming, and is the body tracked?"
            if src.last_error:
                out["error"] += f" ({src.last_error})"
        return out
    finally:
        src.stop()


def probe_devices(cfg: DeviceConfig, skip=frozenset()) -> dict:
    report = {}
    for name, fn in (("servos", probe_servos), ("actuators", probe_actuators), ("ahrs", probe_ahrs), ("mocap", probe_mocap)):
        if name not in skip:
            report[name] = fn(getattr(cfg, name))
    return report


def render(report: dict) -> str:
    lines = []
    for name, part in report.items():
        lines.append(f"{name}: {'OK' if part.get('ok') else 'FAIL'}" + (f"  ({part['error']})" if "error" in part else ""))
        if name == "servos" and "servos" in part:
            for i, s in part["servos"].items():
                if not s["answered"]:
                    lines.append(f"  id {i:2}: no answer")
                else:
                    lines.append(f"  id {i:2}: {s['model']:<12} {s.get('temperature_c', '?')} C  {s.get('voltage_v', '?')} V"
                                 + ("" if s["model_ok"] else f"  (expected {s['expected']})")
                                 + (f"  hardware error: {s['hardware_error']}" if s.get("hardware_error", "none") != "none" else ""))
        else:
            for k, v in part.items():
                if k not in ("ok", "error"):
                    lines.append(f"  {k}: {v}")
    return "\n".join(lines)
