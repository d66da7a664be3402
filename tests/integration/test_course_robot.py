"""`dyret course --agent ID` on the hardware-in-the-loop robot agent (`dyret robot --emulate
--physics`: the unchanged robot agent on emulated devices driven by MuJoCo, here on surface B):
the archive comes from simulated runs on A and B, the decisions from the robot's own telemetry
every window; the course spec is the log's only, the operator's marks (lines on stdin) too; an
e-stop ends the course with what was walked."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from common import keys
from common import messages as m
from common.edge.bus import request
from common.status import WALKING

from tests.procs import hil_robot
from tests.waiting import wait_until

pytest.importorskip("mujoco")
pytest.importorskip("matplotlib")

pytestmark = pytest.mark.slow  # a robot agent on emulated hardware walking a course


def dyret(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "dyret.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, **kw)


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("course-hil")
    for seed, s in ((1, "A"), (2, "B")):  # two seeds: the picks' legs differ, so a switch drives them
        p = dyret("evolve", "--surface", s, "--population", "4", "--generations", "1", "--agents", "1", "--no-rrd",
                  "--no-report", "--duration", "2", "--seed", seed, "--out", root / "exp" / s,
                  "--run-id", f"course-hil-{s.lower()}")
        assert p.returncode == 0, p.stdout + p.stderr
    assert dyret("archive", "build", root / "exp", "--out", root / "archive.sqlite").returncode == 0
    return root / "archive.sqlite"


def test_a_course_walked_on_the_hil_robot_decides_from_its_own_telemetry(bus, archive, tmp_path):
    flags = ["--connect", bus.endpoint, "--no-multicast-scouting"]
    with hil_robot(bus, "hil-course", surface="B"):
        run = tmp_path / "run"
        p = dyret("course", "--agent", "hil-course", "--course", "A:0.6,B:0.6", "--archive", archive,
                  "--window-s", "1.5", "--max-s", "90", "--mark-boundaries", "--out", run, *flags, input="\n")
        assert p.returncode == 0, p.stdout + p.stderr
    timeline = json.loads((run / "timeline.json").read_text())
    rows, summary = timeline["rows"], timeline["summary"]
    assert summary["status"] == "finished" and summary["distance_m"] >= 1.2  # the course's length, by motion capture
    assert timeline["agent"] == "hil-course" and len(timeline["marks"]) == 1
    assert len(rows) >= 3 and all(r["segment"] == 1 for r in rows)  # the operator marked one boundary at once
    picks = {r["individual"] for r in rows}
    assert picks <= {r["next"] for r in rows} | {rows[0]["individual"]} and rows[0]["individual"].startswith("A:")
    assert all(r["sensed"] in ("A", "B", "unknown") and r["distance"] >= 0 for r in rows)  # every window described
    assert all(0.8 <= r["t1_s"] - r["t0_s"] <= 3.0 for r in rows)  # whole periods near 1.5 s
    for s in timeline["switches"]:  # each switch waited for the legs, if they changed
        assert s["reconfigure_s"] is not None and s["reconfigure_s"] >= 0
    assert (run / "course.png").stat().st_size > 10_000 and (run / "course.rrd").stat().st_size > 1_000


def test_an_estop_during_the_course_ends_it_with_what_was_walked(bus, archive, tmp_path):
    flags = ["--connect", bus.endpoint, "--no-multicast-scouting"]
    with hil_robot(bus, "hil-course-stop", surface="A"):
        client = bus.connect()
        run = tmp_path / "run"
        course = subprocess.Popen([sys.executable, "-m", "dyret.cli", "course", "--agent", "hil-course-stop",
                                   "--course", "A:20", "--archive", str(archive), "--window-s", "1.0", "--no-rrd",
                                   "--out", str(run), *flags], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            wait_until(lambda: request(client, keys.state("hil-course-stop"), None, m.AgentState).state == WALKING,
                       60.0, 0.1)
            stop = dyret("operator", "estop", "--agent", "hil-course-stop", *flags, timeout=60)
            assert stop.returncode == 0, stop.stderr
            out, err = course.communicate(timeout=60)
        finally:
            if course.poll() is None:
                course.kill()
    assert course.returncode == 1, out + err
    assert "ended before the course did: estopped" in err and "Traceback" not in err
    timeline = json.loads((run / "timeline.json").read_text())
    assert timeline["summary"]["status"].startswith("estopped") and timeline["summary"]["distance_m"] < 20
