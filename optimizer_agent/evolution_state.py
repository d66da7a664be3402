"""The Evolution's durable state as plain data (numbers, lists, a few strings) in MessagePack.

A run store can come from another machine, so its `algorithm_state` rows are untrusted input:
decoding one never loads code (no pickle), is bounded in size, checks every type with msgspec and
then every value against the run's configuration. `decode_state` raises `StateError` with a
message that says what is wrong; `algorithm.py` builds the pymoo algorithm from a decoded state.

What pymoo 0.6 needs to continue identically (all of it is here):
- the survivors (`algorithm.pop`): genome X, objectives F (one per objective of the run's
  configuration, AlgorithmConfig.objectives: 2 or 3), the generation they were born in and
  what survival wrote on them (rank and crowding for rank-and-crowding survival; rank, niche and
  distance to the niche for NSGA-III's reference-direction survival);
- `algorithm.opt` (the current non-dominated set; only reported, it never steers the search);
- NSGA-III's hyperplane normalisation (ideal, worst and nadir points, extreme points), which
  accumulates over generations;
- the one numpy Generator (PCG64) that every pymoo operator and our mutation draw from
  (`algorithm.random_state`, passed down as `random_state=`), as its bit generator's numbers;
- the generation counter and the asked-but-not-told individuals. pymoo's iteration counter and
  termination progress follow from the generation; its evaluator is never used (we tell).
No pymoo import here: the run store checks a state without loading the algorithm.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
from msgspec import Meta, Struct

from .algorithm_config import AlgorithmConfig, nsga3_directions, nsga3_partitions

STATE_FORMAT = "dyret.evolution/v2"
# A paper-sized state is ~3 KB; 8 MiB holds populations of thousands. Anything larger is refused
# before it is decoded.
MAX_STATE_BYTES = 8 * 1024 * 1024
PICKLE_FORMAT = "dyret.evolution/v1"

U32 = Annotated[int, Meta(ge=0, le=2**32 - 1)]
U64_MAX = 2**64 - 1  # msgspec bounds stop at int64; checked in _check


class StateError(ValueError):
    """An algorithm state that cannot be used (damaged, tampered, foreign or of an old format)."""


class PickledStateError(StateError):
    """An algorithm state written as a pickle by an older dyret: refused, never unpickled."""


class IndividualState(Struct, forbid_unknown_fields=True, omit_defaults=True):
    """One pymoo Individual. F is empty while it is asked and not told; the optional fields are
    what survival wrote on it (absent before survival saw it)."""

    X: list[float]
    n_gen: Annotated[int, Meta(ge=1)]
    F: list[float] = []
    rank: Annotated[int, Meta(ge=0)] | None = None
    crowding: float | None = None
    niche: Annotated[int, Meta(ge=0)] | None = None
    dist_to_niche: float | None = None


class RngState(Struct, forbid_unknown_fields=True):
    """numpy's PCG64 state (`Generator.bit_generator.state`): its 128-bit state and increment as
    (high, low) 64-bit halves, since MessagePack integers have 64 bits."""

    bit_generator: Literal["PCG64"]
    state: tuple[int, int]
    inc: tuple[int, int]
    has_uint32: Annotated[int, Meta(ge=0, le=1)]
    uinteger: U32


class NormalizationState(Struct, forbid_unknown_fields=True):
    """NSGA-III's HyperplaneNormalization (infinite ideal/worst points before the first update)."""

    ideal_point: list[float]
    worst_point: list[float]
    nadir_point: list[float] | None
    extreme_points: list[list[float]] | None


class EvolutionState(Struct, forbid_unknown_fields=True):
    format: Literal["dyret.evolution/v2"]
    config: dict[str, int | float | str]
    generation: Annotated[int, Meta(ge=0)]
    started_at: float | None  # pymoo's start_time (reported only)
    rng: RngState
    pop: list[IndividualState]
    opt: list[IndividualState] | None
    asked: list[IndividualState] | None
    normalization: NormalizationState | None = None


_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(EvolutionState)


def rng_to_state(state: dict) -> RngState:
    """RngState from `Generator.bit_generator.state`."""
    if state.get("bit_generator") != "PCG64":
        raise StateError(f"only numpy's PCG64 generator is stored, not {state.get('bit_generator')!r}")
    s, inc = int(state["state"]["state"]), int(state["state"]["inc"])
    return RngState("PCG64", (s >> 64, s & (2**64 - 1)), (inc >> 64, inc & (2**64 - 1)),
                    int(state["has_uint32"]), int(state["uinteger"]))


def rng_from_state(rng: RngState) -> dict:
    """The `bit_generator.state` dict of an RngState."""
    return {"bit_generator": "PCG64",
            "state": {"state": (rng.state[0] << 64) | rng.state[1], "inc": (rng.inc[0] << 64) | rng.inc[1]},
            "has_uint32": rng.has_uint32, "uinteger": rng.uinteger}


def encode_state(state: EvolutionState) -> bytes:
    return _encoder.encode(state)


def looks_pickled(data: bytes) -> bool:
    """A pickle of protocol 2 or later (what the old dyret wrote) starts with PROTO (0x80) n."""
    return len(data) >= 2 and data[0] == 0x80 and 2 <= data[1] <= 5


def decode_state(data: bytes) -> tuple[EvolutionState, AlgorithmConfig]:
    """Decode and check an algorithm state; never runs code. Raises StateError saying what is wrong."""
    if looks_pickled(data):
        raise PickledStateError(
            f"is a Python pickle, the format of older dyret versions ({PICKLE_FORMAT}); dyret no longer "
            "loads pickles, because loading one can run any code")
    if len(data) > MAX_STATE_BYTES:
        raise StateError(f"it is {len(data)} bytes, more than the {MAX_STATE_BYTES} an algorithm state can be")
    try:
        state = _decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise StateError(f"it is not a {STATE_FORMAT} state: {e}") from None
    try:
        config = AlgorithmConfig.from_dict(dict(state.config))
    except (TypeError, ValueError) as e:
        raise StateError(f"its configuration is invalid: {e}") from None
    _check(state, config)
    return state, config


def _check(state: EvolutionState, c: AlgorithmConfig) -> None:
    """Every value against the configuration: sizes, ranges, and what each algorithm writes."""
    g = state.generation
    if not all(0 <= v <= U64_MAX for v in state.rng.state + state.rng.inc):
        raise StateError("rng: state and inc are two 64-bit halves each (0 <= v < 2**64)")
    if g > c.generations:
        raise StateError(f"generation {g} is past the run's {c.generations} generations")
    _individuals("pop", state.pop, c, g, told=True, count=c.population if g else 0)
    if state.opt is not None:
        _individuals("opt", state.opt, c, g, told=True, count=None)
        if g == 0 or not 1 <= len(state.opt) <= 2 * c.population:
            raise StateError(f"opt has {len(state.opt)} individuals at generation {g}")
    elif g:
        raise StateError(f"opt is missing at generation {g}")
    if state.asked is not None:
        if g >= c.generations:
            raise StateError("asked individuals after the last generation")
        _individuals("asked", state.asked, c, g, told=False, count=c.population)
    has_norm = state.normalization is not None
    if has_norm != (c.algorithm == "nsga3"):
        raise StateError(f"normalization is {'present' if has_norm else 'missing'} for algorithm {c.algorithm}")
    if has_norm:
        _normalization(state.normalization, c.n_obj)


def _individuals(name: str, inds: list[IndividualState], c: AlgorithmConfig, g: int, told: bool,
                 count: int | None) -> None:
    if count is not None and len(inds) != count:
        raise StateError(f"{name} has {len(inds)} individuals, the run's population is {c.population} "
                         f"(generation {g})")
    directions = nsga3_directions(nsga3_partitions(c), c.n_obj)
    for i, ind in enumerate(inds):
        where = f"{name}[{i}]"
        if len(ind.X) != c.n_var or not all(0.0 <= x <= 1.0 for x in ind.X):
            raise StateError(f"{where}: a genome is {c.n_var} numbers in [0, 1]")
        if told != bool(ind.F) or (told and (len(ind.F) != c.n_obj or not all(map(math.isfinite, ind.F)))):
            raise StateError(f"{where}: objectives must be {f'{c.n_obj} finite numbers' if told else 'empty (not told)'}")
        if ind.n_gen > g + 1:
            raise StateError(f"{where}: born in generation {ind.n_gen}, after generation {g + 1}")
        if ind.crowding is not None and not ind.crowding >= 0.0:  # inf is a boundary point
            raise StateError(f"{where}: crowding distance {ind.crowding} is not >= 0")
        if ind.niche is not None and ind.niche >= directions:
            raise StateError(f"{where}: niche {ind.niche} of {directions} reference directions")
        if ind.dist_to_niche is not None and not (math.isfinite(ind.dist_to_niche) and ind.dist_to_niche >= 0):
            raise StateError(f"{where}: distance to niche {ind.dist_to_niche} is not finite and >= 0")


def _normalization(n: NormalizationState, k: int) -> None:
    rows = [n.ideal_point, n.worst_point] + ([n.nadir_point] if n.nadir_point is not None else [])
    rows += n.extreme_points or []
    if n.extreme_points is not None and len(n.extreme_points) != k:
        raise StateError(f"normalization: extreme points must be {k} points of {k} objectives")
    if any(len(r) != k or any(math.isnan(v) for v in r) for r in rows):
        raise StateError(f"normalization: points must be {k} numbers, not NaN")
