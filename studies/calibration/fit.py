"""CMA-ES (the `cma` package) over the unit cube of the free parameters, ask/tell with the caller
owning the evaluations. Deterministic for a seed: cma draws its samples from a generator of its own
seeded with it (by default cma draws from numpy's global generator, which anything else in the
process, a thread or a library, can draw from between two batches and so change the fit), and
results are told in the order they were asked."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import cma
import numpy as np


@dataclass
class Iteration:
    iteration: int
    evaluations: int  # candidates evaluated so far (the start point not counted)
    best: float  # best objective so far
    generation_best: float
    generation_median: float
    sigma: float


@dataclass
class FitResult:
    best_unit: np.ndarray
    best: float
    history: list[Iteration] = field(default_factory=list)
    candidates: list[tuple[np.ndarray, float]] = field(default_factory=list)  # every one, in order
    stop: str = ""


def default_popsize(n: int) -> int:
    return 4 + int(3 * math.log(max(n, 2)))


def stalled(bests: Sequence[float], patience: int, tolerance: float) -> bool:
    """Whether the best so far (one value per generation) has improved by at most `tolerance`
    (relative to the best `patience` generations ago) in the last `patience` generations."""
    if patience < 1 or len(bests) <= patience:
        return False
    before, now = bests[-1 - patience], bests[-1]
    if not math.isfinite(before):
        return False
    return before - now <= tolerance * abs(before)


def cmaes(objective: Callable[[Sequence[np.ndarray]], Sequence[float]], x0: Sequence[float], budget: int,
          seed: int, *, sigma0: float = 0.25, popsize: int | None = None, start_value: float | None = None,
          patience: int = 0, tolerance: float = 0.01,
          on_iteration: Callable[[Iteration], None] | None = None) -> FitResult:
    """Minimise objective (a batch of unit-cube points -> their values) from x0 with at most
    `budget` evaluations. One free parameter is searched with a second, ignored coordinate (cma
    needs two). start_value: the objective at x0 if known (the best until something beats it).
    patience > 0: also stop once the best has improved by at most `tolerance` (relative) over the
    last `patience` generations (the start value counts as generation 0); cma's own termination
    criteria (other than tolfun and flat fitness, switched off) stop it too."""
    x0 = np.clip(np.asarray(x0, dtype=float), 0.0, 1.0)
    n = len(x0)
    pad = n == 1
    lam = max(2, min(popsize or default_popsize(n + pad), budget))
    # the stream cma drew from the global generator seeded so (never 0, which cma takes as "random"):
    # the same fits as before, whatever else the process draws
    rng = np.random.RandomState(seed % (2**31 - 2) + 1)
    opts = {"bounds": [0.0, 1.0], "seed": math.nan, "randn": rng.randn,
            "popsize": lam, "verbose": -9, "maxfevals": budget, "tolfun": 0.0, "tolflatfitness": 10**9}
    es = cma.CMAEvolutionStrategy(np.append(x0, 0.5) if pad else x0, sigma0, opts)
    result = FitResult(x0.copy(), math.inf if start_value is None else float(start_value))
    done, it = 0, 0
    bests = [result.best]
    while done < budget:
        xs = es.ask()
        xs = xs[: budget - done]
        if len(xs) < 2:
            break
        pts = [np.asarray(x[:n], dtype=float) for x in xs]
        fs = [float(f) for f in objective(pts)]
        if len(xs) >= es.sp.weights.mu:  # cma refuses a last batch cut below its parent number
            es.tell(xs, fs)
        done += len(xs)
        it += 1
        for p, f in zip(pts, fs):
            result.candidates.append((p, f))
            if f < result.best:
                result.best, result.best_unit = f, p.copy()
        rec = Iteration(it, done, result.best, min(fs), float(np.median(fs)), float(es.sigma))
        result.history.append(rec)
        if on_iteration is not None:
            on_iteration(rec)
        bests.append(result.best)
        if stalled(bests, patience, tolerance):
            result.stop = (f"converged (the best improved by at most {tolerance:g} relative "
                           f"in the last {patience} generations)")
            break
        stop = {k: v for k, v in es.stop().items() if k != "maxfevals"}
        if stop:
            result.stop = "cma: " + ", ".join(stop)
            break
    result.stop = result.stop or "budget"
    return result
