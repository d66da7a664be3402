"""ViewerCore without zenoh: messages in, rerun data out, read back with rerun's reader."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rerun as rr

from common import foot_paths
from common import geometry as geo
from common import hardware as hw
from common import keys
from common import messages as m
from common.kinematics import leg_fk
from viewer_agent import robot3d
from viewer_agent.core import ViewerCore
from .helpers import column_values, parameters, read_rrd, temporal_rows

A = "sim-0"


def enc(msg):
    return m.encode(msg), m.encoding_for(type(msg))


def joints(i, pos=None):
    pos = pos or [0.01 * i + 0.001 * k for k in range(12)]
    return m.JointTelemetry(t=i * 0.02, position=pos, velocity=[0.0] * 12, current=[0.5] * 12,
                            temperature=[40.0 + k for k in range(12)], voltage=[12.0] * 12,
                            goal=[p + 0.1 for p in pos], stamp=1000.0 + i * 0.02)


def imu(i, q=(1.0, 0.0, 0.0, 0.0)):
    return m.ImuTelemetry(t=i * 0.01, sample_time=i * 0.01, quaternion=list(q), rate_of_turn=[0.1, 0.2, 0.3],
                          acceleration=[0.0, 0.0, 9.81], stamp=1000.0 + i * 0.01)


@pytest.fixture
def open_core(tmp_path):
    """open_core(**ViewerCore options) -> (core recording to an .rrd file, finish() -> its chunks)."""

    def opened(**options):
        path = tmp_path / "core.rrd"
        rec = rr.RecordingStream("dyret-test")
        rec.set_sinks(rr.FileSink(str(path)))
        core = ViewerCore(rec, **options)

        def finish():
            core.flush()
            core.log_stats()
            rec.flush()
            rec.disconnect()
            return read_rrd(path)

        return core, finish

    return opened


@pytest.fixture
def core_rrd(open_core):
    return open_core()


def test_telemetry_entities_rows_and_values(core_rrd):
    core, finish = core_rrd
    for i in range(20):
        core.handle(keys.telemetry(A, "joints"), *enc(joints(i)))
        if i % 5 == 0:
            core.flush()  # several batches must add up
    yaw = math.radians(30)
    for i in range(15):
        core.handle(keys.telemetry(A, "imu"), *enc(imu(i, (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)))))
    core.handle(keys.telemetry(A, "legs"), *enc(m.LegTelemetry(t=0, lengths=[10, 20] * 4, status=[0, 1] * 4)))
    core.handle(keys.telemetry(A, "health"), *enc(m.HealthTelemetry(state="walking", max_temperature_c=55.0,
                                                                    voltage_v=11.9, faults=["FL_tibia overheating"])))
    chunks = finish()
    rows = temporal_rows(chunks)
    for j in geo.JOINT_NAMES:
        for sig in ("position", "goal", "current", "temperature"):
            assert rows[f"/agents/{A}/joints/{j}/{sig}"] == 20, (j, sig)
    for sig in ("orientation", "euler", "rate_of_turn", "acceleration"):
        assert rows[f"/agents/{A}/imu/{sig}"] == 15
    assert rows[f"/agents/{A}/robot/legs"] == 20
    assert rows[f"/agents/{A}/robot/feet"] == 20
    assert rows[f"/agents/{A}/robot/foot_targets"] == 20
    assert rows[f"/agents/{A}/robot"] == 15  # AHRS body pose (no mocap)
    assert rows[f"/agents/{A}/legs/FL_femur/length"] == 1
    assert rows[f"/agents/{A}/health/faults"] == 1

    pos = column_values(chunks, f"/agents/{A}/joints/FR_femur/position", "Scalars:scalars")
    idx = geo.JOINT_NAMES.index("FR_femur")
    assert [v[0] for _, v in pos] == pytest.approx([0.01 * i + 0.001 * idx for i in range(20)])
    at = column_values(chunks, f"/agents/{A}/joints/FR_femur/position", "Scalars:scalars", timeline="agent_time")
    assert [t.total_seconds() for t, _ in at] == pytest.approx([i * 0.02 for i in range(20)], abs=1e-6)
    temp = column_values(chunks, f"/agents/{A}/joints/BL_tibia/temperature", "Scalars:scalars")
    assert temp[0][1] == [40.0 + 11]
    # quaternions go to rerun as xyzw; euler in degrees
    q = column_values(chunks, f"/agents/{A}/imu/orientation", "Scalars:scalars")
    assert q[0][1] == pytest.approx([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    e = column_values(chunks, f"/agents/{A}/imu/euler", "Scalars:scalars")
    assert e[0][1] == pytest.approx([0.0, 0.0, 30.0])
    tq = column_values(chunks, f"/agents/{A}/robot", "Transform3D:quaternion")
    assert tq[0][1][0] == pytest.approx([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], abs=1e-6)
    faults = column_values(chunks, f"/agents/{A}/health/faults", "TextLog:text")
    assert faults[0][1] == ["faults: FL_tibia overheating"]
    lengths = column_values(chunks, f"/agents/{A}/legs/BR_tibia/length", "Scalars:scalars")
    assert lengths[0][1] == [20.0]
    assert core.counts["bad"] == 0 and core.counts["logged"] == 20 + 15 + 2


def test_joint_telemetry_logs_each_legs_power(core_rrd):
    """Each leg's power is its three servos' V x |I| plus their idle draw (common.energy); a
    message with a servo's current missing is refused whole: no power row, never 0 W."""
    core, finish = core_rrd
    current = [(-1) ** k * 0.2 * (k + 1) for k in range(12)]  # signed, as the robot reads them
    voltage = [11.0 + 0.1 * k for k in range(12)]
    for i in range(5):
        msg = joints(i)
        msg.current, msg.voltage = current, voltage
        assert core.handle(keys.telemetry(A, "joints"), *enc(msg))
    missing = joints(5)
    missing.current = [math.nan] + [0.5] * 11
    assert core.handle(keys.telemetry(A, "joints"), *enc(missing)) is False
    chunks = finish()
    for leg_index, leg in enumerate(geo.LEGS):
        servos = range(3 * leg_index, 3 * leg_index + 3)
        expected = sum(voltage[k] * (abs(current[k]) + hw.SERVO_IDLE_CURRENT_A) for k in servos)
        power = column_values(chunks, f"/agents/{A}/legs/{leg}/power", "Scalars:scalars")
        assert [v for _, v in power] == [pytest.approx([expected])] * 5, leg


def test_a_results_energy_and_cost_of_transport_in_the_evaluation_logs(core_rrd):
    core, finish = core_rrd
    R = "run-1"
    measured = m.EvaluationResult(eval_id="e-1", run_id=R, individual_id="ind-1", agent_id=A, agent_kind="sim",
                                  status="ok", speed_m_per_min=4.5, stability=-0.12, duration_s=10.0,
                                  distance_m=0.75, energy_j=41.25, cost_of_transport=1.234, stamp=1003.0)
    unmeasured = m.EvaluationResult(eval_id="e-2", run_id=R, individual_id="ind-2", agent_id=A, agent_kind="robot",
                                    status="ok", speed_m_per_min=4.5, stability=-0.12, duration_s=10.0,
                                    distance_m=0.75, stamp=1004.0)
    for res in (measured, unmeasured):
        core.handle(keys.eval_updates(A, res.eval_id), *enc(res))
    for i, cot in ((1, 0.9), (2, None)):
        core.handle(keys.run_evaluations(R), *enc(m.RunEvaluation(
            run_id=R, eval_index=i, generation=1, individual_id=f"i{i}", eval_id=f"e{i}", agent_id=A,
            agent_kind="sim", surface="A", status="ok", speed_m_per_min=1.0, stability=-0.1, duration_s=10.0,
            parameters={}, cost_of_transport=cot)))
    chunks = finish()
    events = [v[0] for _, v in column_values(chunks, f"/agents/{A}/events", "TextLog:text")]
    assert "energy 41.2 J, cost of transport 1.234" in events[0]
    assert "energy not measured, cost of transport not measured" in events[1]
    run_events = [v[0] for _, v in column_values(chunks, f"/runs/{R}/events", "TextLog:text")]
    assert "cost of transport 0.900" in run_events[0] and "cost of transport not measured" in run_events[1]
    cot = column_values(chunks, f"/runs/{R}/evaluations/cost_of_transport", "Scalars:scalars", timeline="eval_index")
    assert [(t, v[0]) for t, v in cot] == [(1, 0.9)]  # not measured: no row, never 0


def test_legs_follow_common_forward_kinematics():
    rng = np.random.default_rng(1)
    for _ in range(20):
        angles = rng.uniform(-0.6, 0.6, 12)
        fe, ti = rng.uniform(0, 50), rng.uniform(0, 100)
        lines = robot3d.leg_polylines_m(angles, fe, ti)
        for i, leg in enumerate(geo.LEGS):
            foot = (leg_fk(leg, angles[3 * i:3 * i + 3], fe, ti) + geo.HIP_POSITIONS_MM[leg]) / 1000.0
            assert lines[i, 3] == pytest.approx(foot, abs=1e-9)
            assert lines[i, 0] == pytest.approx(geo.HIP_POSITIONS_MM[leg] / 1000.0)
            # link lengths: coxa-femur offset, femur, tibia
            assert np.linalg.norm(lines[i, 1] - lines[i, 0]) * 1000 == pytest.approx(geo.COXA_TO_FEMUR_MM)
            assert np.linalg.norm(lines[i, 2] - lines[i, 1]) * 1000 == pytest.approx(geo.femur_mm(fe))
            assert np.linalg.norm(lines[i, 3] - lines[i, 2]) * 1000 == pytest.approx(geo.tibia_mm(ti))
    # the batched version the core uses at flush agrees, per sample and per-leg extensions
    angles = rng.uniform(-0.6, 0.6, (7, 12))
    fe, ti = rng.uniform(0, 50, (7, 4)), rng.uniform(0, 100, (7, 4))
    batch = robot3d.leg_polylines_batch_m(angles, fe, ti)
    for k in range(7):
        for i, leg in enumerate(geo.LEGS):
            foot = (leg_fk(leg, angles[k, 3 * i:3 * i + 3], fe[k, i], ti[k, i]) + geo.HIP_POSITIONS_MM[leg]) / 1000.0
            assert batch[k, i, 3] == pytest.approx(foot, abs=1e-9)


def test_euler_batch_matches_scalar():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(20, 4))
    batch = robot3d.euler_deg_batch(q)
    for k in range(20):
        assert batch[k] == pytest.approx(robot3d.euler_deg(q[k]), abs=1e-9)


def test_mocap_pose_drives_the_body_and_leg_lengths_the_legs(core_rrd):
    core, finish = core_rrd
    core.handle(keys.telemetry(A, "legs"), *enc(m.LegTelemetry(t=0, lengths=[50, 100] * 4, status=[0] * 8,
                                                               stamp=999.0)))
    core.handle(keys.telemetry(A, "pose"), *enc(m.PoseTelemetry(t=0, position=[1.0, 2.0, 0.4],
                                                                quaternion=[0.0, 1.0, 0.0, 0.0], stamp=1000.0)))
    core.handle(keys.telemetry(A, "imu"), *enc(imu(1)))  # mocap is fresh: the AHRS does not move the body
    core.handle(keys.telemetry(A, "joints"), *enc(joints(0, [0.0] * 12)))
    chunks = finish()
    tr = column_values(chunks, f"/agents/{A}/robot", "Transform3D:translation")
    assert len(tr) == 1 and tr[0][1][0] == pytest.approx([1.0, 2.0, 0.4], abs=1e-6)
    tq = column_values(chunks, f"/agents/{A}/robot", "Transform3D:quaternion")
    assert tq[0][1][0] == pytest.approx([1.0, 0.0, 0.0, 0.0])  # w-first (0,1,0,0) -> xyzw (1,0,0,0)
    feet = column_values(chunks, f"/agents/{A}/robot/feet", "Points3D:positions")
    fl = feet[0][1][0]
    straight = (geo.COXA_TO_FEMUR_MM + geo.femur_mm(50) + geo.tibia_mm(100)) / 1000.0
    assert fl == pytest.approx([geo.HIP_POSITIONS_MM["FL"][0] / 1000, geo.HIP_POSITIONS_MM["FL"][1] / 1000, -straight], abs=1e-6)


def test_eval_phases_eval_time_and_foot_paths(core_rrd):
    core, finish = core_rrd
    core.handle(keys.eval_updates(A, "e-1"), *enc(m.EvaluationProgress(eval_id="e-1", phase="posing",
                                                                       elapsed_s=0.0, stamp=1000.0)))
    core.handle(keys.eval_updates(A, "e-1"), *enc(m.EvaluationProgress(eval_id="e-1", phase="walking",
                                                                       elapsed_s=1.0, stamp=1001.0)))
    core.handle(keys.eval_updates(A, "e-1"), *enc(m.EvaluationProgress(eval_id="e-1", phase="walking",
                                                                       elapsed_s=2.0, stamp=1002.0)))
    j = joints(0)
    j.stamp = 1002.5
    core.handle(keys.telemetry(A, "joints"), *enc(j))
    res = m.EvaluationResult(eval_id="e-1", run_id="run-1", individual_id="ind-1", agent_id=A, agent_kind="sim",
                             status="ok", speed_m_per_min=4.5, stability=-0.12, duration_s=10.0, distance_m=0.75,
                             parameters=parameters(), stamp=1003.0)
    core.handle(keys.eval_updates(A, "e-1"), *enc(res))
    j = joints(1)
    j.stamp = 1004.0
    core.handle(keys.telemetry(A, "joints"), *enc(j))
    chunks = finish()
    events = [v[0] for _, v in column_values(chunks, f"/agents/{A}/events", "TextLog:text")]
    assert len(events) == 3  # posing, walking (once), the result
    assert "posing" in events[0] and "walking" in events[1]
    assert "4.500 m/min" in events[2] and "-0.1200" in events[2]
    et = column_values(chunks, f"/agents/{A}/joints/FL_coxa/position", "Scalars:scalars", timeline="eval_time")
    with_eval = [t for t, _ in et if t is not None]
    assert len(with_eval) == 1 and with_eval[0].total_seconds() == pytest.approx(2.5)
    assert temporal_rows(chunks)[f"/agents/{A}/joints/FL_coxa/position"] == 2
    paths = column_values(chunks, f"/agents/{A}/robot/foot_paths", "LineStrips3D:strips")
    assert len(paths) == 1 and len(paths[0][1]) == 4  # one closed loop per leg


def test_a_results_commanded_and_measured_foot_paths_under_its_run(core_rrd):
    core, finish = core_rrd
    rec = foot_paths.FootPathRecorder(10, every=1)
    for k in range(10):
        rec.add(k / 50, [0.0, 0.1 * k / 10, -0.2] * 4, [0.0, 0.1 * k / 10 - 0.02, -0.2] * 4)
    res = m.EvaluationResult(eval_id="e-2", run_id="run-1", individual_id="ind-2", agent_id=A, agent_kind="sim",
                             status="ok", speed_m_per_min=4.5, stability=-0.12, duration_s=10.0, distance_m=0.75,
                             parameters=parameters(), stamp=1003.0,
                             foot_paths=rec.paths(50.0, 50.0))
    core.handle(keys.eval_updates(A, "e-2"), *enc(res))
    chunks = finish()
    for kind in ("commanded", "measured"):
        strips = column_values(chunks, f"/runs/run-1/foot_paths/ind-2/{kind}", "LineStrips3D:strips")
        assert len(strips) == 1 and len(strips[0][1]) == 4 and all(len(s) == 10 for s in strips[0][1])
    c = column_values(chunks, "/runs/run-1/foot_paths/ind-2/commanded", "LineStrips3D:strips")[0][1]
    meas = column_values(chunks, "/runs/run-1/foot_paths/ind-2/measured", "LineStrips3D:strips")[0][1]
    fl = [p for p in c[0]]
    assert fl[0][0] == pytest.approx(geo.HIP_POSITIONS_MM["FL"][0] / 1000, abs=0.05)  # body frame, metres
    assert not np.allclose(c[0], meas[0])


def test_runs_front_hypervolume_and_evaluations(core_rrd):
    core, finish = core_rrd
    R = "run-1"
    core.handle(keys.run_status(R), *enc(m.RunStatus(run_id=R, state="running", generation=0, hypervolume=0.0)))
    for i in range(1, 5):
        core.handle(keys.run_evaluations(R), *enc(m.RunEvaluation(
            run_id=R, eval_index=i, generation=1, individual_id=f"i{i}", eval_id=f"e{i}", agent_id=A,
            agent_kind="sim", surface="A", status="ok", speed_m_per_min=float(i), stability=-0.1 * i,
            duration_s=10.0, parameters={})))
    front = [m.FrontMember(individual_id="i1", speed_m_per_min=1.0, stability=-0.1, parameters={}),
             m.FrontMember(individual_id="i4", speed_m_per_min=4.0, stability=-0.4, parameters={})]
    core.handle(keys.run_front(R), *enc(m.RunFront(run_id=R, generation=1, hypervolume=2.5, members=front)))
    core.handle(keys.run_status(R), *enc(m.RunStatus(run_id=R, state="running", generation=1,
                                                     evaluations_done=4, hypervolume=2.5)))  # same hv: no row
    core.handle(keys.run_front(R), *enc(m.RunFront(run_id=R, generation=2, hypervolume=3.0, members=front[1:])))
    chunks = finish()
    rows = temporal_rows(chunks)
    assert rows[f"/runs/{R}/front"] == 2
    assert rows[f"/runs/{R}/evaluations/speed"] == 4
    assert rows[f"/runs/{R}/evaluations"] == 4
    hv = column_values(chunks, f"/runs/{R}/hypervolume", "Scalars:scalars", timeline="generation")
    assert [(t, v[0]) for t, v in hv] == [(0, 0.0), (1, 2.5), (2, 3.0)]
    pts = column_values(chunks, f"/runs/{R}/front", "Points2D:positions", timeline="generation")
    assert pts[0][0] == 1 and pts[0][1] == [pytest.approx([1.0, 0.1]), pytest.approx([4.0, 0.4])]
    speeds = column_values(chunks, f"/runs/{R}/evaluations/speed", "Scalars:scalars", timeline="eval_index")
    assert [(t, v[0]) for t, v in speeds] == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 4.0)]
    assert rows[f"/runs/{R}/status"] == 2


def test_bad_and_unknown_messages_are_counted_never_raised(core_rrd):
    core, finish = core_rrd
    good = enc(imu(0))
    bad = [
        (keys.telemetry(A, "imu"), b"\xc1\xff garbage", "application/msgpack"),
        (keys.telemetry(A, "imu"), b"", "application/msgpack"),
        (keys.telemetry(A, "joints"), m.encode(imu(0)), "application/msgpack"),  # wrong type
        (keys.telemetry(A, "joints"), m.encode(m.JointTelemetry(t=0, position=[0] * 12, velocity=[0] * 12,
                                                                current=[0] * 12, temperature=[0] * 12,
                                                                voltage=[0] * 12, goal=[0] * 12))[:-3],
         "application/msgpack"),  # truncated
        (keys.state(A), b'{"schema": "dyret.AgentState/v1", "agent_id": "sim-0", "state": "dancing"}',
         "application/json"),
        (keys.run_front("run-1"), b"[1, 2, 3]", "application/json"),
        (keys.eval_updates(A, "e-1"), b'{"nope": 1}', "application/json"),
        ("dyret/v1/agents/BAD ID/telemetry/imu", good[0], good[1]),
    ]
    for key, payload, encoding in bad:
        assert core.handle(key, payload, encoding) is False
    assert core.handle("dyret/v1/agents/sim-0/telemetry/nonsense", good[0], good[1]) is False
    assert core.handle("other/app/key", b"x", None) is False
    assert core.handle(keys.telemetry(A, "imu"), *good) is True
    chunks = finish()
    assert core.counts["bad"] == len(bad)
    assert core.counts["unknown"] == 2
    assert core.counts["logged"] == 1
    bad_col = column_values(chunks, "/viewer/bad", "Scalars:scalars")
    assert bad_col[-1][1] == [float(len(bad))]


def test_decimation_keeps_one_in_n_of_high_rate_streams(open_core):
    core, finish = open_core(decimate=5)
    for i in range(50):
        core.handle(keys.telemetry(A, "imu"), *enc(imu(i)))
    for _ in range(3):
        core.handle(keys.telemetry(A, "legs"), *enc(m.LegTelemetry(t=0, lengths=[0] * 8, status=[0] * 8)))
    rows = temporal_rows(finish())
    assert rows[f"/agents/{A}/imu/acceleration"] == 10
    assert rows[f"/agents/{A}/legs/FL_femur/length"] == 3  # low-rate streams are never decimated
    assert core.counts["decimated"] == 40


@pytest.mark.parametrize("rate_hz, kept", [(10.0, 20), (0.0, 0), (None, 100)])
def test_the_record_rate_keeps_so_many_high_rate_samples_per_second_of_walk_time(rate_hz, kept, open_core):
    """50 joint samples a second for two seconds (a robot's rate): 10 Hz keeps 20; a new walk (its
    time starting again) is kept from its first sample; low-rate streams are never thinned."""
    core, finish = open_core(rate_hz=rate_hz)
    for walk in range(2):
        for i in range(50):
            core.handle(keys.telemetry(A, "joints"), *enc(joints(i)))  # t = 0 .. 0.98 s
    for _ in range(3):
        core.handle(keys.telemetry(A, "legs"), *enc(m.LegTelemetry(t=0, lengths=[0] * 8, status=[0] * 8)))
    rows = temporal_rows(finish())
    assert rows.get(f"/agents/{A}/joints/FL_coxa/position", 0) == kept
    assert rows[f"/agents/{A}/legs/FL_femur/length"] == 3
    assert core.counts["decimated"] == 100 - kept
