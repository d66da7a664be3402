"""Walk a course of changing floors and adapt as it changes: at every period boundary of the gait
walking, the terrain descriptor of the last window of that walk's own telemetry (common.terrain)
is compared with the archive's surfaces (optimizer_agent.course: the nearest, or "unknown" past a
distance), and the individual the preference picks from that surface's front walks next,
switching there (a period boundary), the legs driven to the new lengths at the actuators' speed.

--kind sim (sim_agent.course): one MuJoCo world with the segments laid one after another. With
--baselines the same course (same world, same seed) is walked by the a-priori individual (the
preference's pick on A), by every surface's pick alone (the best of them in hindsight), and by an
oracle that switches at the true boundaries to the true surface's pick (on a surface the archive
never saw: the pick that walked that segment fastest alone). The last line says
`vs_apriori=X vs_hindsight=Y vs_oracle=Z delay_m=D` (course speed over each baseline's; the mean
distance from a boundary to the switch), also in DIR/comparison.json; the line before it gives the
walks' mean stabilities and names the baselines the adaptive walk is less stable than (a ratio
against one of those is not "at the same or better stability").

Stability: by default the preference alone decides (with --prefer speed the adaptive walk may be
less stable than the a-priori one; the line before the last says so). With --keep-stability the
a-priori individual is the baseline: on each floor an individual is kept only if it measures there as stable as the
a-priori individual does (or, where that one has not walked, as it does on average) or more
(optimizer_agent.course).

--agent ID (optimizer_agent.course_bus): the same decisions on an agent on the bus (the robot, or
any agent) walking a manual gait, from its own telemetry; new legs are driven standing
(cmd/morphology) and the walk goes on once they are there. The course spec is the log's only (its
length ends the walk); with --mark-boundaries each line on stdin (Enter) marks the next boundary
in the log.

--learn: the windows walked on a floor the archive did not know are added to it, filed under a
surface of their own (unknown-<run>-<k>), so the next course knows that floor.

DIR gets timeline.json and timeline.csv (one row per window: position, segment, sensed surface and
its distance, the individual walking, speed, stability), the switches, course.png, course.rrd (a
rerun recording of the timelines) and, with --baselines, each baseline's timeline and
comparison.json. `dyret report DIR` shows it.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
import threading
import time
from pathlib import Path

from common import keys
from common import messages as m
from common import terrain
from common.course import course_length, format_course, parse_course
from common.edge.bus import add_bus_arguments, open_session, options_from_args, request
from common.edge.lifetime import StopSignals
from common.errors import UserError
from common.output_file import write_text
from common.parameters import PARAMETER_SPACE_ID
from dyret.adapt_store import agent_identity, check_agent_id
from optimizer_agent.archive import Archive
from optimizer_agent.course import (PREFERENCES, UNKNOWN, UNKNOWN_DISTANCE, Chooser, Learned, first_surface,
                                    learned_rows, picks, switch_delay_m)

EXAMPLES = """examples:
  dyret archive build runs/exp1 --out archive.sqlite
  dyret course --kind sim --course A:3,B:3,C:2,D:3 --archive archive.sqlite --out runs/course1
  dyret course --course A:2,E:2,B:2 --surfaces-config my-surfaces.toml --archive archive.sqlite --baselines --out runs/c2
  dyret course --course A:3,C:3 --archive archive.sqlite --prefer stability --window-s 3 --seed 2 --out runs/c3
  dyret course --agent dyret-robot --course A:3,B:3 --archive archive.sqlite --mark-boundaries --connect tcp/192.0.2.10:7447 --out runs/lab1
  dyret report runs/course1
"""

WINDOW_MIN_S, WINDOW_MAX_S = 0.5, 30.0


def configure(parser):
    g = parser.add_argument_group("the course")
    g.add_argument("--kind", choices=["sim"], default="sim", help="where to walk without --agent: a simulated course")
    g.add_argument("--agent", metavar="ID", default=None,
                   help="walk on this agent on the bus (the robot, or any agent); the course spec is the log's")
    g.add_argument("--course", required=True, metavar="SPEC", help="segments surface:length_m, e.g. A:3,B:3,C:2")
    g.add_argument("--archive", required=True, metavar="ARCHIVE", help="the terrain archive (dyret archive build)")
    g.add_argument("--surfaces-config", default=None, metavar="FILE", help="extra surfaces (.toml/.json)")
    g.add_argument("--prefer", choices=list(PREFERENCES), default="speed",
                   help="which member of a surface's front walks (cot: the lowest cost of transport)")
    g.add_argument("--min-stability", type=float, default=None, metavar="S",
                   help="with --prefer speed: the fastest member at least this stable (archived stability)")
    g.add_argument("--keep-stability", action="store_true",
                   help="never trade stability for speed: an individual is kept on a floor only if it measures "
                        "there as stable as the a-priori individual (the first surface's pick, which walks first) "
                        "or more, and is not tried where it is expected less stable (default: the preference "
                        "alone decides)")
    g.add_argument("--window-s", type=float, default=2.0, metavar="W",
                   help="s of walking per decision (whole gait periods as near this as they come)")
    g.add_argument("--unknown-distance", type=float, default=None, metavar="D",
                   help="descriptor distance past which a floor is unknown (default: optimizer_agent.course)")
    g.add_argument("--seed", type=int, default=0, help="seed of the textures, placement and sensor noise")
    g.add_argument("--baselines", action="store_true",
                   help="also walk the a-priori, hindsight and oracle baselines (simulation only)")
    g.add_argument("--learn", action="store_true", help="add the windows walked on unknown floors to the archive")
    g.add_argument("--mark-boundaries", action="store_true",
                   help="with --agent: each line on stdin marks the next boundary in the log")
    g.add_argument("--max-s", type=float, default=None, metavar="S",
                   help="give up after this long (default: as slow as 1 m/min over the course, plus 30 s)")
    g.add_argument("--no-rrd", action="store_true", help="no rerun recording (course.rrd)")
    g.add_argument("--out", required=True, metavar="DIR", help="the run directory (created; files in it replaced)")
    add_bus_arguments(parser)


def run(args) -> int:
    # MuJoCo loads only when a course is walked in simulation: `dyret course --help` works without it
    from sim_agent.surfaces import SurfaceError, load_surfaces

    if not (math.isfinite(args.window_s) and WINDOW_MIN_S <= args.window_s <= WINDOW_MAX_S):
        raise UserError(f"--window-s must be {WINDOW_MIN_S:g}..{WINDOW_MAX_S:g} s, got {args.window_s:g}", 2)
    if args.min_stability is not None and not math.isfinite(args.min_stability):
        raise UserError(f"--min-stability must be a number, got {args.min_stability}", 2)
    if args.unknown_distance is not None and not (math.isfinite(args.unknown_distance) and args.unknown_distance > 0):
        raise UserError(f"--unknown-distance must be > 0, got {args.unknown_distance:g}", 2)
    if args.max_s is not None and not (math.isfinite(args.max_s) and args.max_s > 0):
        raise UserError(f"--max-s must be > 0 s, got {args.max_s:g}", 2)
    if args.agent and args.baselines:
        raise UserError("--baselines walks the course once per baseline: simulation only (without --agent)", 2)
    if args.mark_boundaries and not args.agent:
        raise UserError("--mark-boundaries is for a course walked with --agent (a simulated course knows them)", 2)
    if args.agent:
        check_agent_id(args.agent)
    try:
        table = load_surfaces(args.surfaces_config)
    except SurfaceError as e:
        raise UserError(str(e), 2) from None
    segments = parse_course(args.course, table)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is not a directory; nothing was walked", 2)
    if not out.parent.is_dir():
        raise UserError(f"--out {out}: the directory {out.parent} does not exist; nothing was walked", 2)
    with Archive.open(args.archive) as archive:
        if not archive.surfaces():
            raise UserError(f"--archive {args.archive} is empty; build it from runs with `dyret archive build`", 2)
        table_picks = picks(archive, args.prefer, args.min_stability)
    first = first_surface(table_picks)
    max_s = args.max_s or course_length(segments) * 60.0 + 30.0  # as slow as 1 m/min, plus the settling
    learned: list[Learned] = []
    chooser = Chooser(table_picks, first, args.min_stability, args.unknown_distance or UNKNOWN_DISTANCE,
                      keep_stability=args.keep_stability)
    decide = _decider(chooser, learned, out.name)
    if args.agent:
        adaptive, kind = _walk_on_agent(args, table_picks, first, decide, segments, max_s, out)
    else:
        from sim_agent.course import build_course

        out.mkdir(exist_ok=True)
        world = build_course(segments, table, args.seed)
        walker = _Walker(world, table_picks, first, args, max_s)
        adaptive, kind = walker.walk(table_picks[first].key, decide), "sim"
    _write_walk(out, "timeline", adaptive, segments, args)
    print(f"adaptive: {adaptive.status}, {adaptive.distance_m:.2f} m in {adaptive.duration_s:.1f} s, "
          f"{adaptive.speed_m_per_min:.2f} m/min, stability {adaptive.stability:.3f}, "
          f"{len(adaptive.switches)} switches")
    if args.learn:
        _learn(args.archive, out, kind, learned)
    walks = {"adaptive": adaptive.rows}
    if args.baselines:
        comparison, baseline_walks = walker.baselines(adaptive)
        for name, w in baseline_walks.items():
            _write_walk(out, f"baseline_{name}", w, segments, args)
        walks |= {name: w.rows for name, w in baseline_walks.items() if name in ("apriori", "oracle")}
        walks[f"hindsight ({comparison['hindsight_pick']})"] = baseline_walks[
            f"single_{comparison['hindsight_pick']}"].rows
        write_text(out / "comparison.json", json.dumps(comparison, indent=2, sort_keys=True) + "\n")
    from studies.course import course_figure, stability_line

    switches = [{"t_s": s.t_s, "y_m": s.y_m, "individual": s.individual} for s in adaptive.switches]
    where = f"agent {args.agent}" if args.agent else f"seed {args.seed}"
    course_figure(segments, walks, switches, out / "course.png",
                  title=f"course {format_course(segments)}, {where}, prefer {args.prefer}")
    if not args.no_rrd:
        _record(out, segments, walks, switches)
    if args.baselines:
        c = comparison
        print(stability_line(c))
        print(f"vs_apriori={c['vs_apriori']:.3f} vs_hindsight={c['vs_hindsight']:.3f} "
              f"vs_oracle={c['vs_oracle']:.3f} delay_m={c['delay_m']:.3f}")
    if args.agent and adaptive.status != "finished":  # stopped, timed out, or the agent stopped by itself
        print(f"dyret course: the walk on {args.agent} ended before the course did: {adaptive.status}", file=sys.stderr)
        return 1
    return 0


def _decider(chooser, learned: list, run_name: str):
    """decide(window) for a course walk: the chooser's decision, its log, and (for --learn) the
    steady windows walked on unknown floors, each stretch of unknown floor a surface of its own."""
    stretch = {"n": 0, "unknown": False}
    slug = "".join(c if c.isalnum() else "-" for c in run_name.lower()).strip("-")[:30] or "course"

    def decide(w):
        descriptor = terrain.describe(w.traces, w.command)
        walking = chooser.walking
        d = chooser.step(descriptor, w.speed_m_per_min, w.stability, w.steady)
        unknown = d.believed == UNKNOWN
        if unknown and not stretch["unknown"]:
            stretch["n"] += 1
        stretch["unknown"] = unknown
        if unknown and w.steady and descriptor is not None:
            pick = chooser.pick_of(walking)
            learned.append(Learned(f"unknown-{slug}-{stretch['n']}", walking, dict(pick.parameters),
                                   w.speed_m_per_min, w.stability, descriptor))
        return d.walk, {"sensed": d.sensed, "distance": None if math.isnan(d.distance) else round(d.distance, 3),
                        "believed": d.believed, "next": d.walk, "why": d.why}

    return decide


def _learn(path, out: Path, kind: str, learned: list) -> None:
    if not learned:
        print("--learn: no steady window on an unknown floor; the archive is unchanged")
        return
    run_id = "course-" + "".join(c if c.isalnum() else "-" for c in out.resolve().name.lower()).strip("-")[:40]
    with Archive.open(path, create=True) as archive:
        added = archive.add(out, run_id, learned_rows(run_id, kind, learned))
    names = sorted({x.surface for x in learned})
    print(f"--learn: {added} windows on {', '.join(names)} added to {path}")


def _record(out: Path, segments, walks, switches) -> None:
    try:  # the viewer extra is optional: without it the course is walked unrecorded
        from viewer_agent.course import record_course
    except ImportError as e:
        print(f"no rerun recording ({e}); install dyret[viewer] or pass --no-rrd", file=sys.stderr)
        return
    record_course(out / "course.rrd", segments, walks, switches, recording_id=f"course-{out.name}")


def _walk_on_agent(args, table_picks, first, decide, segments, max_s, out: Path):
    """The adaptive walk on args.agent over the bus; (the walk, the agent's kind)."""
    from optimizer_agent.course_bus import CourseBusError, walk_course_on

    session = open_session(options_from_args(args))
    stop = StopSignals()
    try:
        kind, surface = agent_identity(session, args.agent)
        info = request(session, keys.info(args.agent), None, m.AgentInfo, 5.0)
        if info.parameter_space != PARAMETER_SPACE_ID:
            raise UserError(f"agent {args.agent} walks individuals of {info.parameter_space!r}; the archive holds "
                            f"{PARAMETER_SPACE_ID!r} (another robot's archive?); nothing moved", 2)
        marks = _Marks() if args.mark_boundaries else None
        out.mkdir(exist_ok=True)
        print(f"walking the course on {kind} agent {args.agent} (on {surface or '?'}); Ctrl-C stops it", flush=True)
        individuals = {p.key: p.parameters for p in table_picks.values()}
        try:
            walk = walk_course_on(session, args.agent, individuals, table_picks[first].key, decide,
                                  course_m=course_length(segments), window_s=args.window_s, max_s=max_s,
                                  stop=stop.is_set, marked=marks.count if marks else (lambda: -1))
        except CourseBusError as e:
            raise UserError(str(e), 1) from None
        if marks:
            walk.marks = marks.times
        return walk, kind
    finally:
        stop.restore()
        session.close()


class _Marks:
    """The operator's boundary marks: each line read on stdin is one (for the log only)."""

    def __init__(self):
        self.times: list[float] = []
        self._t0 = time.monotonic()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for _ in sys.stdin:
            self.times.append(round(time.monotonic() - self._t0, 3))
            print(f"boundary {len(self.times)} marked", flush=True)

    def count(self) -> int:
        return len(self.times)


class _Walker:
    """The simulated course walks of one command: the adaptive one and the baselines, same world and seed."""

    def __init__(self, world, table_picks, first, args, max_s):
        self.world, self.picks, self.first, self.args = world, table_picks, first, args
        self.individuals = {p.key: p.parameters for p in table_picks.values()}
        self.max_s = max_s

    def walk(self, first_key, decide, truth=None):
        from sim_agent.course import walk_course

        return walk_course(self.world, self.individuals, first_key, decide, window_s=self.args.window_s,
                           seed=self.args.seed, max_s=self.max_s, truth=truth)

    def baselines(self, adaptive):
        keep = lambda w: (None, {})  # noqa: E731 - a single individual: never switches
        singles = {s: self.walk(p.key, keep) for s, p in self.picks.items()}
        # the oracle: the true surface's pick; on a surface the archive never saw, the pick that
        # walked that segment fastest alone (hindsight)
        wanted = []
        for i, seg in enumerate(self.world.segments):
            if seg.surface in self.picks:
                wanted.append(self.picks[seg.surface].key)
            else:
                best = max(singles, key=lambda s: _segment_speed(singles[s], i))
                wanted.append(self.picks[best].key)
        oracle = self.walk(wanted[0], keep, truth=lambda y: wanted[self.world.segment_at(y)])
        apriori = singles[self.first]
        # the best single individual in hindsight: of those that crossed the course, if any did
        crossed = [s for s in singles if singles[s].status == "finished"] or list(singles)
        hindsight = max(crossed, key=lambda s: _course_speed(singles[s]))
        speed = _course_speed(adaptive)

        def vs(w):
            return speed / _course_speed(w) if _course_speed(w) > 0 else float("inf")

        comparison = {
            "course": format_course(self.world.segments), "seed": self.args.seed, "prefer": self.args.prefer,
            "window_s": self.args.window_s, "keep_stability": self.args.keep_stability,
            "adaptive": _summary(adaptive), "apriori": _summary(apriori), "oracle": _summary(oracle),
            "hindsight_pick": hindsight, "singles": {s: _summary(w) for s, w in singles.items()},
            "vs_apriori": vs(apriori), "vs_hindsight": vs(singles[hindsight]), "vs_oracle": vs(oracle),
            "stability_at_least": {n: adaptive.stability >= w.stability for n, w in
                                   (("apriori", apriori), ("hindsight", singles[hindsight]), ("oracle", oracle))},
            "delay_m": switch_delay_m(self.world.segments, wanted, self.picks[self.first].key,
                                      [(s.y_m, s.individual) for s in adaptive.switches]),
            "window_m": speed / 60.0 * self.args.window_s,
            "oracle_picks": wanted,
        }
        walks = {"apriori": apriori, "oracle": oracle} | {f"single_{s}": w for s, w in singles.items()}
        return comparison, walks


def _course_speed(w) -> float:
    """m/min over the course; a walk that fell or timed out: what it covered over the time it walked
    (its status says it did not cross; comparison.json keeps it)."""
    return w.speed_m_per_min


def _segment_speed(w, i: int) -> float:
    rows = [r for r in w.rows if r["segment"] == i]
    dist = sum(r["y1_m"] - r["y0_m"] for r in rows)
    dur = sum(r["t1_s"] - r["t0_s"] for r in rows)
    return dist / dur * 60.0 if dur > 0 else 0.0


def _summary(w) -> dict:
    return {"status": w.status, "distance_m": round(w.distance_m, 4), "duration_s": round(w.duration_s, 3),
            "speed_m_per_min": round(w.speed_m_per_min, 4), "stability": round(w.stability, 5),
            "switches": len(w.switches)}


def _write_walk(out: Path, name: str, walk, segments, args) -> None:
    data = {"course": format_course(segments), "seed": args.seed, "window_s": args.window_s, "agent": args.agent,
            "prefer": args.prefer, "marks": [{"t_s": t} for t in getattr(walk, "marks", [])],
            "segments": [{"surface": s.surface, "start_m": s.start_m, "length_m": s.length_m} for s in segments],
            "summary": _summary(walk),
            "switches": [{"t_s": round(s.t_s, 3), "y_m": round(s.y_m, 4), "individual": s.individual,
                          "reconfigure_s": None if s.reconfigure_s is None else round(s.reconfigure_s, 3)} for s in walk.switches],
            "rows": walk.rows}
    write_text(out / f"{name}.json", json.dumps(data, indent=1) + "\n")
    fields = list(dict.fromkeys(k for r in walk.rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(walk.rows)
    write_text(out / f"{name}.csv", buf.getvalue())

