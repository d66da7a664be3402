"""Serve every device emulator (servos, leg actuators, AHRS, motion capture) until stopped: the
emulator host of testbed.host, the same one `dyret robot --emulate` runs its agent on.

Prints one JSON line {"servos": PATH, "actuators": PATH, "ahrs": PATH, "mocap": ENDPOINT}; the
paths are symlinks to pseudo-terminals, the endpoint a loopback UDP NatNet server (or with
--mocap-protocol qualisys a QTM RT server on TCP). Faults are injected by writing JSON lines to
stdin, e.g. {"device": "servos", "fault": "overheat", "ids": [3]}; --body adds the "body"
pseudo-device, --physics drives the emulators from the MuJoCo model.
"""

from __future__ import annotations

from testbed.host import add_arguments, serve

EXAMPLES = """examples:
  dyret emulate
  dyret emulate --dir /tmp/dyret-dev --devices servos,ahrs
  dyret emulate --mocap-protocol qualisys --qtm-body dyret
  echo '{"device": "servos", "fault": "hardware_error", "ids": [4], "bits": 32}' | dyret emulate
"""


def configure(parser) -> None:
    add_arguments(parser)


def run(args) -> int:
    return serve(args)
