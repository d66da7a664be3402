"""S9 as pure functions on real walks: honest results (real MuJoCo walks on surfaces A-D, random
gaits and seeds, full and reduced traces) pass common.result_check, lies do not; and the speed
ceiling follows from the hardware."""

from __future__ import annotations

import numpy as np
import pytest

from common import hardware as hw
from common import messages as m
from common.fitness import FOOT_SPEED_MAX_M_PER_MIN, SPEED_MAX_M_PER_MIN
from common.parameters import PARAMETERS, mid_parameters
from common.result_check import job_contradiction, traces_contradiction
from common.traces import for_request

pytestmark = pytest.mark.security
pytest.importorskip("mujoco")
from sim_agent.core import SimCore  # noqa: E402

_CORES: dict[str, SimCore] = {}


def _walk(surface: str, seed: int, duration_s: float, distance_m: float) -> m.EvaluationResult:
    core = _CORES.setdefault(surface, SimCore("sim-check", surface))
    rng = np.random.default_rng(seed)
    params = {p.name: float(rng.uniform(p.low, p.high)) for p in PARAMETERS} if seed else mid_parameters()
    req = m.EvaluationRequest(eval_id=f"e-{seed}", run_id="r", individual_id=f"i-{seed}", parameters=params,
                              surface=surface, seed=seed,
                              limits=m.EvaluationLimits(distance_m=distance_m, duration_s=duration_s))
    return core.evaluate(req, lambda *a: None, lambda: False)


def _honest_walks_pass(surface: str, seeds, duration_s: float, distance_m: float) -> int:
    checked = 0
    for seed in seeds:
        result = _walk(surface, seed, duration_s, distance_m)
        assert job_contradiction(result, kind="sim", agent_surface=surface, job_surface=surface) == ""
        for mode in ("full", "reduced"):
            sent = m.EvaluationResult(**{f: getattr(result, f) for f in m.EvaluationResult.__struct_fields__
                                         if f != "schema"})
            sent.traces = for_request(result.traces, mode)
            assert traces_contradiction(sent, mode) == "", (surface, seed, mode)
        checked += result.status == "ok"
    return checked


@pytest.mark.parametrize("surface", "ABCD")
def test_honest_full_and_reduced_results_pass(surface):
    """A few walks per surface, to the duration and stopped at a distance (fewer samples)."""
    ok = _honest_walks_pass(surface, range(3), 6.0, 50.0) + _honest_walks_pass(surface, range(3, 5), 20.0, 1.0)
    assert ok >= 3  # most random gaits walk


@pytest.mark.slow
@pytest.mark.parametrize("surface", "ABCD")
def test_no_false_refusals_over_many_seeds(surface):
    """30 random gaits per surface, to the duration and stopped at a distance: the allowances were
    measured on 809 walks; this keeps a sample of them in every run."""
    ok = (_honest_walks_pass(surface, range(100, 115), 20.0, 50.0)
          + _honest_walks_pass(surface, range(200, 215), 20.0, 1.0))
    assert ok >= 20


@pytest.mark.parametrize("mode", ["full", "reduced"])
def test_numbers_the_traces_contradict_are_refused(mode):
    honest = _walk("A", 0, 6.0, 50.0)
    assert honest.status == "ok"
    honest.traces = for_request(honest.traces, mode)
    for changes in ({"speed_m_per_min": honest.speed_m_per_min * 1.2 + 0.5}, {"stability": 0.0},
                    {"speed_m_per_min": 400.0, "stability": 0.0}, {"traces": None}):
        lie = m.EvaluationResult(**{f: getattr(honest, f) for f in m.EvaluationResult.__struct_fields__
                                    if f != "schema"} | changes)
        assert traces_contradiction(lie, mode), changes
    assert traces_contradiction(honest, "none" if mode == "full" else mode) == ""


def test_a_result_must_answer_its_job():
    r = _walk("B", 0, 2.0, 50.0)
    assert job_contradiction(r, kind="sim", agent_surface="B", job_surface="B") == ""
    assert "surface" in job_contradiction(r, kind="sim", agent_surface="A", job_surface="A")
    assert "agent_kind" in job_contradiction(r, kind="robot", agent_surface="B", job_surface="B")
    r.surface = "=HYPERLINK(\"x\")"
    assert "not a surface name" in job_contradiction(r, kind="sim", agent_surface="B", job_surface="B")
    r.surface = None  # a robot not told its surface may answer with none or with the job's
    assert job_contradiction(r, kind="sim", agent_surface=None, job_surface="B") == ""


def test_the_speed_ceiling_follows_from_the_hardware():
    """The fastest planar foot speed relative to the hip at the servos' no-load speeds, legs at their
    longest: the coxa's sideways sweep and the femur and tibia's forward one, at right angles."""
    rates = {j: hw.JOINT_SERVO[j].no_load_speed_rad_s for j in hw.JOINTS}
    lf, lt = hw.FEMUR_MIN_MM + hw.FEMUR_EXTENSION_MM[1], hw.TIBIA_MIN_MM + hw.TIBIA_EXTENSION_MM[1]
    sideways = rates["coxa"] * (hw.COXA_TO_FEMUR_MM + lf + lt)
    forward = rates["femur"] * (lf + lt) + rates["tibia"] * lt
    assert FOOT_SPEED_MAX_M_PER_MIN == pytest.approx(np.hypot(sideways, forward) * 60 / 1000, rel=1e-6)
    assert FOOT_SPEED_MAX_M_PER_MIN < SPEED_MAX_M_PER_MIN < 599.0
    schema = m.json_schemas()["EvaluationResult"]
    speed = schema["$defs"]["EvaluationResult"]["properties"]["speed_m_per_min"] if "$defs" in schema else None
    assert speed is not None and speed["maximum"] == SPEED_MAX_M_PER_MIN and "no-load speed" in speed["description"]


def test_the_refused_count_is_in_the_run_status_and_old_statuses_still_decode():
    old = b'{"schema": "dyret.RunStatus/v1", "run_id": "r1", "state": "running"}'
    assert m.decode(m.RunStatus, old).refused_results == 0
    assert m.decode(m.RunStatus, m.encode(m.RunStatus(run_id="r1", state="running", refused_results=3))).refused_results == 3
