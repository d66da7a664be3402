"""Adaptation to a new surface in few real evaluations, as an ask/tell algorithm for the run loop.

The budget (real evaluations) is spent in batches of `batch` (one "generation" each):

1. the probe: batch 0 is the fixed probe gait (common.terrain.PROBE, its terrain descriptor tells
   what the surface is like) and, beside it, the best-placed archived individuals of every
   surface (front members, round robin), because nothing is known yet;
2. the archive: the next batches evaluate the best-placed archived individuals of the surfaces
   nearest by descriptor distance to the probe's (optimizer_agent.archive), until `seeds`
   archived individuals have been walked;
3. the surrogate: every later batch is proposed by optimizer_agent.surrogate from everything
   walked here (Gaussian processes, hypervolume improvement of the UCB, pymoo candidates).

The GPs' hyperparameters are carried from batch to batch (P7: optimising them from scratch was
most of a batch's CPU): each surrogate batch's are found by one local search from the last
batch's (from the kernel's initial values at the first).

Everything it asks is a function of its configuration, the archive and the results told, so a
run is resumed by replaying its stored generations (`restore`): no opaque state is kept, and the
state saved after each batch is plain data (its generation) for the store's bookkeeping. The
carried hyperparameters too are a function of the walks told: a resumed run fits the batches it
replays in turn as the uninterrupted run did (a few ms each), so it proposes what that run
proposes, whatever state it resumes from (nothing of them is stored).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import msgspec
import numpy as np

from common import messages as m
from common import objectives as obj
from common import terrain
from common.parameters import N_PARAMETERS, to_genome

from .archive import Archive, spread
from .store import individual_id_for
from .surrogate import Surrogate

STATE_FORMAT = "dyret-adapt/1"
MAX_BUDGET = 10_000


class AdaptError(ValueError):
    """A bad adaptation setting, said with what to do."""


@dataclass(frozen=True)
class AdaptConfig:
    budget: int = 32  # real evaluations, the probe included
    batch: int = 4  # evaluations per batch (agents walking at once)
    seeds: int = 8  # archived individuals to evaluate (the probe batch's included)
    seed: int = 0
    kappa: float = 1.0  # UCB = mean + kappa * std

    def __post_init__(self):
        if not isinstance(self.batch, int) or not 1 <= self.batch <= 256:
            raise AdaptError(f"batch must be an integer in 1..256, got {self.batch!r}")
        if not isinstance(self.budget, int) or not self.batch <= self.budget <= MAX_BUDGET or self.budget % self.batch:
            raise AdaptError(f"budget must be a multiple of the batch ({self.batch}) in {self.batch}..{MAX_BUDGET}, "
                             f"got {self.budget!r}")
        if not isinstance(self.seeds, int) or not 0 <= self.seeds < self.budget:
            raise AdaptError(f"seeds must be an integer in 0..budget-1, got {self.seeds!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise AdaptError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not 0.0 <= float(self.kappa) <= 10.0:
            raise AdaptError(f"kappa must be in [0, 10], got {self.kappa!r}")

    @property
    def generations(self) -> int:
        return self.budget // self.batch

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "AdaptConfig":
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - names)
        if unknown:
            raise AdaptError(f"unknown adaptation setting {unknown[0]!r}")
        return cls(**d)


class AdaptState(msgspec.Struct, forbid_unknown_fields=True):
    format: str
    generation: int


class ArchiveSeeds:
    """The archive's individuals as genomes: over all surfaces, or nearest a descriptor first."""

    def __init__(self, archive: Archive | None):
        self.fronts: dict[str, list[np.ndarray]] = {}
        self.archive = archive
        if archive is not None:
            for s in archive.surfaces():
                self.fronts[s] = [to_genome(e.parameters) for e in archive.summary(s).front]

    def general(self, n: int) -> list[np.ndarray]:
        """n front members of every surface, round robin (surfaces in name order)."""
        per = {s: spread(f, max(1, n)) for s, f in sorted(self.fronts.items())}
        out: list[np.ndarray] = []
        for k in range(max((len(v) for v in per.values()), default=0)):
            out += [v[k] for v in per.values() if k < len(v)]
        return out[:n]

    def nearest(self, descriptor: m.TerrainDescriptor | None) -> tuple[list[np.ndarray], list[tuple[str, float]]]:
        """Front members of the surfaces nearest descriptor first (each front spread evenly),
        and the ranking [(surface, distance)]; without a descriptor, in name order."""
        if self.archive is None:
            return [], []
        ranking = self.archive.nearest(descriptor) if descriptor is not None else []
        ranked = [s for s, _ in ranking] + sorted(s for s in self.fronts if s not in {r for r, _ in ranking})
        out: list[np.ndarray] = []
        for s in ranked:
            out += spread(self.fronts[s], len(self.fronts[s]))
        return out, ranking


class Adaptation:
    """The ask/tell protocol of optimizer_agent.algorithm.Evolution (generation, done, ask, asked,
    adopt_asked, tell, population, state_bytes), for optimizer_agent.run.EvolutionRun.

    Which phase a batch belongs to is a function of its generation alone (the probe and `seeds`
    archived individuals fill the first ceil((seeds + 1) / batch) batches), and what it asks is a
    function of that and of the genomes told before it: replaying the stored batches restores it."""

    def __init__(self, config: AdaptConfig, seeds: ArchiveSeeds,
                 descriptor_of: Callable[[int], m.TerrainDescriptor | None],
                 on_message: Callable[[str], None] = lambda text: None,
                 objectives: Sequence[str] = obj.DEFAULT):
        """descriptor_of(generation): the terrain descriptor of that generation's first evaluation
        (the probe's, for generation 0), or None. objectives: the run's (common.objectives); AdaptError
        for those the surrogate cannot model yet."""
        self.config = config
        self.seeds = seeds
        self.descriptor_of = descriptor_of
        self.on_message = on_message
        self.generation = 0
        self.objectives = obj.parse(objectives)
        self.X = np.zeros((0, N_PARAMETERS))
        self.Y = np.zeros((0, len(self.objectives)))  # one column per objective, in its own units
        self._asked: list[np.ndarray] | None = None
        self.ranking: list[tuple[str, float]] | None = None
        self._rows = [0]  # walks told before each generation
        self._thetas = None  # the last surrogate's GP hyperparameters, one per objective
        self._chain = 0  # the next generation whose surrogate is still to be fitted (_surrogate)

    @property
    def done(self) -> bool:
        return self.generation >= self.config.generations

    @property
    def seed_generations(self) -> int:
        return -(-(self.config.seeds + 1) // self.config.batch)

    def phase(self, generation: int) -> str:
        return "probe" if generation == 0 else "archive" if generation < self.seed_generations else "surrogate"

    def _unused(self, genomes: list[np.ndarray]) -> list[np.ndarray]:
        seen = {x.tobytes() for x in self.X}
        out = []
        for g in genomes:
            if g.tobytes() not in seen:
                seen.add(g.tobytes())
                out.append(g)
        return out

    def _fill(self, batch: list[np.ndarray]) -> list[np.ndarray]:
        """The batch completed with uniform random genomes (seeded by the run and the batch)."""
        rng = np.random.default_rng([self.config.seed, self.generation])
        while len(batch) < self.config.batch:
            batch.append(rng.random(N_PARAMETERS))
        return batch

    def ask(self) -> list[np.ndarray]:
        if self.done:
            raise AdaptError(f"the adaptation is done ({self.config.budget} evaluations)")
        if self._asked is None:
            self._asked = self._propose()
        return [x.copy() for x in self._asked]

    def _propose(self) -> list[np.ndarray]:
        c, n, g = self.config, self.config.batch, self.generation
        slots = min(n, c.seeds + 1 - g * n)  # probe + archived individuals in this batch
        if g == 0:
            probe = to_genome(terrain.PROBE)
            return self._fill([probe] + self._unused([probe] + self.seeds.general(n))[1:slots])
        if self.phase(g) == "archive":
            genomes, ranking = self.seeds.nearest(self.descriptor_of(0))
            if self.ranking is None:
                self.ranking = ranking
                self.on_message("terrain: archive surfaces by descriptor distance: " + (
                    ", ".join(f"{s} {d:.2f}" for s, d in ranking) if ranking else "none (no descriptor)"))
            return self._fill(self._unused(genomes)[:slots])
        if len(self.X) < 2:
            return self._fill([])
        return list(self._surrogate(g).propose(n, seed=c.seed * 1000 + g))

    def _surrogate(self, g: int) -> Surrogate:
        """The surrogate of generation g from the walks told before it, its GPs' hyperparameters
        optimised from the last surrogate batch's (carried): the surrogate batches before g that
        were not asked here (a resumed run adopted them) are fitted first, as the uninterrupted
        run fitted them."""
        for h in range(self._chain, g):
            self._fit(h)
        return self._fit(g)

    def _fit(self, g: int) -> Surrogate | None:
        """Generation g's surrogate (None outside the surrogate phase or on fewer than 2 walks),
        its hyperparameters kept for the next."""
        self._chain = g + 1
        n = self._rows[g]
        if self.phase(g) != "surrogate" or n < 2:
            return None
        sign = np.asarray(obj.signs(self.objectives))  # the surrogate maximises every column
        s = Surrogate(self.X[:n], self.Y[:n] * sign, kappa=self.config.kappa,
                      reference=sign * np.asarray(obj.reference(self.objectives)),
                      upper=sign * np.asarray(obj.best(self.objectives)), thetas=self._thetas)
        self._thetas = s.thetas
        return s

    def asked(self) -> list[np.ndarray] | None:
        return None if self._asked is None else [x.copy() for x in self._asked]

    def adopt_asked(self, genomes: Sequence[np.ndarray]) -> None:
        """The stored genomes of the current batch win (resume): nothing is recomputed."""
        self._asked = [np.asarray(g, dtype=float).copy() for g in genomes]

    def tell(self, genomes: Sequence[np.ndarray], objectives: Sequence[Sequence[float]]) -> None:
        if self._asked is None:
            raise AdaptError("tell before ask")
        k = len(self.objectives)
        G, O = np.asarray(genomes, float).reshape(-1, N_PARAMETERS), np.asarray(objectives, float).reshape(-1, k)
        if len(G) != len(self._asked) or len(O) != len(G) or not np.isfinite(O).all():
            raise AdaptError(f"tell: expected {len(self._asked)} finite ({obj.text(self.objectives)}) results, "
                             f"got {len(G)}")
        self.X, self.Y = np.vstack([self.X, G]), np.vstack([self.Y, O])
        self._rows.append(len(self.X))
        self._asked = None
        self.generation += 1

    def population(self) -> list[tuple[np.ndarray, tuple[float, ...]]]:
        return [(x.copy(), tuple(float(v) for v in y)) for x, y in zip(self.X, self.Y)]

    def state_bytes(self) -> bytes:
        return msgspec.msgpack.encode(AdaptState(STATE_FORMAT, self.generation))


def restore(store, seeds: ArchiveSeeds, on_message: Callable[[str], None] = lambda text: None) -> Adaptation:
    """The Adaptation of a run store: new, or resumed by replaying its told batches (their stored
    genomes and objectives) and adopting the stored genomes of the batch under way."""
    try:
        config = AdaptConfig.from_dict(store.config.get("adapt") or {})
    except (AdaptError, TypeError) as e:
        raise AdaptError(f"{store.path}: the run's adaptation settings are damaged ({e})") from None

    def descriptor_of(generation: int) -> m.TerrainDescriptor | None:
        rows = [e for e in store.evaluations(generation=generation) if e.get("terrain")]
        first = [e for e in rows if e["individual_id"] == individual_id_for(generation, 0)] or rows
        if not first:
            return None
        try:
            return msgspec.convert(first[0]["terrain"], m.TerrainDescriptor)
        except msgspec.ValidationError:
            return None  # a damaged descriptor ranks nothing; the archive is used in name order

    ad = Adaptation(config, seeds, descriptor_of, on_message, store.objectives_names)
    latest = store.latest_state()
    for g in range(0 if latest is None else latest[0] + 1):
        ad.adopt_asked([x for _, x in store.asked(g)])
        ad.tell(*store.objectives(g))
    if not ad.done:
        stored = [x for _, x in store.asked(ad.generation)]
        if stored:
            ad.adopt_asked(stored)
    return ad
