"""The `dyret` command line: help lists every subcommand, unknown subcommands fail clearly."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from dyret import cli


def dyret(*args):
    return subprocess.run([sys.executable, "-m", "dyret.cli", *args], capture_output=True, text=True, timeout=60)


def test_help_lists_every_subcommand():
    out = dyret("--help")
    assert out.returncode == 0, out.stderr
    for name, (_, help_text, _) in cli.SUBCOMMANDS.items():
        assert name in out.stdout, name
        assert help_text.split()[0] in out.stdout
    expected = {"evolve", "sim", "robot", "optimize", "operator", "view", "router", "status", "export",
                "report", "experiment", "replay", "schema", "emulate"}
    assert expected <= set(cli.SUBCOMMANDS)


@pytest.mark.parametrize("name", sorted(cli.SUBCOMMANDS))
def test_each_option_states_its_default_once_and_never_as_none(name):
    try:
        _, parser = cli.subcommand_parser(name)
    except SystemExit as e:  # an optional extra not installed here
        pytest.skip(str(e))
    formatter = parser._get_formatter()  # noqa: SLF001 - each option's help, as --help shows it
    for action in parser._actions:  # noqa: SLF001
        if not action.help or action.help is argparse.SUPPRESS:
            continue
        text = formatter._expand_help(action)  # noqa: SLF001 - argparse's own expansion of %(default)s
        assert text.count("(default") <= 1, (action.option_strings, text)
        assert "(default: None)" not in text and "(default: False)" not in text, (action.option_strings, text)
        if action.default is not None and action.default is not False and action.default is not argparse.SUPPRESS \
                and "(default" not in action.help and action.option_strings:
            assert f"(default: {action.default})" in text, (action.option_strings, text)  # a real one is said


def test_unknown_subcommand_fails_with_clear_message():
    out = dyret("nonsense")
    assert out.returncode != 0
    assert "nonsense" in out.stderr and "unknown subcommand" in out.stderr
    assert "evolve" in out.stderr  # says what the choices are


def test_no_subcommand_prints_help_and_fails():
    out = dyret()
    assert out.returncode != 0
    assert "schema" in out.stdout


def test_unknown_option_fails():
    out = dyret("--frobnicate")
    assert out.returncode != 0 and "frobnicate" in out.stderr


def test_version():
    out = dyret("--version")
    assert out.returncode == 0 and out.stdout.startswith("dyret ")


def test_subcommand_help_in_process(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["schema", "--help"])
    assert e.value.code == 0
    assert "--message" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        cli.main(["nonsense"])
    assert e.value.code != 0


def test_console_script_installed():
    from pathlib import Path

    script = Path(sys.executable).parent / "dyret"
    if not script.exists():
        pytest.skip("the dyret console script is not installed in this environment")
    out = subprocess.run([str(script), "nonsense"], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "unknown subcommand" in out.stderr
