"""Survival is pymoo's NSGA-II rank-and-crowding on the merged parents + children."""

import numpy as np
from pymoo.core.population import Population
from pymoo.core.problem import Problem
from pymoo.operators.survival.rank_and_crowding import RankAndCrowding

from optimizer_agent.algorithm import AlgorithmConfig, Evolution

# (speed m/min, stability), both maximised
F1 = [(10, -0.5), (8, -0.4), (6, -0.3), (4, -0.2), (2, -0.1)]  # first front
F2 = [(9.0, -0.60), (8.8, -0.59), (8.6, -0.58), (5.0, -0.35), (1.0, -0.15), (0.5, -0.14)]  # second
F3 = [(0.1, -0.99), (0.2, -0.98), (0.3, -0.97), (0.4, -0.96), (0.5, -0.95)]
# 5 of F1 survive; 3 of F2 by crowding: both extremes (9.0 and 0.5, infinite distance) and (5.0,
# -0.35), the most isolated interior point (normalised gaps 0.89 + 0.93 against <= 0.98 for others).
EXPECTED = set(F1) | {(9.0, -0.60), (5.0, -0.35), (0.5, -0.14)}


def _run_two_generations(objectives, seed=4):
    ev = Evolution(AlgorithmConfig(seed=seed))
    parents = ev.ask()
    ev.tell(parents, objectives[:8])
    children = ev.ask()
    ev.tell(children, objectives[8:])
    return ev, parents, children


def test_survivors_of_a_known_set():
    objectives = [F3[0], F1[0], F2[1], F1[1], F2[4], F3[1], F1[2], F2[3],
                  F2[0], F3[2], F1[3], F2[2], F3[3], F1[4], F2[5], F3[4]]
    ev, _, _ = _run_two_generations(objectives)
    survivors = {(round(s, 6), round(b, 6)) for _, (s, b) in ev.population()}
    assert survivors == EXPECTED


def test_survivors_equal_pymoo_rank_and_crowding():
    rng = np.random.default_rng(0)
    objectives = [(float(a), float(b)) for a, b in zip(rng.uniform(0, 10, 16), rng.uniform(-1, 0, 16))]
    ev, parents, children = _run_two_generations(objectives)
    merged = Population.new(X=np.array(parents + children), F=-np.array(objectives))
    ref = RankAndCrowding().do(Problem(n_var=18, n_obj=2, xl=0.0, xu=1.0), merged, n_survive=8,
                               random_state=np.random.default_rng(1))
    expected = {x.tobytes() for x in ref.get("X")}
    assert {g.tobytes() for g, _ in ev.population()} == expected
