"""Shared hypothesis strategies and settings for the tests of common/ (imported by the test files)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from common.parameters import N_PARAMETERS, to_parameters

# Moderate example counts: the whole of tests/common must stay well under a minute on 2 cores.
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MEDIUM = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])

unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False, allow_infinity=False)
genomes = st.lists(unit, min_size=N_PARAMETERS, max_size=N_PARAMETERS).map(np.array)
parameter_sets = genomes.map(to_parameters)
femur_lengths = st.floats(min_value=0.0, max_value=50.0, allow_nan=False)
tibia_lengths = st.floats(min_value=0.0, max_value=100.0, allow_nan=False)
legs = st.sampled_from(("FL", "FR", "BR", "BL"))


def wrap(angle):
    """Angle difference wrapped to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(angle)))
