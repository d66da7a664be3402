"""Probe each configured device once and report what answered (used by `dyret robot probe`)."""

from __future__ import annotations

from robot_agent.agent_config import DeviceConfig
from robot_agent.devices.actuators.board import ActuatorBoard, ActuatorBoardError
from robot_agent.devices.ahrs.driver import Ahrs, AhrsError
from robot_agent.devices.mocap import registry as mocap_registry
from robot_agent.devices.servos import control_table as ct
from robot_agent.devices.servos.bus import ServoBus, ServoBusError


def probe_servos(cfg) -> dict:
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
    """The mocap protocol's own probe (robot_agent.devices.mocap.registry)."""
    return mocap_registry.protocol(cfg.source).probe(cfg)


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
