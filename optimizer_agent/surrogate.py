"""Surrogate-assisted proposals for k objectives, every one maximised: (speed m/min, stability) by
default, or any k >= 2 with the caller's objective box.

Objectives: Y (n, k), each column maximised. A minimised objective is passed sign-flipped by the
caller (cost of transport as -cot), with its `reference` (the worst value that still counts, e.g.
-COT_REFERENCE) and `upper` (the best there can be, 0 for -cot) in the same flipped form. For k = 2
the box defaults to the run's (common.fitness HYPERVOLUME_REFERENCE .. OBJECTIVE_UPPER), so the
two-objective API is unchanged.

A Gaussian process per objective (a constant times a Matern-5/2 kernel, one length scale for all
genes or, from 3 walks per gene, one per gene, plus white noise, the targets normalised: the model
of scikit-learn's GaussianProcessRegressor, computed here, see Speed) over the genomes in
[0, 1]^18; its hyperparameters those of the largest marginal likelihood found by one local search
(L-BFGS-B) from the caller's start: `dyret adapt` carries each batch's to the next
(optimizer_agent.adapt). The acquisition is the hypervolume improvement of the optimistic point:
for a candidate x, the point UCB(x) = mean(x) + kappa * std(x) per objective, and its gain
HV(front + UCB(x)) - HV(front) over the front found so far (bounded by the objective box). It is a
simple, well-founded upper-confidence form of expected hypervolume improvement: zero where the
model is sure nothing better lies, large where the prediction or its uncertainty reaches past the
front. With two objectives the gain of all candidates is one vectorised staircase sum (exactly
the difference of common.fitness.hypervolume_2d's areas); with more, moocore's exact hypervolume.

Candidates: NSGA-II on the surrogate (objectives: the k UCBs; inner_nsga2, pymoo's operators)
gives a spread of optimistic genomes, and beside them Gaussian perturbations of the front's genomes
(the local search around what walks well: LOCAL_SIGMA, reflected at the box); from them a batch
is picked greedily by acquisition, each pick's predicted mean added to the front before the next
("kriging believer"), so that a batch spreads along the front instead of piling onto one point.

Speed (P7: a batch's CPU, 1-2.5 s at first, then 69 ms, over half of it scikit-learn fitting the
hyperparameters from scratch): the matrices are tiny (n is a few dozen walks), so the cost is
per call, not per flop. The hyperparameters start from the last batch's (one local search of ~10
likelihood evaluations instead of ~20 from the initial values). The GP is computed here with
scikit-learn's formulas and operations (its kernel objects cost 0.6 ms a likelihood evaluation,
three times the arithmetic; LAPACK is called directly), checked against GaussianProcessRegressor
bit for bit (factor, weights, prediction) and to 1e-8 (likelihood, gradient). BLAS threads only
contend with the walks for the cores, so everything runs on one thread. The inner NSGA-II runs on
whole arrays (pymoo's driver at 48 x 25 cost twice the rest) with pymoo's SBX and polynomial
mutation written on the unit box (the same draws and values as pymoo's functions, a third of
their time) and the crowding of all fronts at once. CANDIDATE_GENERATIONS is the trade of the
rest: each generation costs ~1 ms, and on adaptation data 10 reach a batch's UCB gain ~15% above
4's; over the family of unseen floors (benchmarks/bench_adapt.py) 4 still hold P11 (0.986 mean,
0.941 lowest floor; 10: 1.019 / 0.946) at 11 ms a batch (10: 17 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import moocore
import numpy as np
from scipy.linalg import cho_solve, cholesky
from scipy.linalg.lapack import dpotrf, dpotrs, dtrtrs
from scipy.optimize import minimize
from scipy.spatial.distance import cdist
from threadpoolctl import ThreadpoolController

from common.fitness import HYPERVOLUME_REFERENCE, OBJECTIVE_UPPER, non_dominated

KAPPA = 1.0  # UCB = mean + KAPPA * std
CANDIDATE_POPULATION = 128  # NSGA-II on the surrogate
CANDIDATE_GENERATIONS = 4  # ~1 ms each (see Speed)
LOCAL_CANDIDATES = 400  # perturbations of the front's genomes
LOCAL_SIGMA = 0.08  # genome units
MIN_DISTANCE = 1e-3  # genome units: a candidate this close to an evaluated genome is not proposed
# L-BFGS-B's stopping rule for the hyperparameters: the likelihood still changing by a millionth
# of itself, or its gradient under 1e-3 (scikit-learn's defaults ask for 2e-9 and 1e-5: a third
# more evaluations for hyperparameters no different at the batch's precision)
FIT_OPTIONS = {"ftol": 1e-6, "gtol": 1e-3}
INITIAL_HYPERPARAMETERS = (1.0, 0.5, 1e-2)  # constant, length scale, noise (targets normalised)
HYPERPARAMETER_BOUNDS = ((1e-3, 1e3), (1e-2, 1e2), (1e-6, 1e0))

# Found once (inspecting the loaded libraries costs ~10 ms); limiting through it costs ~0.4 ms.
_THREADS = ThreadpoolController()


def per_gene(n: int, d: int) -> bool:
    """Whether n points over d genes get one length scale per gene: from 3 points per gene (fewer
    cannot tell 18 length scales apart; before, one for all)."""
    return n >= 3 * d


def initial_theta(d: int, n: int, start: np.ndarray | None = None) -> np.ndarray:
    """The GP's hyperparameters for n points over d genes as theta (log constant, log length
    scale(s), log noise; scikit-learn's kernel.theta of ConstantKernel * Matern(nu=2.5) +
    WhiteKernel): start's (the last batch's; its one length scale spread over the genes when they
    now get one each) or the initial ones."""
    theta = np.log(INITIAL_HYPERPARAMETERS) if start is None else np.asarray(start, float)
    if per_gene(n, d) and len(theta) == 3:
        theta = np.concatenate([theta[:1], np.full(d, theta[1]), theta[2:]])
    return theta


def theta_bounds(theta: np.ndarray) -> np.ndarray:
    """(len(theta), 2) log bounds of each hyperparameter (HYPERPARAMETER_BOUNDS)."""
    (c, s, w) = np.log(HYPERPARAMETER_BOUNDS)
    return np.array([c] + [s] * (len(theta) - 2) + [w])


@dataclass(frozen=True)
class GP:
    """A GP conditioned on its data: its hyperparameters theta, the genomes X and X over the
    length scales (Z), the targets' mean and scale (normalised targets, scikit-learn's
    normalize_y), the Cholesky factor L of the kernel matrix and alpha = K^-1 y."""
    theta: np.ndarray
    X: np.ndarray
    Z: np.ndarray
    y_mean: float
    y_std: float
    L: np.ndarray
    alpha: np.ndarray
    constant: float  # exp(theta): the hyperparameters themselves
    scale: np.ndarray
    noise: float


def fit(X: np.ndarray, y: np.ndarray, start: np.ndarray | None = None) -> GP:
    """A GP of y over genomes X (n, d) in [0, 1]^d, its hyperparameters those of the largest
    marginal likelihood found by one local search (L-BFGS-B in the log bounds, as scikit-learn's
    GaussianProcessRegressor.fit) from start's (initial_theta: the last batch's, carried) or the
    initial ones."""
    X, y = np.asarray(X, float), np.asarray(y, float)
    theta = initial_theta(X.shape[1], len(X), start)
    yn = normalised(y)

    def cost(t):
        value, grad = log_marginal_likelihood(t, X, yn)
        return -value, -grad

    r = minimize(cost, theta, method="L-BFGS-B", jac=True, bounds=theta_bounds(theta), options=FIT_OPTIONS)
    return condition(r.x, X, y)


def normalised(y: np.ndarray) -> np.ndarray:
    """The targets as scikit-learn's normalize_y makes them: zero mean, unit scale (a constant
    target's scale 1)."""
    std = np.std(y)
    return (y - np.mean(y)) / (1.0 if std == 0.0 else std)


def matern(Z1: np.ndarray, Z2: np.ndarray) -> np.ndarray:
    """The Matern-5/2 correlation of points already over their length scales, as scikit-learn's
    Matern computes it."""
    r = cdist(Z1, Z2, metric="euclidean") * math.sqrt(5)
    return (1.0 + r + r**2 / 3.0) * np.exp(-r)


def condition(theta: np.ndarray, X: np.ndarray, y: np.ndarray) -> GP:
    """The GP at hyperparameters theta conditioned on y at X: scikit-learn's normalize_y fit
    without an optimizer, the same operations (its jitter 1e-10 on the diagonal)."""
    X, y = np.asarray(X, float), np.asarray(y, float)
    std = np.std(y)
    constant, scale, noise = np.exp(theta[0]), np.exp(theta[1:-1]), np.exp(theta[-1])
    Z = X / scale
    K = constant * matern(Z, Z)
    K[np.diag_indices_from(K)] += noise
    K[np.diag_indices_from(K)] += 1e-10
    L = cholesky(K, lower=True, check_finite=False)
    alpha = cho_solve((L, True), normalised(y), check_finite=False)
    return GP(theta, X, Z, float(np.mean(y)), 1.0 if std == 0.0 else float(std), L, alpha,
              float(constant), scale, float(noise))


def log_marginal_likelihood(theta: np.ndarray, X: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """(log marginal likelihood, its gradient in theta) of the normalised targets y at X under the
    kernel at theta, with scikit-learn's jitter 1e-10: GaussianProcessRegressor's
    log_marginal_likelihood and its formulas, at a third of its cost (its kernel objects are most
    of an evaluation at these sizes; a fit makes 10-30). A kernel matrix that is not positive
    definite gives -inf and a zero gradient, as there."""
    c, scale, noise = np.exp(theta[0]), np.exp(theta[1:-1]), np.exp(theta[-1])
    n = len(X)
    Z = X / scale
    D = None if len(scale) == 1 else (Z[:, None, :] - Z[None, :, :]) ** 2  # (n, n, d): per gene
    r2 = cdist(Z, Z, "sqeuclidean") if D is None else D.sum(axis=2)
    r = np.sqrt(5.0 * r2)
    e = np.exp(-r)
    cM = c * ((1.0 + r + r**2 / 3.0) * e)
    K = cM.copy()
    K.flat[:: n + 1] += noise + 1e-10
    # LAPACK directly: scipy.linalg's checks were half of an evaluation at these sizes
    L, info = dpotrf(K, lower=1, clean=1)
    if info != 0:
        return -np.inf, np.zeros_like(theta)
    alpha, _ = dpotrs(L, y, lower=1)
    inv, _ = dpotrs(L, np.eye(n), lower=1)  # K^-1
    value = -0.5 * y @ alpha - np.log(np.diag(L)).sum() - 0.5 * n * math.log(2 * math.pi)
    A = np.outer(alpha, alpha) - inv
    dscale = c * (5.0 / 3.0) * (1.0 + r) * e  # d K / d log length scale, over the squared difference
    grad_scale = [0.5 * np.sum(A * dscale * r2)] if D is None else 0.5 * np.einsum("ab,ab,abk->k", A, dscale, D)
    return float(value), np.concatenate([[0.5 * np.sum(A * cM)], grad_scale, [0.5 * noise * np.trace(A)]])


class Surrogate:
    """GPs of the k objectives over the evaluated genomes X (n, d) with objectives Y (n, k), every
    column maximised, in the box reference .. upper (k values each; default for k = 2: the run's
    (speed, stability) box). thetas: one per objective, the hyperparameters the fits start from
    (the last batch's `thetas`), or None for the initial ones."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, kappa: float = KAPPA, reference=None, upper=None,
                 thetas: list[np.ndarray] | None = None):
        self.X, self.Y = np.asarray(X, float), np.asarray(Y, float)
        k = self.Y.shape[1] if self.Y.ndim == 2 else 0
        if k < 2 or len(self.Y) != len(self.X):
            raise ValueError(f"objectives must be (n, k >= 2) beside genomes (n, d), got {self.Y.shape} "
                             f"and {self.X.shape}")
        if (reference is None or upper is None) and k != 2:
            raise ValueError(f"{k} objectives need their box: reference and upper (maximised form)")
        self.reference = np.asarray(HYPERVOLUME_REFERENCE if reference is None else reference, float)
        self.upper = np.asarray(OBJECTIVE_UPPER if upper is None else upper, float)
        if self.reference.shape != (k,) or self.upper.shape != (k,) or not (self.upper > self.reference).all():
            raise ValueError(f"the objective box must be {k} values each, upper above reference")
        self.kappa = kappa
        if thetas is not None and len(thetas) != k:
            raise ValueError(f"{k} objectives need {k} hyperparameter starts, got {len(thetas)}")
        starts = [None] * k if thetas is None else thetas
        with _THREADS.limit(limits=1):
            self.models = [fit(self.X, self.Y[:, j], starts[j]) for j in range(k)]
        self.front = self.Y[non_dominated(self.Y)]

    @property
    def thetas(self) -> list[np.ndarray]:
        """The fitted hyperparameters (initial_theta's form), one per objective."""
        return [gp.theta for gp in self.models]

    @property
    def k(self) -> int:
        return len(self.models)

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean (n, k), std (n, k)) at genomes X (n, d)."""
        with _THREADS.limit(limits=1):
            return self._predict(X)

    def _predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = np.atleast_2d(np.asarray(X, float))
        out = [posterior(gp, X) for gp in self.models]
        return np.column_stack([o[0] for o in out]), np.column_stack([o[1] for o in out])

    def ucb(self, X: np.ndarray) -> np.ndarray:
        mu, sd = self._predict(X)
        return self.clip(mu + self.kappa * sd)

    def clip(self, P: np.ndarray) -> np.ndarray:
        """Points clipped to the objective box (reference .. upper)."""
        return np.clip(P, self.reference, self.upper)

    def gain(self, points: np.ndarray, front: np.ndarray | None = None) -> np.ndarray:
        """Hypervolume improvement of each point (m, k) over front (default: the data's), both
        bounded by the objective box."""
        front = self.front if front is None else front
        P = np.asarray(points, float).reshape(-1, self.k)
        if self.k == 2:
            return gain_2d(P, front, self.reference, self.upper)
        return gain_exact(P, front, self.reference, self.upper)

    def candidates(self, seed: int) -> np.ndarray:
        """Optimistic genomes (m, d): NSGA-II on the k UCBs (inner_nsga2), with the data's front
        as part of its first population, and perturbations of the front's genomes."""
        d = self.X.shape[1]
        rng = np.random.default_rng(seed)
        front = self.X[non_dominated(self.Y)]
        start = np.vstack([front, rng.random((CANDIDATE_POPULATION, d))])[:CANDIDATE_POPULATION]
        pop = inner_nsga2(self.ucb, start, CANDIDATE_GENERATIONS, rng)
        local = front[rng.integers(0, len(front), LOCAL_CANDIDATES)] + rng.normal(0, LOCAL_SIGMA, (LOCAL_CANDIDATES, d))
        local = np.abs(local) % 2.0
        local = np.where(local > 1.0, 2.0 - local, local)  # reflected into [0, 1]
        return np.clip(np.vstack([pop, local]), 0.0, 1.0)

    def propose(self, n: int, seed: int) -> np.ndarray:
        """A batch of n genomes: greedy by acquisition over the candidates, kriging believer."""
        with _THREADS.limit(limits=1):
            return self._propose(n, seed)

    def _propose(self, n: int, seed: int) -> np.ndarray:
        C = self.candidates(seed)
        far = cdist(C, self.X).min(axis=1) > MIN_DISTANCE
        C = C[far] if far.any() else C
        mu, sd = self._predict(C)
        ucb = self.clip(mu + self.kappa * sd)
        front = self.front.copy()
        chosen: list[int] = []
        for _ in range(min(n, len(C))):
            g = self.gain(ucb, front)
            g[chosen] = -np.inf
            # no gain anywhere: the most uncertain candidate (exploration), not an arbitrary one
            i = int(np.argmax(g)) if np.max(g) > 0 else int(np.argmax(np.where(np.isin(np.arange(len(C)), chosen),
                                                                              -np.inf, sd.sum(axis=1))))
            chosen.append(i)
            front = np.vstack([front, self.clip(mu[i][None])])
            front = front[non_dominated(front)]
        out = C[chosen]
        if len(out) < n:  # fewer candidates than asked: random genomes fill the batch
            out = np.vstack([out, np.random.default_rng(seed + 1).random((n - len(out), self.X.shape[1]))])
        return out


def posterior(gp: GP, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of gp at genomes X: scikit-learn's predict(X, return_std=True) from the
    Cholesky factor, the same operations in the same order (the constant times the Matern, the
    white noise zero off the data), so the same values, without its checks and kernel objects
    (most of a small prediction's time, and the inner search predicts thousands of times)."""
    K = gp.constant * matern(X / gp.scale, gp.Z)
    mean = gp.y_std * (K @ gp.alpha) + gp.y_mean
    V, _ = dtrtrs(gp.L, K.T, lower=1)  # LAPACK directly (scipy.linalg's checks: a third of a call)
    var = np.full(len(X), gp.constant) + np.full(len(X), gp.noise)
    var -= np.einsum("ij,ji->i", V.T, V)
    var[var < 0] = 0.0  # rounding; scikit-learn does the same
    return mean, np.sqrt(var * gp.y_std**2)


def inner_nsga2(f, start: np.ndarray, generations: int, rng: np.random.Generator) -> np.ndarray:
    """The last population of NSGA-II maximising f (genomes (m, d) in [0, 1]^d -> objectives
    (m, k)) from the population start: binary tournaments on rank then crowding distance, SBX
    (eta 15, 0.9 of the matings, half the genes) and polynomial mutation (eta 20, one gene in d),
    pymoo's operators (sbx, polynomial_mutation), the merged parents and children truncated by
    rank then crowding (moocore's ranks, pymoo's crowding distance). The loop is written here on
    whole arrays because pymoo's driver keeps an object per individual: ~5 ms a generation of
    bookkeeping, 20 times the surrogate's own cost."""
    P, F = start, f(start)
    rank, crowd = _rank_crowding(F)
    m = len(P) // 2
    for _ in range(generations):
        a, b = rng.integers(0, len(P), (2, 2 * m))
        coin = rng.random(2 * m) < 0.5
        a_wins = (rank[a] < rank[b]) | ((rank[a] == rank[b]) & ((crowd[a] > crowd[b]) | ((crowd[a] == crowd[b]) & coin)))
        parents = P[np.where(a_wins, a, b).reshape(2, m)]
        kids = sbx(parents, rng)
        copied = rng.random(m) >= 0.9  # matings without crossover: the parents' copies
        kids[:, copied] = parents[:, copied]
        kids = polynomial_mutation(kids.reshape(-1, P.shape[1]), rng)
        P, F = np.vstack([P, kids]), np.vstack([F, f(kids)])
        rank, crowd = _rank_crowding(F)
        keep = np.lexsort((-crowd, rank))[:len(start)]
        P, F, rank, crowd = P[keep], F[keep], rank[keep], crowd[keep]
    return P


SBX_ETA, PM_ETA = 15.0, 20.0


def sbx(X: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """pymoo's cross_sbx(X, 0, 1, eta 15, prob_var 0.5, prob_bin 0.5) on parents X (2, m, d) in the
    unit box: the same draws from rng in the same order and the same operations, so the same
    children, without its per-call bound and parameter arrays (half of a generation's time)."""
    cross = rng.random(X.shape[1:]) < 0.5
    cross &= ~(np.abs(X[0] - X[1]) <= 1.0e-14)
    p1, p2 = X[0][cross], X[1][cross]
    sm = p1 < p2
    y1, y2 = np.where(sm, p1, p2), np.where(sm, p2, p1)
    rand = rng.random(len(p1))
    delta = y2 - y1
    with np.errstate(divide="ignore", invalid="ignore"):
        c1 = 0.5 * ((y1 + y2) - _betaq(1.0 + (2.0 * y1 / delta), rand) * delta)
        c2 = 0.5 * ((y1 + y2) + _betaq(1.0 + (2.0 * (1.0 - y2) / delta), rand) * delta)
    child1, child2 = np.where(sm, c1, c2), np.where(sm, c2, c1)
    b = np.bitwise_xor(rng.random(len(p1)) < 0.5, p1 > p2)
    child1, child2 = np.where(b, child2, child1), np.where(b, child1, child2)
    Q = X.copy()
    Q[0, cross], Q[1, cross] = child1, child2
    return np.clip(Q, 0.0, 1.0)


def _betaq(beta: np.ndarray, rand: np.ndarray) -> np.ndarray:
    alpha = 2.0 - np.power(beta, -(SBX_ETA + 1.0))
    return np.where(rand <= 1.0 / alpha, np.power(rand * alpha, 1.0 / (SBX_ETA + 1.0)),
                    np.power(1.0 / (2.0 - rand * alpha), 1.0 / (SBX_ETA + 1.0)))


def polynomial_mutation(X: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """pymoo's mut_pm(X, 0, 1, eta 20, prob 1/d, at_least_once False) on X (n, d) in the unit box:
    the same draws and operations, so the same genomes."""
    mut = rng.random(X.shape) < 1.0 / X.shape[1]
    x = X[mut]
    rand = rng.random(x.shape)
    power = 1.0 / (PM_ETA + 1.0)
    with np.errstate(invalid="ignore"):
        low = np.power(2.0 * rand + (1.0 - 2.0 * rand) * np.power(1.0 - x, PM_ETA + 1.0), power) - 1.0
        high = 1.0 - np.power(2.0 * (1.0 - rand) + 2.0 * (rand - 0.5) * np.power(x, PM_ETA + 1.0), power)
    out = X.copy()
    out[mut] = np.clip(x + np.where(rand <= 0.5, low, high), 0.0, 1.0)
    return out


def _rank_crowding(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(non-domination rank from 1, crowding distance within its front) of each row of F, maximised:
    pymoo's calc_crowding_distance of each front (of more than 2 points; inf for smaller ones)
    with the same operations in the same order, all fronts at once (a call per front cost 1.5 ms
    a generation: most of the inner search)."""
    rank = moocore.pareto_rank(F, maximise=True)
    return rank, crowding(-F, rank)


def crowding(F: np.ndarray, rank: np.ndarray) -> np.ndarray:
    """calc_crowding_distance(F[rank == r]) for every front r in one pass: each objective sorted
    within the fronts (stable, as pymoo's mergesort), a point's gaps to its neighbours in its front
    (inf past either end) over the front's range (a zero range counts nothing), summed over the
    objectives, over k; fronts of at most 2 points inf."""
    n, k = F.shape
    terms = np.empty((n, k))
    for j in range(k):
        order = np.lexsort((F[:, j], rank))
        v, r = F[order, j], rank[order]
        start = np.flatnonzero(np.concatenate([[True], r[1:] != r[:-1]]))
        size = np.diff(np.append(start, n))
        norm = np.repeat(np.maximum.reduceat(v, start) - np.minimum.reduceat(v, start), size)
        norm[norm == 0] = np.nan
        same = r[1:] == r[:-1]
        gap = np.where(same, v[1:] - v[:-1], np.inf)
        to_last, to_next = np.concatenate([[np.inf], gap]) / norm, np.append(gap, np.inf) / norm
        to_last[np.isnan(to_last)] = 0.0
        to_next[np.isnan(to_next)] = 0.0
        terms[order, j] = to_last + to_next
    out = np.sum(terms, axis=1) / k
    small = np.bincount(rank)[rank] <= 2
    out[small] = np.inf
    return out


def _counting(front: np.ndarray, reference: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The front's points that count in a hypervolume (finite, past the reference in every
    objective), clipped to upper, non-dominated."""
    F = np.asarray(front, float).reshape(-1, len(reference))
    F = np.minimum(F[np.isfinite(F).all(axis=1) & (F > reference).all(axis=1)], upper)
    return F[non_dominated(F)]


def gain_2d(P: np.ndarray, front: np.ndarray, reference: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Hypervolume improvement of each point of P (m, 2) over front, all at once: the front's
    staircase splits the second objective into bands, in each of which the front covers the first
    up to one value; a point adds, band by band, the band's height times how far it reaches past
    that value."""
    rx, ry = reference
    P = np.minimum(P, upper)
    F = _counting(front, reference, upper)
    F = F[np.argsort(F[:, 1], kind="stable")]  # second ascending, so first descending (non-dominated)
    lo = np.concatenate([[ry], F[:, 1]])  # band j: (lo[j], hi[j]], covered up to cover[j]
    hi = np.concatenate([F[:, 1], [np.inf]])
    cover = np.concatenate([F[:, 0], [rx]])
    height = np.clip(np.minimum(hi[None], P[:, 1:2]) - lo[None], 0.0, None)
    width = np.clip(P[:, 0:1] - cover[None], 0.0, None)
    g = (height * width).sum(axis=1)
    return np.where(np.isfinite(P).all(axis=1), g, 0.0)


def gain_exact(P: np.ndarray, front: np.ndarray, reference: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Hypervolume improvement of each point of P (m, k) over front, point by point with moocore's
    exact hypervolume (any k; moocore minimises, hence the signs)."""
    F = _counting(front, reference, upper)
    base = moocore.hypervolume(-F, ref=-reference) if len(F) else 0.0
    out = np.zeros(len(P))
    for i, p in enumerate(np.minimum(P, upper)):
        if np.isfinite(p).all() and (p > reference).all():
            out[i] = max(moocore.hypervolume(-np.vstack([F, p[None]]), ref=-reference) - base, 0.0)
    return out


def clip_objectives(P: np.ndarray) -> np.ndarray:
    """Points clipped to the two-objective box (reference .. upper)."""
    return np.clip(P, HYPERVOLUME_REFERENCE, OBJECTIVE_UPPER)
