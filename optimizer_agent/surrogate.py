"""Surrogate-assisted proposals for k objectives, every one maximised: (speed m/min, stability) by
default, or any k >= 2 with the caller's objective box.

Objectives: Y (n, k), each column maximised. A minimised objective is passed sign-flipped by the
caller (cost of transport as -cot), with its `reference` (the worst value that still counts, e.g.
-COT_REFERENCE) and `upper` (the best there can be, 0 for -cot) in the same flipped form. For k = 2
the box defaults to the run's (common.fitness HYPERVOLUME_REFERENCE .. OBJECTIVE_UPPER), so the
two-objective API is unchanged.

A Gaussian process per objective (scikit-learn's GaussianProcessRegressor: a constant times a
Matern-5/2 kernel with one length scale per gene, plus white noise, the targets normalised) over
the genomes in [0, 1]^18. The acquisition is the hypervolume improvement of the optimistic point:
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

Speed (P7; a batch cost 1-2.5 s of CPU on a loaded machine, now under 0.1 s, over half of it the
GPs' hyperparameter fits): the matrices are tiny (n is a few dozen walks), so BLAS threads only
contend with the walks for the cores, and every fit and prediction runs on one thread; the
predictions come from the fitted Cholesky factor (posterior), the inner NSGA-II runs on whole
arrays, 128 x 10 (pymoo's driver at 48 x 25 cost twice the rest; on adaptation data this finds
batches of as high an acquisition), and the hyperparameters start once, at the kernel's initial
values (a second, random start never found a better likelihood on adaptation data).
"""

from __future__ import annotations

import warnings

import moocore
import numpy as np
from pymoo.operators.crossover.sbx import cross_sbx
from pymoo.operators.mutation.pm import mut_pm
from pymoo.operators.survival.rank_and_crowding.metrics import calc_crowding_distance
from scipy.linalg import solve_triangular
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel
from threadpoolctl import ThreadpoolController

from common.fitness import HYPERVOLUME_REFERENCE, OBJECTIVE_UPPER, non_dominated

KAPPA = 1.0  # UCB = mean + KAPPA * std
CANDIDATE_POPULATION = 128  # NSGA-II on the surrogate
CANDIDATE_GENERATIONS = 10
LOCAL_CANDIDATES = 400  # perturbations of the front's genomes
LOCAL_SIGMA = 0.08  # genome units
MIN_DISTANCE = 1e-3  # genome units: a candidate this close to an evaluated genome is not proposed

# Found once (inspecting the loaded libraries costs ~10 ms); limiting through it costs ~0.4 ms.
_THREADS = ThreadpoolController()


def fit(X: np.ndarray, y: np.ndarray, seed: int) -> GaussianProcessRegressor:
    """A GP of y over genomes X (n, d) in [0, 1]^d: one length scale per gene once there are 3
    points per gene, one for all before (fewer points cannot tell 18 length scales apart)."""
    d = X.shape[1]
    scales = np.full(d, 0.5) if len(X) >= 3 * d else 0.5
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * Matern(scales, (1e-2, 1e2), nu=2.5) \
        + WhiteKernel(1e-2, (1e-6, 1e0))
    gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=0, random_state=seed)
    with warnings.catch_warnings(), _THREADS.limit(limits=1):
        warnings.simplefilter("ignore", ConvergenceWarning)
        gp.fit(X, y)
    return gp


class Surrogate:
    """GPs of the k objectives over the evaluated genomes X (n, d) with objectives Y (n, k), every
    column maximised, in the box reference .. upper (k values each; default for k = 2: the run's
    (speed, stability) box)."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, seed: int = 0, kappa: float = KAPPA,
                 reference=None, upper=None):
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
        self.models = [fit(self.X, self.Y[:, j], seed + j) for j in range(k)]
        self.front = self.Y[non_dominated(self.Y)]

    @property
    def k(self) -> int:
        return len(self.models)

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean (n, k), std (n, k)) at genomes X (n, d)."""
        X = np.atleast_2d(np.asarray(X, float))
        with _THREADS.limit(limits=1):
            out = [posterior(gp, X) for gp in self.models]
        return np.column_stack([o[0] for o in out]), np.column_stack([o[1] for o in out])

    def ucb(self, X: np.ndarray) -> np.ndarray:
        mu, sd = self.predict(X)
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
        C = self.candidates(seed)
        far = np.min(np.linalg.norm(C[:, None, :] - self.X[None], axis=2), axis=1) > MIN_DISTANCE
        C = C[far] if far.any() else C
        mu, sd = self.predict(C)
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


def posterior(gp: GaussianProcessRegressor, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """gp.predict(X, return_std=True) of a fitted GP (normalize_y) from its Cholesky factor, without
    scikit-learn's input checks (most of a small prediction's time, and the inner search predicts
    thousands of times): the same operations in the same order, so the same values."""
    K = gp.kernel_(X, gp.X_train_)
    mean = gp._y_train_std * (K @ gp.alpha_) + gp._y_train_mean
    V = solve_triangular(gp.L_, K.T, lower=True, check_finite=False)
    var = gp.kernel_.diag(X).copy()
    var -= np.einsum("ij,ji->i", V.T, V)
    var[var < 0] = 0.0  # rounding; scikit-learn does the same
    return mean, np.sqrt(var * gp._y_train_std**2)


def inner_nsga2(f, start: np.ndarray, generations: int, rng: np.random.Generator) -> np.ndarray:
    """The last population of NSGA-II maximising f (genomes (m, d) in [0, 1]^d -> objectives
    (m, k)) from the population start: binary tournaments on rank then crowding distance, pymoo's
    SBX (eta 15, 0.9 of the matings, half the genes) and polynomial mutation (eta 20, one gene in
    d), the merged parents and children truncated by rank then crowding (moocore's ranks, pymoo's
    crowding distance). The loop is written here on whole arrays because pymoo's driver keeps an
    object per individual: ~5 ms a generation of bookkeeping, 20 times the surrogate's own cost."""
    P, F = start, f(start)
    rank, crowd = _rank_crowding(F)
    m, d = len(P) // 2, P.shape[1]
    xl, xu = np.zeros(d), np.ones(d)
    for _ in range(generations):
        a, b = rng.integers(0, len(P), (2, 2 * m))
        coin = rng.random(2 * m) < 0.5
        a_wins = (rank[a] < rank[b]) | ((rank[a] == rank[b]) & ((crowd[a] > crowd[b]) | ((crowd[a] == crowd[b]) & coin)))
        parents = P[np.where(a_wins, a, b).reshape(2, m)]
        kids = cross_sbx(parents, xl, xu, np.full((m, 1), 15.0), np.full((m, 1), 0.5), np.full((m, 1), 0.5),
                         random_state=rng)
        copied = rng.random(m) >= 0.9  # matings without crossover: the parents' copies
        kids[:, copied] = parents[:, copied]
        kids = mut_pm(kids.reshape(-1, d), xl, xu, np.full(2 * m, 20.0), np.full(2 * m, 1.0 / d), False,
                      random_state=rng)
        P, F = np.vstack([P, kids]), np.vstack([F, f(kids)])
        rank, crowd = _rank_crowding(F)
        keep = np.lexsort((-crowd, rank))[:len(start)]
        P, F, rank, crowd = P[keep], F[keep], rank[keep], crowd[keep]
    return P


def _rank_crowding(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(non-domination rank from 1, crowding distance within its front) of each row of F, maximised."""
    rank = moocore.pareto_rank(F, maximise=True)
    crowd = np.full(len(F), np.inf)
    for r in np.unique(rank):
        i = np.flatnonzero(rank == r)
        if len(i) > 2:
            crowd[i] = calc_crowding_distance(-F[i])
    return rank, crowd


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
