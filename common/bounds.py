"""The physical range of every number on the bus, each defined once as a named msgspec type.

Every float of every message (common.messages) has one of these types, so the decoder refuses
NaN, +-inf and absurd values with an error that names the field (msgspec's `$.path`), and the
JSON Schema (`dyret schema`) shows the bounds. msgspec's ge/le refuse NaN too (a NaN compares
false); JSON cannot carry NaN or inf at all, MessagePack can.

The ranges are generous (no real measurement or result is ever refused) but physical, and come
from where the fact already lives: the parameter table, the hardware description, the fitness definition and
the servos' register encodings.
"""

from __future__ import annotations

import math
from typing import Annotated

from msgspec import Meta

from .fitness import FOOT_SPEED_MAX_M_PER_MIN, SPEED_MARGIN, SPEED_MAX_M_PER_MIN, STABILITY_CEILING, STABILITY_FLOOR
from .energy import COT_DISTANCE_MIN_M, GRAVITY_M_S2
from .geometry import COXA_TO_FEMUR_MM, femur_mm, tibia_mm, total_mass_kg
from .hardware import FEMUR_EXTENSION_MM, JOINT_NAMES, TIBIA_EXTENSION_MM
from .parameters import PARAMETERS

# --- the numbers -----------------------------------------------------------------------------
HYPERVOLUME_MAX = SPEED_MAX_M_PER_MIN * (STABILITY_CEILING - STABILITY_FLOOR)  # the whole objective box
EVAL_DISTANCE_MAX_M = 100.0  # the longest walk an evaluation may ask for
EVAL_DURATION_MAX_S = 600.0  # ... and its longest time
DISTANCE_MAX_M = 1000.0  # any distance or position in the lab or the simulated world
DURATION_MAX_S = 7 * 24 * 3600.0  # any duration: elapsed, compute time, trace time
UNIX_TIME_MAX_S = 1e10  # timestamps (Unix seconds, or seconds since a start): up to the year 2286
WATCHDOG_MAX_S = 10.0
ANGLE_MAX_RAD = 2 * math.pi  # joint angles: a servo turns at most one revolution either way
ANGULAR_RATE_MAX_RAD_S = 100.0  # servos reach ~7 rad/s, the AHRS measures up to 35 rad/s
ACCELERATION_MAX_M_S2 = 2000.0  # ~200 g: the AHRS saturates at 16 g, simulated impacts peak higher
QUATERNION_COMPONENT_MAX = 1.0 + 1e-6  # unit quaternions, with float rounding
CURRENT_MAX_A = 120.0  # the servos' signed current register spans +-110 A (the MX-106 stalls at 5 A)
VOLTAGE_MAX_V = 100.0  # the servos run at 12 V
TEMPERATURE_MIN_C, TEMPERATURE_MAX_C = -60.0, 300.0  # the servos' temperature register is 0..255 C
LEG_LENGTH_MAX_MM = 2 * max(FEMUR_EXTENSION_MM[1], TIBIA_EXTENSION_MM[1])  # measured, with overshoot
# a foot in its hip frame: never further than the fully extended leg (twice that, generously)
FOOT_REACH_MAX_MM = 2 * (COXA_TO_FEMUR_MM + femur_mm(FEMUR_EXTENSION_MM[1]) + tibia_mm(TIBIA_EXTENSION_MM[1]))
FOOT_PATH_MAX_SAMPLES = int(EVAL_DURATION_MAX_S * 25) + 1  # foot paths at up to 25 Hz over the longest walk
SINKAGE_MAX_MM = 500.0  # terrain descriptor: body height below (or above) the kinematic one, and its spread
SPEED_RATIO_MAX = 10.0  # achieved over commanded speed: faster than 10 x its gait is a measurement fault
TILT_MAX_DEG = 180.0
TERRAIN_BANDS_HZ = ((0.5, 4.0), (4.0, 12.0), (12.0, 50.0))  # vibration bands: gait, steps, impacts
# energy: every servo at the most voltage and current its registers can report, for the longest walk
ENERGY_MAX_J = len(JOINT_NAMES) * VOLTAGE_MAX_V * CURRENT_MAX_A * EVAL_DURATION_MAX_S
COT_MAX = ENERGY_MAX_J / (total_mass_kg() * GRAVITY_M_S2 * COT_DISTANCE_MIN_M)  # that energy over the shortest walk
NUMBER_MAX = 1e12  # a descriptive number with no physical unit (surface parameters, table entries)


def _range(low: float, high: float, description: str, source: str):
    """A float in [low, high]; the JSON Schema's description says what it is and where its bounds
    come from (`dyret schema`), for client authors."""
    return Annotated[float, Meta(ge=low, le=high, description=f"{description}; bounds: {source}")]


# --- the types -------------------------------------------------------------------------------
Number = _range(-NUMBER_MAX, NUMBER_MAX, "a finite number", "any finite number up to 1e12 (no physical unit)")
SpeedMPerMin = _range(0.0, SPEED_MAX_M_PER_MIN, "planar speed, m/min",
                      f"up to {SPEED_MARGIN} x the fastest a foot moves over the floor relative to its hip "
                      f"({FOOT_SPEED_MAX_M_PER_MIN:.0f} m/min: every joint at its servo's no-load speed, the legs at "
                      "their longest; common.fitness, common.kinematics, common.hardware)")
Stability = _range(STABILITY_FLOOR, STABILITY_CEILING, "stability (common.fitness), 0 = perfectly steady",
                   "minus a sum of standard deviations (never positive), floored at -1 (common.fitness)")
Hypervolume = _range(0.0, HYPERVOLUME_MAX, "area dominated in (speed m/min, stability) from (0, -1)",
                     "the whole objective box: the speed ceiling x the stability range")
Metres = _range(0.0, DISTANCE_MAX_M, "distance, m", "any distance in the lab or the simulated world (1 km)")
PositionM = _range(-DISTANCE_MAX_M, DISTANCE_MAX_M, "position coordinate, m", "any position in the lab or the simulated world (1 km)")
Seconds = _range(0.0, DURATION_MAX_S, "duration, s", "a week")
TraceSeconds = _range(-DURATION_MAX_S, DURATION_MAX_S, "sample time from the start of the walk, s", "a week either way")
UnixSeconds = _range(0.0, UNIX_TIME_MAX_S, "timestamp, Unix s (or s since a start)", "up to the year 2286")
Radians = _range(-ANGLE_MAX_RAD, ANGLE_MAX_RAD, "joint angle, rad", "a servo turns at most one revolution either way")
RadPerS = _range(-ANGULAR_RATE_MAX_RAD_S, ANGULAR_RATE_MAX_RAD_S, "angular rate, rad/s", "servos reach ~7 rad/s, the AHRS measures up to 35 rad/s")
MPerS2 = _range(-ACCELERATION_MAX_M_S2, ACCELERATION_MAX_M_S2, "acceleration with gravity, m/s^2", "~200 g: the AHRS saturates at 16 g, simulated impacts peak higher")
QuatComponent = _range(-QUATERNION_COMPONENT_MAX, QUATERNION_COMPONENT_MAX, "unit quaternion component", "a unit quaternion, with float rounding")
Amperes = _range(-CURRENT_MAX_A, CURRENT_MAX_A, "current, A", "the servos' signed current register spans +-110 A")
Duty = _range(-1.0, 1.0, "motor PWM duty, a fraction of full either way", "full duty either way")
Volts = _range(0.0, VOLTAGE_MAX_V, "voltage, V", "the servos run at 12 V")
Celsius = _range(TEMPERATURE_MIN_C, TEMPERATURE_MAX_C, "temperature, C", "the servos' temperature register is 0..255 C")
LegLengthMm = _range(-LEG_LENGTH_MAX_MM, LEG_LENGTH_MAX_MM, "measured leg extension, mm", "twice the longest actuator travel (common.hardware)")
FootMm = _range(-FOOT_REACH_MAX_MM, FOOT_REACH_MAX_MM, "foot coordinate in its hip frame, mm", "twice the fully extended leg (common.hardware)")
FemurLengthMm = _range(*FEMUR_EXTENSION_MM, "femur extension, mm", "the femur actuator's travel (common.hardware)")
TibiaLengthMm = _range(*TIBIA_EXTENSION_MM, "tibia extension, mm", "the tibia actuator's travel (common.hardware)")
SinkageMm = _range(-SINKAGE_MAX_MM, SINKAGE_MAX_MM, "body height below the kinematic one on a hard floor, mm",
                   "half a metre either way")
SpreadMm = _range(0.0, SINKAGE_MAX_MM, "standard deviation of the body height, mm", "half a metre")
SpeedRatio = _range(0.0, SPEED_RATIO_MAX, "achieved over commanded planar speed", "10 x its gait is a measurement fault")
TiltDeg = _range(0.0, TILT_MAX_DEG, "RMS roll and pitch about their means, deg", "a half turn")
AccelerationRms = _range(0.0, ACCELERATION_MAX_M_S2, "RMS acceleration in a frequency band, m/s^2", "as any acceleration")
AngularRateRms = _range(0.0, ANGULAR_RATE_MAX_RAD_S, "RMS rate of turn in a frequency band, rad/s", "as any angular rate")
Joules = _range(0.0, ENERGY_MAX_J, "electrical energy of the twelve servos over the walk's measured part, J",
                "every servo at the most voltage and current its registers report, for the longest walk")
CostOfTransport = _range(0.0, COT_MAX, "cost of transport E / (m g d), dimensionless (common.energy)",
                         f"the largest energy over the whole robot's weight and the shortest walk that has one "
                         f"({COT_DISTANCE_MIN_M:g} m)")
EvalDistanceM = Annotated[float, Meta(gt=0, le=EVAL_DISTANCE_MAX_M, description="walk until this distance, m; bounds: the longest walk an evaluation may ask for")]
EvalDurationS = Annotated[float, Meta(gt=0, le=EVAL_DURATION_MAX_S, description="walk at most this long, s; bounds: the longest time an evaluation may ask for")]
WatchdogS = Annotated[float, Meta(gt=0, le=WATCHDOG_MAX_S, description="renew within this time, s; bounds: at most 10 s")]

# A parameter set: each value is checked against its own range by common.parameters (errors name
# the parameter); the schema shows every parameter's range.
PARAMETER_SCHEMA = {"properties": {p.name: {"type": "number", "minimum": p.low, "maximum": p.high,
                                            "description": f"{p.description}, {p.unit}"}
                                   for p in PARAMETERS}}
