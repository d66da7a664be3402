"""Fit the simulated surfaces' parameters to real-world observations and write a surfaces config.

The objective runs Experiment-2-style evaluations only: a fixed, seeded set of K individuals (from
an Experiment 1 directory's fronts with --from, as Experiment 2 selects them; otherwise a seeded
Latin hypercube screened once on the starting surfaces), each walked --repeats times on every
surface the observations name, with the candidate surfaces, in a pool of --agents processes. It
compares Experiment 2's distance matrix (computed exactly as `dyret experiment exp2` does) with the
observations' targets and adds their speed observations as penalties, and CMA-ES (the `cma`
package) minimises it within --budget candidates. Experiment 1's H1 outcome (which parameters
differ between A and B) is never a target: it is the validation of a calibration.

Writes OUT (a surfaces config that `--surfaces-config` and sim_agent.surfaces read) and beside it
OUT_STEM-report.json and OUT_STEM-report.md. The same command and seed give the same files.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
from pathlib import Path

import msgspec
from rich.console import Console

from common import run_defaults
from common.errors import UserError
from common.messages import EvaluationLimits
from common.output_file import check_output, write_text
from studies.calibration.errors import CalibrationError
from studies.calibration.free import floor_defaults, load_free, on_surface
from studies.calibration.observations import load_observations
from studies.calibration.report import runs_markdown, write
from sim_agent.surfaces import SurfaceError, load_surfaces

DOCS = Path(__file__).resolve().parents[1] / "docs" / "calibration"
DEFAULT_OBSERVATIONS = DOCS / "paper-observations.toml"
DEFAULT_FREE = DOCS / "free-parameters.toml"

EXAMPLES = f"""examples:
  dyret calibrate --out calibrated.toml                 # the paper's table, the default free parameters
  dyret calibrate --from experiments/exp1 --individuals 12 --repeats 4 --budget 200 --out calibrated.toml
  dyret calibrate --from experiments/exp1 --budget 300 --patience 5 --cma-seed 1 --out restart1.toml
      # to convergence (at most 1% better in 5 generations), a restart on the same individuals and walks
  dyret calibrate --free "B.friction=0.6:1.4,B.solref_timeconst=0.01:0.1:log" --budget 8 --individuals 2 \\
      --repeats 1 --duration 2 --out /tmp/quick.toml      # a quick look
  dyret sim --evaluate mid --surface B --surfaces-config calibrated.toml   # use the result
  dyret calibrate --from-runs runs/lab1 runs/lab2 --surface lab --start B --out lab.toml   # the lab's own walks
  dyret evolve --surfaces-config lab.toml --surface lab                    # ... evolve on the fitted floor

Defaults: --observations {DEFAULT_OBSERVATIONS.relative_to(DOCS.parents[1]) if DOCS.exists() else DEFAULT_OBSERVATIONS.name},
--free {DEFAULT_FREE.relative_to(DOCS.parents[1]) if DOCS.exists() else DEFAULT_FREE.name} (docs/calibration/README.md explains both).
Cost: (budget + 1) candidates x individuals x surfaces x repeats walks (+ 4 x individuals x 2 for
the screening without --from), about 0.1 s each on one core. Interrupted or killed, it continues
with the same command and --resume (its walks so far are in OUT_STEM-progress.jsonl).
Experiment 1's H1 outcome is the validation, never a target: check it afterwards with
`dyret experiment exp1` on the calibrated surfaces.

With --from-runs the observations are the counting walks (ok, fallen) of run stores on one floor
(robot runs, or runs standing in for them): each is replayed --repeats times on candidate surfaces
that start from the built-in --start, and CMA-ES fits the free parameters (default: the start
surface's contact, friction, pile drag and, if textured, texture fields) to the
per-walk prediction error (speed, stability, status, terrain descriptor, foot paths; docs in the
report) in --folds fits, each holding out a fold of the individuals. OUT holds [surfaces.NAME]
(base = the start surface, plus the fitted fields). Cost: about (folds - 1) x budget x walks x
repeats replays. Interrupted or killed, it continues with the same command and --resume (its
replays so far are in OUT_STEM-progress.jsonl).
"""

RUNS_BUDGET = 40  # candidates per fold with --from-runs
RUNS_REPEATS = 2
PAPER_BUDGET = 120
PAPER_REPEATS = 4


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--observations", metavar="FILE", default=str(DEFAULT_OBSERVATIONS),
                        help="the real-world observations to fit (.toml or .json: distance targets, speed penalties)")
    parser.add_argument("--out", metavar="FILE", required=True, help="the surfaces config to write (.toml)")
    parser.add_argument("--free", metavar="SPEC", default=None,
                        help="free parameters and bounds: a spec file, or NAME=LOW:HIGH[:log],... "
                             "(NAME = SURFACE.FIELD or run.FIELD; with --from-runs a bare FIELD is the fitted "
                             f"surface's; default {DEFAULT_FREE.name}, or with --from-runs the start surface's "
                             "contact, friction, pile drag and texture fields)")
    parser.add_argument("--budget", type=int, default=None, metavar="N",
                        help=f"candidates CMA-ES may evaluate (default {PAPER_BUDGET}; with --from-runs "
                             f"{RUNS_BUDGET} per fold)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the individuals, the walks and CMA-ES")
    parser.add_argument("--individuals", type=int, default=12, metavar="K", help="individuals in the fixed set")
    parser.add_argument("--repeats", type=int, default=None,
                        help=f"walks of each individual on each surface per candidate (default {PAPER_REPEATS}; "
                             f"with --from-runs, replays of each observed walk, {RUNS_REPEATS})")
    parser.add_argument("--agents", type=int, default=None, metavar="N",
                        help="worker processes (default: one per core; 1: in this process)")
    parser.add_argument("--from", dest="source", metavar="EXP1_DIR", default=None,
                        help="take the individuals from this Experiment 1's fronts (as Experiment 2 does)")
    parser.add_argument("--surfaces-config", metavar="FILE", default=None,
                        help="start from these surfaces (TOML/JSON, as `dyret sim` reads) instead of the built-in ones")
    parser.add_argument("--distance", type=float, default=run_defaults.DISTANCE_M, help="each walk until this distance (m)")
    parser.add_argument("--duration", type=float, default=run_defaults.DURATION_S, help="... or this time (s)")
    parser.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default 4 + 3 ln n)")
    parser.add_argument("--sigma0", type=float, default=0.25, help="CMA-ES initial step, in the unit cube of the bounds")
    parser.add_argument("--force", action="store_true", help="overwrite OUT and its reports")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted calibration with the same options (its walks so far are in "
                             "OUT_STEM-progress.jsonl; --budget, --patience, --tolerance and --out may change)")
    parser.add_argument("--cma-seed", type=int, default=None, metavar="S",
                        help="CMA-ES's own seed (default: --seed): restarts of one fit on the same individuals and "
                             "walks differ only in it")
    parser.add_argument("--patience", type=int, default=0, metavar="G",
                        help="stop once the best objective has improved by at most --tolerance (relative) in the "
                             "last G generations (default 0: run to --budget or cma's own termination)")
    parser.add_argument("--tolerance", type=float, default=0.01,
                        help="the relative improvement --patience asks for")
    g = parser.add_argument_group("fitting a floor to the walks of runs")
    g.add_argument("--from-runs", nargs="+", metavar="RUN_DIR", default=None,
                   help="the observations: the counting walks of these runs, on one floor")
    g.add_argument("--surface", metavar="NAME", default=None, help="the name of the fitted surface in OUT")
    g.add_argument("--start", metavar="BASE", default=None,
                   help="the built-in surface (or one of --surfaces-config) the fit starts from")
    g.add_argument("--folds", type=int, default=3, metavar="K",
                   help="fits, each holding out a fold of the individuals (the report's before/after and spread)")


def _check(args) -> None:
    for name in ("budget", "individuals", "repeats"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name} must be >= 1, got {getattr(args, name)}", 2)
    if args.seed < 0:
        raise UserError(f"--seed must be >= 0, got {args.seed}", 2)
    if args.agents is not None and args.agents < 1:
        raise UserError(f"--agents must be >= 1, got {args.agents}", 2)
    if args.popsize is not None and args.popsize < 2:
        raise UserError(f"--popsize must be >= 2, got {args.popsize}", 2)
    if not 0 < args.sigma0 <= 1:
        raise UserError(f"--sigma0 must be in (0, 1], got {args.sigma0}", 2)
    if args.cma_seed is not None and args.cma_seed < 0:
        raise UserError(f"--cma-seed must be >= 0, got {args.cma_seed}", 2)
    if args.patience < 0:
        raise UserError(f"--patience must be >= 0, got {args.patience}", 2)
    if not 0 <= args.tolerance < 1:
        raise UserError(f"--tolerance must be in [0, 1), got {args.tolerance}", 2)


def outputs(out: Path) -> tuple[Path, Path, Path]:
    return out, out.with_name(out.stem + "-report.json"), out.with_name(out.stem + "-report.md")


def progress_file(out: Path) -> Path:
    """Where a --from-runs calibration journals its replays until it has written OUT."""
    return out.with_name(out.stem + "-progress.jsonl")


def _journal(args, out: Path, command: str):
    """The journal of this calibration's walks beside OUT: a new one, or with --resume the
    interrupted one (refused if it is of other options); one left by an interrupted run is refused
    without --resume or --force."""
    from .calibration_from_runs import Journal, JournalError

    path = progress_file(out)
    if path.exists() and not (args.resume or args.force):
        raise UserError(f"{path} exists: an interrupted calibration; continue it with --resume (the same "
                        f"options) or start again with --force", 2)
    try:
        return Journal(path, command, args.resume)
    except JournalError as e:
        raise UserError(str(e), 2) from None
    except OSError as e:
        raise UserError(f"cannot write {path}: {e.strerror}", 2) from None


def _writable(args) -> tuple[Path, Path, Path]:
    """OUT and its reports, refused (nothing written) if they exist without --force or have no directory."""
    out = Path(args.out)
    files = outputs(out)
    existing = [str(p) for p in files if p.exists()]
    if existing and not args.force:
        raise UserError(f"{existing[0]} exists; choose another --out or add --force to overwrite it", 2)
    for p in files:  # a device, FIFO or directory, or a missing directory, stops here
        check_output(p)
    return files


def run(args) -> int:
    from sim_agent import overrides, runner

    if args.from_runs is not None:
        if args.cma_seed is not None or args.patience:
            raise UserError("--cma-seed and --patience are options of the fit to the paper's observations; "
                            "leave them out with --from-runs", 2)
        return run_from_runs(args)
    if args.surface is not None or args.start is not None:
        raise UserError("--surface and --start name the fitted floor of --from-runs RUN_DIR ...; "
                        "give --from-runs, or leave them out", 2)
    args.free = args.free or str(DEFAULT_FREE)
    args.budget = PAPER_BUDGET if args.budget is None else args.budget
    args.repeats = PAPER_REPEATS if args.repeats is None else args.repeats
    _check(args)
    files = _writable(args)
    out = files[0]
    try:
        limits = msgspec.convert({"distance_m": args.distance, "duration_s": args.duration}, EvaluationLimits)
    except msgspec.ValidationError as e:
        raise UserError(f"invalid limits (--distance, --duration): {e}", 2) from None
    try:
        observations = load_observations(args.observations)
        free = load_free(args.free)
        table = load_surfaces(args.surfaces_config)
        config = runner.RunConfig()
        surfaces = observations.surfaces
        missing = [s for s in surfaces if s not in table]
        if missing:
            raise CalibrationError(f"{args.observations}: surface {missing[0]!r} is not in the surface table "
                                   f"({', '.join(table)}); add it with --surfaces-config")
        start = {f.name: overrides.current_value(f.name, table, config) for f in free}
    except (CalibrationError, SurfaceError) as e:
        raise UserError(str(e), 2) from None
    from .calibration_run import Calibration

    console = Console(stderr=True)
    workers = args.agents or os.cpu_count() or 1
    calib = Calibration(observations, free, table, config, surfaces, limits, args.individuals, args.repeats,
                        args.seed, workers, args.source, args.cma_seed, args.patience, args.tolerance)
    command = "dyret calibrate " + " ".join(shlex.quote(a) for a in _argv(args))
    journal = _journal(args, out, command)
    try:
        report, toml = calib.run(start, args.budget, args.popsize, args.sigma0, command, console, journal)
    except CalibrationError as e:
        journal.close(done=not args.resume)  # a fresh journal of a refused fit holds nothing worth keeping
        raise UserError(str(e), 2) from None
    except KeyboardInterrupt:
        journal.close(done=False)
        console.print(f"\ninterrupted; continue with: {command} --resume")
        return 130

    write_text(files[0], toml)
    write(report, files[1], files[2])
    journal.close(done=True)
    best = report["best"]
    console.print(f"objective {report['start']['total']:.4g} at the start, {best['total']:.4g} fitted "
                  f"({report['simulations']} walks); wrote {files[0]}, {files[1]}, {files[2]}")
    for p in report["free"]:
        print(f"{p['name']} = {p['fitted']!r}")
    return 0


def _argv(args) -> list[str]:
    """The options that reproduce this calibration (every one spelled out, defaults included)."""
    a = ["--observations", args.observations, "--free", args.free, "--budget", str(args.budget), "--seed",
         str(args.seed), "--individuals", str(args.individuals), "--repeats", str(args.repeats),
         "--distance", repr(args.distance), "--duration", repr(args.duration), "--sigma0", repr(args.sigma0)]
    if args.popsize:
        a += ["--popsize", str(args.popsize)]
    if args.cma_seed is not None:
        a += ["--cma-seed", str(args.cma_seed)]
    if args.patience:
        a += ["--patience", str(args.patience), "--tolerance", repr(args.tolerance)]
    if args.source:
        a += ["--from", args.source]
    if args.surfaces_config:
        a += ["--surfaces-config", args.surfaces_config]
    return a + ["--out", args.out]


def run_from_runs(args) -> int:
    """`dyret calibrate --from-runs ...`: check everything, fit, write OUT and its reports (nothing
    is written on bad input)."""
    from sim_agent import overrides, runner
    from studies.calibration.walks import load_runs

    from .calibration_from_runs import MIN_WALKS_PER_FREE, RunsCalibration

    args.budget = RUNS_BUDGET if args.budget is None else args.budget
    args.repeats = RUNS_REPEATS if args.repeats is None else args.repeats
    _check(args)
    if not args.surface or not args.start:
        raise UserError("--from-runs needs --surface NAME (the fitted floor's name in OUT) and --start BASE "
                        "(the built-in surface to start from)", 2)
    if args.folds < 2:
        raise UserError(f"--folds must be >= 2, got {args.folds}", 2)
    files = _writable(args)
    try:
        known = load_surfaces(args.surfaces_config)
        if args.start not in known:
            raise CalibrationError(f"--start {args.start!r}: unknown surface; known: {', '.join(known)}")
        table = {args.surface: dataclasses.replace(known[args.start], name=args.surface)}
        free = on_surface(load_free(args.free), args.surface) if args.free else \
            floor_defaults(args.surface, table[args.surface])
        config = runner.RunConfig()
        for f in free:
            head = f.name.partition(".")[0]
            if head not in (args.surface, overrides.RUN):
                raise CalibrationError(f"--free {f.name}: only the fitted surface's fields ({args.surface}.FIELD "
                                       f"or FIELD) and run settings (run.FIELD) are free here")
            overrides.current_value(f.name, table, config)  # an unknown field names what exists
        observed = load_runs(args.from_runs)
        need = MIN_WALKS_PER_FREE * len(free)
        if len(observed.walks) < need:
            raise CalibrationError(f"--from-runs: {len(observed.walks)} counting walks, too few to fit {len(free)} free "
                                   f"parameters (need at least {need}: {MIN_WALKS_PER_FREE} per parameter); "
                                   f"give more runs or fewer --free")
        if len(observed.individuals) < args.folds:
            raise CalibrationError(f"--from-runs: {len(observed.individuals)} individuals, fewer than --folds "
                                   f"{args.folds}")
    except (CalibrationError, SurfaceError, ValueError) as e:
        raise UserError(str(e), 2) from None

    console = Console(stderr=True)
    workers = args.agents or os.cpu_count() or 1
    calib = RunsCalibration(observed, free, table, config, args.surface, args.start, args.repeats, args.seed,
                            args.folds, workers)
    command = "dyret calibrate " + " ".join(shlex.quote(a) for a in _argv_runs(args))
    journal = _journal(args, files[0], command)
    try:
        report, toml = calib.run(args.budget, args.popsize, args.sigma0, command, console, journal)
    except KeyboardInterrupt:
        journal.close(done=False)
        console.print(f"\ninterrupted; continue with: {command} --resume")
        return 130
    write_text(files[0], toml)
    write(report, files[1], files[2], markdown=runs_markdown)
    journal.close(done=True)
    cv, cost = report["cross_validation"], report["cost"]
    console.print(f"held-out prediction error {cv['before']:.4g} at the start, {cv['after']:.4g} fitted (ratio "
                  f"{cv['ratio']:.3g}); {cost['simulated_walks']} replays of {cost['observed_walks']} walks in "
                  f"{cost['wall_min']:.1f} min; wrote {files[0]}, {files[1]}, {files[2]}")
    for p in report["free"]:
        print(f"{p['name']} = {p['fitted']!r}")
    return 0


def _argv_runs(args) -> list[str]:
    """The options that reproduce a --from-runs calibration (every one spelled out, defaults included)."""
    a = ["--from-runs", *args.from_runs, "--surface", args.surface, "--start", args.start, "--budget",
         str(args.budget), "--repeats", str(args.repeats), "--folds", str(args.folds), "--seed", str(args.seed),
         "--sigma0", repr(args.sigma0)]
    if args.free:
        a += ["--free", args.free]
    if args.popsize:
        a += ["--popsize", str(args.popsize)]
    if args.surfaces_config:
        a += ["--surfaces-config", args.surfaces_config]
    return a + ["--out", args.out]
