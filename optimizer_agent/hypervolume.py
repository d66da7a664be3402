"""The hypervolume of a run's results, for any of its objectives (common.objectives).

Two objectives (the paper's): common.fitness.hypervolume_2d, the exact area the project has always
reported. Three: moocore's exact hypervolume (the library pymoo's own indicator calls), on the
points turned into minimisation, each objective clipped at its best value (so the volume is at most
the box between the reference point and the best point) and only points strictly better than the
reference in every objective counting, as in two dimensions.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from common import objectives as obj
from common.fitness import hypervolume_2d, non_dominated

PAPER = tuple(obj.DEFAULT)


def hypervolume(points, objectives: Sequence[str] = PAPER) -> float:
    """Hypervolume of points (n, k), each row the objectives' values in their own units (cot as a
    cost), bounded by common.objectives.reference(objectives)."""
    k = len(objectives)
    p = np.asarray(points, dtype=float).reshape(-1, k)
    if tuple(objectives) == PAPER:
        return hypervolume_2d(p, upper=obj.best(objectives))
    sign = np.asarray(obj.signs(objectives))
    # maximised form: sign x value; the box between the reference and the best point
    q = p * sign
    ref, top = np.asarray(obj.reference(objectives)) * sign, np.asarray(obj.best(objectives)) * sign
    q = q[np.isfinite(q).all(axis=1) & (q > ref).all(axis=1)]
    if len(q) == 0:
        return 0.0
    q = np.minimum(q, top)
    import moocore  # loaded only for three objectives (~0.15 s): a two-objective command never waits for it

    return float(min(moocore.hypervolume(-q, ref=-ref), np.prod(top - ref)))


def maximised(points, objectives: Sequence[str]) -> np.ndarray:
    """points (n, k) with every objective turned into one to maximise (sign x value)."""
    return np.asarray(points, dtype=float).reshape(-1, len(objectives)) * np.asarray(obj.signs(objectives))


def front_mask(points, objectives: Sequence[str]) -> np.ndarray:
    """The non-dominated rows of points (n, k) in their own units."""
    return non_dominated(maximised(points, objectives))
