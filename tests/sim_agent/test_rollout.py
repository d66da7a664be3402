"""The walk as MuJoCo rollouts (runner.RunConfig.rollout) gives the tick-by-tick walk's result bit
for bit: status, speed, stability, stop, steps, traces, foot paths and terrain descriptor."""

import dataclasses

import mujoco
from mujoco import rollout
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.messages import EvaluationLimits
from common.parameters import N_PARAMETERS, to_parameters
from sim_agent import model, runner


def both(sim, parameters, seed=0, limits=EvaluationLimits(), **config):
    """(tick-by-tick outcome, rollout outcome) of one evaluation."""
    tick = runner.evaluate(sim, parameters, seed=seed, limits=limits, config=runner.RunConfig(rollout=False, **config))
    rolled = runner.evaluate(sim, parameters, seed=seed, limits=limits, config=runner.RunConfig(**config))
    return tick, rolled


def assert_same(a, b):
    sa, sb = a.summary(), b.summary()
    sa.pop("wall_s"), sb.pop("wall_s")
    assert sa == sb
    assert a.traces == b.traces
    assert a.foot_paths == b.foot_paths
    assert a.terrain == b.terrain
    assert a.surface_parameters == b.surface_parameters


@pytest.mark.parametrize("surface", ["A", "B", "C", "D"])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_rolled_out_walk_to_its_distance_is_the_tick_by_tick_walk(sims, mid, surface, seed):
    tick, rolled = both(sims[surface], mid, seed=seed)
    assert tick.stop == "distance" and tick.status == "ok"
    assert_same(tick, rolled)


def test_a_rolled_out_walk_to_its_duration_is_the_tick_by_tick_walk(sims, mid):
    tick, rolled = both(sims["A"], mid, seed=3, limits=EvaluationLimits(distance_m=50.0, duration_s=2.0))
    assert tick.stop == "duration"
    assert_same(tick, rolled)


def test_a_rolled_out_fall_is_the_tick_by_tick_fall(sims, mid):
    tick, rolled = both(sims["A"], mid, start_roll_rad=2.0)
    assert tick.status == "fallen" and tick.stop == "fallen"
    assert_same(tick, rolled)


@pytest.mark.slow
def test_rolled_out_walks_of_other_genomes_and_bodies_are_the_tick_by_tick_walks(sims):
    rng = np.random.default_rng(31)
    stops = set()
    for i in range(6):
        p = to_parameters(rng.uniform(0, 1, N_PARAMETERS))
        tick, rolled = both(sims["A" if i % 2 else "C"], p, seed=i, backlash_deg=1.0 if i == 2 else 0.0,
                            payload_kg=2.0 if i == 3 else 0.0, reconfigure="slow" if i == 4 else "fast")
        assert_same(tick, rolled)
        stops.add(tick.stop)
    assert len(stops) >= 2  # the genomes end their walks in different ways


def test_the_rollout_is_used_only_where_it_is_exact(sims, mid):
    """Diagnostics are a per-sample recorder: those walks tick by tick. The pile drag (B, D) is a
    plugin in the model: those walks roll out."""
    def plays(surface, **config):
        sim = sims[surface]
        return runner.SimBody(sim, mujoco.MjData(sim.model), np.random.default_rng(0),
                              runner.RunConfig(**config)).plays
    assert plays("A") and plays("B") and plays("C") and plays("D")
    assert not plays("A", diagnostics=True) and not plays("A", rollout=False)
    assert sims["B"].model.nplugin == sims["D"].model.nplugin == 1 and sims["A"].model.nplugin == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-2, 2, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: sum(x * x for x in q) > 1e-6))
def test_tilt_cosines_of_the_framequat_sensor_are_mujocos_xmat_bit_for_bit_below_the_limit_and_close_above(sims, q):
    """A rolled-out run takes its tilts from the framequat sensor rows: the trunk's quaternion as
    mj_kinematics normalizes it, bit for bit, so tilt_cosine of it is xmat's z-z."""
    sim = sims["A"]
    d = mujoco.MjData(sim.model)
    for quat in (np.array(q), np.array(q) / np.linalg.norm(q)):
        d.qpos[3:7] = quat
        mujoco.mj_forward(sim.model, d)
        xmat_zz = d.xmat[sim.trunk_body, 8]
        sensed = d.sensordata[model.SENSOR_QUAT].copy()
        normalized = quat.copy()
        mujoco.mju_normalize4(normalized)
        assert sensed.tolist() == normalized.tolist()
        assert runner.tilt_cosine(quat) == runner.tilt_cosine(sensed) == xmat_zz
        exact = runner.tilt_cosines(sensed[None], exact_below=2.0)[0]  # 2: all exact
        assert exact == xmat_zz
        approx = runner.tilt_cosines(sensed[None], exact_below=-2.0)[0]
        assert abs(approx - xmat_zz) < 1e-12


def test_runs_the_rollout_stops_on_a_warning_are_replayed_tick_by_tick(sims, mid, monkeypatch):
    """A MuJoCo warning stops a rollout early (it fills the rest of the run with the last state):
    such a run is replayed tick by tick. Injected here: every run reports a warning afterwards."""
    class WarnedRollout(rollout.Rollout):  # the real rollout, then a warning counter set (fault injection)
        def rollout(self, model, data, *args, **kwargs):
            out = super().rollout(model, data, *args, **kwargs)
            data[0].warning.number[0] = 1
            return out
    monkeypatch.setattr(runner.rollout, "Rollout", WarnedRollout)
    replayed = []
    tick_run = runner.SimBody._tick_run
    monkeypatch.setattr(runner.SimBody, "_tick_run", lambda self, *a: replayed.append(1) or tick_run(self, *a))
    tick, rolled = both(sims["A"], mid, seed=2)
    assert tick.stop == "distance" and len(replayed) >= 2
    assert_same(tick, rolled)
