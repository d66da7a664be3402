"""Per-evaluation physics: the seeded texture and the randomization, as a copy of the compiled model.

Every evaluation gets its own MjModel (a copy of the surface's compiled one, which stays read-only
and shared) with: the texture's height field drawn from the evaluation's seed (coarse surfaces), and,
drawn from the same seed, the randomization of the real robot's repeat-to-repeat variation
(docs/sim.md "Randomization"): friction, contact stiffness and damping, masses, servo gains, plus a servo
latency, a start-pose error and a sensor-noise level for the runner to apply. The same seed,
individual and surface give the same draws. A payload (kg) can be added at the body centre.
A `ModelCopy` lets one thread's evaluations overwrite one copy instead of copying the model each time.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import mujoco
import numpy as np

from . import sensors
from .model import N_SERVOS, TIMESTEP_S, SimModel, texture_elevation

RNG_STREAM = 7  # the randomization's draws come from default_rng([seed, RNG_STREAM]), apart from noise


@dataclass(frozen=True)
class Randomization:
    """Spreads of the per-evaluation randomization; every factor is drawn uniform in 1 +- spread
    (0 = off). Defaults hand-set so the repeats of one individual on A vary by a few percent of
    speed, as the real robot's do (mid genome, ten seeds: about 5%; to be calibrated, issue 14 item 6)."""

    friction: float = 0.25  # the surface's friction (base and texture, one factor each)
    contact_stiffness: float = 0.3  # the contact pairs' stiffness (base and texture, one factor each)
    contact_damping: float = 0.3  # and damping
    mass: float = 0.1  # every body's mass and inertia, a factor per body
    servo_gain: float = 0.4  # each servo's proportional gain, a factor per servo
    latency_max_s: float = 0.016  # servo command latency, uniform in [0, max], whole physics steps
    start_pose_rad: float = 0.05  # each servo's start angle placed off its goal by up to this (uniform +-)
    sensor_noise: float = 0.3  # the sensors' noise standard deviations, one factor

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"randomization {f.name} must be a number >= 0, got {v!r}")
            if f.name not in ("latency_max_s", "start_pose_rad") and v >= 1:
                raise ValueError(f"randomization {f.name} is a relative spread and must be < 1, got {v!r}")
        if self.latency_max_s > 0.02:
            raise ValueError(f"randomization latency_max_s must be <= 0.02 s (one control tick), got "
                             f"{self.latency_max_s!r}")


OFF = Randomization(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Instance:
    """One evaluation's physics: sim with its own model, and what the runner applies itself."""

    sim: SimModel
    latency_steps: int  # physics steps a new servo goal waits before it acts
    start_offset_rad: np.ndarray  # (12,) start-pose placement error
    noise: sensors.SensorNoise
    drawn: dict[str, float]  # what was drawn (recorded with the result's surface parameters)


# The model fields an instantiation sets (mj_setConst derives more from them: ModelCopy finds those).
RANDOMIZED_FIELDS = ("hfield_data", "pair_friction", "pair_solref", "body_mass", "body_inertia",
                     "actuator_gainprm", "actuator_biasprm")


@lru_cache(maxsize=1)
def _array_fields() -> tuple[str, ...]:
    """The names of an MjModel's arrays (the same for every model)."""
    m = mujoco.MjModel.from_xml_string("<mujoco/>")
    return tuple(n for n in dir(m) if not n.startswith("_") and isinstance(getattr(m, n), np.ndarray))


class ModelCopy:
    """A copy of sim's model for instantiations to overwrite one after another (one thread's
    evaluations of sim), instead of copying the model each time: each restores from sim's model
    what an instantiation changes, the randomized fields and the fields mj_setConst derives from
    them (found once, here, by perturbing them all in a probe copy)."""

    def __init__(self, sim: SimModel):
        base = sim.model
        probe = copy.copy(base)
        rng = np.random.default_rng(0)
        for name in RANDOMIZED_FIELDS:
            getattr(probe, name)[...] *= rng.uniform(1.01, 1.1, getattr(probe, name).shape)
        mujoco.mj_setConst(probe, mujoco.MjData(probe))
        derived = [n for n in _array_fields() if n not in RANDOMIZED_FIELDS
                   and getattr(base, n).tobytes() != getattr(probe, n).tobytes()]
        self.base = sim
        self.sim = replace(sim, model=copy.copy(base))
        self.fields = RANDOMIZED_FIELDS + tuple(derived)
        # the contact pairs with the texture (base pairs are the others): fixed by the model
        self.texture_pairs = _texture_pairs(sim)

    def restore(self) -> mujoco.MjModel:
        """The copy with every field an instantiation changes as sim's model has it."""
        m, base = self.sim.model, self.base.model
        for name in self.fields:
            getattr(m, name)[...] = getattr(base, name)
        return m


def _texture_pairs(sim: SimModel) -> np.ndarray:
    return np.asarray(sim.model.pair_geom2 == sim.texture_geom, dtype=bool)


def _factor(rng: np.random.Generator, spread: float, n: int | None = None):
    return 1.0 + rng.uniform(-spread, spread, n) if spread else (np.ones(n) if n else 1.0)


def instantiate(sim: SimModel, seed: int, randomization: Randomization = Randomization(),
                noise: sensors.SensorNoise = sensors.SensorNoise(), payload_kg: float = 0.0,
                scratch: mujoco.MjData | None = None, into: ModelCopy | None = None) -> Instance:
    """The physics of the evaluation with this seed (the draws are in a fixed order: changing one
    spread to 0 leaves the others' draws as they were). scratch: an MjData of sim's model to use as
    mj_setConst's workspace (its state is overwritten; the evaluation resets it anyway), saving the
    allocation of a new one per evaluation. into: a ModelCopy of sim to overwrite (the instance
    of an earlier call with it is gone) rather than a new copy of the model."""
    if not (math.isfinite(payload_kg) and 0 <= payload_kg <= 20):
        raise ValueError(f"payload must be 0..20 kg, got {payload_kg!r}")
    r = randomization
    rng = np.random.default_rng([seed, RNG_STREAM])
    if into is not None:
        if into.base is not sim:
            raise ValueError("into is a ModelCopy of another model")
        m, texture_pairs = into.restore(), into.texture_pairs
    else:
        m, texture_pairs = copy.copy(sim.model), _texture_pairs(sim)
    if sim.texture_hfield >= 0:
        adr = m.hfield_adr[sim.texture_hfield]
        data = texture_elevation(sim.surface, seed).ravel()
        m.hfield_data[adr:adr + len(data)] = data
    f_friction = _factor(rng, r.friction, 2)
    f_stiff = _factor(rng, r.contact_stiffness, 2)
    f_damp = _factor(rng, r.contact_damping, 2)
    for k, sel in enumerate((~texture_pairs, texture_pairs)):
        m.pair_friction[sel, :2] *= f_friction[k]
        m.pair_solref[sel, 0] *= f_stiff[k]  # direct format: (-stiffness, -damping)
        m.pair_solref[sel, 1] *= f_damp[k]
    f_mass = _factor(rng, r.mass, m.nbody)
    f_mass[0] = 1.0  # the world
    m.body_mass[:] *= f_mass
    m.body_inertia[:] *= f_mass[:, None]
    if payload_kg:
        m.body_mass[sim.trunk_body] += payload_kg  # a point mass at the body centre
    f_gain = _factor(rng, r.servo_gain, N_SERVOS)
    m.actuator_gainprm[:N_SERVOS, 0] *= f_gain
    m.actuator_biasprm[:N_SERVOS, 1] *= f_gain
    latency = int(rng.uniform(0.0, r.latency_max_s) / TIMESTEP_S) if r.latency_max_s else 0
    offset = rng.uniform(-r.start_pose_rad, r.start_pose_rad, N_SERVOS) if r.start_pose_rad else np.zeros(N_SERVOS)
    f_noise = float(_factor(rng, r.sensor_noise))
    scaled = replace(noise, **{f.name: getattr(noise, f.name) * f_noise for f in fields(noise)
                               if f.name.endswith("_std")})
    if r.mass or payload_kg:
        mujoco.mj_setConst(m, scratch if scratch is not None else mujoco.MjData(m))
    drawn = {
        "randomized_friction": float(f_friction[0]), "randomized_texture_friction": float(f_friction[1]),
        "randomized_stiffness": float(f_stiff[0]), "randomized_damping": float(f_damp[0]),
        "randomized_mass_kg": float(np.sum(m.body_mass)), "randomized_servo_gain": float(np.mean(f_gain)),
        "randomized_latency_s": latency * TIMESTEP_S, "randomized_sensor_noise": f_noise,
        "payload_kg": float(payload_kg),
    }
    return Instance(into.sim if into is not None else replace(sim, model=m), latency, offset, scaled, drawn)
