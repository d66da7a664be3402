"""NSGA-II of the DyRET method (docs/method.md "NSGA-II") on pymoo's ask/tell interface, with durable state.

The method, as the paper and the original Sferes2 setup define it:
- population 8, 32 generations including the random first one (256 evaluations);
- no recombination; Gaussian mutation of every gene with sigma = 1/6 of the gene's range, a value
  that leaves [0, 1] reflected back (x > 1 -> 2 - x, x < 0 -> -x) and then clipped as a safeguard;
- binary tournament on non-domination rank, then crowding distance (then a coin flip);
- parents and children merged and truncated by pymoo's rank-and-crowding survival;
- both objectives (speed m/min, stability) MAXIMISED. pymoo minimises, so F = -objectives.
  A run may add a third, the cost of transport (minimised: F = +cot; common.objectives):
  `AlgorithmConfig.objectives` says which, and tell takes one column per objective.

`Evolution` is the only object the optimizer needs. It is deterministic for a seed, and its whole
state (survivors, pymoo's numpy Generator, NSGA-III's normalisation, the asked-but-not-told
population) is plain data (evolution_state.py, never a pickle), so a run killed after any
generation and restored from `state_bytes()` continues exactly like the uninterrupted run (same
final population, bit for bit). `tell` accepts the evaluations in
any order (the dispatcher reorders them by leg length) and hands them to pymoo in the order they
were asked, so the evaluation order never changes the evolution.

No Zenoh, no SQLite here: the run store (store.py) persists the bytes.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
from pymoo.algorithms.base.genetic import GeneticAlgorithm
from pymoo.algorithms.moo.nsga2 import NSGA2, RankAndCrowding, binary_tournament
from pymoo.algorithms.moo.nsga3 import NSGA3, comp_by_cv_then_random
from pymoo.core.individual import Individual
from pymoo.core.mutation import Mutation
from pymoo.core.population import Population
from pymoo.core.problem import Problem
from pymoo.core.crossover import Crossover
from pymoo.operators.sampling.rnd import FloatRandomSampling
from pymoo.operators.selection.tournament import TournamentSelection
from pymoo.termination.max_gen import MaximumGenerationTermination
from pymoo.util.ref_dirs import get_reference_directions

from common import objectives as obj
from common import run_defaults

from .algorithm_config import ALGORITHMS, AlgorithmConfig, nsga3_partitions  # noqa: F401 - part of this module's API
from .evolution_state import (STATE_FORMAT, EvolutionState, IndividualState, NormalizationState, StateError,
                              decode_state, encode_state, rng_from_state, rng_to_state)

# What survival writes on an individual, kept in the state (see evolution_state.py).
SURVIVAL_DATA = ("rank", "crowding", "niche", "dist_to_niche")


class EvolutionError(RuntimeError):
    """Misuse of the ask/tell protocol (tell without ask, unknown genomes, wrong sizes)."""


# --- mutation --------------------------------------------------------------------------------
def reflect(x: np.ndarray) -> np.ndarray:
    """Reflect values that left [0, 1] back inside (x > 1 -> 2 - x, x < 0 -> -x), then clip.

    The two rules apply in sequence, as in Sferes2's evo_float (if f > 1: f = 2 - f; then if
    f < 0: f = -f), and the clip catches what is still outside (a step of more than 6 sigma).
    """
    x = np.asarray(x, dtype=float)
    x = np.where(x > 1.0, 2.0 - x, x)
    x = np.where(x < 0.0, -x, x)
    return np.clip(x, 0.0, 1.0)


def gaussian_reflect(X: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Mutate every gene of every row of X (genome units): reflect(X + N(0, sigma))."""
    X = np.asarray(X, dtype=float)
    return reflect(X + rng.normal(0.0, sigma, size=X.shape))


class GaussianReflectMutation(Mutation):
    """pymoo Mutation: every individual (prob 1), every gene, sigma in genome units."""

    def __init__(self, sigma: float = run_defaults.SIGMA):
        super().__init__(prob=1.0)
        self.sigma = float(sigma)

    def _do(self, problem, X, *args, random_state=None, **kwargs):
        return gaussian_reflect(X, self.sigma, random_state)


class CopyParents(Crossover):
    """No recombination: each child is a fresh copy of its one parent (then mutated).

    pymoo's own NoCrossover hands back the parent Individual objects themselves, so the in-place
    mutation would alter the survivors and duplicate elimination would reject every child; the
    base Crossover with prob 0 copies X into new individuals instead.
    """

    def __init__(self):
        super().__init__(n_parents=1, n_offsprings=1, prob=0.0)


class RandomSearch(GeneticAlgorithm):
    """Baseline: every generation is a fresh uniform sample; the best `pop_size` of everything
    seen survive by rank and crowding."""

    def __init__(self, **kwargs):
        super().__init__(advance_after_initial_infill=True, **kwargs)

    def _infill(self):
        return self.initialization.do(
            self.problem, self.n_offsprings, algorithm=self, random_state=self.random_state
        )


def build_algorithm(config: AlgorithmConfig):
    """The configured pymoo algorithm, set up for the genome problem and seeded."""
    # Objectives come from the robot or the simulation through tell; pymoo never evaluates.
    problem = Problem(n_var=config.n_var, n_obj=config.n_obj, xl=0.0, xu=1.0)
    # output=None: no per-generation indicator computations (they cost milliseconds, P7).
    common = dict(
        pop_size=config.population,
        crossover=CopyParents(),
        mutation=GaussianReflectMutation(config.sigma),
        eliminate_duplicates=True,
        output=None,
    )
    if config.algorithm == "nsga2":
        algorithm = NSGA2(
            selection=TournamentSelection(func_comp=binary_tournament),
            survival=RankAndCrowding(),
            **common,
        )
        algorithm.tournament_type = (
            "comp_by_rank_and_crowding" if config.tournament == "rank_and_crowding"
            else "comp_by_dom_and_crowding"
        )
    elif config.algorithm == "nsga3":
        ref_dirs = get_reference_directions("das-dennis", config.n_obj, n_partitions=nsga3_partitions(config))
        algorithm = NSGA3(ref_dirs=ref_dirs, selection=TournamentSelection(func_comp=comp_by_cv_then_random), **common)
    else:  # random
        algorithm = RandomSearch(sampling=FloatRandomSampling(), survival=RankAndCrowding(), **common)
    algorithm.setup(
        problem,
        termination=MaximumGenerationTermination(config.generations),
        seed=config.seed,
        verbose=False,
    )
    return algorithm


# --- the evolution ---------------------------------------------------------------------------
class Evolution:
    """One run of the optimiser: ask a generation, tell its objectives, repeat until `done`.

    generation: index of the generation being asked / evaluated (0 = the random first one);
        equals the number of generations told so far.
    done: every generation told.
    ask() -> list of genomes (np.ndarray (n_var,) in [0, 1]); idempotent until tell.
    tell(genomes, objectives): objectives[i] = (speed m/min, stability[, cot]) of genomes[i], the
        run's objectives (config.objectives) in their own units, in any order, exactly the asked
        genomes (matched bit for bit).
    population() -> current survivors with their objectives (the same units).
    state_bytes() / Evolution.from_state(bytes): the full state as plain data, including the asked
        population; from_state checks untrusted bytes and raises StateError.
    """

    def __init__(self, config: AlgorithmConfig = AlgorithmConfig()):
        self.config = config
        self._algorithm = build_algorithm(config)
        self._sign = np.asarray(obj.signs(config.objectives))  # pymoo minimises: F = -sign x value
        self.generation = 0
        self._asked = None  # pymoo Population asked but not yet told

    # -- protocol --
    @property
    def done(self) -> bool:
        return self.generation >= self.config.generations

    def ask(self) -> list[np.ndarray]:
        """The genomes of the current generation, to evaluate (the same list until tell)."""
        if self.done:
            raise EvolutionError(f"the evolution is done ({self.config.generations} generations told)")
        if self._asked is None:
            pop = self._algorithm.ask()
            if pop is None or len(pop) != self.config.population:
                raise EvolutionError(
                    f"the algorithm produced {0 if pop is None else len(pop)} individuals, "
                    f"expected {self.config.population} (duplicate elimination exhausted?)"
                )
            self._asked = pop
        return [x.copy() for x in self._asked.get("X")]

    def asked(self) -> list[np.ndarray] | None:
        """The asked-but-not-told genomes, or None."""
        return None if self._asked is None else [x.copy() for x in self._asked.get("X")]

    def adopt_asked(self, genomes: Sequence[np.ndarray]) -> None:
        """Replace the pending asked genomes by stored ones (resume: the store is authoritative,
        because evaluations of those genomes may already be recorded). Call ask() first."""
        if self._asked is None:
            self.ask()
        X = np.asarray(genomes, dtype=float)
        if X.shape != (self.config.population, self.config.n_var):
            raise EvolutionError(f"adopt_asked: expected shape {(self.config.population, self.config.n_var)}, got {X.shape}")
        self._asked.set("X", X.copy())

    def tell(self, genomes: Sequence[np.ndarray], objectives: Sequence[Sequence[float]]) -> None:
        """Give the objectives (config.objectives, in their own units) of the asked generation."""
        if self._asked is None:
            raise EvolutionError("tell before ask")
        X = self._asked.get("X")
        G = np.asarray(genomes, dtype=float)
        O = np.asarray(objectives, dtype=float)
        n, k = len(X), self.config.n_obj
        if G.shape != X.shape or O.shape != (n, k):
            raise EvolutionError(
                f"tell: expected {n} genomes of {X.shape[1]} genes and {n} rows of ({obj.text(self.config.objectives)}), "
                f"got genomes {G.shape} and objectives {O.shape}"
            )
        if not np.isfinite(O).all():
            raise EvolutionError("tell: objectives must be finite")
        # Match each told genome to its asked row by exact bytes: order-free, bit-exact.
        index = {X[i].tobytes(): i for i in range(n)}
        F = np.full((n, k), np.nan)
        for g, o in zip(G, O):
            i = index.get(g.tobytes())
            if i is None or not np.isnan(F[i, 0]):
                raise EvolutionError("tell: a genome was not asked in this generation, or told twice")
            F[i] = -self._sign * o  # pymoo minimises
        self._asked.set("F", F)
        self._algorithm.tell(infills=self._asked)
        self._asked = None
        self.generation += 1

    def population(self) -> list[tuple[np.ndarray, tuple[float, ...]]]:
        """Current survivors: (genome, (speed m/min, stability[, cot])), in pymoo's population order."""
        pop = self._algorithm.pop
        if pop is None or self.generation == 0:
            return []
        return [(x.copy(), tuple(float(v) for v in -self._sign * f)) for x, f in zip(pop.get("X"), pop.get("F"))]

    # -- durability --
    def state_bytes(self) -> bytes:
        """The whole state as plain data (evolution_state.EvolutionState in MessagePack)."""
        a = self._algorithm
        norm = None
        if self.config.algorithm == "nsga3":
            n = a.survival.norm
            norm = NormalizationState(
                _floats(n.ideal_point), _floats(n.worst_point),
                None if n.nadir_point is None else _floats(n.nadir_point),
                None if n.extreme_points is None else [_floats(p) for p in n.extreme_points])
        return encode_state(EvolutionState(
            format=STATE_FORMAT, config=self.config.to_dict(), generation=self.generation,
            started_at=a.start_time, rng=rng_to_state(a.random_state.bit_generator.state),
            pop=_to_individuals(a.pop), opt=None if a.opt is None else _to_individuals(a.opt),
            asked=None if self._asked is None else _to_individuals(self._asked), normalization=norm))

    @classmethod
    def from_state(cls, data: bytes) -> "Evolution":
        """Restore an Evolution from state_bytes(). The bytes are untrusted (a run store may come
        from anywhere): they are checked in full and never run code; StateError says what is wrong."""
        state, config = decode_state(bytes(data))
        self = cls(config)
        a = self._algorithm
        g = self.generation = state.generation
        self._asked = None if state.asked is None else _to_population(state.asked)
        try:
            a.random_state.bit_generator.state = rng_from_state(state.rng)
        except (TypeError, ValueError) as e:
            raise StateError(f"its generator state is invalid: {e}") from None
        if g == 0 and self._asked is None:
            return self  # nothing asked yet: the fresh algorithm, with the stored generator
        # pymoo's counters follow from the generation: n_iter is 1 while the first generation is
        # asked and generation + 1 after it; termination progress is n_gen / n_max_gen as of the
        # last tell (pymoo updates it before incrementing n_iter).
        a.start_time = time.time() if state.started_at is None else state.started_at
        a.n_iter = g + 1
        a.is_initialized = g > 0
        a.pop = _to_population(state.pop)
        a.opt = None if state.opt is None else _to_population(state.opt)
        a.termination.perc = g / self.config.generations
        if state.normalization is not None:
            n, s = a.survival.norm, state.normalization
            n.ideal_point, n.worst_point = np.array(s.ideal_point), np.array(s.worst_point)
            n.nadir_point = None if s.nadir_point is None else np.array(s.nadir_point)
            n.extreme_points = None if s.extreme_points is None else np.array(s.extreme_points)
            a.survival.opt = a.opt  # NSGA-III's optimum is its survival's (same object, as in pymoo)
        return self


def _floats(v) -> list[float]:
    return [float(x) for x in v]


def _to_individuals(pop) -> list[IndividualState]:
    out = []
    for ind in pop if pop is not None else []:
        extra = {k: ind.data[k] for k in SURVIVAL_DATA if ind.data.get(k) is not None}
        out.append(IndividualState(
            X=_floats(ind.X), F=_floats(ind.F), n_gen=int(ind.data["n_gen"]),
            **{k: (int(v) if k in ("rank", "niche") else float(v)) for k, v in extra.items()}))
    return out


def _to_population(inds: list[IndividualState]) -> Population:
    pop = []
    for s in inds:
        ind = Individual(X=np.array(s.X, dtype=float), F=np.array(s.F, dtype=float))
        # pymoo sets n_gen and n_iter together (Algorithm.infill)
        ind.data.update(n_gen=s.n_gen, n_iter=s.n_gen)
        for k in SURVIVAL_DATA:
            v = getattr(s, k)
            if v is not None:
                ind.data[k] = np.float64(v) if isinstance(v, float) else v
        pop.append(ind)
    return Population(pop) if pop else Population.empty()


def run_synthetic(config: AlgorithmConfig, objective) -> Evolution:
    """Run a whole evolution against objective(genome) -> the run's objectives (tests, benchmarks)."""
    ev = Evolution(config)
    while not ev.done:
        genomes = ev.ask()
        ev.tell(genomes, [objective(g) for g in genomes])
    return ev


def seeded_population(fresh: Sequence[np.ndarray], seeds: Sequence[Sequence[float]]) -> list[np.ndarray]:
    """A first generation started from seeds (a sim-seeded run, optimizer_agent.seeding): the seeds
    first, then the freshly sampled genomes. EvolutionError for a seed that is not n_var genes in
    [0, 1] (a damaged run configuration)."""
    out = []
    for s in list(seeds)[: len(fresh)]:
        x = np.asarray(s, dtype=np.float64)
        if x.shape != np.shape(fresh[0]) or not np.all((x >= 0.0) & (x <= 1.0)):
            raise EvolutionError(f"a seed genome is not {np.shape(fresh[0])[0]} genes in [0, 1]")
        out.append(x)
    return out + [np.asarray(x, dtype=np.float64) for x in fresh[len(out):]]

