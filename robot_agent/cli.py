"""The robot agent on the tethered PC. `probe` checks the devices named in robot.toml.

`dyret robot probe --config robot.toml` reports which servos answer (model, temperature, voltage),
whether the actuator board negotiates and reports, the AHRS id and measured rate, and whether the
motion capture delivers poses. Exit status 0 when everything answered, 1 otherwise.
"""

from __future__ import annotations

import json

EXAMPLES = """examples:
  dyret robot probe --config deploy/robot.toml
  dyret robot probe --config robot.toml --json
"""

ACTIONS = ("probe", "run")


def configure(parser) -> None:
    parser.add_argument("action", nargs="?", default="run", choices=ACTIONS, help="what to do")
    parser.add_argument("--config", default="robot.toml", help="robot configuration (TOML)")
    parser.add_argument("--json", action="store_true", help="print the probe report as one JSON object")
    parser.add_argument("--skip", default="", help="comma-separated devices not to probe (servos, actuators, ahrs, mocap)")


def run(args) -> int:
    if args.action != "probe":
        print(f"dyret robot {args.action}: not yet available (only `dyret robot probe` is implemented so far)")
        return 2
    from robot_agent.config import ConfigError, load_device_config
    from robot_agent.probe import probe_devices, render

    try:
        cfg = load_device_config(args.config)
    except ConfigError as e:
        print(f"dyret robot probe: {e}")
        return 2
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    report = probe_devices(cfg, skip)
    print(json.dumps(report) if args.json else render(report))
    return 0 if all(part.get("ok") for part in report.values()) else 1
