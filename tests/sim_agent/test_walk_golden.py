"""Golden results of mid-genome evaluations in simulation, a refactoring guard: a change that is not
meant to change the physics must leave them bit-identical (status, speed, stability, duration,
distance, reason and a hash of every trace sample). Recorded from the model of issue 14 (pair
contacts, torque-speed envelope, seeded textures, per-evaluation randomization on by default); a
deliberate change of the physics re-records them (print the tuples with the loop of this test)."""

import hashlib

import numpy as np
import pytest

from common import messages as m
from common.parameters import mid_parameters
from sim_agent import runner
from sim_agent.core import SimCore

SEED = 11
# name: (surface, RunConfig fields, limits)
CASES = {
    "A": ("A", {}, None),
    "B": ("B", {}, None),
    "A-short": ("A", {}, m.EvaluationLimits(duration_s=1.5)),  # stops on duration
    "A-tipped": ("A", {"start_roll_rad": 2.0}, None),  # stops on the fall
    "B-slow": ("B", {"reconfigure": "slow", "extension_speed_mm_s": 20.0}, None),
    "C": ("C", {}, None),  # the seeded height field
    "D": ("D", {}, None),
}
# name: (status, speed, stability, duration, distance as float.hex(), reason, traces hash)
GOLDEN = {
    "A": ('ok', '0x1.1646e8039b6f3p+3', '-0x1.4af66da9a1946p-3', '0x1.bae147ae147aep+2', '0x1.00c1c3a3c13fbp+0', '', 'a72bfdde6843f81b76c823acd62ac3e0'),
    "B": ('ok', '0x1.0cb431ea06047p+3', '-0x1.70387c2f4199bp-3', '0x1.ca3d70a3d70a4p+2', '0x1.0085cbfb675dbp+0', '', '250a5e78724dea60a60939c49fd5e7b4'),
    "A-short": ('ok', '0x1.0b10ebc03d24ap+3', '-0x1.f7e4fee235d59p-4', '0x1.8000000000000p+0', '0x1.ab4e460061d43p-3', '', '9069314a4d94025aa3087d5fa33aa697'),
    "A-tipped": ('fallen', '0x0.0p+0', '-0x1.0000000000000p+0', '0x1.47ae147ae147bp-6', '0x1.5be76ca8c86c7p-7', 'body tilted 103 deg (limit 60)', '96c595d9090e8c282850c24febd6dafe'),
    "B-slow": ('ok', '0x1.0c10f046020f9p+3', '-0x1.70ff79a089f42p-3', '0x1.cb851eb851eb8p+2', '0x1.00a0f0f1c8a0fp+0', '', '13cf4696c7b258fa2381698ce1e352e4'),
    "C": ('ok', '0x1.1827f3ad75f8cp+3', '-0x1.6a7205840b17ep-3', '0x1.b851eb851eb85p+2', '0x1.00ff1a3e2ec78p+0', '', 'ac3f6675cf8f8f7a9547619e19a6e8f0'),
    "D": ('ok', '0x1.14ff2ee042672p+3', '-0x1.8a635a0cfe022p-3', '0x1.bc28f5c28f5c3p+2', '0x1.00507b3f78d64p+0', '', 'adfe8d7a95b045ab588cd5edca7a5e0b'),
}


def traces_hash(traces: m.Traces) -> str:
    h = hashlib.sha256()
    for name in traces.__struct_fields__:
        h.update(name.encode())
        h.update(np.asarray(getattr(traces, name), dtype=float).tobytes())
    return h.hexdigest()[:32]


@pytest.mark.parametrize("case", list(CASES))
def test_mid_genome_evaluation_is_bit_identical_to_the_recorded_one(case):
    surface, config, limits = CASES[case]
    core = SimCore("sim-golden", surface, config=runner.RunConfig(**config))
    try:
        request = m.EvaluationRequest(eval_id="g1", run_id="r1", individual_id="i1",
                                      parameters=mid_parameters(), seed=SEED,
                                      **({"limits": limits} if limits else {}))
        r = core.evaluate(request, lambda *a: None, lambda: False)
    finally:
        core.close()
    got = (r.status, r.speed_m_per_min.hex(), r.stability.hex(), r.duration_s.hex(), r.distance_m.hex(),
           r.reason, traces_hash(r.traces))
    assert got == GOLDEN[case]
