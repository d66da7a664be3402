"""Adapt to a surface in few real evaluations, from a terrain archive (`dyret archive build`).

It walks the probe gait (common.terrain.PROBE) beside some of the archive's best individuals, ranks
the archive's surfaces by the distance of their terrain descriptors to the probe's, evaluates the
best-placed archived individuals of the nearest surfaces, and spends the rest of --budget on
surrogate-assisted search (Gaussian processes per objective, hypervolume improvement of the upper
confidence bound, candidates from NSGA-II on the surrogate: optimizer_agent.surrogate).

The run directory is an ordinary one (run.sqlite, evaluations.csv, report/): `dyret report`,
`dyret export` and `dyret archive build` read it, `dyret operator` commands it (on the robot,
`ready` between walks), and a killed run continues with --resume RUN_DIR. Without a bus to join
(--connect, --listen, --zenoh-config, --multicast-scouting) or --agent it starts its own simulation
agents on --surface (--surfaces-config: user surfaces).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from common import run_defaults as defaults
from common.edge.bus import add_bus_arguments, free_tcp_port, open_session, options_from_args
from common.edge.lifetime import interrupt_on_sigterm
from common.errors import UserError
from common.status import RUN_FINISHED
from dyret.adapt_store import agent_identity, open_adapt_store
from dyret.local_agents import start_sim_agents, stop_agents
from dyret.run_options import add_objectives_argument, check_embedded_surface, run_to_the_end, settings_for
from dyret.waiting import agent_hint, joins_a_bus
from optimizer_agent.archive import Archive
from studies.outputs import write_outputs

EXAMPLES = """examples:
  dyret archive build runs/exp1 --out archive.sqlite
  dyret adapt --archive archive.sqlite --surface B --budget 32 --out runs/adapt-b
  dyret adapt --archive archive.sqlite --surface wet --surfaces-config my-surfaces.toml
  dyret adapt --archive archive.sqlite --agent robot-1 --connect tls/192.0.2.10:7447 --zenoh-config optimizer.json5
  dyret adapt --resume runs/adapt-b
"""


def configure(parser):
    g = parser.add_argument_group("adaptation (frozen in the run directory; --resume takes them from there)")
    g.add_argument("--archive", metavar="ARCHIVE", help="the terrain archive (dyret archive build)")
    g.add_argument("--agent", metavar="ID", default=None,
                   help="evaluate on this agent (its kind and surface are asked from it); else --kind/--surface")
    g.add_argument("--kind", choices=["sim", "robot"], default="sim", help="which agents evaluate")
    g.add_argument("--surface", default="A", help="the surface to adapt to (agents on others are ignored)")
    g.add_argument("--budget", type=int, default=32, help="real evaluations in all, the probe included")
    g.add_argument("--batch", type=int, default=4, help="evaluations per batch (the budget is a multiple of it)")
    g.add_argument("--seeds", type=int, default=None, help="archived individuals to evaluate (default budget/4)")
    g.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the search and of simulated evaluations")
    add_objectives_argument(g)
    g.add_argument("--distance", type=float, default=defaults.DISTANCE_M, help="an evaluation walks until this distance (m)")
    g.add_argument("--duration", type=float, default=defaults.DURATION_S, help="... or until this time (s)")
    g.add_argument("--eval-timeout", type=float, default=None, help="re-queue an evaluation with no progress this long (s)")
    g.add_argument("--agents-timeout", type=float, default=None, help="give up if no agent appears within this time (s)")
    g.add_argument("--traces", choices=["full", "reduced", "none"], default=None, help="what the store keeps of traces")
    g.add_argument("--run-id", default=None, help="the run's id (a slug; default: generated)")
    g.add_argument("--out", default=None, metavar="RUN_DIR", help="run directory (default runs/<run_id>)")
    g.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue the adaptation in RUN_DIR")
    g.add_argument("--no-report", action="store_true", help="do not write the export and figures at the end")
    g.add_argument("-v", "--verbose", action="store_true", help="print every evaluation")
    e = parser.add_argument_group("embedded agents")
    e.add_argument("--agents", type=int, default=None,
                   help="simulation agents to start (default: one per core without --connect/--agent, else none)")
    e.add_argument("--surfaces-config", default=None, metavar="FILE", help="extra surfaces for the embedded agents")
    add_bus_arguments(parser)


def run(args) -> int:
    # pymoo and scipy (the optimizer extra) load only when the adaptation runs:
    # `dyret adapt --help` works without them
    from optimizer_agent.adapt import ArchiveSeeds, restore

    if not args.resume and not args.archive:
        raise UserError("--archive ARCHIVE is needed (build one with `dyret archive build RUN_DIR... --out FILE`)", 2)
    external = joins_a_bus(args) or bool(args.agent)
    count = (0 if external else (os.cpu_count() or 1)) if args.agents is None else args.agents
    if count < 0:
        raise UserError("--agents must be >= 0", 2)
    options = options_from_args(args)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    if count > 0:
        options.embedded_listener(endpoint)
    options.check()
    if count > 0 and not args.resume and not args.agent:  # refused before anything starts
        check_embedded_surface(args.surface, args.surfaces_config)
    with open_session(options) as session:
        if args.agent and not args.resume:
            args.kind, args.surface = agent_identity(session, args.agent)
        store = open_adapt_store(args)
        if store.finished:
            print(f"run {store.run_id} in {store.run_dir} is already {store.state}; nothing to do")
            return 0
        archive = Archive.open(store.config["adapt_archive"])
        seeds = ArchiveSeeds(archive)
        settings = settings_for(store, args)
        run_dir = Path(store.run_dir)
        interrupt_on_sigterm()
        procs = start_sim_agents(count, settings.surface or "A", endpoint, f"{store.run_id}-sim",
                                 run_dir / "agents", args.surfaces_config)
        try:
            hint = (f"the {count} embedded simulation agents are starting" if count > 0
                    else agent_hint(settings.kind, settings.surface, args))
            state, run = run_to_the_end("adapt", run_dir, session, store, settings, args.verbose,
                                        restore=lambda say: restore(store, seeds, say), waiting_hint=hint)
        finally:
            stop_agents(procs)
            archive.close()
    if state == RUN_FINISHED and not args.no_report:
        write_outputs(store)
    print(f"adapted on {settings.surface}: {run.evaluations_done} evaluations, hypervolume {run.hypervolume:.3f}",
          file=sys.stderr)
    store.close()
    return 0 if state == RUN_FINISHED else 3
