"""Every simulated evaluation result carries the terrain descriptor (common.terrain), and it tells
the soft surface from the hard one: real MuJoCo walks of a few seconds."""

from __future__ import annotations

import time

from common import messages as m
from common import walk
from common.parameters import mid_parameters
from sim_agent import model, runner, surfaces


def test_a_simulated_evaluation_result_carries_the_descriptor_and_soft_ground_sinks():
    limits = m.EvaluationLimits(distance_m=2.0, duration_s=3.0)
    hard = runner.evaluate(model.build(surfaces.get_surface("A")), mid_parameters(), limits=limits, seed=1)
    soft = runner.evaluate(model.build(surfaces.get_surface("B")), mid_parameters(), limits=limits, seed=1)
    assert hard.terrain is not None and soft.terrain is not None
    assert soft.terrain.sinkage_mm > hard.terrain.sinkage_mm  # the soft surface lets the body down
    req = m.EvaluationRequest(sender="opt", eval_id="e1", run_id="r1", individual_id="i1",
                              parameters=mid_parameters())
    res = walk.result_for(req, hard, agent_id="sim-1", agent_kind="sim", surface="A", started_at=time.time())
    back = m.decode(m.EvaluationResult, m.encode(res))
    assert back.terrain == hard.terrain
