"""`dyret sim --evaluate` as a subprocess: one JSON object on stdout, named errors on bad input."""

import json
import subprocess
import sys

import pytest

from common.parameters import mid_parameters

KEYS = {"status", "speed_m_per_min", "stability", "duration_s", "distance_m"}


def _dyret(*args):
    return subprocess.run([sys.executable, "-m", "dyret.cli", "sim", *args], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.slow
def test_evaluate_mid_prints_one_json_object():
    r = _dyret("--evaluate", "mid", "--surface", "A", "--seed", "1")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1
    out = json.loads(lines[0])
    assert KEYS <= set(out) and out["status"] == "ok" and out["speed_m_per_min"] > 3
    assert out["surface_parameters"]["name"] == "A"


@pytest.mark.slow
def test_evaluate_params_file_on_a_soft_surface(tmp_path):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(mid_parameters() | {"frequency": 0.5}))
    r = _dyret("--evaluate", str(p), "--surface", "B", "--seed", "2", "--duration", "3")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert KEYS <= set(out) and out["duration_s"] == pytest.approx(3.0)


@pytest.mark.slow
@pytest.mark.parametrize("content, name", [
    (lambda p: p | {"tibia_length": 500}, "tibia_length"),
    (lambda p: {k: v for k, v in p.items() if k != "wag_phase"}, "wag_phase"),
    (lambda p: p | {"bogus": 1}, "bogus"),
])
def test_bad_parameters_fail_naming_the_parameter(tmp_path, content, name):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(content(mid_parameters())))
    r = _dyret("--evaluate", str(p))
    assert r.returncode != 0 and name in r.stderr and r.stdout == ""


@pytest.mark.slow
def test_unreadable_file_and_unknown_surface_fail_clearly(tmp_path):
    p = tmp_path / "p.json"
    p.write_text("{not json")
    r = _dyret("--evaluate", str(p))
    assert r.returncode != 0 and "cannot read parameters" in r.stderr
    r = _dyret("--evaluate", "mid", "--surface", "Q")
    assert r.returncode != 0 and "unknown surface 'Q'" in r.stderr


@pytest.mark.slow
def test_threads_are_refused_with_slow_reconfiguration_or_below_one():
    r = _dyret("--threads", "2", "--reconfigure", "slow", "--evaluate", "mid")
    assert r.returncode == 2 and "--reconfigure fast" in r.stderr and r.stdout == ""
    r = _dyret("--threads", "0", "--evaluate", "mid")
    assert r.returncode == 2 and "--threads must be >= 1" in r.stderr
