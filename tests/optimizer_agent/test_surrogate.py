"""The surrogate (optimizer_agent.surrogate) and the adaptation's ask/tell (optimizer_agent.adapt) on a
synthetic two-objective problem: proposals in the genome box, never an evaluated genome again,
reproducible with the seed, and better than as many random genomes; with three objectives the
same; and its fast parts against what they stand for (scikit-learn's prediction, the difference
of common.fitness.hypervolume_2d's areas, moocore's exact hypervolume)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("sklearn")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from common.fitness import HYPERVOLUME_REFERENCE, OBJECTIVE_UPPER, hypervolume_2d  # noqa: E402
from optimizer_agent.adapt import AdaptConfig, AdaptError, Adaptation, ArchiveSeeds  # noqa: E402
from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: E402
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel  # noqa: E402

from optimizer_agent.surrogate import (Surrogate, fit, gain_2d, gain_exact, inner_nsga2,  # noqa: E402
                                       log_marginal_likelihood, normalised, posterior)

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


@pytest.mark.parametrize("n", [12, 3 * D])  # one length scale; one per gene
def test_the_gp_is_scikit_learns_bit_for_bit(n):
    """The factor, alpha and prediction at the fitted hyperparameters, and the fit's likelihood,
    against scikit-learn's GaussianProcessRegressor (normalize_y) with the same kernel; a constant
    target among them."""
    rng = np.random.default_rng(2)
    X, C = rng.random((n, D)), rng.random((200, D))
    for y in (objectives(X)[:, 1], objectives(X)[:, 0], np.full(n, 3.0)):
        ours = fit(X, y)
        kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * Matern(np.exp(ours.theta[1:-1]), (1e-2, 1e2), nu=2.5)
                  + WhiteKernel(1.0, (1e-6, 1e0))).clone_with_theta(ours.theta)
        theirs = GaussianProcessRegressor(kernel, normalize_y=True, optimizer=None).fit(X, y)
        mean, std = theirs.predict(C, return_std=True)
        assert np.array_equal(ours.L, theirs.L_) and np.array_equal(ours.alpha, theirs.alpha_)
        assert np.array_equal(posterior(ours, C)[0], mean) and np.array_equal(posterior(ours, C)[1], std)
        best = GaussianProcessRegressor(initial_kernel(n), normalize_y=True).fit(X, y)  # scikit-learn's own fit
        assert theirs.log_marginal_likelihood_value_ >= best.log_marginal_likelihood_value_ - 1e-3 * abs(
            best.log_marginal_likelihood_value_)


def initial_kernel(n):
    """scikit-learn's kernel at the initial hyperparameters, as the surrogate's fit starts."""
    scale = np.full(D, 0.5) if n >= 3 * D else 0.5
    return ConstantKernel(1.0, (1e-3, 1e3)) * Matern(scale, (1e-2, 1e2), nu=2.5) + WhiteKernel(1e-2, (1e-6, 1e0))


@settings(max_examples=60, deadline=None)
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

