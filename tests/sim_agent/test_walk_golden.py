"""Golden results of mid-genome evaluations in simulation, recorded before the walk procedure moved
to common.walk: the move must leave them bit-identical (status, speed, stability, duration,
distance, reason and a hash of every trace sample)."""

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
}
# name: (status, speed, stability, duration, distance as float.hex(), reason, traces hash)
GOLDEN = {
    "A": ('ok', '0x1.fa62ce4d396d6p+2', '-0x1.1d4504ab9163ap-3', '0x1.e7ae147ae147bp+2', '0x1.013e7b3bb5bfcp+0', '', '44b59af197a7322eadee9f69d836ae97'),
    "B": ('ok', '0x1.1e72a6ac1e817p+1', '-0x1.23580146e0f6dp-2', '0x1.4000000000000p+3', '0x1.7dee339028ac9p-2', '', '716104b09d70387f77f1ede280017a9b'),
    "A-short": ('ok', '0x1.f32c7f80ecde0p+2', '-0x1.0a1d969a725e7p-3', '0x1.8000000000000p+0', '0x1.8f56cc6723e4dp-3', '', '518203bcd9c1533c915f66454bb52a0c'),
    "A-tipped": ('fallen', '0x0.0p+0', '-0x1.0000000000000p+0', '0x1.47ae147ae147bp-6', '0x1.484a7dc443756p-7', 'body tilted 104 deg (limit 60)', '7b653c03f9e8143f8aff4af16859809c'),
    "B-slow": ('ok', '0x1.1fcf291ffb291p+1', '-0x1.22365a72c1738p-2', '0x1.4000000000000p+3', '0x1.7fbee17ff98c1p-2', '', '02ee5c3e2d5a6734094a8b0627813a34'),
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
