"""Evolution: configuration, the ask/tell protocol, determinism and resume equivalence."""

import pickle

import msgspec
import numpy as np
import pytest

from optimizer_agent.algorithm import ALGORITHMS, AlgorithmConfig, Evolution, EvolutionError, run_synthetic
from optimizer_agent.evolution_state import PickledStateError, StateError

from .synthetic import changed_state, objective


def _snapshot(ev):
    return [(g.tobytes(), f) for g, f in ev.population()]


def test_defaults_are_the_paper():
    c = AlgorithmConfig()
    assert (c.population, c.generations, c.evaluations, c.sigma, c.algorithm) == (8, 32, 256, 1 / 6, "nsga2")
    assert AlgorithmConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize("bad", [dict(population=1), dict(population=10**9), dict(generations=0), dict(sigma=0.0), dict(seed=-1),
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


def _plain_data(value) -> bool:
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain_data(v) for k, v in value.items())
    if isinstance(value, list):
        return all(map(_plain_data, value))
    return value is None or isinstance(value, (bool, int, float, str))


@pytest.mark.parametrize("name", ALGORITHMS)
@pytest.mark.parametrize("asked", [False, True])
def test_every_algorithm_resumes_bit_for_bit_after_any_generation(name, asked):
    """For nsga2, nsga3 and random: the state after every generation (optionally with the next one
    asked) is plain data, re-encodes to the same bytes once restored, and the restored run ends
    exactly as the uninterrupted one (population, objectives and the generator's state)."""
    cfg = AlgorithmConfig(algorithm=name, seed=3, generations=6)
    ref = run_synthetic(cfg, objective)
    ref_rng = ref._algorithm.random_state.bit_generator.state
    for kill_after in range(cfg.generations):
        ev = Evolution(cfg)
        for _ in range(kill_after):
            g = ev.ask()
            ev.tell(g, [objective(x) for x in g])
        if asked:
            ev.ask()
        data = ev.state_bytes()
        assert _plain_data(msgspec.msgpack.decode(data))
        restored = Evolution.from_state(data)
        assert restored.state_bytes() == data
        while not restored.done:
            g = restored.ask()
            restored.tell(g, [objective(x) for x in g])
        assert _snapshot(restored) == _snapshot(ref), f"{name}: resumed after generation {kill_after}"
        assert _without_start(restored) == _without_start(ref)  # the whole state, bit for bit
        assert restored._algorithm.random_state.bit_generator.state == ref_rng


def _without_start(ev) -> dict:
    state = msgspec.msgpack.decode(ev.state_bytes())
    del state["started_at"]  # pymoo's wall-clock start: reported only
    return state


def _state(**change):
    """A real state (nsga2, after 2 generations) as a dict, with fields replaced (a__b) or removed (None)."""
    ev = Evolution(AlgorithmConfig(seed=1, generations=4))
    for _ in range(2):
        g = ev.ask()
        ev.tell(g, [objective(x) for x in g])
    return changed_state(msgspec.msgpack.decode(ev.state_bytes()), **change)


class _CreatesFile:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_pickled_state_is_refused_unopened(tmp_path):
    """Old stores (a pickle) and malicious ones: refused as pickles, and nothing is unpickled."""

    marker = tmp_path / "ran"
    for data in (pickle.dumps({"format": "dyret.evolution/v1"}), pickle.dumps(_CreatesFile(marker), protocol=2)):
        with pytest.raises(PickledStateError, match="no longer loads pickles"):
            Evolution.from_state(data)
    assert not marker.exists()


@pytest.mark.parametrize("data, match", [
    (b"", "not a dyret.evolution/v2 state"),
    (b"\x00garbage", "not a dyret.evolution/v2 state"),
    (msgspec.msgpack.encode([1, 2, 3]), "not a dyret.evolution/v2 state"),
    (b"\x91" + b"\x00" * (9 * 1024 * 1024), "more than"),
    (dict(format="dyret.evolution/v1"), "format"),
    (dict(generation="2"), "generation"),
    (dict(generation=-1), "generation"),
    (dict(generation=9), "past the run"),
    (dict(rng=None), "rng"),
    (dict(rng__bit_generator="MT19937"), "bit_generator"),
    (dict(rng__state=[-1, 0]), "64-bit"),
    (dict(rng__extra=1), "extra"),
    (dict(config__population=10**9), "population must be"),
    (dict(config__population=16), "pop has 8 individuals, the run's population is 16"),
    (dict(config__algorithm="exec"), "algorithm"),
    (dict(config__n_var="18"), "n_var"),
    (dict(pop=[]), "pop has 0 individuals"),
    (dict(pop__0__X=[0.5] * 17), "genome"),
    (dict(pop__0__X=[float("nan")] * 18), "genome"),
    (dict(pop__0__X=["0.5"] * 18), "X"),
    (dict(pop__0__F=[1e308, float("inf")]), "objectives"),
    (dict(pop__0__F=None), "objectives"),
    (dict(pop__0__crowding=float("nan")), "crowding"),
    (dict(pop__0__rank=-1), "rank"),
    (dict(pop__0__n_gen=99), "born"),
    (dict(opt=None), "opt"),
    (dict(asked=[]), "asked has 0"),
    (dict(normalization={"ideal_point": [0, 0], "worst_point": [0, 0], "nadir_point": None,
                           "extreme_points": None}), "normalization"),
])
def test_a_tampered_state_is_a_clear_error(data, match):
    with pytest.raises(StateError, match=match):
        Evolution.from_state(data if isinstance(data, bytes) else _state(**data))
