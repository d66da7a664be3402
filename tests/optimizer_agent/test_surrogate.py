"""The surrogate (optimizer_agent.surrogate) and the adaptation's ask/tell (optimizer_agent.adapt) on a
synthetic two-objective problem: proposals in the genome box, never an evaluated genome again,
reproducible with the seed, and better than as many random genomes; with three objectives the
same; and its fast parts against what they stand for (scikit-learn's prediction, the difference
of common.fitness.hypervolume_2d's areas, moocore's exact hypervolume)."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

pytest.importorskip("sklearn")

import moocore  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from common.fitness import HYPERVOLUME_REFERENCE, OBJECTIVE_UPPER, hypervolume_2d  # noqa: E402
from optimizer_agent.adapt import AdaptConfig, AdaptError, Adaptation, ArchiveSeeds, restore  # noqa: E402
from optimizer_agent.store import RunStore  # noqa: E402
from pymoo.operators.crossover.sbx import cross_sbx  # noqa: E402
from pymoo.operators.mutation.pm import mut_pm  # noqa: E402
from pymoo.operators.survival.rank_and_crowding.metrics import calc_crowding_distance  # noqa: E402
from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: E402
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel  # noqa: E402

from optimizer_agent.surrogate import (Surrogate, crowding, fit, gain_2d, gain_exact, inner_nsga2,  # noqa: E402
                                       log_marginal_likelihood, normalised, polynomial_mutation, posterior,
                                       sbx)

D = 18


def objectives(X):
    """Speed peaks at x0 = 0.7, stability at x1 = 0.3 and x0 = 0.4: a trade-off front."""
    X = np.atleast_2d(X)
    speed = 20.0 * np.exp(-8 * (X[:, 0] - 0.7) ** 2) * (1 - 0.3 * X[:, 2])
    stab = -0.05 - 0.5 * (X[:, 1] - 0.3) ** 2 - 0.4 * (X[:, 0] - 0.4) ** 2
    return np.column_stack([speed, stab])


def hv(Y):
    return hypervolume_2d(Y, upper=OBJECTIVE_UPPER)


@pytest.mark.slow
def test_proposals_are_in_the_box_new_and_reproducible():
    rng = np.random.default_rng(0)
    X = rng.random((10, D))
    s = Surrogate(X, objectives(X))
    a, b = s.propose(4, seed=3), Surrogate(X, objectives(X)).propose(4, seed=3)
    assert a.shape == (4, D) and np.all((a >= 0) & (a <= 1))
    assert np.array_equal(a, b)
    assert len({x.tobytes() for x in a}) == 4
    assert not ({x.tobytes() for x in a} & {x.tobytes() for x in X})


@pytest.mark.slow
def test_the_adaptation_beats_random_search_on_a_synthetic_problem():
    cfg = AdaptConfig(budget=24, batch=4, seeds=0, seed=5)
    ad = Adaptation(cfg, ArchiveSeeds(None), lambda g: None)
    while not ad.done:
        G = ad.ask()
        ad.tell(G, objectives(np.array(G)))
    rand = np.random.default_rng(5).random((24, D))
    assert hv(ad.Y) > hv(objectives(rand))
    assert ad.phase(0) == "probe" and ad.phase(1) == "surrogate"


@pytest.mark.parametrize("bad", [dict(budget=7, batch=2), dict(budget=0), dict(seeds=32), dict(batch=0),
                                 dict(seed=-1), dict(kappa=float("nan"))])
def test_bad_settings_are_refused(bad):
    with pytest.raises(AdaptError):
        AdaptConfig(**bad)


@pytest.mark.parametrize("n", [12, pytest.param(3 * D, marks=pytest.mark.slow)])  # one length scale; one per gene
@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")  # scikit-learn's own fit, the yardstick
def test_the_gp_is_scikit_learns_bit_for_bit(n):
    """The factor, alpha and prediction at the fitted hyperparameters, and the fit's likelihood,
    against scikit-learn's GaussianProcessRegressor (normalize_y) with the same kernel; a constant
    target among them."""
    rng = np.random.default_rng(2)
    X, C = rng.random((n, D)), rng.random((200, D))
    for y in (np.full(n, 3.0), objectives(X)[:, 0], objectives(X)[:, 1]):
        ours = fit(X, y)
        kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * Matern(np.exp(ours.theta[1:-1]), (1e-2, 1e2), nu=2.5)
                  + WhiteKernel(1.0, (1e-6, 1e0))).clone_with_theta(ours.theta)
        theirs = GaussianProcessRegressor(kernel, normalize_y=True, optimizer=None).fit(X, y)
        mean, std = theirs.predict(C, return_std=True)
        assert np.array_equal(ours.L, theirs.L_) and np.array_equal(ours.alpha, theirs.alpha_)
        assert np.array_equal(posterior(ours, C)[0], mean) and np.array_equal(posterior(ours, C)[1], std)
    best = GaussianProcessRegressor(initial_kernel(n), normalize_y=True).fit(X, y)  # scikit-learn's own fit
    assert theirs.log_marginal_likelihood_value_ >= best.log_marginal_likelihood_value_ - 1e-3 * abs(
        best.log_marginal_likelihood_value_)  # of the last, non-constant target


def initial_kernel(n):
    """scikit-learn's kernel at the initial hyperparameters, as the surrogate's fit starts."""
    scale = np.full(D, 0.5) if n >= 3 * D else 0.5
    return ConstantKernel(1.0, (1e-3, 1e3)) * Matern(scale, (1e-2, 1e2), nu=2.5) + WhiteKernel(1e-2, (1e-6, 1e0))


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 40), st.integers(0, 2**32 - 1))
def test_the_likelihood_and_its_gradient_are_scikit_learns(n, seed):
    """log_marginal_likelihood against GaussianProcessRegressor.log_marginal_likelihood at random
    hyperparameters in the bounds, one length scale and one per gene."""
    rng = np.random.default_rng(seed)
    X = rng.random((n, D))
    y = normalised(objectives(X)[:, int(rng.integers(0, 2))] + rng.normal(0, 0.1, n))
    for kernel in (initial_kernel(n), initial_kernel(3 * D)):
        theta = rng.uniform(kernel.bounds[:, 0], kernel.bounds[:, 1])
        gp = GaussianProcessRegressor(kernel, optimizer=None).fit(X, y)
        want, want_grad = gp.log_marginal_likelihood(theta, eval_gradient=True)
        got, grad = log_marginal_likelihood(theta, X, y)
        assert np.isclose(got, want, rtol=1e-8, atol=1e-8) and np.allclose(grad, want_grad, rtol=1e-6, atol=1e-6)


POINTS_2D = st.lists(st.tuples(st.floats(-3.0, 25.0, allow_nan=False), st.floats(-1.5, 0.2, allow_nan=False)),
                     min_size=0, max_size=8).map(lambda p: np.array(p, float).reshape(-1, 2))
BOX_2D = (np.asarray(HYPERVOLUME_REFERENCE, float), np.asarray(OBJECTIVE_UPPER, float))


@settings(max_examples=150, deadline=None)
@given(POINTS_2D, POINTS_2D)
def test_the_two_objective_gain_is_the_difference_of_the_areas(front, points):
    """The vectorised staircase against common.fitness.hypervolume_2d, points outside the box,
    behind the reference and dominated ones included."""
    base = hypervolume_2d(front, upper=OBJECTIVE_UPPER) if len(front) else 0.0
    want = [hypervolume_2d(np.vstack([front, p[None]]), upper=OBJECTIVE_UPPER) - base for p in points]
    assert np.allclose(gain_2d(points, front, *BOX_2D), want, rtol=1e-9, atol=1e-9)
    assert np.allclose(gain_exact(points, front, *BOX_2D), want, rtol=1e-9, atol=1e-9)  # moocore's, any k


def test_a_point_past_the_front_gains_its_own_box_in_three_objectives():
    ref, top = np.array([0.0, -1.0, -15.0]), np.array([30.0, 0.0, 0.0])
    front = np.array([[10.0, -0.5, -5.0]])
    g = gain_exact(np.array([[12.0, -0.5, -5.0], [5.0, -0.8, -9.0], [10.0, -0.2, -5.0], [np.nan, 0.0, 0.0]]),
                   front, ref, top)
    assert np.allclose(g, [2.0 * 0.5 * 10.0, 0.0, 10.0 * 0.3 * 10.0, 0.0])


def three_objectives(X):
    """objectives() and a cost of transport (minimised, passed as -cot) lowest at x3 = 0.2."""
    return np.column_stack([objectives(X), -(2.0 + 8.0 * (np.atleast_2d(X)[:, 3] - 0.2) ** 2)])


def test_three_objectives_give_k_columns_and_reproducible_new_proposals():
    X = np.random.default_rng(0).random((10, D))
    Y = three_objectives(X)
    box = dict(reference=[0.0, -1.0, -15.0], upper=[OBJECTIVE_UPPER[0], OBJECTIVE_UPPER[1], 0.0])
    s = Surrogate(X, Y, **box)
    mean, std = s.predict(X[:3])
    assert mean.shape == std.shape == (3, 3) and s.k == 3 and s.front.shape[1] == 3
    a = s.propose(4, seed=3)
    assert a.shape == (4, D) and np.all((a >= 0) & (a <= 1))
    assert np.array_equal(a, Surrogate(X, Y, **box).propose(4, seed=3))
    assert not ({x.tobytes() for x in a} & {x.tobytes() for x in X})
    with pytest.raises(ValueError, match="need their box"):
        Surrogate(X, Y)
    with pytest.raises(ValueError, match="objectives must be"):
        Surrogate(X, Y[:, :1])


def test_the_inner_nsga2_is_seeded_and_moves_its_population_forward():
    def f(P):  # two conflicting objectives, maximised: near x0 = 1, near x0 = 0
        return np.column_stack([-(P[:, 0] - 1.0) ** 2 - P[:, 1] ** 2, -P[:, 0] ** 2 - P[:, 1] ** 2])

    start = np.random.default_rng(1).random((32, 4))
    a = inner_nsga2(f, start, 10, np.random.default_rng(7))
    assert a.shape == start.shape and np.array_equal(a, inner_nsga2(f, start, 10, np.random.default_rng(7)))
    assert hypervolume_2d(f(a), reference=(-2.0, -2.0)) > hypervolume_2d(f(start), reference=(-2.0, -2.0))



def _walk(store: RunStore, ad: Adaptation, rng: np.random.Generator) -> None:
    """One batch of the run loop: ask, store the genomes, record results (the synthetic problem
    with noise), tell what the store reads back, save the state."""
    G = ad.ask()
    g = ad.generation
    ids = store.start_generation(g, G)
    noisy = objectives(np.array(G)) + rng.normal(0, [0.3, 0.005], (len(G), 2))
    for eval_id, (speed, stab) in zip(ids, np.clip(noisy, [0.0, -np.inf], [np.inf, 0.0])):  # the store's ranges
        store.record_result(eval_id, status="ok", speed_m_per_min=float(speed), stability=float(stab))
    ad.tell(*store.objectives(g))
    store.save_state(g, ad.state_bytes())


@pytest.mark.slow
def test_a_resumed_adaptation_proposes_what_the_uninterrupted_one_does(tmp_path):
    """The carried hyperparameters are recomputed from the stored walks: a run restored (from its
    SQLite store, whose plain state holds no hyperparameters, as every state before them) after
    any batch, or with a batch asked and not yet told, asks every later batch bit for bit as the
    run that went on; its first surrogate batch included."""
    config = AdaptConfig(budget=28, batch=4, seeds=3, seed=7)
    store = RunStore.create(tmp_path / "run", {"algorithm": {"algorithm": "adapt"}, "adapt": config.to_dict()})
    ad, rng = Adaptation(config, ArchiveSeeds(None), lambda g: None), np.random.default_rng(1)
    asked = []
    while not ad.done:
        asked.append([x.copy() for x in ad.ask()])
        _walk(store, ad, rng)
    assert ad.phase(1) == "surrogate" and len(asked) == 7
    with sqlite3.connect(tmp_path / "run" / "run.sqlite") as c:
        states = {g: s for g, s in c.execute("SELECT generation, state FROM algorithm_state")}
    for cut in range(1, 7):
        for adopted in (False, True):  # killed after batch cut-1 was told / after batch cut was asked
            with sqlite3.connect(tmp_path / "run" / "run.sqlite") as c:  # the store as the kill left it
                c.execute("DELETE FROM algorithm_state")
                c.executemany("INSERT INTO algorithm_state (generation, state, saved_at) VALUES (?, ?, 0)",
                              [(g, s) for g, s in states.items() if g < cut])
            with RunStore.open(tmp_path / "run", readonly=True) as s:
                with_asked = _Asked(s, cut if adopted else None)
                resumed = restore(with_asked, ArchiveSeeds(None))
                assert resumed.generation == cut
                if adopted:
                    assert all(np.array_equal(a, b) for a, b in zip(resumed.asked(), asked[cut]))
                    resumed.tell(*s.objectives(cut))
                for g in range(resumed.generation, 7):
                    assert all(np.array_equal(a, b) for a, b in zip(resumed.ask(), asked[g])), (cut, adopted, g)
                    resumed.tell(*s.objectives(g))


class _Asked:
    """A read-only store as a kill leaves it: every generation's results after `asked_upto`
    hidden (not yet walked), that generation's asked genomes kept (asked, not told)."""

    def __init__(self, store: RunStore, asked_upto: int | None):
        self.store, self.asked_upto = store, asked_upto

    def __getattr__(self, name):
        return getattr(self.store, name)

    def asked(self, generation: int):
        latest = self.store.latest_state()
        told = -1 if latest is None else latest[0]
        if generation <= told or generation == self.asked_upto:
            return self.store.asked(generation)
        return []


OBJECTIVE_ROWS = st.integers(2, 3).flatmap(lambda k: st.lists(
    st.lists(st.sampled_from([0.0, 0.25, 0.5, 1.0]) | st.floats(-5.0, 5.0, allow_nan=False), min_size=k, max_size=k),
    min_size=1, max_size=60))


@settings(max_examples=60, deadline=None)
@given(OBJECTIVE_ROWS)
def test_the_crowding_of_all_fronts_at_once_is_pymoos_front_by_front(rows):
    """Ties, equal columns and fronts of 1-2 points included (those inf, as before)."""
    F = np.array(rows, float)
    rank = moocore.pareto_rank(F, maximise=True)
    want = np.full(len(F), np.inf)
    for r in np.unique(rank):
        i = np.flatnonzero(rank == r)
        if len(i) > 2:
            want[i] = calc_crowding_distance(-F[i])
    assert np.array_equal(crowding(-F, rank), want)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 70), st.integers(1, 20), st.integers(0, 2**32 - 1), st.booleans())
def test_the_operators_are_pymoos_bit_for_bit(m, d, seed, ties):
    """sbx and polynomial_mutation against pymoo's cross_sbx and mut_pm in the unit box, from the
    same random state: parents equal in some genes and on the bounds included."""
    X = np.random.default_rng(seed).random((2, m, d))
    if ties:
        X[1, :, ::2] = X[0, :, ::2]
        X[:, :, -1] = 1.0
        X = np.round(X * 3) / 3
    lo, hi = np.zeros(d), np.ones(d)
    with np.errstate(all="ignore"):
        want = cross_sbx(X, lo, hi, np.full((m, 1), 15.0), np.full((m, 1), 0.5), np.full((m, 1), 0.5),
                         random_state=np.random.default_rng(seed))
        assert np.array_equal(sbx(X, np.random.default_rng(seed)), want)
        Y = X.reshape(-1, d)
        want = mut_pm(Y, lo, hi, np.full(2 * m, 20.0), np.full(2 * m, 1.0 / d), False,
                      random_state=np.random.default_rng(seed))
        assert np.array_equal(polynomial_mutation(Y, np.random.default_rng(seed)), want)
