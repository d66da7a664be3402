"""A run's objectives (common.objectives): parsing, reading them from results, NSGA-II on three
objectives (ask/tell, the direction of cot, the state's round trip), and the 3-D hypervolume
against values computed by hand."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from common import messages as m
from common import objectives as obj
from common.fitness import hypervolume_2d
from optimizer_agent.algorithm import ALGORITHMS, AlgorithmConfig, Evolution, EvolutionError, run_synthetic
from optimizer_agent.evolution_state import StateError
from optimizer_agent.hypervolume import front_mask, hypervolume

from .synthetic import changed_state, objective

THREE = ("speed", "stability", "cot")


def objective3(genome) -> tuple[float, float, float]:
    """The synthetic (speed, stability) and a cost of transport that grows with the speed's genes
    (a real three-way trade-off)."""
    g = np.asarray(genome)
    speed, stability = objective(g)
    return speed, stability, 1.0 + 8.0 * float(np.mean(g[:9])) + 4.0 * float(g[17])


# --- parsing -----------------------------------------------------------------------------------
@pytest.mark.parametrize("text, expected", [
    ("speed,stability", ("speed", "stability")),
    ("speed,stability,cot", THREE),
    ("cot, stability ,speed", THREE),  # any order, spaces: canonical order
])
def test_parse_gives_the_canonical_order(text, expected):
    assert obj.parse(text) == expected
    assert AlgorithmConfig(objectives=text).objectives == expected


@pytest.mark.parametrize("text, message", [
    ("speed,stability,energy", "unknown objective 'energy'; objectives: speed, stability, cot"),
    ("speed,stability,cot,cot", "objective 'cot' is named twice"),
    ("speed,speed,stability", "objective 'speed' is named twice"),
    ("speed,cot", "must include speed and stability (missing stability)"),
    ("", "unknown objective ''"),
])
def test_bad_objectives_are_one_line_errors(text, message):
    with pytest.raises(obj.ObjectivesError) as e:
        obj.parse(text)
    assert message in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValueError, match="objectives: "):
        AlgorithmConfig(objectives=text)


def test_the_papers_configuration_is_unchanged_and_a_third_objective_is_kept():
    assert "objectives" not in AlgorithmConfig().to_dict()  # a two-objective run's config and state as before
    c = AlgorithmConfig(objectives="speed,stability,cot")
    assert c.to_dict()["objectives"] == "speed,stability,cot" and c.n_obj == 3
    assert AlgorithmConfig.from_dict(c.to_dict()) == c


def test_values_of_a_result_and_of_a_walk_without_a_cost():
    def result(status="ok", cot=2.5, energy=120.0):
        return m.EvaluationResult(eval_id="e-1", run_id="r-1", individual_id="g000-i00", agent_id="sim-1",
                                  agent_kind="sim", status=status, speed_m_per_min=6.0, stability=-0.2,
                                  duration_s=10.0, distance_m=1.0, energy_j=energy, cost_of_transport=cot)

    assert obj.values(result(), THREE) == (6.0, -0.2, 2.5)
    assert obj.values(result(), obj.DEFAULT) == (6.0, -0.2)
    # energy not measured (None, never 0): the worst cost that counts; so for fallen and invalid walks
    assert obj.values(result(cot=None, energy=None), THREE)[2] == obj.COT_REFERENCE
    assert obj.values(result(status="fallen"), THREE)[2] == obj.COT_REFERENCE
    # a run store's row (a mapping) reads the same
    row = {"status": "ok", "speed_m_per_min": 6.0, "stability": -0.2, "cost_of_transport": 2.5}
    assert obj.values(row, THREE) == (6.0, -0.2, 2.5)
    assert obj.signs(THREE) == (1.0, 1.0, -1.0) and obj.needs_energy(THREE) and not obj.needs_energy(obj.DEFAULT)


# --- the hypervolume ---------------------------------------------------------------------------
def test_three_dimensional_hypervolume_against_hand_computed_values():
    """Reference (speed 0, stability -1, cot 15); each box is speed x (stability + 1) x (15 - cot)."""
    a = (10.0, -0.5, 5.0)  # box 10 x 0.5 x 10 = 50
    assert hypervolume([a], THREE) == pytest.approx(50.0)
    b = (4.0, -0.2, 11.0)  # box 4 x 0.8 x 4 = 12.8; overlap with a: 4 x 0.5 x 4 = 8
    assert hypervolume([a, b], THREE) == pytest.approx(50.0 + 12.8 - 8.0)
    dominated = (3.0, -0.6, 6.0)  # inside a's box: adds nothing
    assert hypervolume([a, b, dominated], THREE) == pytest.approx(54.8)
    # outside the reference in any objective (cot above 15, speed 0): nothing; an empty set: 0
    assert hypervolume([(10.0, -0.5, 16.0), (0.0, -0.1, 1.0)], THREE) == 0.0
    assert hypervolume(np.zeros((0, 3)), THREE) == 0.0
    # beyond the best (cot 0 is the best there is): clipped to the box
    assert hypervolume([(10.0, -0.5, -1.0)], THREE) == pytest.approx(10.0 * 0.5 * 15.0)


def test_two_objectives_are_the_papers_area():
    pts = np.array([[10.0, -0.5], [4.0, -0.2], [3.0, -0.6]])
    assert hypervolume(pts, obj.DEFAULT) == hypervolume_2d(pts, upper=obj.best(obj.DEFAULT)) == pytest.approx(10 * 0.5 + 4 * 0.3)


def test_the_front_minimises_cot():
    pts = np.array([[10.0, -0.5, 5.0], [10.0, -0.5, 4.0], [10.0, -0.5, 6.0], [9.0, -0.4, 7.0]])
    assert front_mask(pts, THREE).tolist() == [False, True, False, True]


# --- NSGA-II on three objectives ---------------------------------------------------------------
def test_three_objective_ask_tell_and_its_errors():
    cfg = AlgorithmConfig(population=8, generations=4, seed=2, objectives="speed,stability,cot")
    ev = Evolution(cfg)
    genomes = ev.ask()
    with pytest.raises(EvolutionError, match=r"rows of \(speed,stability,cot\)"):
        ev.tell(genomes, [objective(g) for g in genomes])  # two columns for a three-objective run
    ev.tell(genomes[::-1], [objective3(g) for g in genomes[::-1]])  # in any order
    pop = ev.population()
    assert len(pop) == 8 and all(len(o) == 3 for _, o in pop)
    # told values come back in their own units (cot positive, not negated)
    told = {g.tobytes(): objective3(g) for g in genomes}
    assert all(o == pytest.approx(told[g.tobytes()]) for g, o in pop)


def test_nsga2_on_three_objectives_lowers_the_cost_of_transport():
    """cot is minimised: with the speed and stability of every genome equal, the evolution drives
    the cost down (a maximised cot would drive it up)."""
    cfg = AlgorithmConfig(population=8, generations=12, seed=4, objectives="speed,stability,cot")

    def flat(g):
        return 1.0, -0.5, 1.0 + 10.0 * float(np.mean(g))

    ev = Evolution(cfg)
    first = ev.ask()
    ev.tell(first, [flat(g) for g in first])
    while not ev.done:
        g = ev.ask()
        ev.tell(g, [flat(x) for x in g])
    final = [o[2] for _, o in ev.population()]
    assert np.mean(final) < np.mean([flat(g)[2] for g in first]) - 1.0


@pytest.mark.parametrize("name", ALGORITHMS)
def test_three_objective_state_round_trip_resumes_bit_for_bit(name):
    cfg = AlgorithmConfig(algorithm=name, population=8, generations=5, seed=3, objectives="speed,stability,cot")
    ref = run_synthetic(cfg, objective3)
    for kill_after in (1, 3):
        ev = Evolution(cfg)
        for _ in range(kill_after):
            g = ev.ask()
            ev.tell(g, [objective3(x) for x in g])
        ev.ask()
        data = ev.state_bytes()
        restored = Evolution.from_state(data)
        assert restored.config.objectives == THREE and restored.state_bytes() == data
        while not restored.done:
            g = restored.ask()
            restored.tell(g, [objective3(x) for x in g])
        assert [(g.tobytes(), o) for g, o in restored.population()] == [(g.tobytes(), o) for g, o in ref.population()]


def test_a_state_whose_objectives_do_not_match_its_configuration_is_refused():
    ev = Evolution(AlgorithmConfig(population=8, generations=4, seed=1, objectives="speed,stability,cot"))
    g = ev.ask()
    ev.tell(g, [objective3(x) for x in g])
    state = msgspec.msgpack.decode(ev.state_bytes())
    with pytest.raises(StateError, match="objectives must be 3 finite numbers"):
        Evolution.from_state(changed_state(state, pop__0__F=[1.0, -0.5]))
    state = msgspec.msgpack.decode(ev.state_bytes())
    with pytest.raises(StateError, match="objectives must be 2 finite numbers"):  # its config says two
        Evolution.from_state(changed_state(state, config__objectives=None))
    state = msgspec.msgpack.decode(ev.state_bytes())
    with pytest.raises(StateError, match="unknown objective"):
        Evolution.from_state(changed_state(state, config__objectives="speed,stability,joy"))
