"""Energy and cost of transport of a walk, the same way on the robot and in simulation.

A servo's electrical power is what it draws from the supply: P = V x pwm x I, the supply voltage
times the drive's duty (Present PWM, the fraction of V across the motor) times the motor's current
(Present Current), plus its electronics' idle draw V x SERVO_IDLE_CURRENT_A. The robot reads all
three every tick (the control loop's one sync read of 124..146); the simulation derives pwm and I
from the actuator torque and the joint velocity with the motor model of common.hardware (`drive`),
and the servo emulator of the hardware-in-the-loop rehearsal reports them the same way. Power a
servo would give back (the motor braking, pwm and I of opposite signs) is not credited: the
supply is a battery the MX drives do not recharge.

The energy is the power integrated over the walk's measured part, the window the fitness scores
(the first to the last motion-capture sample, common.fitness); the cost of transport is
CoT = E / (m g d), with m the whole robot (common.geometry.total_mass_kg, plus any payload) and d
the planar distance walked. A walk whose power was not measured over the whole window (no
samples, a non-finite one, or a gap longer than POWER_GAP_MAX_S) has energy None: not measured,
never zero. Pure: numpy only.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import numpy as np

from . import hardware as hw

GRAVITY_M_S2 = 9.81
POWER_GAP_MAX_S = 0.25  # power samples further apart than this (or from the window's ends): not measured
COT_DISTANCE_MIN_M = 0.05  # a walk shorter than this has no cost of transport (it went nowhere)

_SERVOS = tuple(hw.servo_at(i) for i in hw.SERVO_IDS)
_KT = np.array([s.torque_constant_nm_per_a for s in _SERVOS])
_KE = np.array([s.back_emf_v_s_per_rad for s in _SERVOS])
_R = np.array([s.winding_resistance_ohm for s in _SERVOS])


class Powered(Protocol):
    """What the energy needs from a walk's recording: the power samples and the fitness window."""

    power_t: Sequence[float]  # s, on the clock of pose_t
    power_w: Sequence[float]  # W, the twelve servos together (NaN where a sample was not measured)
    pose_t: Sequence[float]


def drive(torque_nm, velocity_rad_s, servo: hw.ServoSpec | None = None,
          supply_v: float = hw.SUPPLY_V) -> tuple[np.ndarray, np.ndarray]:
    """(pwm, motor current A) of servos applying drive torque torque_nm at velocity_rad_s: the
    motor model's inverse. The drive torque is what the applied voltage would give with the rotor
    still (V_a = torque x R / Kt, saturating at the supply: pwm = V_a / supply_v in -1..1); the
    current is what is left of it after the back-EMF, I = (V_a - Ke w) / R. servo: one model
    (scalars or any shape); None: the twelve servos, servo-id order (arrays of shape (..., 12))."""
    kt, ke, r = (_KT, _KE, _R) if servo is None else (
        servo.torque_constant_nm_per_a, servo.back_emf_v_s_per_rad, servo.winding_resistance_ohm)
    applied_v = np.clip(np.asarray(torque_nm, dtype=float) * r / kt, -supply_v, supply_v)
    current = (applied_v - ke * np.asarray(velocity_rad_s, dtype=float)) / r
    return applied_v / supply_v, current


def servo_power_w(voltage_v, current_a, pwm, idle_current_a: float = hw.SERVO_IDLE_CURRENT_A) -> np.ndarray:
    """Electrical power (W) each servo draws: max(0, V x pwm x I) + V x idle_current_a, elementwise."""
    v = np.asarray(voltage_v, dtype=float)
    motor = v * np.asarray(pwm, dtype=float) * np.asarray(current_a, dtype=float)
    return np.maximum(motor, 0.0) + v * idle_current_a


def leg_power_w(voltage_v, current_a, pwm=None) -> np.ndarray:
    """Electrical power (W) of each leg, (..., 4) in common.hardware.LEGS order, from per-servo
    voltage, current and PWM duty (..., 12) in servo-id order: servo_power_w summed over the leg's
    three servos, what the walk's energy integrates. Where the duty is not known (pwm None, or NaN
    for a servo: telemetry from an agent that does not send it), full duty in the current's
    direction (V x |I| plus the idle draw): the most the servo draws at that current. NaN for a
    leg with a servo's current or voltage missing (NaN): not measured, never zero."""
    current = np.asarray(current_a, dtype=float)
    duty = np.sign(current) if pwm is None else np.asarray(pwm, dtype=float)
    duty = np.where(np.isnan(duty), np.sign(current), duty)
    per_servo = servo_power_w(voltage_v, current, duty)
    return per_servo.reshape(*per_servo.shape[:-1], len(hw.LEGS), len(hw.JOINTS)).sum(axis=-1)


def energy_j(t_s, power_w, window_s: tuple[float, float]) -> float | None:
    """The integral (J) of power_w (W) sampled at t_s (s, increasing) over window_s = (t0, t1), by
    the trapezoid rule with the power at t0 and t1 interpolated; None (not measured) if the samples
    do not cover the window (a gap, or an end, further than POWER_GAP_MAX_S from a sample) or any
    sample is not finite."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    p = np.asarray(power_w, dtype=float).reshape(-1)
    t0, t1 = window_s
    if len(t) == 0 or len(t) != len(p) or not (np.isfinite(t0) and np.isfinite(t1)) or t1 < t0:
        return None
    inside = (t >= t0) & (t <= t1)
    # the samples that bound the window too, so a window between two samples is covered
    lo, hi = max(0, int(np.searchsorted(t, t0, "right")) - 1), int(np.searchsorted(t, t1, "left")) + 1
    inside[lo:hi] = True
    ts, ps = t[inside], p[inside]
    if not (np.isfinite(ts).all() and np.isfinite(ps).all()) or np.any(np.diff(ts) < 0):
        return None
    edges = np.concatenate([[ts[0] - t0 if ts[0] > t0 else 0.0], np.diff(ts), [t1 - ts[-1] if ts[-1] < t1 else 0.0]])
    if np.max(edges) > POWER_GAP_MAX_S:
        return None
    grid = np.concatenate([[t0], ts[(ts > t0) & (ts < t1)], [t1]])
    return float(np.trapezoid(np.interp(grid, ts, ps), grid))


def cost_of_transport(energy: float | None, mass_kg: float, distance_m: float) -> float | None:
    """CoT = E / (m g d), dimensionless; None without an energy or for a walk shorter than
    COT_DISTANCE_MIN_M."""
    if energy is None or not distance_m >= COT_DISTANCE_MIN_M or not mass_kg > 0:
        return None
    return float(energy / (mass_kg * GRAVITY_M_S2 * distance_m))


def of_walk(recorded: Powered, mass_kg: float, distance_m: float) -> tuple[float | None, float | None]:
    """(energy J, cost of transport) of a walk over the fitness window (its first to last pose
    sample); (None, None) when the power was not measured."""
    pose_t = np.asarray(recorded.pose_t, dtype=float)
    if len(pose_t) < 2:
        return None, None
    e = energy_j(recorded.power_t, recorded.power_w, (float(pose_t[0]), float(pose_t[-1])))
    return e, cost_of_transport(e, mass_kg, distance_m)
