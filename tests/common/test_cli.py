"""The `dyret` command line: help lists every subcommand, unknown subcommands fail clearly."""

from __future__ import annotations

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
