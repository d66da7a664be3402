"""Hardware-in-the-loop: the unchanged robot agent on the emulators, whose physical state is the
MuJoCo model stepped in real time; the emulated robot walks forward and resets itself."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco")

from common.edge.bus import free_tcp_port, loopback_options, open_session  # noqa: E402
from robot_agent.agent import RobotAgent  # noqa: E402
from testbed.launcher import EmulatorProcess  # noqa: E402

from tests.waiting import wait_until  # noqa: E402

from .helpers import agent_config_for, request  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]  # the MuJoCo model stepped in real time behind the emulators


def test_hil_robot_walks_the_simulated_robot_forward_and_resets_itself():
    emu = EmulatorProcess(body=True, physics=True, actuator_speed_mm_s=50.0)
    session = open_session(loopback_options(listen_port=free_tcp_port()))
    agent = RobotAgent(agent_config_for(agent={"id": "hil-test"}), session, emulator=emu, physics=True).start()
    try:
        assert agent.core.info().can_self_reset
        wait_until(lambda: agent.core.loop.torque_on)
        assert agent.core.info().measures_energy  # its servos (emulated) report current
        starts = []
        for k in range(2):
            req = request(f"e-hil-{k}", duration_s=3.0)
            assert agent.core.check_request(req) is None
            res = agent.core.evaluate(req, lambda *a: None, lambda: False)
            assert res.status == "ok", res.reason
            p0, p1 = res.traces.pose_pos[0], res.traces.pose_pos[-1]
            starts.append(p0)
            assert p1[1] - p0[1] > 0.15, (p0, p1)  # walked forward (+y), not just swayed
            assert res.speed_m_per_min > 3.0
            print(f"\nHIL walk {k}: {res.distance_m:.2f} m in {res.duration_s:.1f} s = {res.speed_m_per_min:.2f} m/min, "
                  f"stability {res.stability:.3f}")
        assert abs(starts[1][1]) < 0.05  # the second walk started back at the origin: self-reset
    finally:
        agent.close()
        emu.stop()
        session.close()


# The robot's energy (the servos' PWM, current and voltage read over the bus, common.energy) against
# the simulation's (the same motor model on the same physics, computed from its own samples) for the
# mid genome's walk. The rehearsal walks in real time: on a loaded machine its window runs longer
# than the planned duration (ticks late), so the energy is compared as mean power over the window
# (measured: within 3 %); the cost of transport changes with the pace the machine allowed (measured
# 12-25 % above the simulation's), so it is only checked to be there. Also between them: 50 Hz reads against 100 Hz samples, the bus's latency
# and the registers' resolution (3.36 mA, 1/885 PWM, 0.1 V).
HIL_POWER_TOLERANCE = 0.10


def test_hil_robot_measures_the_energy_the_simulation_computes_for_the_same_walk():
    from sim_agent import model, randomize, runner, sensors
    from sim_agent.surfaces import get_surface

    duration_s = 3.0
    emu = EmulatorProcess(body=True, physics=True, actuator_speed_mm_s=50.0)
    session = open_session(loopback_options(listen_port=free_tcp_port()))
    agent = RobotAgent(agent_config_for(agent={"id": "hil-energy"}), session, emulator=emu, physics=True).start()
    try:
        wait_until(lambda: agent.core.loop.torque_on, 5.0)
        res = agent.core.evaluate(request("e-hil-energy", duration_s=duration_s), lambda *a: None, lambda: False)
    finally:
        agent.close()
        emu.stop()
        session.close()
    assert res.status == "ok", res.reason
    nominal = runner.RunConfig(randomization=randomize.OFF, noise=sensors.EXACT, start_jitter_m=0.0,
                               start_yaw_jitter_rad=0.0)
    sim = runner.evaluate(model.build(get_surface("A")), request(duration_s=duration_s).parameters, seed=0,
                          config=nominal, limits=request(duration_s=duration_s).limits)
    assert res.energy_j is not None and sim.energy_j is not None
    print(f"\nenergy: robot (HIL) {res.energy_j:.1f} J over {res.duration_s:.2f} s, CoT {res.cost_of_transport}; "
          f"simulation {sim.energy_j:.1f} J over {sim.duration_s:.2f} s, CoT {sim.cost_of_transport}")
    assert res.energy_j / res.duration_s == pytest.approx(sim.energy_j / sim.duration_s, rel=HIL_POWER_TOLERANCE)
    assert res.cost_of_transport is not None and res.cost_of_transport > 0
