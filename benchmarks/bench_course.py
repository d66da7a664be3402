"""Issue 30's benchmark: `dyret course --baselines` on a seeded course that includes a surface no
archive run has seen, against the a-priori individual, the best single individual in hindsight and
the oracle.

1. the archive: one `dyret evolve` run per surface A-D (--population x --generations, each its own
   seed), gathered by `dyret archive build` (or --archive FILE: reuse one);
2. the course --course (default A:3,B:3,C:2,E:3; E from benchmarks/heldout_surfaces.toml, softer
   and slipperier than B) walked by `dyret course --baselines` for each of --seeds seeds (its
   default: an individual is kept on a floor only if as stable there as the a-priori one);
3. prints each seed's comparison line, then the walks' mean stabilities (and in how many seeds the
   adaptive walk was as stable as each baseline or more: the issue's ratios are "at the same or
   better mean stability"), then the mean as the same line
   `vs_apriori=X vs_hindsight=Y vs_oracle=Z delay_m=D`, and writes benchmarks/out/bench_course.json.
The issue's targets: vs_apriori > 1.05, vs_oracle >= 0.9, delay_m within one window.

--bound: also what the archive allows at all on the course (seed 0): every member of every
surface's front walked alone over it, then the fastest switching among them at the true
boundaries with no cost and every segment's figures known (a linear program over the fraction of
each segment each walks), at a mean stability at least the a-priori walk's and at any; printed as
a ratio to the a-priori walk (its per-segment figures taken the same way).

Usage: python benchmarks/bench_course.py [--quick] [--seeds 3] [--archive FILE] [--course SPEC] [--bound] [--keep-stability]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

from common.course import course_length, parse_course
from optimizer_agent.archive import Archive
from optimizer_agent.course import first_surface, picks
from sim_agent.course import build_course, walk_course
from sim_agent.surfaces import load_surfaces

HERE = Path(__file__).resolve().parent
SURFACES = HERE / "heldout_surfaces.toml"
KEYS = ("vs_apriori", "vs_hindsight", "vs_oracle", "delay_m")
WALKS = ("adaptive", "apriori", "hindsight", "oracle")


def _stability(r: dict, walk: str) -> float:
    return (r["singles"][r["hindsight_pick"]] if walk == "hindsight" else r[walk])["stability"]


def dyret(*args) -> str:
    p = subprocess.run([sys.executable, "-m", "dyret.cli", *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"bench_course: dyret {args[0]} failed: {p.stderr.strip()[-400:]}")
    return p.stdout


def build_archive(root: Path, population: int, generations: int, duration: float) -> Path:
    for i, s in enumerate("ABCD", 1):
        dyret("evolve", "--surface", s, "--population", population, "--generations", generations, "--agents", 1,
              "--duration", duration, "--seed", i, "--no-rrd", "--no-report", "--out", root / "exp" / s,
              "--run-id", f"bench-course-{s.lower()}")
    dyret("archive", "build", root / "exp", "--out", root / "archive.sqlite")
    return root / "archive.sqlite"


def segment_figures(walk, n: int) -> list[tuple[float, float]] | None:
    """(speed m/min, stability) per segment: the means of the walk's windows there (None: not crossed)."""
    out = []
    for i in range(n):
        ws = [w for w in walk.windows if w.segment == i]
        if walk.status != "finished" or not ws:
            return None
        out.append((float(np.mean([w.speed_m_per_min for w in ws])), float(np.mean([w.stability for w in ws]))))
    return out


def bound(archive_path: Path, course: str, window_s: float, seed: int = 0) -> dict:
    """What switching among the archive's front members can give on the course (module doc)."""
    table = load_surfaces(SURFACES)
    segments = parse_course(course, table)
    with Archive.open(archive_path) as archive:
        members = {f"{s}:{e.run_id}/{e.eval_id}": dict(e.parameters) for s in archive.surfaces()
                   for e in archive.summary(s).front}
        table_picks = picks(archive)
    apriori = table_picks[first_surface(table_picks)].key
    world = build_course(segments, table, seed)
    figures = {}
    for key in members:
        walk = walk_course(world, members, key, lambda w: (None, {}), window_s=window_s, seed=seed,
                           max_s=course_length(segments) * 60.0 + 30.0)  # as slow as 1 m/min, as dyret course
        figures[key] = segment_figures(walk, len(segments))
    if figures[apriori] is None:
        raise SystemExit(f"bench_course: the a-priori individual {apriori} did not cross {course}: no bound")
    keys = [k for k, f in figures.items() if f is not None]
    lengths = np.array([s.length_m for s in segments])
    # t[i, k]: min on segment i walked by k; the mean stability is time-weighted
    t = np.array([[lengths[i] / figures[k][i][0] for k in keys] for i in range(len(segments))])
    st = np.array([[figures[k][i][1] for k in keys] for i in range(len(segments))])
    a = keys.index(apriori)
    a_time = float(t[:, a].sum())
    a_stab = float((t[:, a] * st[:, a]).sum() / a_time)
    eq = np.kron(np.eye(len(segments)), np.ones(len(keys)))  # each segment walked whole

    def fastest(at_stability: bool) -> float:
        ub = dict(A_ub=[(-(t * (st - a_stab))).ravel()], b_ub=[0.0]) if at_stability else {}
        r = linprog(t.ravel(), A_eq=eq, b_eq=np.ones(len(segments)), bounds=(0, 1), **ub)
        return a_time / float(r.fun)

    return {"seed": seed, "members": len(keys), "apriori_stability": a_stab,
            "at_stability": fastest(True), "any_stability": fastest(False)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small version: archive 8 x 5 per surface, 2 seeds")
    ap.add_argument("--seeds", type=int, default=None, help="course seeds (default 3, --quick 2)")
    ap.add_argument("--archive", default=None, help="reuse this archive instead of building one")
    ap.add_argument("--course", default="A:3,B:3,C:2,E:3")
    ap.add_argument("--window-s", type=float, default=2.0)
    ap.add_argument("--keep-stability", action="store_true", help="walk the courses with dyret course --keep-stability")
    ap.add_argument("--bound", action="store_true", help="also what switching among all front members allows")
    ap.add_argument("--out", default=str(HERE / "out" / "bench_course.json"))
    a = ap.parse_args()
    population, generations = (8, 5) if a.quick else (16, 10)
    seeds = a.seeds or (2 if a.quick else 3)
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="bench-course-") as tmp:
        root = Path(tmp)
        archive = Path(a.archive) if a.archive else build_archive(root, population, generations, 6.0)
        print(f"archive {archive} ready after {time.time() - t0:.0f} s", file=sys.stderr)
        results = []
        for seed in range(seeds):
            out = root / f"course-{seed}"
            text = dyret("course", "--course", a.course, "--surfaces-config", SURFACES, "--archive", archive,
                         "--window-s", a.window_s, "--seed", seed, "--baselines", "--out", out,
                         *(["--keep-stability"] if a.keep_stability else []))
            print(f"seed {seed}: {text.strip().splitlines()[-1]}")
            results.append(json.loads((out / "comparison.json").read_text()))
        limit = bound(archive, a.course, a.window_s) if a.bound else None
    mean = {k: float(np.mean([r[k] for r in results])) for k in KEYS}
    stability = {n: float(np.mean([_stability(r, n) for r in results])) for n in WALKS}
    at_least = {n: sum(bool(r["stability_at_least"][n]) for r in results) for n in WALKS[1:]}
    window_m = float(np.mean([r["window_m"] for r in results]))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"course": a.course, "seeds": seeds, "quick": a.quick, "mean": mean,
                                       "stability": stability, "stability_at_least": at_least,
                                       "window_m": window_m, "bound": limit, "runs": results}, indent=1) + "\n")
    print(f"mean over {seeds} seeds ({time.time() - t0:.0f} s; a window is {window_m:.2f} m):", file=sys.stderr)
    print("mean stability: " + ", ".join(f"{n} {stability[n]:.3f}" for n in WALKS) + "; the adaptive walk as stable "
          "or more in " + ", ".join(f"{at_least[n]}/{seeds} against {n}" for n in WALKS[1:]))
    if limit:
        print(f"bound (seed {limit['seed']}, {limit['members']} front members switched at the true boundaries at no "
              f"cost): at least as stable as the a-priori walk ({limit['apriori_stability']:.3f}) at most "
              f"{limit['at_stability']:.3f} its speed, at any stability {limit['any_stability']:.3f}")
    print(" ".join(f"{k}={mean[k]:.3f}" for k in KEYS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
