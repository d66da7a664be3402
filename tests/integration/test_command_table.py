"""The one command table (common.commands): every cmd/* key has its message type and a handler in
both evaluating cores, and the cores are handed typed messages, never bytes."""

import inspect

import pytest

from common import commands, keys
from common import messages as m
from robot_agent.core import RobotCore
from sim_agent.core import SimCore


def test_the_table_covers_every_command_key_with_its_message_type():
    assert tuple(commands.COMMANDS) == keys.COMMANDS
    for name, command in commands.COMMANDS.items():
        assert command.message_type is m.COMMAND_TYPES[name]


@pytest.mark.parametrize("core_type", [RobotCore, SimCore])
def test_both_cores_implement_every_command_with_a_typed_message(core_type):
    assert not hasattr(core_type, "command")  # no bytes entry point left
    for command in commands.COMMANDS.values():
        handler = getattr(core_type, command.method)
        params = list(inspect.signature(handler).parameters)
        assert params == ["self", "msg"], (command.name, params)


def test_bad_payloads_and_unknown_commands_never_reach_the_core():
    core = SimCore("sim-table", "A")
    called = []
    core.cmd_morphology = lambda msg: called.append(msg)
    try:
        bad = commands.run(core, "morphology", b'{"schema": "dyret.MorphologyCommand/v1", "femur_length": 99}')
        assert not bad.ok and bad.error and bad.sender == "sim-table"
        assert not commands.run(core, "fly", b"").ok
        wrong = commands.dispatch(core, "morphology", m.SimpleCommand())
        assert not wrong.ok and "MorphologyCommand" in wrong.error
        assert called == []
    finally:
        core.close()
