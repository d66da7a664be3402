"""An instantiation into a kept model copy (randomize.ModelCopy, what runner.evaluate uses) is the
instantiation into a fresh copy of the model, field by field, whatever instantiations went before."""

import numpy as np
import pytest

from sim_agent import randomize
from sim_agent.randomize import ModelCopy, Randomization, instantiate

# one after another into the same copy: each changes other fields than the one before leaves
SEQUENCE = [(0, Randomization(), 0.0), (1, Randomization(), 2.0), (2, randomize.OFF, 0.0),
            (3, Randomization(mass=0.0), 0.0), (4, Randomization(friction=0.0, servo_gain=0.0), 5.0),
            (5, randomize.OFF, 0.0), (6, Randomization(), 0.0)]


def model_fields(m):
    arrays = {n: getattr(m, n).copy() for n in dir(m)
              if not n.startswith("_") and isinstance(getattr(m, n), np.ndarray)}
    stat = {n: np.copy(getattr(m.stat, n)) for n in dir(m.stat) if not n.startswith("_")}
    return arrays, stat


@pytest.mark.parametrize("surface", ["A", "B", "D"])
def test_an_instantiation_into_a_model_copy_is_one_into_a_fresh_copy_field_by_field(sims, surface):
    sim = sims[surface]
    compiled = model_fields(sim.model)[0]
    kept = ModelCopy(sim)
    for seed, randomization, payload in SEQUENCE:
        fresh = instantiate(sim, seed, randomization, payload_kg=payload)
        into = instantiate(sim, seed, randomization, payload_kg=payload, into=kept)
        assert into.sim.model is kept.sim.model and fresh.sim.model is not sim.model
        (a, sa), (b, sb) = model_fields(fresh.sim.model), model_fields(into.sim.model)
        assert len(a) > 400 and a.keys() == b.keys()
        assert [n for n in a if not np.array_equal(a[n], b[n], equal_nan=True)] == []
        assert all(np.array_equal(sa[n], sb[n]) for n in sa)
        assert (fresh.latency_steps, fresh.noise, fresh.drawn) == (into.latency_steps, into.noise, into.drawn)
        assert np.array_equal(fresh.start_offset_rad, into.start_offset_rad)
    after = model_fields(sim.model)[0]
    assert [n for n in compiled if not np.array_equal(compiled[n], after[n], equal_nan=True)] == []  # untouched


def test_a_model_copy_of_another_model_is_refused(sims):
    with pytest.raises(ValueError, match="another model"):
        instantiate(sims["A"], 0, into=ModelCopy(sims["B"]))
