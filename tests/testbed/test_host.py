"""The emulator host as the robot agent sees it: every motion-capture protocol it serves reaches the
agent's own source through the device tables it gives (testbed.host.device_tables ->
robot_agent.agent_config.with_endpoints -> the mocap registry), in a real subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from robot_agent.agent_config import config_from_dict, with_endpoints
from robot_agent.devices.mocap import registry
from testbed.host import MOCAP_EMULATORS
from testbed.launcher import EmulatorError, EmulatorProcess
from tests.waiting import wait_until

pytestmark = pytest.mark.timeout(90)

# a lab's [mocap] table: none of it reaches an emulator on loopback
LAB_MOCAP = {"source": "natnet", "server": "udp/192.168.1.10:1510", "rigid_body_id": 3,
             "local_address": "192.168.1.20"}


@pytest.mark.slow
@pytest.mark.parametrize("protocol", sorted(MOCAP_EMULATORS))
def test_every_emulated_protocol_reaches_the_agents_source(protocol):
    assert protocol in registry.PROTOCOLS  # an emulator serves a protocol the agent reads
    with EmulatorProcess(devices=("mocap",), mocap_protocol=protocol) as emu:
        cfg = with_endpoints(config_from_dict({"mocap": LAB_MOCAP}), emu.tables)
        mocap = cfg.devices.mocap
        assert mocap.source == protocol and mocap.server == emu.paths["mocap"]
        assert mocap.local_address == "" and (protocol != "natnet" or mocap.rigid_body_id == 1)
        src = registry.protocol(mocap.source).open(mocap, None)
        src.start()
        try:
            wait_until(lambda: src.latest() is not None, 10.0, what=f"a pose from the {protocol} emulator")
            assert src.latest().position_m[2] > 0.3  # the still robot stands
            assert src.drain()  # the agent's recording source keeps every pose
        finally:
            src.stop()


def test_the_serial_devices_keep_their_other_keys():
    with EmulatorProcess(devices=("servos", "ahrs")) as emu:
        cfg = with_endpoints(config_from_dict({"servos": {"latency_timer_ms": 100, "baudrate": 57600},
                                               "actuators": {"port": "/dev/lab-board"}}), emu.tables)
        d = cfg.devices
        assert (d.servos.port, d.servos.latency_timer_ms, d.servos.baudrate) == (emu.paths["servos"], 100.0, 57600)
        assert d.ahrs.port == emu.paths["ahrs"] and d.actuators.port == "/dev/lab-board"  # not emulated: as configured
    assert not os.path.exists(emu.directory)  # the links' directory it made is gone with it


def test_a_given_directory_is_left_where_it_was(tmp_path):
    with EmulatorProcess(devices=("ahrs",), directory=str(tmp_path / "links")) as emu:
        assert os.path.exists(emu.paths["ahrs"])
    assert (tmp_path / "links").is_dir()


@pytest.mark.slow
def test_the_body_device_is_an_option_of_the_one_host():
    with EmulatorProcess(devices=("ahrs",)) as plain:
        with pytest.raises(EmulatorError, match="device 'body' is not running; running: ahrs"):
            plain.inject("body", "inspect")
    with EmulatorProcess(devices=("ahrs",), body=True) as emu:
        assert emu.inject("body", "inspect")["goals"] == [None] * 12
        assert emu.inject("body", "tilt", roll_deg=80)["fault"] == "tilt"
        with pytest.raises(EmulatorError, match="unknown body fault"):
            emu.inject("body", "levitate")


@pytest.mark.slow
def test_the_emulator_host_ends_with_its_parent_even_when_that_is_sigkilled():
    """An EmulatorProcess's host never outlives the process that started it (no orphaned emulators
    holding pseudo-terminals after a killed test or agent)."""
    code = ("from testbed.launcher import EmulatorProcess; import time; "
            "e = EmulatorProcess(); print(e.proc.pid, flush=True); time.sleep(60)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    host = int(parent.stdout.readline())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(10)

    def gone():
        try:
            os.kill(host, 0)
        except ProcessLookupError:
            return True
        return False

    try:
        wait_until(gone, 10, what="the emulator host to end with its parent")
    finally:
        if not gone():
            os.kill(host, signal.SIGKILL)
