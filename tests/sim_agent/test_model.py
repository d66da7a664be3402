"""The generated model: geometry from common, joint zero = common's FK, masses, standing still."""

import mujoco
import numpy as np
import pytest

from common import geometry as geo
from common import hardware as hw
from common.fitness import tilt_rad
from common.gait import gait_for
from common.kinematics import leg_fk, legs_ik
from sim_agent import model, randomize, runner
from sim_agent.surfaces import get_surface

EXTREMES = {"short": (0.0, 0.0), "mid": (25.0, 50.0), "long": (50.0, 100.0)}


def _feet_in_hip_frames(sim, d):
    """Foot site positions (mm) in each leg's hip frame, for a trunk at the identity orientation."""
    mujoco.mj_kinematics(sim.model, d)
    return np.array([(d.site_xpos[sim.foot_sites[i]] - d.qpos[:3]) / model.MM - geo.HIP_POSITIONS_MM[leg]
                     for i, leg in enumerate(geo.LEGS)])


@pytest.mark.parametrize("seed", range(5))
def test_joint_zero_and_axes_match_common_fk(sims, seed):
    sim = sims["A"]
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-1.4, 1.4, 12)
    ef, et = rng.uniform(0, 50), rng.uniform(0, 100)
    d = mujoco.MjData(sim.model)
    d.qpos[sim.servo_qpos] = angles
    d.qpos[sim.ext_qpos] = np.tile([ef * model.MM, et * model.MM], 4)
    feet = _feet_in_hip_frames(sim, d)
    for i, leg in enumerate(geo.LEGS):
        np.testing.assert_allclose(feet[i], leg_fk(leg, angles[3 * i:3 * i + 3], ef, et), atol=1e-6)


@pytest.mark.parametrize("morph", EXTREMES.values(), ids=EXTREMES.keys())
def test_ik_from_common_puts_the_simulated_feet_on_the_targets(sims, mid, morph):
    sim = sims["A"]
    gait = gait_for({**mid, "femur_length": morph[0], "tibia_length": morph[1]})
    targets = gait.foot_targets(0.3)
    d = mujoco.MjData(sim.model)
    d.qpos[sim.servo_qpos] = legs_ik(targets, *morph).reshape(12)
    d.qpos[sim.ext_qpos] = np.tile(np.array(morph) * model.MM, 4)
    np.testing.assert_allclose(_feet_in_hip_frames(sim, d), targets, atol=1e-6)


def test_model_facts(sims):
    m = sims["A"].model
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.impratio == pytest.approx(10)
    assert float(np.sum(m.body_mass)) == pytest.approx(geo.total_mass_kg(), abs=1e-9)
    # Radians, not MJCF's default degrees: hinge ranges are +-pi/2.
    hinge = m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(m.jnt_range[hinge], [[-geo.JOINT_LIMIT_RAD, geo.JOINT_LIMIT_RAD]] * 12)
    floor = sims["A"].floor_geom
    assert m.geom_priority[floor] == 1
    foot = sims["A"].foot_geoms[0]
    assert m.geom_size[foot, 0] == pytest.approx(geo.FOOT_RADIUS_MM * model.MM)
    forces = m.actuator_forcerange[:12, 1]
    assert forces[0] == pytest.approx(hw.MX64.stall_torque_nm)
    assert forces[1] == pytest.approx(hw.MX106.stall_torque_nm)
    assert list(m.sensor_type[:3]) == [mujoco.mjtSensor.mjSENS_ACCELEROMETER, mujoco.mjtSensor.mjSENS_GYRO,
                                      mujoco.mjtSensor.mjSENS_FRAMEQUAT]


@pytest.mark.parametrize("surface", "ABCD")
@pytest.mark.parametrize("morph", EXTREMES.values(), ids=EXTREMES.keys())
def test_stands_still_for_5_s_without_a_gait(sims, mid, surface, morph):
    sim = sims[surface]
    params = {**mid, "femur_length": morph[0], "tibia_length": morph[1]}
    d0 = runner.stand(sim, params, 0.5)
    d = runner.stand(sim, params, 5.0)
    assert np.degrees(tilt_rad(d.qpos[3:7]))[0] < 3.0
    assert np.linalg.norm(d.qpos[:2] - d0.qpos[:2]) < 0.01  # m, no creeping
    assert abs(d.qpos[2] - d0.qpos[2]) < 0.005  # no slow sinking or bouncing
    assert np.linalg.norm(d.qvel[:6]) < 0.02  # at rest
    gait = gait_for(params)
    # The body stands at the gait's ground height (less what the feet sink in).
    assert d.qpos[2] == pytest.approx(-gait.ground_height_mm * model.MM + geo.FOOT_RADIUS_MM * model.MM, abs=0.03)


def test_feet_sink_deeper_on_soft_surfaces_in_proportion_to_the_load(sims, mid):
    sink = {s: runner.foot_sinkage_m(sims[s], runner.stand(sims[s], mid, 2.0)).mean() for s in "ABCD"}
    # the calibrated B and D (docs/calibration) are stiffer than the hand-set ones: about 1.4 and
    # 1.0 mm standing, still over 10 times what the hard surfaces give
    for soft in "BD":
        for hard in "AC":
            assert sink[soft] > 0.001 and sink[soft] > 5 * sink[hard], sink
    assert 0.001 <= sink["B"] <= 0.01, sink  # a millimetre or more standing (force-space compliance)
    assert sink["A"] < 0.0005, sink
    # docs/sim.md, the surfaces: load-proportional sinkage: twice the mass, about twice the sinkage.
    heavy = randomize.instantiate(sims["B"], 0, randomize.OFF, payload_kg=geo.total_mass_kg()).sim
    loaded = runner.foot_sinkage_m(heavy, runner.stand(heavy, mid, 2.0)).mean()
    assert 1.7 < loaded / sink["B"] < 2.4, (loaded, sink["B"])


def test_actuators_read_the_hardware_description():
    """Each hinge's force limit is its servo's stall torque; each extension's range its travel."""
    m = model.build(get_surface("A")).model
    n = model.N_SERVOS
    np.testing.assert_array_equal(m.actuator_forcerange[:n, 1], hw.STALL_TORQUE_NM)
    travel = [hw.EXTENSION_MM[name.split("_")[1]] for name in geo.ACTUATOR_NAMES]
    np.testing.assert_allclose(m.actuator_ctrlrange[n:], np.array(travel) * model.MM)


@pytest.mark.slow
@pytest.mark.parametrize("user_value", [None, "glfw"])
def test_mujoco_skips_its_gl_context_unless_the_user_asks_for_one(user_value):
    """Nothing here renders through MuJoCo's GL context, so sim_agent turns it off before MuJoCo
    loads (its GLFW probe starts a Python subprocess); a MUJOCO_GL the user set is kept."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    if user_value is not None:
        env["MUJOCO_GL"] = user_value
    out = subprocess.run([sys.executable, "-c", "import os, sys, sim_agent.model; "
                          "print(os.environ['MUJOCO_GL'], 'glfw' in sys.modules)"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    value, glfw_loaded = out.stdout.split()
    if user_value is None:
        assert (value, glfw_loaded) == ("disable", "False")  # no GL context, no GLFW probe
    else:
        assert value == user_value  # the user's choice stands (whether GLFW loads is then MuJoCo's business)
