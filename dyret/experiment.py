"""The paper's two experiments end to end, in simulation (embedded agents) or on the agents of a bus.

exp1: evolutionary runs on surfaces A and B, alternating (default 5 each, 8 x 32), each a normal
run directory under OUT/runs/; then OUT/analysis/: Pareto fronts with lowess lines, mean
hypervolume with a 95% band, Mann-Whitney U per parameter (Holm-Bonferroni, p < 0.01) in
mann_whitney.csv, box and raincloud plots, mean foot trajectories with control-point KDEs.

exp2: six random Pareto individuals per surface of an Experiment 1 (--from), each evaluated 20
times on A, B, C and D; every evaluation stored in OUT/evaluations.sqlite; then OUT/analysis/:
min-max normalised performance, distance_matrix.csv (mean Euclidean distance between the surfaces),
one performance plot per individual, a heat map.

Both are resumable: re-run the same command on the same --out and it continues where it stopped
(finished runs and stored evaluations are skipped). Both end with OUT/report/report.{md,html}
and the verdict on H1 or H2 (also `dyret report OUT...`).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from common import objectives as obj
from common import run_defaults as defaults
from common.edge.bus import add_bus_arguments, options_from_args
from common.edge.lifetime import interrupt_on_sigterm
from studies.experiments import exp1, exp2
from dyret.experiment_bus import agents_per_surface, open_bus
from dyret.run_options import add_objectives_argument, objectives_of
from studies.experiments.layout import ExperimentError, read_experiment
from studies.experiments.summary import experiment_report

EXAMPLES = f"""examples:
  dyret experiment exp1                                  # 5 + 5 runs of {defaults.POPULATION} x {defaults.GENERATIONS} -> experiments/exp1
  dyret experiment exp1 --runs-per-surface 1 --population 4 --generations 2 --out /tmp/e1   # a quick look
  dyret experiment exp2 --from experiments/exp1          # 6 + 6 individuals x 20 x 4 -> experiments/exp2
  dyret experiment exp2 --from /tmp/e1 --individuals 2 --repeats 2 --out /tmp/e2
  dyret experiment exp1 --agents 0 --connect tcp/127.0.0.1:7447   # only agents already on that bus
  dyret experiment exp1 --kind robot --connect tls/192.0.2.10:7447 --zenoh-config optimizer.json5 --out exp1-robot
      # on the robot: A1, B1, A2, ... one after the other; each run waits for a robot agent on its
      # surface (change the floor, restart the robot agent with that surface); `dyret operator ready --run ID`
  dyret report experiments/exp1 experiments/exp2         # both verdicts in one report
"""


def configure(parser) -> None:
    sub = parser.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    fmt = dict(formatter_class=parser.formatter_class, epilog=EXAMPLES)
    e1 = sub.add_parser("exp1", **fmt, help="evolutionary runs on A and B, and their analysis (H1)",
                        description="Experiment 1: evolutionary runs on surfaces A and B, alternating; "
                        "analysis into OUT/analysis/.")
    e1.add_argument("--runs-per-surface", type=int, default=5, help="runs on each surface")
    e1.add_argument("--population", type=int, default=defaults.POPULATION, help="individuals per generation")
    e1.add_argument("--generations", type=int, default=defaults.GENERATIONS, help="generations per run")
    e1.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the first run (run k uses seed + k)")
    e1.add_argument("--out", default="experiments/exp1", metavar="DIR", help="experiment directory")
    e1.add_argument("--distance", type=float, default=defaults.DISTANCE_M, help="an evaluation walks until this distance (m)")
    e1.add_argument("--duration", type=float, default=defaults.DURATION_S, help="... or until this time (s)")
    add_objectives_argument(e1)
    e1.add_argument("--traces", choices=["full", "reduced", "none"], default=None,
                    help="what each run's store keeps of the raw traces (default: reduced in simulation, full "
                    "on the robot; frozen in each run: a re-run keeps the runs' own)")
    _common(e1)
    add_bus_arguments(e1)

    e2 = sub.add_parser("exp2", **fmt, help="re-evaluate Pareto individuals on A-D, and the analysis (H2)",
                        description="Experiment 2: random Pareto individuals of an Experiment 1, each "
                        "evaluated --repeats times on every surface; analysis into OUT/analysis/.")
    e2.add_argument("--from", dest="source", required=True, metavar="EXP1_DIR", help="the Experiment 1 directory")
    e2.add_argument("--individuals", type=int, default=6, help="random Pareto individuals per training surface")
    e2.add_argument("--repeats", type=int, default=20, help="evaluations of each individual on each surface")
    e2.add_argument("--surfaces", default="A,B,C,D", help="surfaces to evaluate on (comma separated)")
    e2.add_argument("--seed", type=int, default=0, help="seed of the selection and of the evaluations")
    e2.add_argument("--out", default="experiments/exp2", metavar="DIR", help="experiment directory")
    _common(e2)
    add_bus_arguments(e2)


def _common(p) -> None:
    p.add_argument("--kind", choices=("sim", "robot"), default="sim",
                   help="who evaluates: simulation agents, or the robot agent on the --connect bus (then "
                   "the work goes one surface at a time, waiting for a robot agent on each surface: change "
                   "the floor and restart the robot agent with that surface when the run asks for it)")
    p.add_argument("--agents", type=int, default=None,
                   help="embedded simulation agents in all, split evenly over the surfaces, at least one "
                   "each (default: one per core; 0: only agents on the --connect bus; none with --kind robot)")
    p.add_argument("--eval-timeout", type=float, default=None,
                   help="re-queue an evaluation with no progress for this long (s; default "
                   f"{defaults.eval_timeout_s('sim'):g} in simulation, {defaults.eval_timeout_s('robot'):g} on the robot)")
    p.add_argument("--agents-timeout", type=float, default=None,
                   help="give up on a surface if no agent appears within this time (s; default 120 with "
                   "embedded agents, wait forever with --agents 0)")
    p.add_argument("--sim-config", default=None, metavar="FILE",
                   help="the embedded agents' simulation config (table 'randomization': the spreads; see `dyret sim`)")
    p.add_argument("--no-report", action="store_true", help="do not write OUT/report/ at the end")
    p.add_argument("-v", "--verbose", action="store_true", help="print agent and evaluation messages")


def run(args) -> int:
    interrupt_on_sigterm()
    if args.sim_config is not None:  # imported only then: it loads MuJoCo, which this process needs for nothing else
        from sim_agent.sim_config import SimConfigError, checked_path

        if args.kind == "robot":
            print("--sim-config configures embedded simulation agents; drop it with --kind robot", file=sys.stderr)
            return 2
        try:
            args.sim_config = checked_path(args.sim_config)
        except SimConfigError as e:
            print(f"dyret experiment {args.experiment}: {e}", file=sys.stderr)
            return 2
    if args.kind == "robot":
        if args.agents:
            print("--kind robot evaluates on the robot agent of the --connect bus; drop --agents", file=sys.stderr)
            return 2
        if not args.connect and not args.zenoh_config:
            print("--kind robot needs --connect ENDPOINT (the bus of the robot agent, e.g. its router)",
                  file=sys.stderr)
            return 2
        args.agents = 0
    if args.eval_timeout is None:
        args.eval_timeout = defaults.eval_timeout_s(args.kind)
    total = (0 if args.zenoh_config else (os.cpu_count() or 1)) if args.agents is None else args.agents
    if total < 0:
        print("--agents must be >= 0", file=sys.stderr)
        return 2
    if total == 0 and not args.connect and not args.zenoh_config:
        print("--agents 0 needs --connect ENDPOINT (a bus with simulation agents on it)", file=sys.stderr)
        return 2
    args.bus = _bus_options(args, total)
    timeout = args.agents_timeout if args.agents_timeout is not None else (120.0 if total > 0 else None)
    try:
        if args.experiment == "exp1":
            return _exp1(args, total, timeout)
        return _exp2(args, total, timeout)
    except ExperimentError as e:
        print(f"dyret experiment {args.experiment}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with the same command (dyret experiment {args.experiment} --out {args.out} ...)",
              file=sys.stderr)
        return 130


def _bus_options(args, total: int):
    """The session's options, checked before the experiment directory is touched (BusError): with
    embedded agents a loopback listener for them (refused next to a zenoh config); on the robot, no
    listener of its own unless --listen names one."""

    options = options_from_args(args)
    if total > 0:
        options.allow_embedded_agents()  # their listener is added by open_bus
    elif args.kind == "robot" and options.listen is None and not options.config_file:
        options.listen = []
    return options.check()


def _progress(console):
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[note]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=console, transient=False)


def _exp1(args, total: int, timeout) -> int:
    for name in ("runs_per_surface", "population", "generations"):
        if getattr(args, name) < 1:
            print(f"--{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    options = exp1.Exp1Options(runs_per_surface=args.runs_per_surface, population=args.population,
                               generations=args.generations, seed=args.seed, distance_m=args.distance,
                               duration_s=args.duration, kind=args.kind,
                               objectives=obj.text(objectives_of(args)))
    meta = exp1.start(args.out, options)
    out = Path(args.out)
    console = Console(stderr=True)
    per = agents_per_surface(total, options.surfaces)
    console.print(f"Experiment 1 [bold]{meta['id']}[/] in {out}: {options.runs_per_surface} runs on each of "
                  f"{', '.join(options.surfaces)}, {options.population} x {options.generations}; "
                  + ("on the robot, one run after the other (A1, B1, ...): each waits for a robot agent on its "
                   "surface" if args.kind == "robot" else f"{per} embedded agent(s) per surface")
                  + (f", bus {', '.join(args.connect)}" if args.connect else ""))
    need = sorted({p.surface for p in exp1.plan_runs(out, options, meta["id"]) if not exp1.run_finished(p)})
    with open_bus(need, per, f"e1-{meta['id']}", out / "agents", args.bus, sim_config=args.sim_config) as bus:
        progress = _progress(console)
        per_run = options.population * options.generations
        tasks = {s: progress.add_task(f"surface {s}", total=options.runs_per_surface * per_run, note="")
                 for s in options.surfaces}
        runner = exp1.Exp1Runner(
            bus.session, out, options, meta["id"], eval_timeout_s=args.eval_timeout, agents_timeout_s=timeout,
            traces=args.traces,
            on_progress=lambda s, done, tot, note: progress.update(tasks[s], completed=done, total=tot, note=note),
            on_message=(lambda text: progress.console.print(f"[dim]{text}")) if args.verbose or args.kind == "robot" else
            (lambda text: progress.console.print(f"[dim]{text}") if "failed" in text else None))
        with progress:
            outcomes = runner.execute()
    for o in outcomes.values():
        console.print(f"  run {o.plan.name} ({o.plan.run_dir}): {o.state}"
                      + (f" in {o.seconds:.0f} s" if o.state == "finished" else "") + (f" - {o.error}" if o.error else ""))
    unfinished = [o for o in outcomes.values() if o.state not in ("finished", "skipped")]
    analysis = exp1.analyse(out)
    console.print(f"analysis: {analysis.out_dir} (Pareto-optimal individuals: "
                  + ", ".join(f"{s} {n}" for s, n in analysis.n.items()) + ")")
    print(analysis.h1.text)
    print(analysis.h1_run_level.text)
    if not args.no_report:
        _report([out], out / "report", console)
    if unfinished:
        console.print(f"[yellow]{len(unfinished)} run(s) not finished; re-run the same command to continue")
        return 3
    return 0


def _exp2(args, total: int, timeout) -> int:
    surfaces = tuple(s.strip() for s in args.surfaces.split(",") if s.strip())
    if args.individuals < 1 or args.repeats < 1 or not surfaces:
        print("--individuals and --repeats must be >= 1 and --surfaces not empty", file=sys.stderr)
        return 2
    options = exp2.Exp2Options(source=str(Path(args.source).resolve()), individuals=args.individuals,
                               repeats=args.repeats, surfaces=surfaces, seed=args.seed, kind=args.kind)
    out = Path(args.out)
    console = Console(stderr=True)
    try:
        meta, selection = exp2.start(out, options)
    except (FileNotFoundError, ValueError) as e:
        print(f"dyret experiment exp2: {e}", file=sys.stderr)
        return 2
    source = (read_experiment(options.source) or {}).get("options", {})
    store = exp2.Exp2Store(out)
    jobs = exp2.plan_jobs(selection, options, meta["id"])
    todo = [j for j in jobs if not store.has(j.eval_id)]
    per = agents_per_surface(total, surfaces)
    console.print(f"Experiment 2 [bold]{meta['id']}[/] in {out}: {len(selection)} individuals x {options.repeats} "
                  f"repeats x {len(surfaces)} surfaces = {len(jobs)} evaluations, {len(jobs) - len(todo)} stored; "
                  f"{per} embedded agent(s) per surface")
    failed = {}
    if todo:
        need = sorted({j.surface for j in todo})
        with open_bus(need, per, f"e2-{meta['id']}", out / "agents", args.bus, sim_config=args.sim_config) as bus:
            progress = _progress(console)
            task = progress.add_task("evaluations", total=len(jobs), completed=len(jobs) - len(todo), note="")
            with progress:
                failed = exp2.evaluate(
                    bus.session, store, todo, kind=args.kind, eval_timeout_s=args.eval_timeout,
                    agents_timeout_s=timeout,
                    distance_m=float(source.get("distance_m", defaults.DISTANCE_M)),
                    duration_s=float(source.get("duration_s", defaults.DURATION_S)),
                    on_result=lambda row: progress.update(
                        task, advance=1, note=f"{row['individual']} on {row['surface']}: {row['status']}"),
                    on_message=(lambda t: progress.console.print(f"[dim]{t}")) if args.verbose else None)
    for s, why in failed.items():
        console.print(f"[yellow]surface {s}: {why}")
    analysis = exp2.analyse(out)
    console.print(f"analysis: {analysis.out_dir}")
    print(analysis.h2.text)
    store.close()
    if not args.no_report:
        _report([out], out / "report", console)
    return 3 if failed or analysis.missing else 0


def _report(dirs, out_dir, console) -> None:
    try:
        rep = experiment_report(dirs, out_dir)
        console.print(f"report: {rep.markdown}, {rep.html}")
    except Exception as e:  # noqa: BLE001 - the report is a convenience; the data is stored
        console.print(f"[yellow]report failed: {e} (run `dyret report {' '.join(map(str, dirs))}`)")
