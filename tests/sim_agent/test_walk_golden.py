"""Golden results of mid-genome evaluations in simulation, a refactoring guard: a change that is not
meant to change the physics must leave them as recorded (status, speed, stability, duration, distance,
reason, and a summary of every trace field). Recorded from the model of issue 14 (pair contacts,
torque-speed envelope, seeded textures, per-evaluation randomization on by default); B, B-slow and D
again when their pile drag became a MuJoCo plugin acting every physics step (issue 31: it was a
Python force set every sample, held for 5 steps); a deliberate change of the physics re-records them
(`python -m tests.sim_agent.test_walk_golden` prints the table).

MuJoCo's floating point differs between processors in the last bits (the record was made on one
processor; an AMD EPYC gives values up to 1.5e-14 apart, relative), so numbers compare with a relative
tolerance, REL; a change of one contact parameter by 1% moves them by 3.6e-6 or more (the test below
holds it to that). Status and reason compare exactly, and two walks in one process are bit-identical
(what determinism and resume rely on)."""

import dataclasses
import math

import numpy as np
import pytest

from common import messages as m
from common.parameters import mid_parameters
from sim_agent import runner
from sim_agent.core import SimCore
from sim_agent.surfaces import BUILTIN

SEED = 11
# Measured spread between two processors: 1.5e-14; the smallest effect of a 1% contact change: 3.6e-6.
REL = 1e-9
ABS = 1e-12  # for values that are zero or nearly (a fallen walk's speed)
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
EXACT = ("status", "reason")
# The result's numbers were recorded on one processor, the trace summaries on an AMD EPYC (B, B-slow and D
# entirely on an AMD EPYC).
GOLDEN = {
    'A': {
        'status': 'ok', 'reason': '', 'speed': 8.696155554814572, 'stability': -0.16160283731387376,
        'duration': 6.92, 'distance': 1.0029566073219474,
        'imu_t.n': 693,
        'imu_t.mean': [3.4599999999999995],
        'imu_t.std': [2.0005165999477903],
        'imu_quat.n': 693,
        'imu_quat.mean': [0.9979289671935395, 0.0021269324408768825, -0.0005603284536817157, 0.055403724067835065],
        'imu_quat.std': [0.0017599809215664028, 0.005413994314677592, 0.005955755070336444, 0.031551324855313756],
        'imu_acc.n': 693,
        'imu_acc.mean': [-0.03570756598323287, 0.026678563527607044, 9.78899067059248],
        'imu_acc.std': [1.0813398550526163, 1.4872493117361607, 1.2141039094048092],
        'imu_gyro.n': 693,
        'imu_gyro.mean': [-0.0010022902608596846, -0.0006334821318093908, 0.0326963698146589],
        'imu_gyro.std': [0.12007680487839521, 0.13029564329027382, 0.17192734798294557],
        'pose_t.n': 693,
        'pose_t.mean': [3.4599999999999995],
        'pose_t.std': [2.0005165999477903],
        'pose_pos.n': 693,
        'pose_pos.mean': [-0.057462454547182205, 0.4968012371437196, 0.4984272303747593],
        'pose_pos.std': [0.04079572905100381, 0.28725167862079487, 0.001534011993700371],
        'pose_quat.n': 693,
        'pose_quat.mean': [0.997929428558798, 0.0020670893266001435, -0.0005982448391413543, 0.05540394061693196],
        'pose_quat.std': [0.0017599800997352344, 0.005380455561718364, 0.005934980385753782, 0.03154928527043448],
    },
    'B': {
        'status': 'ok', 'reason': '', 'speed': 8.396996506017725, 'stability': -0.1797952217053615,
        'duration': 7.16, 'distance': 1.0020415830514484,
        'imu_t.n': 717,
        'imu_t.mean': [3.5799999999999996],
        'imu_t.std': [2.069798701967577],
        'imu_quat.n': 717,
        'imu_quat.mean': [0.9987275594025586, 0.0019408802480939246, -8.406125603141457e-05, 0.04250037927410518],
        'imu_quat.std': [0.0010653040751739892, 0.008102783218202196, 0.00869102035001663, 0.02430806379696688],
        'imu_acc.n': 717,
        'imu_acc.mean': [0.0006730144776651861, 0.08538618003908803, 9.829443345740428],
        'imu_acc.std': [1.4991931222408443, 1.8709584945900755, 1.5090157567231892],
        'imu_gyro.n': 717,
        'imu_gyro.mean': [-0.0016106718151636468, 0.0004161337689179194, 0.024191703523234333],
        'imu_gyro.std': [0.17754249742988518, 0.17152348900943967, 0.1350027024706771],
        'pose_t.n': 717,
        'pose_t.mean': [3.5799999999999996],
        'pose_t.std': [2.069798701967577],
        'pose_pos.n': 717,
        'pose_pos.mean': [-0.0539618674669428, 0.5002506536806127, 0.4953098735696465],
        'pose_pos.std': [0.036926785984274825, 0.29114137824710684, 0.0018007118314540195],
        'pose_quat.n': 717,
        'pose_quat.mean': [0.9987291695568568, 0.0018898894931355474, -0.00012275933964949072, 0.04249567313222052],
        'pose_quat.std': [0.0010626624407728206, 0.008095338864441262, 0.008662289625370842, 0.0242668058221837],
    },
    'A-short': {
        'status': 'ok', 'reason': '', 'speed': 8.34581553980492, 'stability': -0.1230211216346694,
        'duration': 1.5, 'distance': 0.208645388495123,
        'imu_t.n': 151,
        'imu_t.mean': [0.75],
        'imu_t.std': [0.43588989435406733],
        'imu_quat.n': 151,
        'imu_quat.mean': [0.9997702607093716, 0.0021027389471350833, -8.778162363954565e-05, 0.014292159785062172],
        'imu_quat.std': [0.00021085524225512766, 0.0052172193347052595, 0.006123493192924089, 0.013637072511922671],
        'imu_acc.n': 151,
        'imu_acc.mean': [-0.1081552313295322, 0.04040553153593819, 9.802867809869284],
        'imu_acc.std': [1.1097654493946985, 1.4173436878979842, 1.1293317450111702],
        'imu_gyro.n': 151,
        'imu_gyro.mean': [-0.006521234677347538, -0.005177994167003196, 0.030174735782690736],
        'imu_gyro.std': [0.1192031399978706, 0.12539093198811346, 0.18509378333494728],
        'pose_t.n': 151,
        'pose_t.mean': [0.75],
        'pose_t.std': [0.43588989435406733],
        'pose_pos.n': 151,
        'pose_pos.mean': [-0.009667193001699185, 0.10752022109568976, 0.49882936627818586],
        'pose_pos.std': [0.006217485574318871, 0.06416067481483467, 0.001525003709077534],
        'pose_quat.n': 151,
        'pose_quat.mean': [0.9997678611994643, 0.002181566114699363, -1.321297793168627e-05, 0.014360904334734345],
        'pose_quat.std': [0.00021228384502345124, 0.0052486272075912156, 0.006151895758482144, 0.013703640414984123],
    },
    'A-tipped': {
        'status': 'fallen', 'reason': 'body tilted 103 deg (limit 60)', 'speed': 0.0, 'stability': -1.0,
        'duration': 0.02, 'distance': 0.010617187553694575,
        'imu_t.n': 3,
        'imu_t.mean': [0.01],
        'imu_t.std': [0.008164965809277261],
        'imu_quat.n': 3,
        'imu_quat.mean': [0.6284485071918625, 0.7777575187199209, -0.0070580749384565695, -0.0030136132740959548],
        'imu_quat.std': [0.007204221145130295, 0.005834918601516893, 0.0008713134018166436, 0.00033366406772267665],
        'imu_acc.n': 3,
        'imu_acc.mean': [-0.08557614937968967, 6.23382225541133, 0.8085138056857183],
        'imu_acc.std': [1.031448431893707, 1.1983444563159265, 2.7511467000145116],
        'imu_gyro.n': 3,
        'imu_gyro.mean': [-2.548589629262356, -0.08020644145677262, 0.09504467453004979],
        'imu_gyro.std': [0.040290565822434586, 0.01952429904812644, 0.014905487522946079],
        'pose_t.n': 3,
        'pose_t.mean': [0.01],
        'pose_t.std': [0.008164965809277261],
        'pose_pos.n': 3,
        'pose_pos.mean': [-0.014751634654319293, 0.04651519229195707, 0.23278231457102525],
        'pose_pos.std': [0.00012802252823510945, 0.0043391927476797605, 0.001337391342828614],
        'pose_quat.n': 3,
        'pose_quat.mean': [0.6276679580415185, 0.7783858734540395, -0.00717993366305462, -0.002811016677328976],
        'pose_quat.std': [0.0073121239917214535, 0.00591440999602013, 0.0005787589502302241, 0.00036170184214189054],
    },
    'B-slow': {
        'status': 'ok', 'reason': '', 'speed': 8.377067740399767, 'stability': -0.18017476644197122,
        'duration': 7.18, 'distance': 1.0024557729345054,
        'imu_t.n': 719,
        'imu_t.mean': [3.59],
        'imu_t.std': [2.0755722102591374],
        'imu_quat.n': 719,
        'imu_quat.mean': [0.9986645672877944, 0.001894577773540827, -7.696881728644066e-05, 0.04382864633254947],
        'imu_quat.std': [0.00110413499133958, 0.0081111617602494, 0.00866585409679956, 0.024544436619963472],
        'imu_acc.n': 719,
        'imu_acc.mean': [-0.003228294875132105, 0.0884374042630469, 9.831574752523066],
        'imu_acc.std': [1.4944050854413113, 1.8685080624234869, 1.5130190343664045],
        'imu_gyro.n': 719,
        'imu_gyro.mean': [-0.0016394771978377142, 0.0004900610789389325, 0.023978956774988885],
        'imu_gyro.std': [0.17733320442742084, 0.17147336009951294, 0.13615151992583283],
        'pose_t.n': 719,
        'pose_t.mean': [3.59],
        'pose_t.std': [2.0755722102591374],
        'pose_pos.n': 719,
        'pose_pos.mean': [-0.057897965848080615, 0.49917888893274487, 0.4953164463034823],
        'pose_pos.std': [0.03783577696425919, 0.2916854701022272, 0.001796888490212405],
        'pose_quat.n': 719,
        'pose_quat.mean': [0.9986670011425479, 0.0018426246026263915, -0.00011575749144524249, 0.04381733985380305],
        'pose_quat.std': [0.0011013538339326567, 0.008060085584475674, 0.008626986698116032, 0.02450000066274971],
    },
    'C': {
        'status': 'ok', 'reason': '', 'speed': 8.754876936712911, 'stability': -0.1769752913400104,
        'duration': 6.88, 'distance': 1.003892555409747,
        'imu_t.n': 689,
        'imu_t.mean': [3.44],
        'imu_t.std': [1.9889695824722913],
        'imu_quat.n': 689,
        'imu_quat.mean': [0.997462272175546, 0.00014656872086188524, -0.00027136744178910655, 0.06060785235358169],
        'imu_quat.std': [0.0021959274302077274, 0.005916014156521068, 0.00690028494602315, 0.03616868042504842],
        'imu_acc.n': 689,
        'imu_acc.mean': [-0.025416022190794075, 0.03656499540001277, 9.841229843564149],
        'imu_acc.std': [1.0474543375981438, 1.5528032655685375, 1.3423207376090185],
        'imu_gyro.n': 689,
        'imu_gyro.mean': [0.001973665743823332, 0.001624201952826976, 0.033699183219731275],
        'imu_gyro.std': [0.1225734835669991, 0.1358796617153659, 0.18397409689732386],
        'pose_t.n': 689,
        'pose_t.mean': [3.44],
        'pose_t.std': [1.9889695824722913],
        'pose_pos.n': 689,
        'pose_pos.mean': [-0.06349250077526142, 0.49942359968318134, 0.5006600386383914],
        'pose_pos.std': [0.04328967882644876, 0.2896602315919696, 0.00214744206807035],
        'pose_quat.n': 689,
        'pose_quat.mean': [0.9974627095786207, 8.355613912739271e-05, -0.0003209349939880904, 0.06060930456495757],
        'pose_quat.std': [0.002195330064474606, 0.0059051152980839445, 0.00687431026360145, 0.03616074137726164],
    },
    'D': {
        'status': 'ok', 'reason': '', 'speed': 8.654342228670604, 'stability': -0.19359864427624252,
        'duration': 6.94, 'distance': 1.0010189177828999,
        'imu_t.n': 695,
        'imu_t.mean': [3.4699999999999993],
        'imu_t.std': [2.0062901086333453],
        'imu_quat.n': 695,
        'imu_quat.mean': [0.9977818388619368, 0.002270520444531759, -0.0005694512481531067, 0.05589800212954896],
        'imu_quat.std': [0.0018404674299852789, 0.0077672745577888475, 0.00858883119527516, 0.03411524529714287],
        'imu_acc.n': 695,
        'imu_acc.mean': [-0.009531757430473123, 0.060941167825290354, 9.782536613751248],
        'imu_acc.std': [1.5838164389628615, 1.7334454464336688, 1.3112596424517222],
        'imu_gyro.n': 695,
        'imu_gyro.mean': [-0.002954426608959384, -0.0020071161162701417, 0.03144318776449102],
        'imu_gyro.std': [0.172543180649611, 0.17346770289128757, 0.14644929824099528],
        'pose_t.n': 695,
        'pose_t.mean': [3.4699999999999993],
        'pose_t.std': [2.0062901086333453],
        'pose_pos.n': 695,
        'pose_pos.mean': [-0.0616344447997078, 0.4904811460051151, 0.49680862820899285],
        'pose_pos.std': [0.0436751386107412, 0.28670797371098705, 0.0018102404355185662],
        'pose_quat.n': 695,
        'pose_quat.mean': [0.9977828339112357, 0.002211585366816212, -0.000601625980686935, 0.055897819927525454],
        'pose_quat.std': [0.0018398380038105314, 0.0077132030894484765, 0.008567497311047098, 0.03410742587478365],
    },
}


def evaluate(case: str, surfaces=None) -> m.EvaluationResult:
    surface, config, limits = CASES[case]
    core = SimCore("sim-golden", surface, surfaces=surfaces, config=runner.RunConfig(**config))
    try:
        request = m.EvaluationRequest(eval_id="g1", run_id="r1", individual_id="i1",
                                      parameters=mid_parameters(), seed=SEED,
                                      **({"limits": limits} if limits else {}))
        return core.evaluate(request, lambda *a: None, lambda: False)
    finally:
        core.close()


def summary(r: m.EvaluationResult) -> dict:
    """The record of one walk: the result's fields, and per trace field its sample count and the
    mean and standard deviation of each column (a physics change moves them; a hash would also
    break on the last bits)."""
    out = {"status": r.status, "reason": r.reason, "speed": r.speed_m_per_min, "stability": r.stability,
           "duration": r.duration_s, "distance": r.distance_m}
    for name in r.traces.__struct_fields__:
        a = np.asarray(getattr(r.traces, name), dtype=float).reshape(len(getattr(r.traces, name)), -1)
        out[f"{name}.n"] = len(a)
        out[f"{name}.mean"] = [float(v) for v in a.mean(axis=0)]
        out[f"{name}.std"] = [float(v) for v in a.std(axis=0)]
    return out


def mismatches(got: dict, record: dict) -> list[str]:
    """The names of the record's entries that `got` does not match (exact or within REL)."""
    bad = []
    for key, want in record.items():
        have = got.get(key)
        if key in EXACT or key.endswith(".n"):
            ok = have == want
        else:
            have, want = np.atleast_1d(have), np.atleast_1d(want)
            ok = have.shape == want.shape and all(math.isclose(x, y, rel_tol=REL, abs_tol=ABS)
                                                  for x, y in zip(have, want))
        if not ok:
            bad.append(key)
    return bad


@pytest.mark.parametrize("case", list(CASES))
def test_mid_genome_evaluation_matches_the_record(case):
    got = summary(evaluate(case))
    assert mismatches(got, GOLDEN[case]) == [], {k: (got.get(k), GOLDEN[case][k])
                                                 for k in mismatches(got, GOLDEN[case])}


def test_a_one_percent_change_of_a_contact_parameter_falls_outside_the_tolerance():
    surfaces = dict(BUILTIN, A=dataclasses.replace(BUILTIN["A"], friction=BUILTIN["A"].friction * 1.01))
    bad = mismatches(summary(evaluate("A", surfaces)), GOLDEN["A"])
    assert {"speed", "stability", "distance"} <= set(bad)
    assert any(k.startswith("pose_pos.") for k in bad)  # the traces alone would show it too
    assert any(k.startswith("imu_acc.") for k in bad)


def test_a_one_percent_change_of_the_pile_drag_falls_outside_the_tolerance():
    surfaces = dict(BUILTIN, D=dataclasses.replace(BUILTIN["D"], pile_drag=BUILTIN["D"].pile_drag * 1.01))
    bad = mismatches(summary(evaluate("D", surfaces)), GOLDEN["D"])
    assert {"speed", "stability", "distance"} <= set(bad)


def test_two_walks_with_one_seed_in_one_process_are_bit_identical():
    a, b = evaluate("D"), evaluate("D")
    assert a.speed_m_per_min.hex() == b.speed_m_per_min.hex()
    assert a.stability.hex() == b.stability.hex()
    assert a.distance_m.hex() == b.distance_m.hex()
    for name in a.traces.__struct_fields__:
        assert np.array_equal(np.asarray(getattr(a.traces, name)), np.asarray(getattr(b.traces, name))), name


if __name__ == "__main__":
    for case in CASES:
        print(f"    {case!r}: {summary(evaluate(case))!r},")
