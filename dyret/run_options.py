"""What `dyret evolve` and `dyret optimize` share: the run options, the run directory, the progress
display and the outputs written when a run ends (export, figures)."""

from __future__ import annotations

import argparse
import os
import sys

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn,
                           TimeRemainingColumn)

from common import objectives as obj
from common import run_defaults as defaults
from dyret.waiting import waiting_line
from common.errors import UserError
from optimizer_agent.algorithm_config import AlgorithmConfig
from optimizer_agent.bus_run import zenoh_run
from optimizer_agent.out_dir import make_out_dir
from optimizer_agent.run import RunSettings
from optimizer_agent.seeding import seeds_from
from optimizer_agent.store import DB_NAME, RunExistsError, RunStore, RunStoreError, new_run_id, synchronous_for
from optimizer_agent.traces import MODE_OF_OLD_RUNS
from optimizer_agent.traces import default_mode as default_traces
from sim_agent.surfaces import SurfaceError, get_surface, load_surfaces

SURFACES_CONFIG = "surfaces_config"  # the frozen configuration's key for --surfaces-config
RUN_OPTIONS_HELP = "run options (frozen in the run directory; --resume takes them from there)"


def add_run_arguments(parser: argparse.ArgumentParser, default_kind: str = "sim") -> None:
    g = parser.add_argument_group(RUN_OPTIONS_HELP)
    g.add_argument("--kind", choices=["sim", "robot"], default=default_kind,
                   help="which agents evaluate: simulation agents or the robot")
    g.add_argument("--surface", default="A", help="surface the run evolves on (agents on other surfaces are ignored)")
    g.add_argument("--population", type=int, default=defaults.POPULATION, help="individuals per generation")
    g.add_argument("--generations", type=int, default=defaults.GENERATIONS, help="generations, the random first one included")
    g.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the algorithm and of every simulated evaluation")
    g.add_argument("--sigma", type=float, default=defaults.SIGMA, help="Gaussian mutation sigma, in genome units")
    g.add_argument("--algorithm", default=defaults.ALGORITHM, choices=["nsga2", "nsga3", "random"], help="pymoo algorithm")
    add_objectives_argument(g)
    g.add_argument("--distance", type=float, default=defaults.DISTANCE_M, help="an evaluation walks until this planar distance (m)")
    g.add_argument("--duration", type=float, default=defaults.DURATION_S, help="... or until this time (s)")
    g.add_argument("--eval-timeout", type=float, default=None,
                   help="re-queue an evaluation with no progress for this long "
                   f"(s; default {defaults.eval_timeout_s('sim'):g} sim, {defaults.eval_timeout_s('robot'):g} robot)")
    g.add_argument("--agents-timeout", type=float, default=None,
                   help="give up if no agent appears within this time (s; default: wait forever)")
    g.add_argument("--traces", choices=["full", "reduced", "none"], default=None,
                   help="what the run store keeps of each evaluation's raw traces: full, reduced (10 Hz, "
                        "float32: what reports, the viewer and a replay need) or none (default: reduced "
                        "in simulation, full on the robot)")
    g.add_argument("--seed-from", default=None, metavar="RUN_DIR|ARCHIVE",
                   help="start the first generation from the front found there (an archive: of --surface, "
                   "or of --seed-surface)")
    g.add_argument("--seed-surface", default=None, metavar="SURFACE",
                   help="with an archive for --seed-from: the archived surface whose front to start from")
    g.add_argument("--run-id", default=None, help="the run's id (a slug; default: generated)")
    g.add_argument("--out", default=None, metavar="RUN_DIR", help="run directory (default runs/<run_id>)")
    g.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR")
    g.add_argument("--no-report", action="store_true", help="do not write the export and figures at the end")
    g.add_argument("-v", "--verbose", action="store_true", help="print every evaluation")


def add_objectives_argument(group) -> None:
    group.add_argument("--objectives", default=None, metavar="LIST",
                       help=f"what the run optimises: {obj.DEFAULT_TEXT} (default, the paper's) or {obj.DEFAULT_TEXT},cot "
                       "(the cost of transport too, minimised; needs agents that measure energy)")


def objectives_of(args) -> tuple[str, ...]:
    """The objectives --objectives names (the default without it); UserError in one line otherwise."""
    try:
        given = getattr(args, "objectives", None)  # a command without the option: the default
        return obj.parse(obj.DEFAULT if given is None else given)
    except obj.ObjectivesError as e:
        raise UserError(f"--objectives: {e}", exit_code=2) from None


def frozen_options(args) -> dict:
    """What a new run freezes of the options a resume must keep besides the algorithm's: the
    --surfaces-config of a command that has it (its embedded agents simulate the same surfaces)."""
    if not hasattr(args, "surfaces_config"):
        return {}
    return {SURFACES_CONFIG: None if args.surfaces_config is None else os.path.abspath(args.surfaces_config)}


def check_frozen_options(store, args) -> None:
    """A resume keeps what the run was started with: --objectives, and --surfaces-config where the
    command has it (filled in from the run when not given). UserError in one line if a given one
    differs (a run from before a setting was frozen takes what is given)."""
    if getattr(args, "objectives", None) is not None and objectives_of(args) != store.objectives_names:
        raise UserError(f"cannot resume: the run's objectives are {obj.text(store.objectives_names)}, --objectives "
                        f"says {obj.text(objectives_of(args))} (a run's objectives are frozen: leave the option out, "
                        "or start a new run)", exit_code=2)
    if hasattr(args, "surfaces_config") and SURFACES_CONFIG in store.config:
        frozen = store.config[SURFACES_CONFIG]
        given = None if args.surfaces_config is None else os.path.abspath(args.surfaces_config)
        if args.surfaces_config is not None and given != frozen:
            raise UserError(f"cannot resume: the run was started with --surfaces-config {frozen or '(none)'}, not "
                            f"{given} (leave the option out: the run keeps its own)", exit_code=2)
        args.surfaces_config = frozen


def resumed_with(store, args):
    """The resumed store, once check_frozen_options passed (closed, and the UserError raised, if not)."""
    try:
        check_frozen_options(store, args)
    except UserError:
        store.close()
        raise
    return store


def check_embedded_surface(surface: str, surfaces_config: str | None) -> None:
    """UserError naming the known surfaces unless the embedded simulation agents know `surface` (the
    built-in ones and those of --surfaces-config): they would refuse it, and the run wait for ever."""
    try:
        get_surface(surface, load_surfaces(surfaces_config))
    except SurfaceError as e:
        hint = "" if surfaces_config else " (add your own with --surfaces-config FILE)"
        raise UserError(f"{e}{hint}", exit_code=2) from None


def open_store(args):
    """The run store for these arguments: resumed, or created (never overwriting a run, nor writing
    into a directory of other files: out_dir.OutDirError)."""

    if args.resume:
        try:
            store = RunStore.open(args.resume, readonly=True)
            kind = store.config.get("kind", "sim")
            store.close()
            store = RunStore.open(args.resume, synchronous=synchronous_for(kind))
            if not store.finished:
                store.check_state()  # a damaged or tampered state stops here, before anything starts
        except RunStoreError as e:
            raise SystemExit(f"cannot resume: {e}")
        return resumed_with(store, args)
    objectives = objectives_of(args)  # checked before a run directory exists
    seed_from = None
    if getattr(args, "seed_from", None):
        seed_from = seeds_from(args.seed_from, args.surface, args.population, args.seed_surface)
    run_id = args.run_id or new_run_id()
    run_dir = make_out_dir(args.out or os.path.join("runs", run_id), DB_NAME, "run")
    try:
        algorithm = AlgorithmConfig(population=args.population, generations=args.generations,
                                    sigma=args.sigma, seed=args.seed, algorithm=args.algorithm,
                                    objectives=objectives)
    except ValueError as e:
        raise SystemExit(f"bad run option: {e}")
    config = {"algorithm": algorithm.to_dict(), "kind": args.kind, "surface": args.surface,
              "distance_m": args.distance, "duration_s": args.duration,
              "traces": args.traces or default_traces(args.kind)}
    if seed_from is not None:
        config["seed_from"] = seed_from
    config.update(frozen_options(args))
    try:
        return RunStore.create(run_dir, config, run_id=run_id, synchronous=synchronous_for(args.kind))
    except RunExistsError as e:
        raise SystemExit(f"{e} (dyret never overwrites a run: use --resume {run_dir} or another --out)")
    except ValueError as e:
        raise SystemExit(f"bad run option: {e}")


def settings_for(store, args):
    c = store.config
    kind = c.get("kind", "sim")
    timeout = args.eval_timeout or defaults.eval_timeout_s(kind)
    return RunSettings(kind=kind, surface=c.get("surface"), distance_m=float(c.get("distance_m", defaults.DISTANCE_M)),
                       duration_s=float(c.get("duration_s", defaults.DURATION_S)), eval_timeout_s=timeout,
                       agents_timeout_s=args.agents_timeout, traces=c.get("traces", MODE_OF_OLD_RUNS))


def run_to_the_end(command: str, resume_dir, session, store, settings, verbose: bool = False, **kw) -> tuple[str, object]:
    """run_with_progress for `dyret COMMAND`: Ctrl-C (or SIGTERM) ends the command with 130 after the
    line that resumes it, a failed run with 1 after one line; cleanup in the caller's finally runs."""
    try:
        return run_with_progress(session, store, settings, verbose, **kw)
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with: dyret {command} --resume {resume_dir}", file=sys.stderr)
        raise SystemExit(130) from None
    except RuntimeError as e:
        print(f"dyret {command}: {e}", file=sys.stderr)
        raise SystemExit(1) from None


def run_with_progress(session, store, settings, verbose: bool = False, restore=None,
                      waiting_hint: str = "") -> tuple[str, object]:
    """Execute the run with a progress bar (generation, evaluations, hypervolume). While it waits
    for agents it says so once, with waiting_hint (how to get one; dyret.waiting.agent_hint)."""

    console = Console(stderr=True)
    progress = Progress(
        SpinnerColumn(), TextColumn("[bold]{task.fields[gen]}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("evaluations  HV {task.fields[hv]:.3f}  {task.fields[note]}"),
        TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False,
    )
    task = progress.add_task("run", total=1, gen="starting", hv=0.0, note="")

    said = set()

    def on_update(run):
        st = run.status()
        if st.waiting_for.startswith("an agent") and st.waiting_for not in said:  # once per wait, at once
            said.add(st.waiting_for)
            progress.console.print(waiting_line(st.waiting_for, waiting_hint), highlight=False, markup=False,
                                   soft_wrap=True)
        note = f"[yellow]waiting for {st.waiting_for}" if st.waiting_for else (
            "[yellow]paused" if st.paused else f"{len(st.agents)} agents")
        progress.update(task, total=st.evaluations_planned, completed=st.evaluations_done,
                        gen=f"gen {min(st.generation + 1, st.generations)}/{st.generations}",
                        hv=st.hypervolume, note=note)

    def on_message(text: str):
        interesting = verbose or not (": ok," in text)
        if interesting:
            progress.console.print(f"[dim]{text}")

    run = zenoh_run(session, store, settings, on_update=on_update, on_message=on_message,
                    restore=None if restore is None else (lambda: restore(run.on_message)))
    console.print(f"run [bold]{store.run_id}[/] in {store.run_dir}  ({settings.kind}, surface {settings.surface}); "
                  f"operator: dyret operator status --run {store.run_id}")
    with progress:
        state = run.execute()
    return state, run
