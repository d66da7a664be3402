"""Evolution: configuration, the ask/tell protocol, determinism and resume equivalence."""

import numpy as np
import pytest

from optimizer_agent.algorithm import ALGORITHMS, AlgorithmConfig, Evolution, EvolutionError, run_synthetic

from .synthetic import objective


def _snapshot(ev):
    return [(g.tobytes(), f) for g, f in ev.population()]


def test_defaults_are_the_paper():
    c = AlgorithmConfig()
    assert (c.population, c.generations, c.evaluations, c.sigma, c.algorithm) == (8, 32, 256, 1 / 6, "nsga2")
    assert AlgorithmConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize("bad", [dict(population=1), dict(generations=0), dict(sigma=0.0), dict(seed=-1),
                                 dict(algorithm="cmaes"), dict(tournament="coin")])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError):
        AlgorithmConfig(**bad)
    with pytest.raises(ValueError, match="unknown algorithm setting"):
        AlgorithmConfig.from_dict({"populaton": 8})


def test_full_run_is_256_evaluations_in_bounds_and_deterministic():
    seen = []

    def counted(g):
        seen.append(g)
        return objective(g)

    a = run_synthetic(AlgorithmConfig(seed=7), counted)
    assert a.done and a.generation == 32 and len(seen) == 256
    G = np.array(seen)
    assert ((0 <= G) & (G <= 1)).all() and len({g.tobytes() for g in G}) == 256
    b = run_synthetic(AlgorithmConfig(seed=7), objective)
    assert _snapshot(a) == _snapshot(b)
    c = run_synthetic(AlgorithmConfig(seed=8), objective)
    assert _snapshot(a) != _snapshot(c)
    # the evolution improves on its random first generation
    assert max(s for _, (s, _) in a.population()) > max(objective(g)[0] for g in seen[:8])


def test_tell_in_any_order_is_the_same_evolution():
    a, b = Evolution(AlgorithmConfig(seed=2, generations=6)), Evolution(AlgorithmConfig(seed=2, generations=6))
    rng = np.random.default_rng(0)
    while not a.done:
        ga, gb = a.ask(), b.ask()
        a.tell(ga, [objective(g) for g in ga])
        perm = rng.permutation(len(gb))
        b.tell([gb[i] for i in perm], [objective(gb[i]) for i in perm])
    assert _snapshot(a) == _snapshot(b)


def test_protocol_misuse_is_an_error():
    ev = Evolution(AlgorithmConfig(seed=1, generations=2))
    with pytest.raises(EvolutionError, match="before ask"):
        ev.tell([], [])
    g = ev.ask()
    assert all((x == y).all() for x, y in zip(g, ev.ask()))  # ask is idempotent until tell
    with pytest.raises(EvolutionError):
        ev.tell(g[:7], [objective(x) for x in g[:7]])
    wrong = [x.copy() for x in g]
    wrong[0][0] = np.nextafter(wrong[0][0], 2.0)  # one ulp off is another genome
    with pytest.raises(EvolutionError, match="not asked"):
        ev.tell(wrong, [objective(x) for x in g])
    with pytest.raises(EvolutionError, match="finite"):
        ev.tell(g, [(np.nan, 0.0)] * 8)
    ev.tell(g, [objective(x) for x in g])
    g = ev.ask()
    ev.tell(g, [objective(x) for x in g])
    with pytest.raises(EvolutionError, match="done"):
        ev.ask()


@pytest.mark.parametrize("kill_after", [0, 1, 5, 17, 30])
@pytest.mark.parametrize("asked", [False, True])
def test_restore_from_bytes_continues_bit_for_bit(kill_after, asked):
    """Run uninterrupted == run stopped after generation k (optionally after asking k+1), restored
    from state_bytes() in a fresh object, and continued."""
    cfg = AlgorithmConfig(seed=5)
    reference = run_synthetic(cfg, objective)
    ev = Evolution(cfg)
    for _ in range(kill_after + 1):
        g = ev.ask()
        ev.tell(g, [objective(x) for x in g])
    pending = ev.ask() if asked else None
    restored = Evolution.from_state(ev.state_bytes())
    del ev
    assert restored.generation == kill_after + 1
    if asked:
        assert all((a == b).all() for a, b in zip(restored.asked(), pending))
    while not restored.done:
        g = restored.ask()
        restored.tell(g, [objective(x) for x in g])
    assert _snapshot(restored) == _snapshot(reference)


@pytest.mark.parametrize("name", ALGORITHMS)
def test_every_algorithm_runs_and_resumes(name):
    cfg = AlgorithmConfig(algorithm=name, seed=3, generations=5)
    ref = run_synthetic(cfg, objective)
    ev = Evolution(cfg)
    for _ in range(2):
        g = ev.ask()
        ev.tell(g, [objective(x) for x in g])
    ev = Evolution.from_state(ev.state_bytes())
    while not ev.done:
        g = ev.ask()
        ev.tell(g, [objective(x) for x in g])
    assert len(ev.population()) == 8 and _snapshot(ev) == _snapshot(ref)


def test_state_is_refused_if_not_ours():
    import pickle

    with pytest.raises(EvolutionError):
        Evolution.from_state(pickle.dumps({"format": "other"}))
