"""Golden results of mid-genome evaluations in simulation, a refactoring guard: a change that is not
meant to change the physics must leave them as recorded (status, speed, stability, duration, distance,
reason, and a summary of every trace field). Recorded from the model of issue 14 (pair contacts,
torque-speed envelope, seeded textures, per-evaluation randomization on by default); B, B-slow and D
again when their pile drag became a MuJoCo plugin acting every physics step (issue 31: it was a
Python force set every sample, held for 5 steps); all of them when the built-in A-D were calibrated
again, on evolved individuals (issue 28); a deliberate change of the physics re-records them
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
# Recorded on an AMD EPYC (the calibrated A-D of issue 28).
GOLDEN = {
    'A': {
        'status': 'ok', 'reason': '', 'speed': 8.69520893279747, 'stability': -0.16200399202757282,
        'duration': 6.92, 'distance': 1.0028474302493082,
        'imu_t.n': 693,
        'imu_t.mean': [3.4599999999999995],
        'imu_t.std': [2.0005165999477903],
        'imu_quat.n': 693,
        'imu_quat.mean': [0.997871045069875, 0.0021678384214219373, -0.0005577255751817271, 0.05623513475180087],
        'imu_quat.std': [0.0018021686537917736, 0.005443449301007057, 0.005997359214781551, 0.03189246274063724],
        'imu_acc.n': 693,
        'imu_acc.mean': [-0.023574935843957444, 0.046727490387485006, 9.789927231917549],
        'imu_acc.std': [1.0599321966357256, 1.4756433657617374, 1.2257515500979281],
        'imu_gyro.n': 693,
        'imu_gyro.mean': [-0.0008421171319201068, -0.0006301197106996064, 0.033005599373641274],
        'imu_gyro.std': [0.12059655181533642, 0.13085068524986807, 0.17241627823133837],
        'pose_t.n': 693,
        'pose_t.mean': [3.4599999999999995],
        'pose_t.std': [2.0005165999477903],
        'pose_pos.n': 693,
        'pose_pos.mean': [-0.05844001317361115, 0.49662590071793494, 0.4984182259327805],
        'pose_pos.std': [0.041279700652116044, 0.2871987049008544, 0.0015370883517968616],
        'pose_quat.n': 693,
        'pose_quat.mean': [0.9978715037957369, 0.0021080290721641882, -0.0005957061492263807, 0.056235350329889626],
        'pose_quat.std': [0.00180215099120252, 0.005410723300377118, 0.005977290036273656, 0.03189038981128008],
    },
    'B': {
        'status': 'ok', 'reason': '', 'speed': 8.603595451229902, 'stability': -0.17208653793148682,
        'duration': 6.98, 'distance': 1.0008849374930786,
        'imu_t.n': 699,
        'imu_t.mean': [3.49],
        'imu_t.std': [2.01783712590156],
        'imu_quat.n': 699,
        'imu_quat.mean': [0.9982170512044688, 0.0024470016594601695, -0.00034805833720121497, 0.051265608532310124],
        'imu_quat.std': [0.0014759909135664314, 0.007292899580017847, 0.008039030494244542, 0.028433363501263277],
        'imu_acc.n': 699,
        'imu_acc.mean': [-0.015833901919995202, 0.038167152746919834, 9.775582971262338],
        'imu_acc.std': [1.4244245330894063, 1.5951363947300938, 1.2061717423186626],
        'imu_gyro.n': 699,
        'imu_gyro.mean': [-0.001617676474627031, -0.0010591772153800366, 0.02893884364154515],
        'imu_gyro.std': [0.15901565420450683, 0.16121830407668253, 0.14640154805028888],
        'pose_t.n': 699,
        'pose_t.mean': [3.49],
        'pose_t.std': [2.01783712590156],
        'pose_pos.n': 699,
        'pose_pos.mean': [-0.058848086688954096, 0.49340599920497874, 0.49653556051330305],
        'pose_pos.std': [0.040124180895187544, 0.28719826605886817, 0.0016357105639188713],
        'pose_quat.n': 699,
        'pose_quat.mean': [0.998218726763141, 0.0023894030589378446, -0.00038539049438362724, 0.05126783051321901],
        'pose_quat.std': [0.0014740782506436551, 0.0071914385799682476, 0.007995504599103581, 0.028413157721347386],
    },
    'A-short': {
        'status': 'ok', 'reason': '', 'speed': 8.344185937698681, 'stability': -0.12343874899265979,
        'duration': 1.5, 'distance': 0.20860464844246704,
        'imu_t.n': 151,
        'imu_t.mean': [0.75],
        'imu_t.std': [0.43588989435406733],
        'imu_quat.n': 151,
        'imu_quat.mean': [0.9997644242025385, 0.0021370216046051687, -9.148410725535344e-05, 0.014541038966271444],
        'imu_quat.std': [0.00021712497811977223, 0.0052467005804319395, 0.006171355475866372, 0.013762936293579804],
        'imu_acc.n': 151,
        'imu_acc.mean': [-0.09039066905798433, 0.04801543809585519, 9.797049046157337],
        'imu_acc.std': [1.1229890323129912, 1.4157682942809395, 1.1183317673627835],
        'imu_gyro.n': 151,
        'imu_gyro.mean': [-0.00639982728009848, -0.005376655420156762, 0.030917690105127783],
        'imu_gyro.std': [0.1197469380617663, 0.1261873206358229, 0.18569527485761234],
        'pose_t.n': 151,
        'pose_t.mean': [0.75],
        'pose_t.std': [0.43588989435406733],
        'pose_pos.n': 151,
        'pose_pos.mean': [-0.00997290724047357, 0.10746382005779681, 0.4988176398576743],
        'pose_pos.std': [0.006415401990642035, 0.06410249294348147, 0.0015244598865545194],
        'pose_quat.n': 151,
        'pose_quat.mean': [0.9997619917457277, 0.0022158211629408286, -1.6916949729993924e-05, 0.01460977998294493],
        'pose_quat.std': [0.00021858872475225932, 0.005277493537268087, 0.006199674680308546, 0.013829980283715878],
    },
    'A-tipped': {
        'status': 'fallen', 'reason': 'body tilted 103 deg (limit 60)', 'speed': 0.0, 'stability': -1.0,
        'duration': 0.02, 'distance': 0.010511365309042503,
        'imu_t.n': 3,
        'imu_t.mean': [0.01],
        'imu_t.std': [0.008164965809277261],
        'imu_quat.n': 3,
        'imu_quat.mean': [0.6282906542204331, 0.7778716115552301, -0.00842483368246298, -0.0030260243020630907],
        'imu_quat.std': [0.007176767574110755, 0.005813620683671483, 0.0010303632640131437, 0.00033058032858042076],
        'imu_acc.n': 3,
        'imu_acc.mean': [0.014535010266094531, 6.209225046360124, 0.6144467784848192],
        'imu_acc.std': [0.907473396794565, 1.127071023494853, 2.5115134046104814],
        'imu_gyro.n': 3,
        'imu_gyro.mean': [-2.5393605696455626, -0.10204171647648068, 0.13107093511396162],
        'imu_gyro.std': [0.04086471985096947, 0.01575103098821866, 0.016333681933515493],
        'pose_t.n': 3,
        'pose_t.mean': [0.01],
        'pose_t.std': [0.008164965809277261],
        'pose_pos.n': 3,
        'pose_pos.mean': [-0.01524901307647341, 0.04615082407047002, 0.2329771411158048],
        'pose_pos.std': [0.00018318208802126903, 0.004293930892791322, 0.0013640596682467537],
        'pose_quat.n': 3,
        'pose_quat.mean': [0.6275101359594298, 0.7784995495470607, -0.008546744730415308, -0.0028220896607799063],
        'pose_quat.std': [0.007284935360240216, 0.005892838930677428, 0.0007378770687160073, 0.0003595708925546636],
    },
    'B-slow': {
        'status': 'ok', 'reason': '', 'speed': 8.552103080217693, 'stability': -0.17264313819789617,
        'duration': 7.02, 'distance': 1.00059606038547,
        'imu_t.n': 703,
        'imu_t.mean': [3.5100000000000002],
        'imu_t.std': [2.0293841430345316],
        'imu_quat.n': 703,
        'imu_quat.mean': [0.9981118758855163, 0.002372778412911397, -0.00032772641586081684, 0.05313883729876481],
        'imu_quat.std': [0.0015382501766464387, 0.007243985393143735, 0.007989910147161978, 0.028714621757721274],
        'imu_acc.n': 703,
        'imu_acc.mean': [0.000118258800705682, 0.02901706132201578, 9.778439018295263],
        'imu_acc.std': [1.4306374273642233, 1.597994323274461, 1.2062977802548858],
        'imu_gyro.n': 703,
        'imu_gyro.mean': [-0.001990279745206328, -0.0007582970083967461, 0.028560156891901417],
        'imu_gyro.std': [0.15837983726576388, 0.1604895174352686, 0.1473088915574604],
        'pose_t.n': 703,
        'pose_t.mean': [3.5100000000000002],
        'pose_t.std': [2.0293841430345316],
        'pose_pos.n': 703,
        'pose_pos.mean': [-0.06361692618676616, 0.49334235405737037, 0.49653305071314335],
        'pose_pos.std': [0.0416789019566236, 0.28844507301248695, 0.001626377638520775],
        'pose_quat.n': 703,
        'pose_quat.mean': [0.9981135639397374, 0.002320070648870122, -0.000357571477296024, 0.05313989247668191],
        'pose_quat.std': [0.0015346792865815605, 0.00719906263528896, 0.007945479837057958, 0.028681742079664157],
    },
    'C': {
        'status': 'ok', 'reason': '', 'speed': 8.69288344565722, 'stability': -0.1772490507269135,
        'duration': 6.92, 'distance': 1.0025792240657994,
        'imu_t.n': 693,
        'imu_t.mean': [3.4599999999999995],
        'imu_t.std': [2.0005165999477903],
        'imu_quat.n': 693,
        'imu_quat.mean': [0.9976426683716166, -0.00025421214120221005, 3.044703545779046e-05, 0.0585356423105195],
        'imu_quat.std': [0.0020104460499818485, 0.006283164236048415, 0.007649362696442673, 0.03435966351728644],
        'imu_acc.n': 693,
        'imu_acc.mean': [-0.019431511126411026, 0.04693209639436957, 9.827364798512846],
        'imu_acc.std': [1.1040081352293043, 1.5496314014002701, 1.3713171598294494],
        'imu_gyro.n': 693,
        'imu_gyro.mean': [0.0013904969851683978, 0.002129400405772006, 0.03186829585457319],
        'imu_gyro.std': [0.13054499023717533, 0.14168165654611964, 0.1770419246753875],
        'pose_t.n': 693,
        'pose_t.mean': [3.4599999999999995],
        'pose_t.std': [2.0005165999477903],
        'pose_pos.n': 693,
        'pose_pos.mean': [-0.06118076671573664, 0.4996690065859466, 0.5008320754232664],
        'pose_pos.std': [0.04163075960596146, 0.2897966758789062, 0.002553428050109597],
        'pose_quat.n': 693,
        'pose_quat.mean': [0.9976430977616465, -0.0003140653275436048, -7.760467513909647e-06, 0.058535641432895844],
        'pose_quat.std': [0.002010031597135699, 0.006236472084857167, 0.007636885978620658, 0.03435802140392036],
    },
    'D': {
        'status': 'ok', 'reason': '', 'speed': 8.67178616628424, 'stability': -0.18124507775350468,
        'duration': 6.92, 'distance': 1.000146004511449,
        'imu_t.n': 693,
        'imu_t.mean': [3.4599999999999995],
        'imu_t.std': [2.0005165999477903],
        'imu_quat.n': 693,
        'imu_quat.mean': [0.9980290683090299, 0.0023048770681659983, -0.0007073682740234984, 0.05310920496530084],
        'imu_quat.std': [0.0016437955988597367, 0.007176554343280675, 0.007932047294142422, 0.03153499579038425],
        'imu_acc.n': 693,
        'imu_acc.mean': [0.004952393815770081, 0.09000703529431939, 9.801612410180569],
        'imu_acc.std': [1.4485744510269158, 1.6564075076773477, 1.2888231455756658],
        'imu_gyro.n': 693,
        'imu_gyro.mean': [-0.002360167735190591, -0.0016443602554529096, 0.030299185119274433],
        'imu_gyro.std': [0.1587986376846096, 0.16198821802642757, 0.15224927356418544],
        'pose_t.n': 693,
        'pose_t.mean': [3.4599999999999995],
        'pose_t.std': [2.0005165999477903],
        'pose_pos.n': 693,
        'pose_pos.mean': [-0.05714544885538697, 0.4925308741627264, 0.49728093396916895],
        'pose_pos.std': [0.039881686547891995, 0.2869140444287417, 0.0017482225140339701],
        'pose_quat.n': 693,
        'pose_quat.mean': [0.9980295461204078, 0.0022450918892721354, -0.0007451483981370788, 0.053109369225243626],
        'pose_quat.std': [0.001643810322335132, 0.007142723197467321, 0.007929264334116948, 0.03153142000495173],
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
