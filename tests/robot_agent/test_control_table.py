import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from robot_agent.devices.servos import control_table as ct


def test_position_conversion_anchors():
    assert ct.rad_to_ticks(0.0) == 2048
    assert ct.rad_to_ticks(math.pi / 2) == 3072
    assert ct.rad_to_ticks(-math.pi) == 0
    assert ct.ticks_to_rad(1024) == pytest.approx(-math.pi / 2)


@given(st.integers(-100000, 100000))
def test_ticks_round_trip(ticks):
    assert ct.rad_to_ticks(ct.ticks_to_rad(ticks)) == ticks


def test_non_finite_angle_refused():
    with pytest.raises(ValueError, match="not finite"):
        ct.rad_to_ticks(float("nan"))


def test_tables_have_the_addresses_the_driver_uses():
    for model in (ct.MX64_2, ct.MX106_2):
        assert (model.register("goal_position").address, model.register("goal_position").size) == (116, 4)
        assert model.register("hardware_error_status").address == 70
        assert model.register("present_temperature").address == 146
    assert ct.MX64_2.defaults["model_number"] == 311 and ct.MX106_2.defaults["model_number"] == 321
    assert ct.expected_model(0) is ct.MX64_2 and ct.expected_model(4) is ct.MX106_2
    with pytest.raises(KeyError, match="no register 'goal_speed'"):
        ct.MX64_2.register("goal_speed")


def test_registers_do_not_overlap():
    spans = sorted((r.address, r.address + r.size) for r in ct.MX2_REGISTERS)
    assert all(a_end <= b_start for (_, a_end), (b_start, _) in zip(spans, spans[1:]))


def _block(pwm, cur, vel, pos, vtraj, ptraj, volt, temp):
    return struct.pack("<hhiiiiHB", pwm, cur, vel, pos, vtraj, ptraj, volt, temp)


def test_state_block_decodes_signs_and_units():
    s = ct.decode_state_block(_block(-885, -100, -10, 1024, 5, 3072, 121, 47))
    assert s.pwm == pytest.approx(-1.0)
    assert s.current_a == pytest.approx(-0.336)
    assert s.velocity_rad_s == pytest.approx(-10 * 0.229 * 2 * math.pi / 60)
    assert s.position_rad == pytest.approx(-math.pi / 2)
    assert s.position_trajectory_rad == pytest.approx(math.pi / 2)
    assert s.voltage_v == pytest.approx(12.1) and s.temperature_c == 47


@given(st.integers(-32768, 32767), st.integers(-2**31, 2**31 - 1), st.integers(0, 255))
def test_state_block_property(cur, pos, temp):
    s = ct.decode_state_block(_block(0, cur, 0, pos, 0, 0, 120, temp))
    assert s.current_a == pytest.approx(cur * 0.00336)
    assert s.position_rad == pytest.approx(ct.ticks_to_rad(pos))
    assert s.temperature_c == temp


def test_state_block_length_checked():
    with pytest.raises(ValueError, match="23"):
        ct.decode_state_block(bytes(22))


@given(st.integers(0, 2**32 - 1))
def test_to_signed_matches_struct(v):
    assert ct.to_signed(v, 4) == struct.unpack("<i", struct.pack("<I", v))[0]


def test_encode_value_range():
    with pytest.raises(ValueError, match="does not fit"):
        ct.encode_value(ct.MX64_2.register("torque_enable"), 256)
    assert ct.encode_value(ct.MX64_2.register("goal_current"), -1) == b"\xff\xff"


def test_hardware_error_describe():
    assert ct.HardwareError(0x24).describe() == "overheating, overload"
    assert ct.HardwareError(0).describe() == "none"
