"""The robot agent's servo tables, control loop and configuration defaults come from common.hardware."""

import numpy as np

from common import hardware as hw
from robot_agent import control_loop
from robot_agent.agent_config import AgentConfig
from robot_agent.devices.assembly import pid_for
from robot_agent.devices.mocap import sources
from robot_agent.devices.servos import bus, control_table as ct


def test_control_table_models_are_the_hardware_servos():
    for spec, model in ((hw.MX64, ct.MX64_2), (hw.MX106, ct.MX106_2)):
        assert (model.number, model.name, model.defaults["model_number"]) == (spec.model_number, spec.name,
                                                                               spec.model_number)
        assert (model.no_load_speed_rad_s, model.stall_torque_nm, model.stall_current_a) == \
            (spec.no_load_speed_rad_s, spec.stall_torque_nm, spec.stall_current_a)
    assert [ct.expected_model(i).number for i in hw.SERVO_IDS] == [hw.servo_at(i).model_number for i in hw.SERVO_IDS]


def test_control_loop_speed_limits_are_the_servos_no_load_speeds():
    np.testing.assert_array_equal(control_loop.MAX_SPEED_RAD_S, hw.NO_LOAD_SPEED_RAD_S)
    assert control_loop.MAX_SPEED_RAD_S[0] == hw.MX64.no_load_speed_rad_s
    assert control_loop.MAX_SPEED_RAD_S[1] == control_loop.MAX_SPEED_RAD_S[2] == hw.MX106.no_load_speed_rad_s


def test_configuration_defaults_are_the_hardware_defaults():
    cfg = AgentConfig()
    c, s = cfg.control, cfg.safety
    assert (c.rate_hz, c.settle_s, c.hardware_error_period_s) == (hw.CONTROL_HZ, hw.SETTLE_S,
                                                                  hw.HARDWARE_ERROR_PERIOD_S) == (50.0, 0.5, 0.1)
    assert (s.cooldown_above_c, s.resume_below_c, s.reject_above_c) == (60.0, 50.0, 70.0)
    assert (s.voltage_min_v, s.voltage_max_v) == (hw.VOLTAGE_MIN_V, hw.VOLTAGE_MAX_V) == (11.1, 14.8)
    assert (s.mocap_stale_s, s.fall_tilt_deg, s.gait_watchdog_s) == (hw.MOCAP_STALE_S, hw.FALL_TILT_DEG,
                                                                      hw.GAIT_WATCHDOG_S) == (0.2, 60.0, 1.0)
    assert sources.STALE_AFTER_S == hw.MOCAP_STALE_S and bus.HARDWARE_ERROR_PERIOD_S == hw.HARDWARE_ERROR_PERIOD_S
    assert (cfg.pid.coxa_p, cfg.pid.femur_p, cfg.pid.tibia_p) == (8.0, 6.6, 6.6)
    gains = pid_for(cfg)
    assert [gains[i].p for i in hw.SERVO_IDS] == [bus.DYRET_PID[i].p for i in hw.SERVO_IDS] \
        == [hw.JOINT_P_GAIN[hw.joint_of(i)] for i in hw.SERVO_IDS]
