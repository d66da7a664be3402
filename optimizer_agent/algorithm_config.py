"""The optimiser's settings (defaults = the paper), without importing pymoo, so a command can
read or check a run's configuration quickly; `algorithm.py` builds the algorithm from them."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from common import objectives as obj
from common import run_defaults as defaults
from common.parameters import N_PARAMETERS

ALGORITHMS = ("nsga2", "nsga3", "random")
# Bounds far beyond any run, so that a tampered configuration cannot make the optimiser allocate
# without end (NSGA-III builds `population` reference directions).
MAX_POPULATION = 10_000
MAX_GENERATIONS = 100_000
MAX_N_VAR = 1_000


@dataclass(frozen=True)
class AlgorithmConfig:
    """Every setting of the optimiser (defaults = the paper, common.run_defaults).

    population: individuals per generation (and survivors kept).
    generations: generations including the random first one; evaluations = population * generations.
    sigma: standard deviation of the Gaussian mutation, in genome units (1 = the whole range).
    seed: seed of the numpy Generator that drives sampling, selection and mutation.
    algorithm: "nsga2" (the paper), "nsga3" (reference directions, same operators) or "random"
        (every generation sampled uniformly, the best `population` kept by rank and crowding; a
        baseline).
    tournament: "rank_and_crowding" (docs/method.md) or "dominance_and_crowding" (Sferes2's rule).
    n_var: genes per genome (the 18 parameters).
    objectives: what the run optimises (common.objectives; default the paper's speed, stability),
        a tuple in canonical order; a text `speed,stability,cot` is accepted and parsed.
    """

    population: int = defaults.POPULATION
    generations: int = defaults.GENERATIONS
    sigma: float = defaults.SIGMA
    seed: int = defaults.SEED
    algorithm: str = defaults.ALGORITHM
    tournament: str = "rank_and_crowding"
    n_var: int = N_PARAMETERS
    objectives: tuple[str, ...] = obj.DEFAULT

    def __post_init__(self):
        try:
            object.__setattr__(self, "objectives", obj.parse(self.objectives))
        except (obj.ObjectivesError, TypeError, AttributeError) as e:
            raise ValueError(f"objectives: {e}") from None
        if not isinstance(self.population, int) or not 2 <= self.population <= MAX_POPULATION:
            raise ValueError(f"population must be an integer in [2, {MAX_POPULATION}], got {self.population!r}")
        if not isinstance(self.generations, int) or not 1 <= self.generations <= MAX_GENERATIONS:
            raise ValueError(f"generations must be an integer in [1, {MAX_GENERATIONS}], got {self.generations!r}")
        if not (0.0 < float(self.sigma) <= 1.0):
            raise ValueError(f"sigma must be in (0, 1] (genome units), got {self.sigma!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {', '.join(ALGORITHMS)}, got {self.algorithm!r}")
        if self.tournament not in ("rank_and_crowding", "dominance_and_crowding"):
            raise ValueError(
                f"tournament must be rank_and_crowding or dominance_and_crowding, got {self.tournament!r}"
            )
        if not isinstance(self.n_var, int) or not 1 <= self.n_var <= MAX_N_VAR:
            raise ValueError(f"n_var must be an integer in [1, {MAX_N_VAR}], got {self.n_var!r}")

    @property
    def evaluations(self) -> int:
        """Planned evaluations of a run (not counting retries)."""
        return self.population * self.generations

    @property
    def n_obj(self) -> int:
        return len(self.objectives)

    def to_dict(self) -> dict:
        """Plain data (the run store's JSON, the algorithm state). The objectives as their text, and
        left out when they are the paper's, so a two-objective run's configuration and state are
        what they were before there was a choice."""
        d = asdict(self)
        if self.objectives == obj.DEFAULT:
            del d["objectives"]
        else:
            d["objectives"] = obj.text(self.objectives)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "AlgorithmConfig":
        """Build from a dict (e.g. the run store's frozen JSON); unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown algorithm setting {unknown[0]!r}; settings: {', '.join(sorted(names))}")
        return cls(**data)


def nsga3_partitions(config: AlgorithmConfig) -> int:
    """Das-Dennis partitions for NSGA-III: the most whose reference directions are at most the
    population (two objectives: population - 1, one direction per individual), at least 1."""
    p = 1
    while nsga3_directions(p + 1, config.n_obj) <= config.population:
        p += 1
    return p


def nsga3_directions(partitions: int, n_obj: int) -> int:
    """How many Das-Dennis reference directions `partitions` give in n_obj dimensions."""
    return math.comb(partitions + n_obj - 1, n_obj - 1)
