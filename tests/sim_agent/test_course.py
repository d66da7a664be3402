"""The course world (sim_agent.course) in real MuJoCo: the segments lie one after another along +y,
each foot touches the floor with the contact of the segment it stands on (so the contact changes
at the boundaries), and the robot walks across them without stopping, switching gaits when told."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from common.course import parse_course
from common.gait import gait_for
from common.kinematics import legs_ik
from common.parameters import mid_parameters
from sim_agent import surfaces
from sim_agent.course import build_course, walk_course
from sim_agent.model import N_SERVOS, TIMESTEP_S
from sim_agent.runner import RunConfig, reset

COURSE = "A:0.6,B:0.6,D:0.6,C:0.6"


@pytest.fixture(scope="module")
def world():
    return build_course(parse_course(COURSE, surfaces.BUILTIN), surfaces.BUILTIN, seed=2)


def _foot_contacts(world, d):
    """[(foot y, the floor geom it touches, the contact's solref)] of every foot contact."""
    feet = set(world.sim.foot_geoms.tolist())
    out = []
    for c in d.contact[: d.ncon]:
        if c.geom1 in feet or c.geom2 in feet:
            foot, other = (c.geom1, c.geom2) if c.geom1 in feet else (c.geom2, c.geom1)
            out.append((float(d.geom_xpos[foot][1]), int(other), tuple(np.round(c.solref, 6))))
    return out


@pytest.mark.parametrize("y", [0.0, 0.55, 0.9, 1.2, 1.5, 2.1])
def test_each_foot_touches_the_contact_of_the_segment_under_it(world, y):
    params = mid_parameters()
    gait = gait_for(params)
    d = mujoco.MjData(world.sim.model)
    start = legs_ik(gait.start_pose(), gait.femur_length, gait.tibia_length).reshape(N_SERVOS)
    reset(world.sim, d, gait, start, np.random.default_rng(0), RunConfig(start_jitter_m=0, start_yaw_jitter_rad=0))
    d.qpos[1] = y
    mujoco.mj_forward(world.sim.model, d)
    mujoco.mj_step(world.sim.model, d, nstep=int(0.5 / TIMESTEP_S))
    contacts = _foot_contacts(world, d)
    assert len({round(c[0], 2) for c in contacts}) >= 3  # standing on (at least) three feet
    for foot_y, geom, solref in contacts:
        i = world.segment_at(foot_y)
        surface = world.surfaces[i]
        if geom == world.slab_geoms[i]:
            assert solref == tuple(np.round(surface.solref, 6))
        else:  # a knot of the segment's texture
            assert geom == world.texture_geoms[i] and surface.textured
            assert solref == tuple(np.round((-surface.texture_stiffness, -surface.texture_damping), 6))
    segments_touched = {world.segment_at(c[0]) for c in contacts}
    if y == 0.55:  # the robot stands across the A|B boundary: both contacts at once
        assert segments_touched == {0, 1}


def test_the_robot_walks_across_every_segment_and_switches_at_a_period_boundary(world):
    a, b = mid_parameters(), mid_parameters() | {"frequency": 0.6}
    seen = []

    def decide(w):
        seen.append(w)
        return ("b" if w.index == 1 else None), {"told": w.index}

    walk = walk_course(world, {"a": a, "b": b}, "a", decide, window_s=2.0, seed=1, max_s=120)
    assert walk.status == "finished" and walk.rows[-1]["y1_m"] >= 2.4 and walk.distance_m >= 2.3
    assert [r["segment"] for r in walk.rows] == sorted(r["segment"] for r in walk.rows)
    assert {r["segment"] for r in walk.rows} == {0, 1, 2, 3}
    assert len(walk.switches) == 1 and walk.switches[0].individual == "b"
    t = walk.switches[0].t_s
    period = 1.0 / gait_for(a).frequency
    ends = [w.t1_s for w in seen]
    # windows are whole periods of the gait walking, as near 2 s as they come, one decided every
    # period (they overlap); the switch comes as the window that decided it ends
    assert all(0.0 <= math.ceil(e / period) * period - e <= 0.02 + 1e-9 for e in ends[:2])  # a tick before one
    assert all(abs((w.t1_s - w.t0_s) - 2.0) <= period / 2 + 0.02 for w in seen[:2])
    assert abs((ends[1] - ends[0]) - period) <= 0.02 + 1e-9
    assert abs(t - (ends[1] + 0.02)) < 1e-9  # the next tick: the period boundary that ended window 1
    after = [w for w in seen if w.t1_s > t]
    assert after[0].t0_s >= t - 0.02 and after[0].individual == "b"  # the next window: all b's
    assert walk.switches[0].reconfigure_s == 0.0  # same legs: nothing to drive
    assert all(w.individual == ("a" if w.t1_s <= t else "b") for w in seen if not (w.t0_s < t < w.t1_s))
    assert walk.rows[0]["told"] == 0 and walk.speed_m_per_min > 0
