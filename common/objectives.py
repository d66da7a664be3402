"""The objectives a run optimises, defined once: names, directions, how to read them from a result,
and the hypervolume's reference point.

- speed (m/min, maximised) and stability (maximised): the paper's two, always part of a run;
- cot, the cost of transport E / (m g d) (common.energy, minimised): the optional third, as in
  the successor study on the same robot (Nygaard et al., Nature Machine Intelligence 2021).

A run's objectives are part of its frozen configuration (AlgorithmConfig.objectives). They are
kept in CANONICAL order whatever order the user names them in, so `cot,speed,stability` and
`speed,stability,cot` are the same run.

Reading a result: speed and stability as reported (a fallen or invalid walk reports the floor).
cot is the walk's cost of transport where it has one; a walk without one (fallen, invalid, one that
went nowhere, or one whose energy was not measured) scores COT_REFERENCE, the worst cost that
still counts: it contributes nothing to the hypervolume, like the floor of the other two. Its
stored energy and cost stay None (not measured), never 0.

Pure: no pymoo here (the robot's side and the run store use these names without the optimiser).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from .fitness import SPEED_MAX_M_PER_MIN, STABILITY_CEILING, STABILITY_FLOOR
from .status import OK


# The hypervolume's reference for cot: BigDog's cost of transport, 15, the costliest legged robot in
# the range published for them (Seok et al. 2013, IEEE/ASME Trans. Mechatronics, Fig. 1; from about
# 1.7 for iSprawl). A gait that costs more than the least efficient published walker adds nothing to
# a front. (DyRET's mid-range genome walks at about 4.6 in simulation; docs/method.md.)
COT_REFERENCE = 15.0


@dataclass(frozen=True)
class Objective:
    """One objective: its name, whether it is maximised, the result field it is read from, the
    hypervolume's reference (the worst value that still counts) and the best value there can be."""

    name: str
    maximised: bool
    field: str
    reference: float
    best: float
    label: str  # for figures and tables

    @property
    def sign(self) -> float:
        """+1 for a maximised objective, -1 for a minimised one: sign x value is maximised."""
        return 1.0 if self.maximised else -1.0


OBJECTIVES: dict[str, Objective] = {o.name: o for o in (
    Objective("speed", True, "speed_m_per_min", 0.0, SPEED_MAX_M_PER_MIN, "speed (m/min)"),
    Objective("stability", True, "stability", STABILITY_FLOOR, STABILITY_CEILING, "stability"),
    Objective("cot", False, "cost_of_transport", COT_REFERENCE, 0.0, "cost of transport"),
)}
CANONICAL = tuple(OBJECTIVES)
REQUIRED = ("speed", "stability")  # the paper's two: every run has them
DEFAULT = REQUIRED
DEFAULT_TEXT = ",".join(DEFAULT)
ENERGY_OBJECTIVES = frozenset({"cot"})  # what needs agents that measure energy


class ObjectivesError(ValueError):
    """Objectives that are not a run's: unknown, repeated or missing one of the paper's two."""


def parse(text: str | Sequence[str]) -> tuple[str, ...]:
    """The objectives of `speed,stability[,cot]` (a comma-separated text or a sequence of names), in
    canonical order; ObjectivesError in one line for an unknown, repeated or missing one."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text)]
    known = ", ".join(CANONICAL)
    for i, n in enumerate(names):
        if n not in OBJECTIVES:
            raise ObjectivesError(f"unknown objective {n!r}; objectives: {known}")
        if n in names[:i]:
            raise ObjectivesError(f"objective {n!r} is named twice")
    missing = [n for n in REQUIRED if n not in names]
    if missing:
        raise ObjectivesError(f"the objectives must include {' and '.join(REQUIRED)} (missing {', '.join(missing)}); "
                              f"e.g. {DEFAULT_TEXT} or {DEFAULT_TEXT},cot")
    return tuple(n for n in CANONICAL if n in names)


def text(objectives: Sequence[str]) -> str:
    return ",".join(objectives)


def needs_energy(objectives: Sequence[str]) -> bool:
    """True if a run with these objectives needs agents that measure energy."""
    return bool(ENERGY_OBJECTIVES & set(objectives))


def of(objectives: Sequence[str]) -> tuple[Objective, ...]:
    return tuple(OBJECTIVES[n] for n in objectives)


def signs(objectives: Sequence[str]) -> tuple[float, ...]:
    """Per objective, +1 (maximised) or -1 (minimised)."""
    return tuple(o.sign for o in of(objectives))


def reference(objectives: Sequence[str]) -> tuple[float, ...]:
    """The hypervolume's reference point, in each objective's own units."""
    return tuple(o.reference for o in of(objectives))


def best(objectives: Sequence[str]) -> tuple[float, ...]:
    """The best value each objective can have (the hypervolume's box ends there)."""
    return tuple(o.best for o in of(objectives))


def _get(record: Any, key: str) -> Any:
    return record.get(key) if isinstance(record, Mapping) else getattr(record, key, None)


def value(record: Any, name: str) -> float:
    """Objective `name` of one result: an EvaluationResult, or a run store's evaluation row (a
    mapping with the same field names). See the module's docstring for a walk without a cost."""
    o = OBJECTIVES[name]
    v = _get(record, o.field)
    if name == "cot" and (v is None or _get(record, "status") != OK):
        return COT_REFERENCE
    return float(v)


def values(record: Any, objectives: Sequence[str]) -> tuple[float, ...]:
    """The objectives of one result, in each objective's own units (cot as a cost, not negated)."""
    return tuple(value(record, n) for n in objectives)
