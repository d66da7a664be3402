"""The prediction error of `dyret calibrate --from-runs`: how far the simulation's replays of an
observed walk land from it, as a pure function of the two sides, and the folds that hold
individuals out.

One walk's error is the Euclidean norm of its normalised residuals, each over its own scale:
- speed: (mean replay speed - observed) / SPEED_SCALE_M_PER_MIN;
- stability: (mean replay stability - observed) / STABILITY_SCALE;
- status: the fraction of replays that fell minus 1 if the walk fell, else 0;
- terrain (where both sides have a descriptor): the RMS over the features of common.terrain.features
  (each already over its own scale) between the observed walk and the replays' mean;
- foot paths (where both sides have them): the mean over the legs of |replay - observed|
  commanded-against-measured error (common.foot_paths.error_mm) / FOOT_SCALE_MM.
The prediction error of a set of walks is the mean of their errors (what CMA-ES minimises and what
the report compares before and after the fit).

Compared on the means of a few walks per side, that error keeps the walks' own scatter: two sets of
8 walks of the same individual on the same floor differ by about half of what a wrong floor adds.
`bias_squared` takes the scatter out: per term the squared difference of the means less its
expected value from the scatter alone (the variance of each mean, from the walks), so that a
floor's bias over a set of individuals, `rms_bias`, is about 0 for the floor itself (what a
twin experiment compares).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from common.status import FALLEN

SPEED_SCALE_M_PER_MIN = 1.0  # about the spread of one gait's repeats on one floor
STABILITY_SCALE = 0.05
FOOT_SCALE_MM = 5.0
TERMS = ("speed", "stability", "status", "terrain", "feet")


@dataclass(frozen=True)
class Replay:
    """One simulated walk of an observed one (sim_agent.batch.Result's fields)."""

    status: str
    speed_m_per_min: float
    stability: float
    terrain: tuple[float, ...] | None = None
    foot_error_mm: tuple[float, ...] | None = None


def residuals(observed, replays: Sequence[Replay]) -> dict[str, float]:
    """The normalised residuals of one observed walk (studies.calibration.walks.ObservedWalk, or
    anything with its fields) against its replays; terrain and feet only where both sides have them."""
    return mean_residuals([observed], replays)


def mean_residuals(observed: Sequence, replays: Sequence[Replay]) -> dict[str, float]:
    """The residuals of the mean of some walks of one individual against its replays' mean (the
    status term: the fractions that fell); one observed walk is `residuals`."""
    if not observed or not replays:
        raise ValueError("need at least one observed walk and one replay")

    def mean(walks, key):
        return float(np.mean([key(w) for w in walks]))

    out = {"speed": (mean(replays, lambda w: w.speed_m_per_min) - mean(observed, lambda w: w.speed_m_per_min))
           / SPEED_SCALE_M_PER_MIN,
           "stability": (mean(replays, lambda w: w.stability) - mean(observed, lambda w: w.stability)) / STABILITY_SCALE,
           "status": mean(replays, lambda w: w.status == FALLEN) - mean(observed, lambda w: w.status == FALLEN)}
    for term, field, scale in (("terrain", "terrain", None), ("feet", "foot_error_mm", FOOT_SCALE_MM)):
        a = [getattr(w, field) for w in observed if getattr(w, field) is not None]
        b = [getattr(w, field) for w in replays if getattr(w, field) is not None]
        if a and b:
            diff = np.mean(np.asarray(b, dtype=float), axis=0) - np.mean(np.asarray(a, dtype=float), axis=0)
            out[term] = float(np.sqrt(np.mean(diff ** 2))) if scale is None else float(np.mean(np.abs(diff))) / scale
    return out


def bias_squared(observed: Sequence, replays: Sequence) -> float:
    """An unbiased estimate of the squared bias of the replays' mean against the observed walks' mean
    (at least 2 walks a side), over the terms of mean_residuals: per term and feature (d^2 - var_a/n_a
    - var_b/n_b) / scale^2, the terrain and foot features averaged; may come out below 0."""
    if len(observed) < 2 or len(replays) < 2:
        raise ValueError("need at least two walks on each side")

    def term(a, b, scale):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        d2 = (b.mean(axis=0) - a.mean(axis=0)) ** 2
        noise = a.var(axis=0, ddof=1) / len(a) + b.var(axis=0, ddof=1) / len(b)
        return float(np.mean(d2 - noise)) / scale ** 2

    total = (term([w.speed_m_per_min for w in observed], [w.speed_m_per_min for w in replays], SPEED_SCALE_M_PER_MIN)
             + term([w.stability for w in observed], [w.stability for w in replays], STABILITY_SCALE)
             + term([w.status == FALLEN for w in observed], [w.status == FALLEN for w in replays], 1.0))
    for field, scale in (("terrain", 1.0), ("foot_error_mm", FOOT_SCALE_MM)):
        a = [getattr(w, field) for w in observed if getattr(w, field) is not None]
        b = [getattr(w, field) for w in replays if getattr(w, field) is not None]
        if len(a) >= 2 and len(b) >= 2:
            total += term(a, b, scale)
    return total


def rms_bias(squared: Sequence[float]) -> float:
    """The root of the mean of some individuals' bias_squared (0 where noise outweighs the bias)."""
    return float(math.sqrt(max(0.0, float(np.mean(squared))))) if len(squared) else math.nan


def signed_rms_bias(squared: Sequence[float]) -> float:
    """rms_bias with the mean's sign kept (-sqrt(-mean) where it came out below 0): for a floor
    with no bias, how far the estimate strays either side of 0 from the walks' scatter alone."""
    if not len(squared):
        return math.nan
    m = float(np.mean(squared))
    return math.copysign(math.sqrt(abs(m)), m)


def walk_error(res: dict[str, float]) -> float:
    return float(math.sqrt(sum(v * v for v in res.values())))


def mean_error(errors: Sequence[float]) -> float:
    return float(np.mean(errors)) if len(errors) else math.nan


def term_means(all_res: Sequence[dict[str, float]]) -> dict[str, float]:
    """Per term, the mean absolute residual over the walks that have it (what the error is made of)."""
    return {t: float(np.mean([abs(r[t]) for r in all_res if t in r])) for t in TERMS
            if any(t in r for r in all_res)}


def folds(individuals: Sequence[str], k: int, seed: int) -> list[list[str]]:
    """The individuals in k folds of near-equal size, shuffled by the seed (every walk of an
    individual in the same fold, so a fold's walks are of individuals the fit never saw)."""
    names = sorted(individuals)
    if k < 2 or k > len(names):
        raise ValueError(f"need 2 <= folds <= individuals ({len(names)}), got {k}")
    order = np.random.default_rng(seed).permutation(len(names))
    return [sorted(names[i] for i in order[j::k]) for j in range(k)]
