"""Walking a course of changing floors: which archived individual walks next, from what a window
of walking told (its terrain descriptor, common.terrain), and nothing else.

- `picks`: per archived surface, the front member the preference picks (speed: the fastest with
  stability >= min_stability, else the most stable; stability: the most stable; cot: the lowest
  cost of transport of those that have one), with the descriptor of that very evaluation and the
  surface's own (the median of its evaluations).
- `Chooser.step(descriptor, speed, stability, steady)`: the sensed surface, its distance and who
  walks next. A descriptor depends on the gait that walked as well as on the floor, so each surface
  is compared as the individual walking would see it: its own archived descriptor shifted by the
  difference of the two surfaces' descriptors (in common.terrain.features space), the features
  weighed by how well one window measures them (WINDOW_WEIGHTS); once the walker has walked steady
  windows that confirmed the believed surface, the surfaces are expected relative to what it
  measured there (the anchor: its own bias cancels). Before it has an anchor, the first
  CALIBRATION steady windows that confirm the believed surface calibrate out what a window differs
  from an archived evaluation by. The walk's first window (from standing, as an archived evaluation
  is) neither calibrates nor anchors, and until the first walker is anchored the first surface is
  held against a window not yet where another surface is (nearer it by less than (1 - margin) of
  the two surfaces' spacing in the archive, `spacings`). Farther than `unknown_distance` from every
  surface is "unknown".
  Hysteresis: on a steady window the believed surface changes only to one nearer by `margin`
  (relative), or to one sensed nearest two windows in a row, or at once when the believed surface
  fits the window far worse than it fitted the windows that confirmed it (SUSPECT); while the legs
  change, to the surface the evidence of the windows since points at (summed relative leads, the
  margin of it). On an unknown floor the picks of the `tries` nearest surfaces walk a window each
  and the best measured (speed at >= min_stability) is kept while the floor stays unknown; it
  counts as left after LEAVE_UNKNOWN windows well inside the threshold (another individual walking
  an unknown floor may well look like a known one for a window). What
  is measured is kept on known floors too: once a surface's pick has walked a steady window there,
  the individual that measured fastest there walks it.
- Stability (keep_stability, `dyret course --keep-stability`; off by default: the preference alone
  decides): adaptation is to buy speed, not to pay for it with the stability the user's baseline gives. The a-priori individual (the first surface's pick, what
  walks first) is the reference: on a floor, an individual is kept only if its measured stability
  there is the same as the a-priori individual's there or better; where the a-priori individual
  has not walked, its mean over the floors it walked stands in (the archived stabilities, of
  evaluations from standing, do not carry to walking on). Every window counts, steady or not (what
  the walk gets). An individual is not tried on a floor where it is expected less stable: by what
  it measured there, or else by how it measured against the a-priori individual on the floors both
  walked. If no individual measured there is stable enough, the a-priori individual walks (it is,
  by definition). A try still walks a window before it is known: what finding out costs.
Pure: numpy and the archive's data, no bus and no simulation.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import msgspec
import numpy as np

from common import messages as m
from common import terrain
from common.course import Segment
from common.status import OK

from .archive import Archive, ArchiveError

PREFERENCES = ("speed", "stability", "cot")
FIRST_SURFACE = "A"  # what a user runs without adaptation: the pick on the hard floor
UNKNOWN = "unknown"
UNKNOWN_DISTANCE = 2.5  # feature units (common.terrain): farther from every surface = an unknown floor
MARGIN = 0.3  # a new surface must be this much (relative) nearer than the believed one
TRIES = 3  # nearest surfaces' picks tried on an unknown floor
# A window of steady walking differs from an archived evaluation (which starts from standing) by
# about the same in features on every floor: the median of the residuals of the first CALIBRATION
# windows that confirmed the believed surface is taken off before ranking (then frozen, so that a
# wrong belief later cannot drift it).
CALIBRATION = 5
LEAVE_UNKNOWN = 2  # consecutive windows well inside the threshold before an unknown floor counts as left
# A window's features weighed by how well a window of walking measures them: its speed ratio
# (the body's speed over one or two gait periods) varies from window to window on one floor about
# ten times as much as the other features do (measured on the simulated course: std ~1.1 feature
# units against ~0.15), so it counts a tenth.
WINDOW_WEIGHTS = np.array([1.0, 1.0, 0.1, 1.0] + [1.0] * (2 * len(terrain.BANDS_HZ)))
# A change of floor shows first as the believed surface fitting worse than it did: in a steady
# window the believed one SUSPECT times as far as its median on the windows that confirmed it. If
# another surface is nearest, it is believed at once (no second window, no margin); if the believed
# one is still nearest but another is nearly as near (within the margin), that other is: a walker
# may see two floors alike (A's pick sees C and D much as A), and a floor it fits far worse than it
# did is not the one it was.
SUSPECT = 2.0
SUSPECT_AFTER = 3  # confirmed windows before the believed surface's own fit counts
# means of equal stabilities differ in their last bits: "the same" is within this
STABILITY_ROUNDING = 1e-9
ANCHOR_WINDOWS = 3  # the anchor: the mean of the walker's first steady windows that confirmed the believed floor
# The walk's first window starts from standing, as an archived evaluation does, and steady walking
# differs from it by more than the archive's surfaces differ from each other (on the built-in A-D:
# ~1.5 feature units against 0.57-0.86 between references): calibrated or anchored on it, the first
# walker sees its own floor as another (A's pick on A as D) and switches on the first metre, to legs
# that take longer to reach than the rest of the course. So that window neither calibrates nor
# anchors, and until the first walker has its anchor the first surface is held against a window
# that is not yet where another surface is (by the archive's own spacing of the two: `spacings`).
FROM_STANDING = 1  # windows at the walk's start that include its start from standing


@dataclass(frozen=True)
class Pick:
    surface: str
    key: str  # "<surface>:<run_id>/<eval_id>"
    parameters: dict
    speed_m_per_min: float
    stability: float
    own: m.TerrainDescriptor | None  # the pick's own evaluation's descriptor (on its surface)
    reference: m.TerrainDescriptor | None  # the surface's (median of its evaluations)


def choose(front: list, prefer: str, min_stability: float | None, surface: str = ""):
    """The member of a front (archive Entries) the preference picks: speed (the fastest at least
    min_stability stable, else the most stable), stability (the most stable) or cot (the lowest cost
    of transport among the members that have one; ArchiveError if none has)."""
    if prefer not in PREFERENCES:
        raise ValueError(f"prefer must be one of {', '.join(PREFERENCES)}, got {prefer!r}")
    if prefer == "cot":
        measured = [e for e in front if e.cost_of_transport is not None]
        if not measured:
            raise ArchiveError(f"surface {surface or '?'}: no member of its front has a cost of transport (its runs "
                               "did not measure energy); use --prefer speed or stability", 2)
        return min(measured, key=lambda e: (e.cost_of_transport, -e.speed_m_per_min))
    if prefer == "stability":
        return max(front, key=lambda e: (e.stability, e.speed_m_per_min))
    ok = [e for e in front if min_stability is None or e.stability >= min_stability]
    if not ok:
        return max(front, key=lambda e: (e.stability, e.speed_m_per_min))
    return max(ok, key=lambda e: (e.speed_m_per_min, e.stability))


def picks(archive: Archive, prefer: str = "speed", min_stability: float | None = None) -> dict[str, Pick]:
    """Each archived surface's pick (surfaces with a front and a descriptor); ArchiveError if none."""
    out: dict[str, Pick] = {}
    for s in archive.surfaces():
        summary = archive.summary(s)
        if not summary.front or summary.descriptor is None:
            continue
        e = choose(summary.front, prefer, min_stability, s)
        out[s] = Pick(s, f"{s}:{e.run_id}/{e.eval_id}", dict(e.parameters), e.speed_m_per_min, e.stability,
                      e.terrain, summary.descriptor)
    if not out:
        raise ArchiveError(f"{archive.path}: no surface with a front and terrain descriptors; build the archive "
                           "from runs that recorded them (`dyret archive build RUN_DIR... --out FILE`)", 2)
    return out


def first_surface(table: Mapping[str, Pick]) -> str:
    """The surface whose pick walks first and is the a-priori individual: FIRST_SURFACE if archived."""
    return FIRST_SURFACE if FIRST_SURFACE in table else sorted(table)[0]


def expected_features(walking: Pick, surface: Pick) -> np.ndarray:
    """What the walking pick's descriptor would look like on `surface` (features space)."""
    if walking.own is None:
        return terrain.features(surface.reference)
    return terrain.features(walking.own) + terrain.features(surface.reference) - terrain.features(walking.reference)


def ranking(descriptor: m.TerrainDescriptor, walking: Pick, table: Mapping[str, Pick],
            offset: np.ndarray | None = None, anchor: tuple[str, np.ndarray] | None = None) -> list[tuple[str, float]]:
    """The surfaces by weighted distance (WINDOW_WEIGHTS) to the descriptor (less offset, features
    space) as walking would see them, nearest first. anchor (surface, features): what walking
    measured on that surface in this walk; each surface is then expected where the anchor is, moved
    by the difference of the two surfaces' references (the walker's own bias cancels)."""
    f = terrain.features(descriptor)
    if anchor is not None:
        base, at = anchor[1], terrain.features(table[anchor[0]].reference)
        out = [(s, float(np.linalg.norm((f - (base + terrain.features(p.reference) - at)) * WINDOW_WEIGHTS)))
               for s, p in table.items()]
    else:
        f = f - (0.0 if offset is None else offset)
        out = [(s, float(np.linalg.norm((f - expected_features(walking, p)) * WINDOW_WEIGHTS)))
               for s, p in table.items()]
    return sorted(out, key=lambda t: (t[1], t[0]))


def spacings(table: Mapping[str, Pick]) -> dict[tuple[str, str], float]:
    """(a, b) -> the weighted distance (WINDOW_WEIGHTS) between the two surfaces' references: how
    far apart the archive itself sees them."""
    f = {s: terrain.features(p.reference) for s, p in table.items()}
    return {(a, b): float(np.linalg.norm((f[a] - f[b]) * WINDOW_WEIGHTS)) for a in f for b in f}


@dataclass
class Decision:
    sensed: str  # a surface, UNKNOWN, or "" (no descriptor: the window said nothing)
    distance: float
    believed: str
    walk: str  # the pick's key to walk next
    why: str


@dataclass
class Chooser:
    table: Mapping[str, Pick]
    first: str  # the surface whose pick walks first (what one runs without knowing)
    min_stability: float | None = None
    unknown_distance: float = UNKNOWN_DISTANCE
    margin: float = MARGIN
    tries: int = TRIES
    keep_stability: bool = False  # never keep an individual less stable than the a-priori one (module doc)
    apriori: str = field(init=False, default="")  # the a-priori individual's key: the stability reference
    believed: str = ""
    walking: str = ""  # pick key walking
    _trial: list = field(default_factory=list)  # pick keys still to try on the unknown floor
    _measured: dict = field(default_factory=dict)  # pick key -> [(speed, stability)] on the unknown floor
    _on_known: dict = field(default_factory=dict)  # surface -> pick key -> [(speed, stability)], steady windows
    _known_streak: int = 0  # consecutive known windows while on an unknown floor
    _residuals: list = field(default_factory=list)  # features: window - expected, on confirmed windows
    _last_sensed: str = ""  # the known surface the window before sensed
    _anchor: list = field(default_factory=list)  # features of the walker's steady windows confirming the belief
    _evidence: dict = field(default_factory=dict)  # surface -> the evidence against the belief (_decide)
    _fit: list = field(default_factory=list)  # the believed surface's distance on the windows that confirmed it
    _stability: dict = field(default_factory=dict)  # (floor, pick key) -> stabilities measured (floor: _floor())
    _stretch: int = 0  # unknown floors met so far (each its own floor for the stabilities)
    _windows: int = 0  # windows with a descriptor so far
    _holding: bool = True  # the first surface held until the first walker is anchored (FROM_STANDING)

    def __post_init__(self):
        self.believed = self.first
        self.walking = self.apriori = self.table[self.first].key
        self._by_key = {p.key: p for p in self.table.values()}
        self._spacing = spacings(self.table)

    def step(self, descriptor: m.TerrainDescriptor | None, speed: float, stability: float,
             steady: bool = True) -> Decision:
        """The decision after a window walked by self.walking that measured (speed, stability);
        steady: one individual walked all of it with its own legs (what a known floor keeps)."""
        walker = self._by_key[self.walking]
        if descriptor is None:
            return Decision("", float("nan"), self.believed, self.walking, "no descriptor")
        f = terrain.features(descriptor)
        offset = np.median(self._residuals, axis=0) if self._residuals else None
        anchor = (self.believed, np.mean(self._anchor, axis=0)) if self._anchor else None
        rank = ranking(descriptor, walker, self.table, offset, anchor)
        nearest, dist = rank[0]
        sensed = nearest if dist <= self.unknown_distance else UNKNOWN
        self._windows += 1
        if self._holding and steady and sensed not in (UNKNOWN, self.believed):
            held = dict(rank)[self.believed]
            if held - dist < (1.0 - self.margin) * self._spacing[(self.believed, sensed)]:
                sensed, dist = self.believed, held  # not where the other surface is: the walker's bias is not known yet
        # the windows from standing are not what steady walking looks like: they confirm nothing
        if steady and self._windows > FROM_STANDING and sensed == self.believed != UNKNOWN:  # confirmed
            if len(self._residuals) < CALIBRATION:
                self._residuals.append(f - expected_features(walker, self.table[sensed]))
            if len(self._anchor) < ANCHOR_WINDOWS:  # then frozen: one that followed the floor would never see it change
                self._anchor.append(f)
            self._fit.append(dist)
        walking_before, believed_before = self.walking, self.believed
        decision = self._decide(sensed, dist, rank, speed, stability, steady)
        if len(self._anchor) >= ANCHOR_WINDOWS or (self.walking, self.believed) != (walking_before, believed_before):
            self._holding = False
        if (self.walking, self.believed) != (walking_before, believed_before):
            self._anchor = []  # another walker or another floor: anchored anew
            self._fit = []
        return decision

    def _decide(self, sensed: str, dist: float, rank: list, speed: float, stability: float,
                steady: bool) -> Decision:
        if sensed == UNKNOWN:
            if self.believed != UNKNOWN:  # a new unknown floor: try the nearest surfaces' picks
                self.believed = UNKNOWN
                self._stretch += 1
                self._measured = {}
                self._trial = [self.table[s].key for s, _ in rank[: self.tries]]
                if self.walking in self._trial:  # already walking one of them: it is measured now
                    self._trial.remove(self.walking)
                    self._trial.insert(0, self.walking)
            self._measure_unknown(speed, stability)
            if self._trial:
                self.walking = self._trial[0]
                return Decision(sensed, dist, self.believed, self.walking, "unknown floor: trying")
            self.walking = self._best()
            return Decision(sensed, dist, self.believed, self.walking, "unknown floor: the best measured")
        if self.believed == UNKNOWN:  # leaving an unknown floor: LEAVE_UNKNOWN windows well inside the threshold
            self._known_streak = self._known_streak + 1 if dist < (1.0 - self.margin) * self.unknown_distance else 0
            if self._known_streak < LEAVE_UNKNOWN:
                self._measure_unknown(speed, stability)
                self.walking = self._trial[0] if self._trial else self._best()
                return Decision(sensed, dist, self.believed, self.walking, "unknown floor: not left yet")
        self._known_streak = 0
        if steady:
            self._on_known.setdefault(sensed, {}).setdefault(self.walking, []).append((speed, stability))
        # every window counts for stability: it is what the walk gets, and after a switch the legs
        # change for most of it; a window walked while they change is sensed less surely, so it is
        # filed under the floor believed
        floor = sensed if steady or self.believed == UNKNOWN else self.believed
        self._stability.setdefault((floor, self.walking), []).append(stability)
        current = dict(rank).get(self.believed)
        why = "keep"
        again, self._last_sensed = self._last_sensed == sensed, sensed
        suspect = (steady and current is not None and len(self._fit) >= SUSPECT_AFTER
                   and current > SUSPECT * float(np.median(self._fit)))
        if steady or current is None:
            self._evidence = {}
            if sensed != self.believed and (again or suspect or current is None or dist < (1.0 - self.margin) * current):
                self.believed, why = sensed, "switch"
            elif suspect and len(rank) > 1 and current > (1.0 - self.margin) * rank[1][1]:
                self.believed, why = rank[1][0], "switch: the belief fits far worse"
        else:
            # legs changing (the walker is between two morphologies): one window is noisy, so the
            # evidence against the belief accumulates instead of two windows in a row deciding: per
            # surface, how much nearer than the believed one it was (relative), never below 0
            for s, d in rank:
                if s != self.believed:
                    self._evidence[s] = max(0.0, self._evidence.get(s, 0.0) + (current - d) / max(current, 1e-9))
            lead = max(self._evidence, key=self._evidence.get) if self._evidence else ""
            if lead and self._evidence[lead] >= self.margin:
                self.believed, why, self._evidence = lead, "switch", {}
        best = self._best_on(self.believed)
        if best != self.walking and why == "keep":
            why = "the best measured here"
        self.walking = best
        return Decision(sensed, dist, self.believed, self.walking, why)

    def pick_of(self, key: str) -> Pick:
        return self._by_key[key]

    def _measure_unknown(self, speed: float, stability: float) -> None:
        """A window walked on the unknown floor: measured, and the picks still to try on it (less
        those expected less stable than the a-priori individual there)."""
        self._measured.setdefault(self.walking, []).append((speed, stability))
        self._stability.setdefault((self._floor(), self.walking), []).append(stability)
        self._trial = [k for k in self._trial if k not in self._measured and self._stable_enough(k, self._floor())]

    def _floor(self, surface: str | None = None) -> str:
        """The floor the stabilities are filed under: a known surface, or this unknown stretch."""
        surface = surface or self.believed
        return f"{UNKNOWN}#{self._stretch}" if surface == UNKNOWN else surface

    def reference_stability(self, floor: str) -> float | None:
        """What the a-priori individual gives on floor: measured there, else its mean over every
        floor it walked (None before it has walked a window)."""
        here = self._stability.get((floor, self.apriori))
        if here:
            return float(np.mean(here))
        everywhere = [x for (_, k), v in self._stability.items() if k == self.apriori for x in v]
        return float(np.mean(everywhere)) if everywhere else None

    def expected_stability(self, key: str, floor: str) -> float | None:
        """key's stability on floor: measured there, else the reference moved by how key measured
        against the a-priori individual on the floors both walked (None: nothing to go by)."""
        here = self._stability.get((floor, key))
        if here:
            return float(np.mean(here))
        ref = self.reference_stability(floor)
        both = [f for (f, k) in self._stability if k == key and (f, self.apriori) in self._stability]
        if ref is None or not both:
            return None
        return ref + float(np.mean([np.mean(self._stability[(f, key)]) - np.mean(self._stability[(f, self.apriori)])
                                    for f in both]))

    def _stable_enough(self, key: str, floor: str) -> bool:
        """keep_stability: key's expected stability on floor is at least the reference's (or nothing
        tells yet: worth a try)."""
        if not self.keep_stability or key == self.apriori:
            return True
        got, ref = self.expected_stability(key, floor), self.reference_stability(floor)
        return got is None or ref is None or got >= ref - STABILITY_ROUNDING

    def _best_on(self, surface: str) -> str:
        """The surface's pick until it has walked a steady window there (unless it is expected less
        stable than the a-priori individual there); then the best measured there of every
        individual that walked it."""
        measured = self._on_known.get(surface, {})
        own = self.table[surface].key
        if own not in measured and self._stable_enough(own, surface):
            return own
        return self._best_of(measured, surface)

    def _best(self) -> str:
        return self._best_of(self._measured, self._floor(UNKNOWN))

    def _best_of(self, measured: Mapping[str, list], floor: str) -> str:
        """The fastest measured (at >= min_stability; with keep_stability at least as stable as the
        a-priori individual there, which walks if none is)."""
        means = {k: tuple(np.mean(v, axis=0)) for k, v in measured.items()}
        ok = {k: v for k, v in means.items() if self.min_stability is None or v[1] >= self.min_stability}
        if self.keep_stability:
            ok = {k: v for k, v in ok.items() if self._stable_enough(k, floor)}
            if not ok:
                return self.apriori
        pool = ok or means
        return max(pool, key=lambda k: (pool[k][0], pool[k][1]))


def switch_delay_m(segments: Sequence[Segment], wanted: Sequence[str], first: str,
                   switches: Sequence[tuple[float, str]]) -> float:
    """The mean distance (m) from a boundary to the first switch after it, over the boundaries
    where the individual walking is not the one wanted on the new segment (wanted[i], e.g. the
    oracle's); a segment crossed with no switch counts its whole length. switches: (y_m, key)."""
    delays = []
    for i in range(1, len(segments)):
        seg = segments[i]
        walking = first
        for y, k in switches:
            if y <= seg.start_m:
                walking = k
        if walking == wanted[i]:
            continue
        after = [y for y, _ in switches if seg.start_m <= y < seg.end_m]
        delays.append((min(after) - seg.start_m) if after else seg.length_m)
    return float(np.mean(delays)) if delays else 0.0


@dataclass(frozen=True)
class Learned:
    """A window walked on a floor the archive did not know: what `--learn` keeps."""

    surface: str  # the name the floor is filed under
    pick: str  # the pick's key that walked it
    parameters: dict
    speed_m_per_min: float
    stability: float
    descriptor: m.TerrainDescriptor


def learned_rows(run_id: str, agent_kind: str, learned: Sequence[Learned]) -> list[tuple]:
    """The archive rows (optimizer_agent.archive's evaluations columns) of the learned windows; a
    window's energy is not measured on its own (None), so `--prefer cot` never picks from them."""
    return [(run_id, f"w{i:05d}", x.surface, agent_kind, OK, float(x.speed_m_per_min), float(x.stability),
             json.dumps(x.parameters, sort_keys=True), json.dumps(msgspec.to_builtins(x.descriptor)), None, None)
            for i, x in enumerate(learned)]
