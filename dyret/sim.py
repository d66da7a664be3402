"""Run one simulation agent on the Zenoh bus (DyRET in MuJoCo on one surface), or evaluate one
individual locally with --evaluate and print the result as one JSON object on stdout."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import msgspec

from common import keys
from common.edge.bus import add_bus_arguments, open_session, options_from_args
from common.edge.evaluator_edge import SIM_PROGRESS_INTERVAL_S, EvaluatorEdge
from common.edge.lifetime import StopSignals, child_environment
from common.messages import EvaluationLimits
from common.run_defaults import DISTANCE_M, DURATION_S
from dyret.command import BadInput, load_parameters
from sim_agent.surfaces import SurfaceError, get_surface, load_surfaces

EXAMPLES = """examples:
  dyret sim --surface A --id sim-1 -e tcp/127.0.0.1:7447  # an agent on that bus (peer; loopback, no scouting by default)
  dyret sim --surface B --id sim-b1 -e tcp/127.0.0.1:7447 --mode client
  dyret sim --count 8 --id-prefix lab2 -e tcp/127.0.0.1:7447   # agents lab2-1..lab2-8, one process each
  dyret sim --count 4 --nice 0 -e tcp/127.0.0.1:7447     # at the normal CPU priority (default: niceness 10)
  dyret sim --count 2 --id-prefix sim -c 'deploy/zenoh/dev/{id}.json5'   # one identity per agent
  dyret sim --evaluate mid --surface A --seed 1          # the mid-range genome, one JSON line
  dyret sim --evaluate params.json --surface D --seed 3 --traces
  dyret sim --evaluate mid --surface B --seed 1 --diagnostics --payload-kg 5
  dyret sim --evaluate mid --surface E --surfaces-config my_surfaces.toml
  dyret sim --evaluate mid --sim-config sim.toml --backlash-deg 1 --diagnostics
  dyret sim --evaluate mid --view                        # watch it in the MuJoCo viewer

PARAMS.json is an object of the 18 named parameters (see `dyret schema` / docs/method.md).
A surfaces config (.toml or .json) adds or overrides surfaces:
  [surfaces.E]
  base = "B"
  contact_stiffness = 300
  friction = 0.8
A simulation config (.toml or .json) sets the randomization spreads (sim_agent/README.md):
  [randomization]
  friction = 0.1
  servo_gain = 0.2
"""


# Simulation agents yield the CPU: with more agents than cores, at the normal priority the router and
# the optimizer got 1/(agents + 2) of the cores each and answered 0.5-1 s late (an agent then ran
# out of queued work); niced, they answer in milliseconds (benchmarks/bench_scale.py, agent idle ms).
AGENT_NICE = 10


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--surface", default="A", help="surface to simulate: A, B, C, D or one from --surfaces-config")
    parser.add_argument("--id", default="sim-1", dest="agent_id", help="agent id on the bus (a slug)")
    parser.add_argument("--count", type=int, default=1, metavar="N",
                        help="run N agents, one process each, with ids PREFIX-1..PREFIX-N (--id-prefix); "
                             "Ctrl-C or SIGTERM stops them all, and they die with this process")
    parser.add_argument("--id-prefix", default=None, metavar="PREFIX",
                        help="with --count: the agents' ids are PREFIX-1..PREFIX-N (default: sim)")
    parser.add_argument("--surfaces-config", metavar="FILE", default=None,
                        help="TOML or JSON file of extra surfaces (table 'surfaces')")
    parser.add_argument("--sim-config", metavar="FILE", default=None,
                        help="TOML or JSON file of the simulation's settings (table 'randomization': the spreads)")
    parser.add_argument("--backlash-deg", type=float, default=0.0, metavar="DEG",
                        help="play of every servo joint (deg, 0..10; default 0 = none)")
    parser.add_argument("--evaluate", metavar="PARAMS.json|mid", default=None,
                        help="evaluate one individual locally and print one JSON object ('mid' = every gene 0.5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation (placement, sensor noise)")
    parser.add_argument("--distance", type=float, default=DISTANCE_M, help="walk until this planar distance (m)")
    parser.add_argument("--duration", type=float, default=DURATION_S, help="or until this time (s)")
    parser.add_argument("--traces", action="store_true", help="include the raw traces in the --evaluate output")
    parser.add_argument("--no-noise", action="store_true", help="exact sensors (no AHRS/mocap noise)")
    parser.add_argument("--no-randomize", action="store_true",
                        help="the nominal physics (no per-evaluation randomization of friction, contact, masses, "
                             "servo gains and latency, start pose and noise level)")
    parser.add_argument("--diagnostics", action="store_true",
                        help="--evaluate: add swing_contact_fraction, stance_slip_m, sinkage_mm, "
                             "torque_saturation_fraction and the foot paths (commanded and measured) to the JSON")
    parser.add_argument("--payload-kg", type=float, default=0.0, metavar="KG",
                        help="a payload at the body centre (kg, 0..20)")
    parser.add_argument("--telemetry-every", type=int, default=5, metavar="TICKS",
                        help="agent mode: publish telemetry every N control ticks (50 Hz simulated)")
    parser.add_argument("--reconfigure", choices=["fast", "slow"], default="fast",
                        help="leg-length change: set at reset (fast) or driven at the actuators' ~1 mm/s "
                             "from the previous lengths (slow; --evaluate starts from 0/0)")
    parser.add_argument("--queue-depth", type=int, default=1, metavar="N",
                        help="agent mode: accept up to N evaluations behind the running one, so the next "
                             "starts without waiting for the optimizer (0 = one at a time, like the robot)")
    parser.add_argument("--threads", type=int, default=1, metavar="N",
                        help="agent mode: evaluate up to N requests at once on threads when several are "
                             "queued (the results are those of one at a time; needs --reconfigure fast; "
                             "the queue depth is raised to at least N - 1)")
    parser.add_argument("--nice", type=int, default=AGENT_NICE, metavar="N",
                        help=f"agent mode: run at CPU niceness at least N (0..19; default {AGENT_NICE}), so that the "
                             "router, the optimizer and the operator's tools on the same machine get a core as "
                             "soon as they need one and the evaluations use the rest (0 = normal priority)")
    parser.add_argument("--view", action="store_true",
                        help="open the MuJoCo viewer and show the evaluation in real time (needs a display)")
    add_bus_arguments(parser)


def _fail(message: str, code: int = 2) -> int:
    print(f"dyret sim: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    # MuJoCo (the sim extra) loads only here: `dyret sim --help` works without it, and a missing extra is
    # named by cli.main
    from sim_agent import model, randomize, runner, sensors
    from sim_agent.sim_config import SimConfig, SimConfigError, load_sim_config

    try:
        table = load_surfaces(args.surfaces_config)
        surface = get_surface(args.surface, table)
    except SurfaceError as e:
        return _fail(str(e))
    try:
        limits = msgspec.convert({"distance_m": args.distance, "duration_s": args.duration}, EvaluationLimits)
    except msgspec.ValidationError as e:
        return _fail(f"invalid limits (--distance, --duration): {e}")
    if args.seed < 0:
        return _fail(f"--seed must be >= 0, got {args.seed}")
    if not 0 <= args.nice <= 19:
        return _fail(f"--nice must be 0..19, got {args.nice}")
    if args.threads < 1:
        return _fail(f"--threads must be >= 1, got {args.threads}")
    if args.threads > 1 and args.reconfigure == "slow":
        return _fail("--threads above 1 needs --reconfigure fast (a slow reconfiguration starts from the "
                     "previous walk's leg lengths, so walks cannot run side by side)")
    if args.telemetry_every < 1:
        return _fail(f"--telemetry-every must be >= 1, got {args.telemetry_every}")
    if not (math.isfinite(args.payload_kg) and 0 <= args.payload_kg <= 20):
        return _fail(f"--payload-kg must be 0..20 kg, got {args.payload_kg}")
    try:
        model.check_backlash(args.backlash_deg)
    except ValueError as e:
        return _fail(f"--backlash-deg: {e}")
    try:
        sim_config = load_sim_config(args.sim_config) if args.sim_config else SimConfig()
    except SimConfigError as e:
        return _fail(str(e))
    if args.no_randomize and sim_config.has_randomization:
        return _fail(f"--no-randomize contradicts the [randomization] table of {args.sim_config}; drop one of them")
    config = runner.RunConfig(noise=sensors.EXACT if args.no_noise else sensors.SensorNoise(),
                              telemetry_every=1 if args.view else args.telemetry_every,
                              reconfigure=args.reconfigure, payload_kg=args.payload_kg,
                              randomization=randomize.OFF if args.no_randomize else sim_config.randomization,
                              diagnostics=args.diagnostics, backlash_deg=args.backlash_deg)

    if args.evaluate is not None or args.view:
        try:
            parameters = load_parameters(args.evaluate or "mid")
        except BadInput as e:  # names the file, or the parameter and its range
            return _fail(str(e))
        return _evaluate(surface, parameters, limits, args, config)
    if args.count != 1 or args.id_prefix is not None:
        return _fleet(args)
    return _agent(table, args, config)


def _evaluate(surface, parameters, limits, args, config) -> int:
    from sim_agent import model, runner  # MuJoCo: see run

    sim = model.build(surface, config.backlash_deg)
    on_tick = None
    viewer = None
    if args.view:
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            return _fail("--view needs a display (DISPLAY or WAYLAND_DISPLAY is not set); run without --view "
                         "for a headless evaluation")
        import mujoco  # MuJoCo: see run
        import mujoco.viewer

        data = mujoco.MjData(sim.model)
        try:
            viewer = mujoco.viewer.launch_passive(sim.model, data)
        except Exception as e:  # noqa: BLE001 - no GL context, no display...
            return _fail(f"cannot open the MuJoCo viewer: {e}")
        wall0 = [None]

        def on_tick(d, k, t):  # pace the walk at real time and redraw every tick
            if wall0[0] is None:
                wall0[0] = time.perf_counter() - t
            delay = wall0[0] + t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            viewer.sync()
    else:
        data = None
    outcome = runner.evaluate(sim, parameters, limits=limits, seed=args.seed, config=config, data=data,
                              on_tick=on_tick, with_traces=args.traces)
    if viewer is not None:
        viewer.close()
    out = outcome.summary()
    out.update(surface=surface.name, seed=args.seed, parameters=parameters,
               surface_parameters=outcome.surface_parameters)
    if args.diagnostics:
        out.update(outcome.diagnostics)
    if args.traces and outcome.traces is not None:
        out["traces"] = msgspec.to_builtins(outcome.traces)  # as the optimizer stores them: with the foot paths
        if outcome.foot_paths is not None:
            out["traces"]["foot_paths"] = msgspec.to_builtins(outcome.foot_paths)
    print(json.dumps(out))
    return 0


def _agent(table, args, config) -> int:
    from sim_agent.core import SimCore  # MuJoCo: see run

    _yield_cpu(args.nice)

    try:
        core = SimCore(args.agent_id, args.surface, surfaces=table, config=config, threads=args.threads)
    except ValueError as e:
        return _fail(str(e))
    try:
        session = open_session(options_from_args(args))
    except RuntimeError as e:
        return _fail(str(e), 1)
    stop = StopSignals()
    with session:
        try:
            edge = EvaluatorEdge(session, core, queue_depth=max(args.queue_depth, args.threads - 1),
                                 progress_interval_s=SIM_PROGRESS_INTERVAL_S)
        except ValueError as e:
            return _fail(str(e))
        edge.start()
        print(f"dyret sim: agent {args.agent_id!r} (surface {args.surface}) is up; Ctrl-C to stop", file=sys.stderr)
        try:
            stop.wait()  # until Ctrl-C or SIGTERM
        finally:
            edge.close()
    return 0


def _yield_cpu(nice: int) -> None:
    """Run this process at niceness at least `nice` (raising it needs no privilege; never lowered).
    On Linux the niceness is per thread and new threads inherit their creator's: every thread
    started so far is set (numpy's BLAS pool starts at import), the later ones follow."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # not Linux: the process
        tids = [0]
    for tid in tids:
        try:
            if nice > os.getpriority(os.PRIO_PROCESS, tid):
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:  # a thread that ended meanwhile
            continue


def _child_argv(args, agent_id: str) -> list[str]:
    """The `dyret sim` command line of one agent of a --count fleet: these options, its own id."""
    argv = [sys.executable, "-m", "dyret.cli", "sim", "--surface", args.surface, "--id", agent_id,
            "--telemetry-every", str(args.telemetry_every), "--reconfigure", args.reconfigure,
            "--queue-depth", str(args.queue_depth), "--threads", str(args.threads), "--nice", str(args.nice),
            "--payload-kg", repr(args.payload_kg), "--backlash-deg", repr(args.backlash_deg)]
    if args.surfaces_config:
        argv += ["--surfaces-config", args.surfaces_config]
    if args.sim_config:
        argv += ["--sim-config", args.sim_config]
    if args.no_noise:
        argv.append("--no-noise")
    if args.no_randomize:
        argv.append("--no-randomize")
    if args.mode:
        argv += ["--mode", args.mode]
    for endpoint in args.connect:
        argv += ["--connect", endpoint]
    if args.zenoh_config:
        argv += ["--zenoh-config", args.zenoh_config.replace("{id}", agent_id)]
    if args.multicast_scouting is not None:
        argv.append("--multicast-scouting" if args.multicast_scouting else "--no-multicast-scouting")
    return argv


def _fleet(args) -> int:
    """--count N: N agents, one `dyret sim` process each (ids PREFIX-1..PREFIX-N), stopped together
    on Ctrl-C/SIGTERM; each dies with this process even if it is SIGKILLed (common.edge.lifetime)."""

    if not 1 <= args.count <= 256:
        return _fail(f"--count must be 1..256, got {args.count}")
    if args.listen:
        return _fail("--listen names one endpoint and --count starts several agents: drop --listen (each "
                     "agent listens on its own random loopback port) or start the agents one by one")
    if args.zenoh_config and args.count > 1 and "{id}" not in args.zenoh_config:
        return _fail("each agent has its own identity (certificate CN = agent id): give --zenoh-config as a "
                     "path with {id} in it, e.g. -c 'deploy/zenoh/dev/{id}.json5' (one file per agent)")
    prefix = args.id_prefix or "sim"
    ids = [f"{prefix}-{k + 1}" for k in range(args.count)]
    try:
        for aid in ids:
            keys.check_slug(aid, "agent id")
    except ValueError as e:
        return _fail(f"bad --id-prefix: {e}")
    stop = StopSignals()
    procs: dict[str, subprocess.Popen] = {}
    try:
        for aid in ids:
            procs[aid] = subprocess.Popen(_child_argv(args, aid), stdin=subprocess.DEVNULL,
                                          env=child_environment())
        print(f"dyret sim: {len(ids)} agents {ids[0]}..{ids[-1]} (surface {args.surface}) starting; "
              f"Ctrl-C to stop them all", file=sys.stderr)
        running = dict(procs)
        while running and not stop.wait(0.5):
            for aid, p in list(running.items()):
                if p.poll() is not None:
                    del running[aid]
                    print(f"dyret sim: agent {aid} exited with code {p.returncode}", file=sys.stderr)
        failed = [aid for aid, p in procs.items() if p.poll() not in (None, 0)]
    finally:
        _stop_all(procs.values())
    return 1 if failed and not stop.is_set() else 0


def _stop_all(procs, timeout_s: float = 10.0) -> None:
    """SIGTERM to every agent at once, then wait; SIGKILL to any that outlives the timeout."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
