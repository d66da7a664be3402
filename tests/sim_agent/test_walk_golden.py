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
    "A": ('ok', '0x1.1678fe4b19f9cp+3', '-0x1.48bd056c2a42dp-3', '0x1.bae147ae147aep+2', '0x1.00effa544ff21p+0', '', '3df2a81047c3c1252b62f4a005d34ddf'),
    "B": ('ok', '0x1.096a705295f4ap+3', '-0x1.7dfc3e1452699p-3', '0x1.cf5c28f5c28f6p+2', '0x1.0036f653d19c5p+0', '', 'cddfaddd77eb1eb4450302b88cb599c3'),
    "A-short": ('ok', '0x1.0b411653cfa69p+3', '-0x1.ec9066efb7a48p-4', '0x1.8000000000000p+0', '0x1.ab9b56ec7f70fp-3', '', '9d4dc5163d183f13000ba2972f91a32b'),
    "A-tipped": ('fallen', '0x0.0p+0', '-0x1.0000000000000p+0', '0x1.47ae147ae147bp-6', '0x1.5ce794baedbddp-7', 'body tilted 103 deg (limit 60)', 'c8ab930da18f90d498707d3dbe48d412'),
    "B-slow": ('ok', '0x1.08f32dbdd43d1p+3', '-0x1.81966666f58eep-3', '0x1.d0a3d70a3d70ap+2', '0x1.0078b57e69185p+0', '', '1eb66046378e676e7cc3a6790d4763d5'),
    "C": ('ok', '0x1.14d301738a5b0p+3', '-0x1.6a50f4259b560p-3', '0x1.bc28f5c28f5c3p+2', '0x1.00279a42a2d75p+0', '', '9010aa0c98f097bdce5a757e75de5771'),
    "D": ('ok', '0x1.088e1100e991fp+3', '-0x1.bf1fb8ebff882p-3', '0x1.d0a3d70a3d70ap+2', '0x1.0016d51144665p+0', '', 'd0bba7d27de1578557128b01e87dc2d7'),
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
