"""The experiments' statistics against known values: Mann-Whitney U (scipy) on fixed samples and an
exact enumeration, Holm-Bonferroni against a hand calculation, the hypervolume mean and 95% band on
synthetic runs (real run stores driven by the synthetic objective), the distance matrix and the
verdicts on constructed data."""

import csv
import itertools
import math

import numpy as np
import pytest

from common.parameters import PARAMETER_NAMES
from optimizer_agent.experiments import stats
from optimizer_agent.store import RunStore

from .synthetic import drive


# --- Mann-Whitney U -----------------------------------------------------------------------------
def _exact_two_sided(x, y):
    """U of x and the exact two-sided p by enumerating every split of the pooled sample (no ties)."""
    pooled = list(x) + list(y)
    n1 = len(x)

    def u_of(a, b):
        return sum(1.0 for i in a for j in b if i > j)

    u = u_of(x, y)
    mean = n1 * len(y) / 2
    us = []
    for idx in itertools.combinations(range(len(pooled)), n1):
        a = [pooled[i] for i in idx]
        b = [pooled[i] for i in range(len(pooled)) if i not in idx]
        us.append(u_of(a, b))
    p = sum(1 for v in us if abs(v - mean) >= abs(u - mean) - 1e-12) / len(us)
    return u, p


def test_mann_whitney_matches_an_exact_enumeration_and_known_values():
    a = {"x": [1.0, 2.0, 3.0, 4.0, 5.0], "y": [0.3, 4.1, 2.2, 7.5, 1.9]}
    b = {"x": [6.0, 7.0, 8.0, 9.0, 10.0], "y": [3.3, 0.8, 5.6, 6.1, 2.7]}
    table = stats.mann_whitney_table(a, b, ["x", "y"])
    # completely separated samples of 5: U = 0, exact two-sided p = 2 / C(10, 5)
    assert table[0].U == 0.0 and table[0].p == pytest.approx(2 / 252)
    u, p = _exact_two_sided(a["y"], b["y"])
    assert table[1].U == u == 10.0 and table[1].p == pytest.approx(p)
    assert (table[0].n_a, table[0].n_b) == (5, 5)
    # Holm over the two: 2 * 0.00794 for the smaller, then max(that, p_y)
    assert table[0].p_holm == pytest.approx(4 / 252)
    assert table[1].p_holm == pytest.approx(max(4 / 252, p))
    assert not table[0].significant  # 0.0159 is not < 0.01
    assert table[0].median_a == 3.0 and table[0].median_b == 8.0


def test_mann_whitney_flags_only_the_parameter_that_differs_after_holm():
    rng = np.random.default_rng(0)
    a = {n: rng.uniform(0, 1, 30) for n in PARAMETER_NAMES}
    b = {n: rng.uniform(0, 1, 25) for n in PARAMETER_NAMES}
    b["tibia_length"] = b["tibia_length"] + 0.8  # a clear shift
    table = stats.mann_whitney_table(a, b, PARAMETER_NAMES)
    from scipy.stats import mannwhitneyu

    ref = mannwhitneyu(a["tibia_length"], b["tibia_length"], alternative="two-sided")
    row = next(r for r in table if r.parameter == "tibia_length")
    assert row.U == ref.statistic and row.p == ref.pvalue
    assert [r.parameter for r in table if r.significant] == ["tibia_length"]
    assert row.p_holm == pytest.approx(min(1.0, 18 * ref.pvalue))  # the smallest p is multiplied by m
    v = stats.h1_verdict(table)
    assert v.supported and "tibia_length" in v.text and "morphology only" in v.text


def test_mann_whitney_with_an_empty_group_is_not_significant():
    table = stats.mann_whitney_table({"x": [1.0, 2.0]}, {"x": []}, ["x"])
    assert math.isnan(table[0].p) and not table[0].significant
    assert not stats.h1_verdict(table).supported


# --- Holm-Bonferroni ------------------------------------------------------------------------------
def test_holm_against_a_hand_calculation():
    # sorted: 0.005 (x4 = 0.02), 0.01 (x3 = 0.03), 0.03 (x2 = 0.06), 0.04 (x1 = 0.04 -> monotone 0.06)
    p = [0.01, 0.04, 0.03, 0.005]
    assert stats.holm(p).tolist() == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert stats.holm([0.5, 0.9]).tolist() == pytest.approx([1.0, 1.0])  # capped at 1
    out = stats.holm([0.02, math.nan, 0.01])  # NaN is left out of the family
    assert out[0] == pytest.approx(0.02) and math.isnan(out[1]) and out[2] == pytest.approx(0.02)


def test_holm_agrees_with_statsmodels():
    from statsmodels.stats.multitest import multipletests

    p = np.random.default_rng(3).uniform(0, 0.05, 18)
    assert stats.holm(p) == pytest.approx(multipletests(p, method="holm")[1])


# --- hypervolume mean and confidence band ----------------------------------------------------------
def test_mean_ci_of_constructed_curves():
    mean, lo, hi = stats.mean_ci([[1, 2, 3, 9], [3, 4, 5]])  # cut to the shortest curve
    assert mean.tolist() == [2.0, 3.0, 4.0]
    half = 12.706204736174698 * math.sqrt(2) / math.sqrt(2)  # t(0.975, 1) * sd / sqrt(n)
    assert (mean - lo).tolist() == pytest.approx([half] * 3) and (hi - mean).tolist() == pytest.approx([half] * 3)
    m1, l1, _ = stats.mean_ci([[1.0, 2.0]])
    assert m1.tolist() == [1.0, 2.0] and np.isnan(l1).all()


@pytest.fixture(scope="module")
def synthetic_exp1(tmp_path_factory):
    """An Experiment 1 directory whose runs are real stores driven by the synthetic objective."""
    from optimizer_agent.algorithm import AlgorithmConfig
    from optimizer_agent.experiments import exp1

    out = tmp_path_factory.mktemp("exp1")
    options = exp1.Exp1Options(runs_per_surface=3, population=8, generations=3, seed=10)
    meta = exp1.start(out, options)
    for plan in exp1.plan_runs(out, options, meta["id"]):
        config = {"algorithm": AlgorithmConfig(population=8, generations=3, seed=plan.seed).to_dict(),
                  "surface": plan.surface, "kind": "sim"}
        with RunStore.create(plan.run_dir, config, run_id=plan.run_id) as s:
            drive(s)
    return out, exp1.analyse(out)


def test_hypervolume_band_on_synthetic_runs(synthetic_exp1):
    out, _ = synthetic_exp1
    curves = {"A": [], "B": []}
    for name in ("A1", "B1", "A2", "B2", "A3", "B3"):
        with RunStore.open(out / "runs" / name, readonly=True) as s:
            curves[name[0]].append([hv for _, hv in s.hypervolume_history()])
    with open(out / "analysis" / "hypervolume.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 24
    t2 = 4.302652729911275  # t(0.975, 2): three runs per surface
    for r in rows:
        ys = np.array([c[int(r["evaluations"]) - 1] for c in curves[r["surface"]]])
        half = t2 * ys.std(ddof=1) / math.sqrt(3)
        assert float(r["mean"]) == pytest.approx(ys.mean())
        assert float(r["ci_low"]) == pytest.approx(ys.mean() - half)
        assert float(r["ci_high"]) == pytest.approx(ys.mean() + half)
        assert r["runs"] == "3"


def test_mann_whitney_csv_of_synthetic_runs_is_scipy_on_the_pooled_fronts(synthetic_exp1):
    from scipy.stats import mannwhitneyu

    out, analysis = synthetic_exp1
    pooled = {"A": [], "B": []}
    for name in ("A1", "B1", "A2", "B2", "A3", "B3"):
        with RunStore.open(out / "runs" / name, readonly=True) as s:
            pooled[name[0]] += [e["parameters"] for e in s.best_front()]
    with open(out / "analysis" / "mann_whitney.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        assert reader.fieldnames[:5] == ["parameter", "U", "p", "p_holm", "significant"]
        assert {"n_a", "n_b"} <= set(reader.fieldnames)
    assert [r["parameter"] for r in rows] == list(PARAMETER_NAMES)
    ps = []
    for r in rows:
        ref = mannwhitneyu([p[r["parameter"]] for p in pooled["A"]], [p[r["parameter"]] for p in pooled["B"]],
                           alternative="two-sided")
        assert float(r["U"]) == ref.statistic and float(r["p"]) == pytest.approx(ref.pvalue)
        assert int(r["n_a"]) == len(pooled["A"]) and int(r["n_b"]) == len(pooled["B"])
        ps.append(ref.pvalue)
    holm = stats.holm(ps)
    assert [float(r["p_holm"]) for r in rows] == pytest.approx(holm.tolist())
    assert [r["significant"] == "true" for r in rows] == [bool(h < 0.01) for h in holm]
    assert analysis.n == {"A": len(pooled["A"]), "B": len(pooled["B"])}
    for name in ("pareto", "hypervolume", "parameters", "rainclouds", "trajectory"):
        assert (out / "analysis" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"


# --- Experiment 2: distance matrix ---------------------------------------------------------------
def test_distance_matrix_on_constructed_data():
    S = ["A", "B", "C", "D"]
    rows = []
    # individual p: means (speed, stability) A (0, -1), B (10, -1), C (0, 0), D (10, 0) -> after
    # normalisation (speed / 10, stability + 1): A (0,0), B (1,0), C (0,1), D (1,1)
    for s, (sp, st) in zip(S, [(0, -1), (10, -1), (0, 0), (10, 0)]):
        rows += [{"individual": "p", "surface": s, "speed": sp + d, "stability": st} for d in (-0.0, 0.0)]
    # individual q: the same on every surface except D, two evaluations averaging (5, -0.5)
    for s in "ABC":
        rows.append({"individual": "q", "surface": s, "speed": 5.0, "stability": -0.5})
    rows += [{"individual": "q", "surface": "D", "speed": 4.0, "stability": -0.5},
             {"individual": "q", "surface": "D", "speed": 6.0, "stability": -0.5}]
    mean, per = stats.distance_matrix(rows, S)
    r2 = math.sqrt(2)
    assert per["p"] == pytest.approx(np.array([[0, 1, 1, r2], [1, 0, r2, 1], [1, r2, 0, 1], [r2, 1, 1, 0]]))
    assert per["q"] == pytest.approx(np.zeros((4, 4)))
    assert mean == pytest.approx(per["p"] / 2)
    assert (mean == mean.T).all() and (np.diag(mean) == 0).all()


def test_distance_matrix_ignores_a_missing_surface_of_one_individual():
    rows = [{"individual": "p", "surface": "A", "speed": 0.0, "stability": 0.0},
            {"individual": "p", "surface": "B", "speed": 2.0, "stability": 0.0},
            {"individual": "q", "surface": "A", "speed": 1.0, "stability": 1.0}]
    mean, per = stats.distance_matrix(rows, ["A", "B"])
    assert np.isnan(per["q"][0, 1]) and mean[0, 1] == pytest.approx(1.0)


def test_h2_verdict_on_the_papers_matrix_and_on_a_contrary_one():
    S = ["A", "B", "C", "D"]

    def matrix(d):
        m = np.zeros((4, 4))
        for (a, b), v in d.items():
            m[S.index(a), S.index(b)] = m[S.index(b), S.index(a)] = v
        return m

    v = stats.h2_verdict(matrix(stats.PAPER_DISTANCES), S)
    assert v.supported and "A-C and B-D" in v.text
    assert [p[:2] for p in stats.pairs_by_distance(matrix(stats.PAPER_DISTANCES), S)][:2] == [("B", "D"), ("A", "C")]
    contrary = dict(stats.PAPER_DISTANCES)
    contrary[("A", "C")], contrary[("A", "D")] = 0.108, 0.053
    v2 = stats.h2_verdict(matrix(contrary), S)
    assert not v2.supported and v2.text.startswith("H2 is not supported")
    v3 = stats.h2_verdict(matrix({**stats.PAPER_DISTANCES, ("A", "B"): 0.01}), S)
    assert not v3.supported and v3.text.startswith("H2 is partly supported")


def test_minmax():
    assert stats.minmax([2.0, 4.0, 3.0]).tolist() == [0.0, 1.0, 0.5]
    assert stats.minmax([1.0, 1.0]).tolist() == [0.0, 0.0]
