"""Physics that must hold (docs/sim.md): no swing drag, load-proportional sinkage, stance grip,
a torque-speed envelope, repeats that vary, textures drawn from the evaluation's seed."""

import dataclasses
import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from common import geometry as geo
from common import hardware as hw
from common.parameters import mid_parameters
from sim_agent import model, randomize, runner, sensors
from sim_agent.surfaces import BUILTIN
from tests.procs import ROOT

DIAG = runner.RunConfig(diagnostics=True)
SEED = 1


def _eval(sims, surface, seed=SEED, config=DIAG, **kw):
    return runner.evaluate(sims[surface], mid_parameters(), seed=seed, config=dataclasses.replace(config, **kw))


@pytest.fixture(scope="module")
def walks(sims):
    return {"A": _eval(sims, "A"), "B": _eval(sims, "B"), "B+5": _eval(sims, "B", payload_kg=5.0)}


@pytest.mark.slow
def test_no_swing_drag_on_soft_ground(walks):
    b = walks["B"]
    assert b.status == "ok", b.reason
    assert b.diagnostics["swing_contact_fraction"] <= 0.2, b.diagnostics
    assert b.speed_m_per_min > 0.7 * walks["A"].speed_m_per_min  # the first model lost 70% here


@pytest.mark.slow
def test_sinkage_grows_with_the_load(walks):
    light, heavy = walks["B"].diagnostics["sinkage_mm"], walks["B+5"].diagnostics["sinkage_mm"]
    assert light > 1.0 and heavy >= 1.5 * light, (light, heavy)
    assert walks["B+5"].surface_parameters["payload_kg"] == 5.0


@pytest.mark.slow
def test_stance_feet_grip_on_soft_ground_as_on_hard(walks):
    a, b = walks["A"].diagnostics["stance_slip_m"], walks["B"].diagnostics["stance_slip_m"]
    assert a > 0 and a / 2 <= b <= 2 * a, (a, b)


@pytest.mark.slow
def test_repeats_on_a_vary_by_a_few_percent(sims):
    speeds = [_eval(sims, "A", seed=s, config=runner.RunConfig()).speed_m_per_min for s in range(10)]
    cv = np.std(speeds, ddof=1) / np.mean(speeds)
    assert 0.02 <= cv <= 0.20, (cv, speeds)


def test_same_seed_same_draws_and_zero_spread_is_the_nominal_model(sims):
    a = randomize.instantiate(sims["D"], 5)
    b = randomize.instantiate(sims["D"], 5)
    assert a.drawn == b.drawn and a.latency_steps == b.latency_steps
    np.testing.assert_array_equal(a.sim.model.pair_solref, b.sim.model.pair_solref)
    np.testing.assert_array_equal(a.sim.model.body_mass, b.sim.model.body_mass)
    off = randomize.instantiate(sims["A"], 5, randomize.OFF, sensors.SensorNoise())
    np.testing.assert_array_equal(off.sim.model.body_mass, sims["A"].model.body_mass)
    np.testing.assert_array_equal(off.sim.model.actuator_gainprm, sims["A"].model.actuator_gainprm)
    assert off.latency_steps == 0 and off.noise == sensors.SensorNoise()
    assert sims["A"].model is not a.sim.model  # the shared compiled model is never modified


@pytest.mark.slow
def test_coarse_ground_differs_from_seed_to_seed(sims):
    """Randomization off and exact sensors: only the texture drawn from the seed differs."""
    nominal = runner.RunConfig(randomization=randomize.OFF, noise=sensors.EXACT)
    r = [_eval(sims, "C", seed=s, config=nominal) for s in (1, 2)]
    assert all(x.status == "ok" for x in r)
    assert r[0].traces != r[1].traces and r[0].speed_m_per_min != r[1].speed_m_per_min
    h = [randomize.instantiate(sims["C"], s, randomize.OFF).sim.model.hfield_data.copy() for s in (1, 2)]
    assert not np.array_equal(h[0], h[1])
    again = _eval(sims, "C", seed=1, config=nominal)
    assert again.speed_m_per_min == r[0].speed_m_per_min


def test_servos_follow_the_torque_speed_envelope_of_the_hardware(sims):
    """Drive saturated at stall torque less the back-EMF damping: stall x (1 - speed / no-load)."""
    m = sims["A"].model
    for i in range(model.N_SERVOS):
        servo = hw.servo_at(i)
        stall, w0 = servo.stall_torque_nm, servo.no_load_speed_rad_s
        dof = sims["A"].servo_dof[i]
        assert m.actuator_forcerange[i, 1] == pytest.approx(stall)
        for w in (0.0, 0.5 * w0, w0):
            net = m.actuator_forcerange[i, 1] - (m.dof_damping[dof] - model.SERVO_DAMPING) * w
            assert net == pytest.approx(stall * (1 - w / w0), abs=1e-9)


@pytest.mark.slow
def test_a_heavy_robot_saturates_its_servos(walks):
    assert walks["B+5"].diagnostics["torque_saturation_fraction"] > 2 * walks["B"].diagnostics[
        "torque_saturation_fraction"]


@pytest.mark.slow
def test_foot_paths_commanded_and_measured(walks):
    fp = walks["A"].diagnostics["foot_paths"]
    n = len(fp["t"])
    assert n > 100 and np.shape(fp["commanded_mm"]) == (n, 4, 3) == np.shape(fp["measured_mm"])
    err = walks["A"].diagnostics["foot_path_error_mm"]
    assert set(err) == {"FL", "FR", "BR", "BL"} and all(0 < e < 40 for e in err.values()), err


def _dyret(*args):
    return subprocess.run([sys.executable, "-m", "dyret.cli", "sim", *args], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.slow
def test_cli_diagnostics_and_payload():
    r = _dyret("--evaluate", "mid", "--surface", "B", "--seed", "1", "--diagnostics", "--payload-kg", "2",
               "--duration", "2")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("swing_contact_fraction", "stance_slip_m", "sinkage_mm", "torque_saturation_fraction"):
        assert isinstance(out[key], float), key
    assert out["surface_parameters"]["payload_kg"] == 2.0
    r = _dyret("--evaluate", "mid", "--payload-kg", "-1")
    assert r.returncode == 2 and "--payload-kg" in r.stderr and r.stdout == ""


def test_bad_randomization_is_refused_by_name():
    with pytest.raises(ValueError, match="servo_gain"):
        randomize.Randomization(servo_gain=1.5)
    with pytest.raises(ValueError, match="latency_max_s"):
        randomize.Randomization(latency_max_s=0.5)
    assert BUILTIN["B"].pile_drag > 0 and BUILTIN["A"].pile_drag == 0


@pytest.mark.parametrize("sink_mm", [0.0, 4.0, 15.0])
def test_the_pile_drag_plugin_pushes_a_sunk_foot_against_its_horizontal_velocity(sims, sink_mm):
    """The plugin's passive force is J^T f of f = -pile_drag x the foot's horizontal velocity x
    min(1, sink / pile_depth), at each foot site below the surface, and nothing above it."""
    surface = BUILTIN["D"]
    with_drag = sims["D"]
    without = model.build(dataclasses.replace(surface, pile_drag=0.0))
    assert with_drag.model.nplugin == 1 and without.model.nplugin == 0
    r = geo.FOOT_RADIUS_MM * model.MM
    forces = []
    for sim in (with_drag, without):
        d = mujoco.MjData(sim.model)
        mujoco.mj_resetData(sim.model, d)
        d.qpos[sim.ext_qpos] = 0.0
        mujoco.mj_kinematics(sim.model, d)
        lowest = min(d.site_xpos[s, 2] for s in sim.foot_sites)
        d.qpos[2] += r - sink_mm * model.MM - lowest  # the lowest foot sunk by sink_mm
        d.qvel[:3] = (0.3, -0.2, 0.05)  # the trunk sliding (and sinking)
        d.qvel[3:6] = (0.0, 0.0, 0.4)
        mujoco.mj_forward(sim.model, d)
        forces.append(d.qfrc_passive.copy())
    want = np.zeros(sim.model.nv)
    vel = np.zeros(6)
    for s, b in zip(sim.foot_sites, sim.foot_bodies):
        sink = r - d.site_xpos[s, 2]
        if sink <= 0:
            continue
        mujoco.mj_objectVelocity(sim.model, d, mujoco.mjtObj.mjOBJ_SITE, s, vel, 0)
        k = surface.pile_drag * min(1.0, sink / surface.pile_depth)
        mujoco.mj_applyFT(sim.model, d, np.array([-vel[3] * k, -vel[4] * k, 0.0]), np.zeros(3), d.site_xpos[s],
                          b, want)
    np.testing.assert_allclose(forces[0] - forces[1], want, rtol=1e-12, atol=1e-12)
    assert (np.abs(want).max() > 0.01) == (sink_mm > 0)


@pytest.mark.slow
def test_the_pile_drag_plugin_is_built_on_first_use_and_without_a_compiler_the_error_says_so(tmp_path):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "dyret.cli", "sim", "--evaluate", "mid", "--surface", "B",
                        "--duration", "0.5"], capture_output=True, text=True, timeout=120,
                       env={**env, "CC": str(tmp_path / "no-such-cc")})
    assert r.returncode != 0 and "C compiler" in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.count("\n") == 1
    r = subprocess.run([sys.executable, "-m", "dyret.cli", "sim", "--evaluate", "mid", "--surface", "B",
                        "--duration", "0.5"], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["status"] == "ok"
    assert len(list((tmp_path / "cache" / "dyret").glob("pile_drag-*.so"))) == 1
