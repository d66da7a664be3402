"""Foot paths in the result (issue 14 item 5): recorded by the one walk procedure, carried by the
result as messages.FootPaths (bounded, optional, default none), from joint angles through the one
forward kinematics."""

from __future__ import annotations

import json

import msgspec
import numpy as np
import pytest

from common import bounds, foot_paths
from common import messages as M
from common.gait import gait_for
from common.kinematics import legs_fk
from common.parameters import mid_parameters
from common.walk import plan

P = mid_parameters()


def _result(foot_paths):
    return M.EvaluationResult(
        sender="sim-1", eval_id="e-1", run_id="run-1", individual_id="ind-3", agent_id="sim-1",
        agent_kind="sim", surface="A", status="ok", speed_m_per_min=4.2, stability=-0.3, duration_s=10.0,
        distance_m=0.7, parameters=P, foot_paths=foot_paths)


def _recorded(n_ticks=100, lag=0.02):
    """A recorder fed with a real gait's plan as goals and, as measured, the goals lagged and offset."""
    gait = gait_for(P)
    goals = plan(gait, n_ticks / 50.0).goals
    rec = foot_paths.FootPathRecorder(len(goals))
    for k in range(len(goals)):
        if rec.wants(k):
            rec.add((k + 1) / 50.0, goals[k], goals[max(0, k - 1)] + lag)
    return gait, goals, rec


def test_the_recorder_samples_at_the_reduced_rate_through_the_forward_kinematics():
    gait, goals, rec = _recorded()
    paths = rec.paths(gait.femur_length, gait.tibia_length)
    every = foot_paths.TICKS_PER_SAMPLE
    assert every == 2 and len(paths.t) == len(paths.commanded) == len(paths.measured) == 50
    assert paths.t[:2] == [0.02, 0.06]  # 25 Hz
    want = legs_fk(goals[::every].reshape(-1, 4, 3), gait.femur_length, gait.tibia_length).reshape(-1, 12)
    np.testing.assert_allclose(paths.commanded, want, atol=0.05)  # rounded to 0.1 mm
    err = foot_paths.error_mm(paths)
    assert set(err) == {"FL", "FR", "BR", "BL"} and all(1.0 < e < 50.0 for e in err.values()), err
    t, c, meas = foot_paths.as_arrays(msgspec.to_builtins(paths))  # the stored (plain data) form too
    assert c.shape == meas.shape == (50, 4, 3) and len(t) == 50


def test_a_non_finite_measurement_drops_its_sample_not_the_record():
    gait, goals, rec = _recorded()
    rec.angles[3, 4] = np.nan
    paths = rec.paths(gait.femur_length, gait.tibia_length)
    assert len(paths.t) == 49 and M.out_of_range(paths) is None


def test_foot_paths_round_trip_in_a_result_and_old_results_still_decode():
    gait, _, rec = _recorded()
    res = _result(rec.paths(gait.femur_length, gait.tibia_length))
    back = M.decode(M.EvaluationResult, M.encode(res))
    assert back.foot_paths == res.foot_paths and len(back.foot_paths.t) == 50
    old = json.loads(M.encode(_result(None)))  # a result from an agent that records none
    del old["foot_paths"]
    assert M.decode(M.EvaluationResult, json.dumps(old)).foot_paths is None


@pytest.mark.parametrize("field, value, why", [
    ("commanded", [[1e9] + [0.0] * 11], "commanded"),
    ("measured", [[float("nan")] * 12], "measured"),
    ("measured", [[0.0] * 11], "measured"),
])
def test_out_of_range_foot_paths_are_refused_by_name(field, value, why):
    fp = {"t": [0.1], "commanded": [[0.0] * 12], "measured": [[0.0] * 12], field: value}
    res = msgspec.to_builtins(_result(None))
    res["foot_paths"] = fp
    payload = msgspec.msgpack.encode(res)  # MessagePack can carry NaN; the decoder refuses it
    with pytest.raises(M.MessageError, match=why):
        M.decode(M.EvaluationResult, payload, M.ENCODING_MSGPACK)


def test_foot_paths_with_rows_missing_are_refused():
    res = msgspec.to_builtins(_result(None))
    res["foot_paths"] = {"t": [0.1, 0.2], "commanded": [[0.0] * 12] * 2, "measured": [[0.0] * 12]}
    with pytest.raises(M.MessageError, match="one row per sample"):
        M.decode(M.EvaluationResult, json.dumps(res))


def test_the_bounds_are_physical_and_in_the_schema():
    assert 500 < bounds.FOOT_REACH_MAX_MM < 5000
    assert bounds.FOOT_PATH_MAX_SAMPLES >= bounds.EVAL_DURATION_MAX_S * foot_paths.SAMPLE_HZ
    schema = json.dumps(M.json_schemas()["EvaluationResult"])
    assert "FootPaths" in schema and "foot coordinate in its hip frame, mm" in schema
