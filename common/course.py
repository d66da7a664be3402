"""A course of floors: segments laid one after another along the walking direction.

`parse_course("A:3,B:3,C:2,E:3", known)` reads a course spec (surface name and length in m, comma
separated) against the names of the known surfaces; `segment_at` says which segment a distance
along the course lies on (for the log and the oracle only: the decisions never know it). Pure.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Collection, Sequence

from .errors import UserError

SEGMENT_MIN_M = 0.2  # shorter than the robot's body: no floor of its own
SEGMENT_MAX_M = 100.0
COURSE_MAX_SEGMENTS = 50
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,40}$")


class CourseError(UserError):
    """A course spec that does not parse or names an unknown surface (one line, what to write)."""


@dataclass(frozen=True)
class Segment:
    surface: str
    length_m: float
    start_m: float  # distance along the course where it begins

    @property
    def end_m(self) -> float:
        return self.start_m + self.length_m


def parse_course(spec: str, known: Collection[str]) -> list[Segment]:
    """The segments of a spec "S:L,S:L,...": surface S (one of known), length L m in
    SEGMENT_MIN_M..SEGMENT_MAX_M. CourseError (one line) for anything else."""
    if not isinstance(spec, str) or not spec.strip():
        raise CourseError("--course is empty; write surface:length pairs, e.g. --course A:3,B:3,C:2", 2)
    parts = [p.strip() for p in spec.split(",")]
    if len(parts) > COURSE_MAX_SEGMENTS:
        raise CourseError(f"--course has {len(parts)} segments; at most {COURSE_MAX_SEGMENTS}", 2)
    out: list[Segment] = []
    start = 0.0
    for i, part in enumerate(parts, 1):
        name, sep, length = part.partition(":")
        name, length = name.strip(), length.strip()
        if not sep or not name or not length:
            raise CourseError(f"--course segment {i} {part[:40]!r} is not surface:length (e.g. A:3)", 2)
        if not _NAME.match(name):
            raise CourseError(f"--course segment {i}: {name[:40]!r} is not a surface name", 2)
        if name not in known:
            raise CourseError(f"--course segment {i}: unknown surface {name!r}; known: {', '.join(sorted(known))} "
                              "(add one with --surfaces-config FILE)", 2)
        try:
            value = float(length)
        except ValueError:
            raise CourseError(f"--course segment {i}: length {length[:40]!r} is not a number of m", 2) from None
        if not (math.isfinite(value) and SEGMENT_MIN_M <= value <= SEGMENT_MAX_M):
            raise CourseError(f"--course segment {i}: length {length[:40]} m is outside "
                              f"{SEGMENT_MIN_M:g}..{SEGMENT_MAX_M:g} m", 2)
        out.append(Segment(name, value, start))
        start += value
    return out


def course_length(segments: Sequence[Segment]) -> float:
    return segments[-1].end_m if segments else 0.0


def segment_at(segments: Sequence[Segment], distance_m: float) -> int:
    """The index of the segment at distance_m along the course (clamped to the first and last)."""
    for i, s in enumerate(segments):
        if distance_m < s.end_m:
            return i
    return len(segments) - 1


def format_course(segments: Sequence[Segment]) -> str:
    """The spec of segments (parse_course's inverse)."""
    return ",".join(f"{s.surface}:{s.length_m:g}" for s in segments)


def timeline_row(w) -> dict:
    """One window of a course walk as a timeline row (sim_agent.course and optimizer_agent.course_bus
    windows: index, t0_s, t1_s, y0_m, y1_m, segment, individual, speed_m_per_min, stability, steady)."""
    return {"window": w.index, "t0_s": round(w.t0_s, 3), "t1_s": round(w.t1_s, 3), "y0_m": round(w.y0_m, 4),
            "y1_m": round(w.y1_m, 4), "segment": w.segment, "individual": w.individual,
            "speed_m_per_min": round(w.speed_m_per_min, 4), "stability": round(w.stability, 5), "steady": w.steady}


def windows_stability(windows) -> float:
    """The walk time-weighted mean of a course walk's windows' stability (windows with t0_s, t1_s,
    stability, in order; they may overlap: each weighs the time it adds)."""
    ends = [0.0] + [w.t1_s for w in windows]
    parts = [(w.t1_s - max(w.t0_s, prev), w.stability) for w, prev in zip(windows, ends)]
    total = sum(d for d, _ in parts)
    return sum(d * s for d, s in parts) / total if total > 0 else 0.0


class WalkFigures:
    """The course speed and mean stability of a course walk (a dataclass with distance_m,
    duration_s and windows): one definition for the simulated and the bus walks."""

    @property
    def speed_m_per_min(self) -> float:
        return self.distance_m / self.duration_s * 60.0 if self.duration_s > 0 else 0.0

    @property
    def stability(self) -> float:
        return windows_stability(self.windows)
