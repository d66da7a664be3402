"""common.energy.leg_power_w, the viewer's power per leg: the servos' power summed per leg."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common import energy
from common import hardware as hw

volts = st.floats(0.0, 16.0)
amps = st.floats(-10.0, 10.0)


@given(st.lists(volts, min_size=12, max_size=12), st.lists(amps, min_size=12, max_size=12))
def test_a_legs_power_is_non_negative_and_the_sum_of_its_servos(voltage, current):
    legs = energy.leg_power_w(voltage, current)
    assert legs.shape == (len(hw.LEGS),)
    assert (legs >= 0).all()
    # servo-id order: leg i's servos are 3i..3i+2, each at full duty in its current's direction
    servos = [energy.servo_power_w(v, abs(i), 1.0) for v, i in zip(voltage, current)]
    for leg in range(len(hw.LEGS)):
        assert legs[leg] == pytest.approx(sum(servos[3 * leg:3 * leg + 3]), rel=1e-12, abs=1e-12)


@given(st.lists(volts, min_size=12, max_size=12), st.lists(amps, min_size=12, max_size=12),
       st.integers(0, 11))
def test_a_missing_current_leaves_its_leg_not_measured_never_zero(voltage, current, missing):
    current[missing] = math.nan
    legs = energy.leg_power_w(voltage, current)
    assert math.isnan(legs[missing // 3])
    others = [leg for leg in range(len(hw.LEGS)) if leg != missing // 3]
    assert np.isfinite(legs[others]).all()


@given(st.lists(volts, min_size=12, max_size=12), st.lists(amps, min_size=12, max_size=12),
       st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12), st.integers(0, 11))
def test_with_the_duty_a_legs_power_is_what_the_energy_integrates(voltage, current, pwm, unknown):
    """The duty sent (the robot's present_pwm, the simulation's motor model): each servo's
    servo_power_w; a servo whose duty is unknown (NaN) counts at full duty, as without any."""
    pwm[unknown] = math.nan
    legs = energy.leg_power_w(voltage, current, pwm)
    duty = [abs(i) / i if k == unknown and i else (1.0 if k == unknown else p)
            for k, (i, p) in enumerate(zip(current, pwm))]
    servos = [energy.servo_power_w(v, i, d) for v, i, d in zip(voltage, current, duty)]
    for leg in range(len(hw.LEGS)):
        assert legs[leg] == pytest.approx(sum(servos[3 * leg:3 * leg + 3]), rel=1e-12, abs=1e-12)
    assert (legs <= energy.leg_power_w(voltage, current) + 1e-12).all()  # never above the full-duty bound


def test_rows_of_samples_give_rows_of_legs():
    """The viewer's batch: (n, 12) in, (n, 4) out, each row its own sample."""
    rng = np.random.default_rng(3)
    voltage, current = rng.uniform(11, 12.5, (7, 12)), rng.uniform(-3, 3, (7, 12))
    batch = energy.leg_power_w(voltage, current)
    assert batch.shape == (7, 4)
    for k in range(7):
        assert batch[k] == pytest.approx(energy.leg_power_w(voltage[k], current[k]))
