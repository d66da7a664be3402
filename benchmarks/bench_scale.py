"""P9: dispatch at scale. Simulation agents behind one `dyret router` (and behind a second router
linked to the first, as across machines), 1, 2, 4, 8, 16 and 32 of them (`dyret sim --count N`),
fed by the bus Dispatcher with short evaluations (the request's duration limit) so that dispatch
costs show, asking for the raw traces a simulation run keeps by default (reduced). All on loopback.

The agents' busy time is what P9's overhead is measured against: the CPU time of their
evaluation threads (the kernel knows them as "<agent id>-eval"), per evaluation, over the same
run, from the scheduler's nanosecond count of each thread. It is measured in the same seconds as
the throughput, so this machine's speed, which drifts by up to 40% within a minute here, drifts
out of the ratio. For each count, over the steady window
(from the moment every agent has started its first timed evaluation to the moment the first agent
runs out of work):
  evals/s       = throughput in the window; ideal/s = min(agents, cores) / busy: every core
                  evaluating all the time at this run's speed; ratio = evals/s / ideal/s
  overhead ms   = min(agents, cores) / (evals/s) - busy: the wall time per evaluation, per core,
                  beyond the agents' busy time: what dispatch, the bus, the routers and the agents'
                  edges cost. With no more agents than cores it is the time an agent waits between
                  two evaluations; with more, agents waiting for a core cost nothing while the others
                  use it, and only time the cores spend on anything else counts
  T1 ratio, T1 overhead = the same against T1, a lone agent's evaluation time on the bus
                  (`compute_s`, wall) measured right before and right after each count (the mean of
                  the two). It also counts what 16 evaluations per core cost the evaluations
                  themselves (caches, switches), and, as evaluation time, whatever held a lone
                  agent's evaluation back (its own threads, stolen time); and it is noisier, since
                  the machine's speed in those seconds is not the run's
  agent idle ms = (agents x window - the agents' wall time evaluating in it) / evaluations in it: the
                  wall time an agent spends between evaluations (beyond the cores, mostly waiting)
  cpu ms/eval   = the CPU time of all our processes (agents, routers, this optimizer) per
                  evaluation; extra = that minus one evaluation's own CPU time (in-process, no bus)
  idle %, steal % = of the machine's CPU time during the run: idle, and stolen by the hypervisor
                  (a virtual machine's cores not running at all: it counts as overhead here)
A second table says where the CPU goes, in ms per evaluation and as a share of the agents'
evaluating CPU: the agents' evaluation threads; their edge's own threads (results, telemetry,
state); their other threads (zenoh's, and the queries and callbacks run on them); the routers; the
dispatcher's loop (this thread); this process's other threads (zenoh's, and the subscribers run on
them). A throughput of 0.9 of the ideal leaves at most 11% beside the evaluation. With -v, each
count also prints the CPU per evaluation of each kind of thread, by process role and the name the
kernel knows it by (e.g. "agent -state", "router rx", "optimizer python").
All of that twice: the counts with short walks (--duration, 1 s: dispatch costs show), then
--long-counts (32) with the walks a user runs (--long-duration, the default 10 s limit), where P9 is
judged (throughput at least 0.9 of the cores' ideal). The fixed CPU beside each evaluation (extra
cpu ms: agents' edges, bus, routers, optimizer) is a figure of its own, goal at most 2 ms.
Last line: overhead_ms_at_32=X throughput_ratio_at_32=Y (targets <= 2 ms and >= 0.9), then the same
against T1, the extra CPU per evaluation, the busy time, T1, and the CPU beside the evaluation as a
share of it, all of the short walks; then throughput_ratio_at_32_10s, overhead_ms_at_32_10s and
extra_cpu_ms_at_32_10s of the long ones.
Usage: python benchmarks/bench_scale.py [--counts 1,2,4,8,16,32] [--duration 1.0] [--per-agent 16]
       [--long-counts 32] [--long-duration 10] [--long-per-agent 10] [--no-linked] [--profile] [-v] [--quick]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import messages as m  # noqa: E402
from common.edge.bus import BusOptions, free_tcp_port, open_session  # noqa: E402
from common.parameters import mid_parameters  # noqa: E402
from optimizer_agent.dispatcher import Dispatcher, Job  # noqa: E402
from optimizer_agent.traces import default_mode  # noqa: E402


AGENT_ARGS: list[str] = []  # extra `dyret sim` options (--agent-args)
MIN_EVALS = [96]  # timed evaluations per count at the least (--quick lowers it)
TARGET_OVERHEAD_MS, TARGET_RATIO = 2.0, 0.9  # P9 (docs/targets.md)
TARGET_EXTRA_CPU_MS = 2.0  # the fixed CPU beside each evaluation (issue 31)


def _dyret(log: Path, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    with open(log, "ab") as out:
        return subprocess.Popen([sys.executable, "-m", "dyret.cli", *args], stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env)


def _wait_port(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"no router on port {port}")


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    try:
        p.wait(30)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


# Where the CPU goes (the second table): each of our threads falls in one part, by process and by
# the name the kernel knows it by (common.edge.evaluator_edge names an agent's own threads).
PARTS = ("agents evaluating", "agents' edge threads", "agents' other threads", "routers",
         "optimizer loop", "optimizer's other threads")
EDGE_THREADS = ("-results", "-telemetry", "-state")


def _task_cpu_s(task: Path) -> float:
    """CPU seconds so far of one thread: the scheduler's nanosecond count (/proc/.../schedstat),
    else the user + system ticks of its stat file, which are truncated to 10 ms per thread and
    so undercount threads that run often and briefly. 0 for a thread that is gone."""
    try:
        return int((task / "schedstat").read_text().split()[0]) / 1e9
    except FileNotFoundError:
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except FileNotFoundError:
            return 0.0
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


def _threads(pid: int):
    """(thread id, kernel name, CPU seconds so far) of every live thread of a process. A thread
    that ended in between counts nothing: our processes keep theirs for their lifetime."""
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except FileNotFoundError:
        return
    for task in tasks:
        try:
            name = (task / "comm").read_text().strip()
        except FileNotFoundError:
            continue
        yield int(task.name), name, _task_cpu_s(task)


def _cpu_parts(optimizer_pid: int, loop_tid: int, routers: list[int], agents: list[int]) -> dict[str, float]:
    """CPU seconds so far of each of PARTS (the agents' pids include `dyret sim --count`'s own)."""
    parts = dict.fromkeys(PARTS, 0.0)
    for tid, _, cpu in _threads(optimizer_pid):
        parts["optimizer loop" if tid == loop_tid else "optimizer's other threads"] += cpu
    for pid in routers:
        parts["routers"] += sum(cpu for _, _, cpu in _threads(pid))
    for pid in agents:
        for _, name, cpu in _threads(pid):
            part = ("agents evaluating" if name.endswith("-eval") else
                    "agents' edge threads" if name.endswith(EDGE_THREADS) else "agents' other threads")
            parts[part] += cpu
    return parts


def _thread_kind(name: str, agent_prefix: str) -> str:
    """A thread's kernel name without what tells one agent or worker from another (its agent id,
    a worker's number): the rows of the verbose per-thread table."""
    if name.startswith(agent_prefix):  # "<prefix>-<n>-eval" -> "-eval"
        name = name[len(agent_prefix):].lstrip("0123456789")
    return name.rstrip("0123456789-") or name


def _cpu_by_thread(optimizer_pid: int, routers: list[int], agents: list[int], agent_prefix: str) -> dict[str, float]:
    """CPU seconds so far of each kind of thread (_thread_kind), by process role."""
    out: dict[str, float] = {}
    for role, pids in (("optimizer", [optimizer_pid]), ("router", routers), ("agent", agents)):
        for pid in pids:
            for _, name, cpu in _threads(pid):
                key = f"{role} {_thread_kind(name, agent_prefix)}"
                out[key] = out.get(key, 0.0) + cpu
    return out


def _cpu_times() -> list[int]:
    """The machine's CPU time so far by kind (/proc/stat: user, nice, system, idle, iowait, irq,
    softirq, steal), in ticks."""
    return [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def evaluation_cpu_s(duration_s: float, n: int = 5) -> float:
    """The CPU time of one evaluation alone (MuJoCo, controller, sensors, fitness; no bus), in this
    process: the reference."""
    from sim_agent import model, runner
    from sim_agent.surfaces import get_surface, load_surfaces

    sim = model.build(get_surface("A", load_surfaces(None)))
    limits = m.EvaluationLimits(distance_m=50.0, duration_s=duration_s)
    runner.evaluate(sim, mid_parameters(), limits=limits, seed=0, with_traces=True)
    times = []
    for k in range(n):
        c0 = time.thread_time()
        runner.evaluate(sim, mid_parameters(), limits=limits, seed=k + 1, with_traces=True)
        times.append(time.thread_time() - c0)
    return sorted(times)[len(times) // 2]


def _jobs(tag: str, n: int, duration_s: float) -> list[Job]:
    params = mid_parameters()
    limits = m.EvaluationLimits(distance_m=50.0, duration_s=duration_s)  # the duration ends every walk
    traces = default_mode("sim")  # what a simulation run asks for by default (`--traces`)
    return [Job(m.EvaluationRequest(sender="bench", eval_id=f"bench-{tag}-e{k:05d}", run_id=f"bench-{tag}",
                                    individual_id=f"g000-i{k:05d}", parameters=params, surface="A",
                                    limits=limits, seed=k, traces=traces)) for k in range(n)]


def _window(results: list[m.EvaluationResult], agents: int) -> tuple[float, float, int]:
    """(window length s, agents' busy time in it s, evaluations ended in it) of the steady window."""
    by_agent: dict[str, list[tuple[float, float]]] = {}
    for r in results:
        by_agent.setdefault(r.agent_id, []).append((r.started_at, r.started_at + r.compute_s))
    if len(by_agent) < agents:
        raise RuntimeError(f"only {len(by_agent)} of {agents} agents evaluated")
    lo = max(min(a for a, _ in spans) for spans in by_agent.values())
    hi = min(max(b for _, b in spans) for spans in by_agent.values())
    busy = sum(max(0.0, min(b, hi) - max(a, lo)) for spans in by_agent.values() for a, b in spans)
    ended = sum(1 for spans in by_agent.values() for _, b in spans if lo < b <= hi)
    return hi - lo, busy, ended


def measure(count: int, agent_endpoint: str, optimizer_endpoint: str, duration_s: float, per_agent: int,
            logs: Path, tag: str, routers: list[int], profile: bool = False) -> dict:
    fleet = _dyret(logs / f"fleet-{tag}.log", "sim", "--count", str(count), "--id-prefix", f"b{tag}",
                   "--connect", agent_endpoint, "--mode", "client", "--no-multicast-scouting", *AGENT_ARGS)
    session = open_session(BusOptions(mode="client", connect=[optimizer_endpoint], listen=[], multicast_scouting=False))
    dispatcher = Dispatcher(session, kind="sim", surface="A", eval_timeout_s=300.0)
    dispatcher.start()
    try:
        got = dispatcher.wait_for_agents(count, 300.0)
        mine = [a for a in dispatcher.usable_agents() if a.agent_id.startswith(f"b{tag}-")]
        if got < count or len(mine) < count:
            raise RuntimeError(f"{got} of {count} agents appeared (see {logs})")
        dispatcher.run(_jobs(f"{tag}-warm", count, duration_s), lambda job, r: None)  # every agent warm
        results: list[m.EvaluationResult] = []
        jobs = _jobs(tag, max(MIN_EVALS[0], per_agent * count), duration_s)
        prof = cProfile.Profile() if profile else None
        agents = [fleet.pid, *_children(fleet.pid)]
        loop = threading.get_native_id()  # the dispatcher's loop runs on this thread
        parts0, machine0 = _cpu_parts(os.getpid(), loop, routers, agents), _cpu_times()
        threads0 = _cpu_by_thread(os.getpid(), routers, agents, f"b{tag}-")
        t0 = time.perf_counter()
        if prof:
            prof.enable()
        dispatcher.run(jobs, lambda job, r: results.append(r))
        if prof:
            prof.disable()
        wall = time.perf_counter() - t0
        parts1, machine = _cpu_parts(os.getpid(), loop, routers, agents), _cpu_times()
        threads1 = _cpu_by_thread(os.getpid(), routers, agents, f"b{tag}-")
        machine = [b - a for a, b in zip(machine0, machine)]
    finally:
        dispatcher.close()
        session.close()
        _stop(fleet)
    window, busy, ended = _window(results, count)
    out = {"agents": count, "evaluations": len(results), "wall_s": wall, "window_s": window, "busy_s": busy,
           "ended": ended, "compute_s": sum(r.compute_s for r in results) / len(results),
           "busy_cpu_s": (parts1["agents evaluating"] - parts0["agents evaluating"]) / len(results),
           "idle_share": machine[3] / max(1, sum(machine)), "steal_share": machine[7] / max(1, sum(machine)),
           "cpu_s": sum(parts1.values()) - sum(parts0.values()),
           "cpu_parts_ms": {k: (parts1[k] - parts0[k]) * 1e3 / len(results) for k in PARTS},
           "cpu_threads_ms": {k: (v - threads0.get(k, 0.0)) * 1e3 / len(results) for k, v in threads1.items()},
           "counters": dict(dispatcher.counters)}
    if prof:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(25)
        out["profile"] = s.getvalue()
    return out


def run_table(counts: list[int], duration_s: float, per_agent: int, linked: bool, profile: bool) -> tuple:
    """(rows, the in-process evaluation CPU s, the lone agent's runs) of one table: the counts
    behind one router (and the largest behind two linked ones), a lone agent before and after each."""
    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp)
        rows: list[dict] = []
        p1, p2 = free_tcp_port(), free_tcp_port()
        e1, e2 = f"tcp/127.0.0.1:{p1}", f"tcp/127.0.0.1:{p2}"
        routers = [_dyret(logs / "router1.log", "router", "--listen", e1, "--no-multicast-scouting")]
        try:
            _wait_port(p1)
            if linked:
                routers.append(_dyret(logs / "router2.log", "router", "--listen", e2, "--connect", e1,
                                      "--no-multicast-scouting"))
                _wait_port(p2)
            router_pids = [p.pid for p in routers]
            cpu1 = evaluation_cpu_s(duration_s)
            plan = [("one router", n, e1, e1) for n in counts]
            if linked:
                plan.append(("two linked routers", counts[-1], e2, e1))
            solo = [measure(1, e1, e1, duration_s, per_agent, logs, "solo-0", router_pids)]
            for k, (topology, n, agent_ep, opt_ep) in enumerate(plan):
                print(f"measuring {n} agent(s) behind {topology}, {duration_s:g} s walks...", file=sys.stderr,
                      flush=True)
                r = dict(solo[-1]) if (n == 1 and topology == "one router") else measure(
                    n, agent_ep, opt_ep, duration_s, per_agent, logs, f"{k}", router_pids,
                    profile=profile and n == counts[-1] and topology == "one router")
                solo.append(measure(1, e1, e1, duration_s, per_agent, logs, f"solo-{k + 1}", router_pids))
                r["topology"] = topology
                r["t1"] = (solo[-2]["compute_s"] + solo[-1]["compute_s"]) / 2  # before and after this count
                rows.append(r)
        finally:
            for p in reversed(routers):
                _stop(p)
    return rows, cpu1, solo


def print_table(rows: list[dict], cpu1: float, solo: list[dict], duration_s: float, verbose: bool) -> dict:
    """Print one table and where its CPU goes; returns the row P9 is read from (32 agents, one router)."""
    cores = os.cpu_count() or 1
    t1s = [r["compute_s"] * 1e3 for r in solo]
    print(f"cores: {cores}; one evaluation ({duration_s:g} s simulated): {cpu1 * 1e3:.1f} ms CPU in-process "
          f"(no bus); T1 on a lone agent between the counts: {', '.join(f'{t:.1f}' for t in t1s)} ms; "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'topology':<19}{'agents':>6}{'evals':>6}{'window s':>9}{'busy ms':>8}{'evals/s':>8}{'ideal/s':>8}"
          f"{'ratio':>7}{'overhead ms':>12}{'T1 ms':>6}{'T1 ratio':>9}{'T1 overhead':>12}{'agent idle ms':>14}"
          f"{'cpu ms/eval':>12}{'extra cpu ms':>13}{'idle %':>7}{'steal %':>8}")
    for r in rows:
        n = r["agents"]
        rate = r["ended"] / r["window_s"] if r["window_s"] > 0 else float("nan")
        t1, busy = r["t1"], r["busy_cpu_s"]
        ideal = min(n, cores) / busy  # every core evaluating all the time, at this run's speed
        cpu_per_eval = r["cpu_s"] / r["evaluations"]  # agents + routers + optimizer, per evaluation
        r.update(rate=rate, ratio=rate / ideal, overhead_ms=(min(n, cores) / rate - busy) * 1e3,
                 t1_ratio=rate * t1 / min(n, cores), t1_overhead_ms=(min(n, cores) / rate - t1) * 1e3,
                 idle_ms=(n * r["window_s"] - r["busy_s"]) / max(1, r["ended"]) * 1e3,
                 extra_ms=(cpu_per_eval - cpu1) * 1e3)
        print(f"{r['topology']:<19}{n:>6}{r['evaluations']:>6}{r['window_s']:>9.2f}{busy * 1e3:>8.1f}{rate:>8.1f}"
              f"{ideal:>8.1f}{r['ratio']:>7.3f}{r['overhead_ms']:>12.2f}{t1 * 1e3:>6.1f}{r['t1_ratio']:>9.3f}"
              f"{r['t1_overhead_ms']:>12.2f}{r['idle_ms']:>14.2f}{cpu_per_eval * 1e3:>12.1f}"
              f"{r['extra_ms']:>13.2f}{r['idle_share'] * 100:>7.1f}"
              f"{r['steal_share'] * 100:>8.1f}", flush=True)
        if verbose:
            print("   dispatcher counters:", r["counters"])
            top = sorted(r["cpu_threads_ms"].items(), key=lambda kv: -kv[1])
            print("   CPU ms per evaluation by thread:", ", ".join(f"{k} {v:.2f}" for k, v in top if v >= 0.01))
        if "profile" in r:
            print(r["profile"])
    # Where the CPU goes: what P9's overhead is made of, against what the target allows
    print(f"where the CPU goes, ms per evaluation (and % of the agents' evaluating CPU); P9 allows "
          f"{1 / TARGET_RATIO - 1:.0%} beside the evaluation:")
    widths = {p: max(len(p), 10) + 2 for p in (*PARTS, "beside the evaluation")}
    print(f"{'topology':<19}{'agents':>6}" + "".join(f"{p:>{w}}" for p, w in widths.items()))
    for r in rows:
        parts = r["cpu_parts_ms"]
        busy_ms = parts["agents evaluating"]
        beside = sum(parts.values()) - busy_ms
        r["beside_share"] = beside / busy_ms
        cells = {**{k: f"{v:.2f} ({v / busy_ms:.0%})" for k, v in parts.items()},
                 "agents evaluating": f"{busy_ms:.2f}", "beside the evaluation": f"{beside:.2f} ({beside / busy_ms:.0%})"}
        print(f"{r['topology']:<19}{r['agents']:>6}" + "".join(f"{cells[p]:>{w}}" for p, w in widths.items()))
    return next((r for r in rows if r["topology"] == "one router" and r["agents"] == 32),
                next(r for r in reversed(rows) if r["topology"] == "one router"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", default="1,2,4,8,16,32")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated seconds per evaluation")
    ap.add_argument("--per-agent", type=int, default=16, help="timed evaluations per agent (at least 96 in all)")
    ap.add_argument("--long-counts", default="32", help="the counts of the second table, with long walks")
    ap.add_argument("--long-duration", type=float, default=m.EvaluationLimits().duration_s,
                    help="simulated seconds per evaluation of the second table (the default walk)")
    ap.add_argument("--long-per-agent", type=int, default=10,
                    help="timed evaluations per agent of the second table (3 left a steady window of about 3 s "
                         "at 32 agents: mostly its edges)")
    ap.add_argument("--no-linked", action="store_true", help="skip the two linked routers")
    ap.add_argument("-v", "--verbose", action="store_true",
                    help="print the dispatcher's counters and the CPU per kind of thread for each count")
    ap.add_argument("--profile", action="store_true", help="print a profile of the dispatcher at the largest count")
    ap.add_argument("--agent-args", default="", help="extra `dyret sim` options, e.g. '--telemetry-every 25'")
    ap.add_argument("--quick", action="store_true", help="a smoke-test size (seconds): 2 agents behind one router, "
                    "8 evaluations of 0.5 s, then 8 of 1 s")
    a = ap.parse_args()
    if a.quick:
        a.counts, a.duration, a.per_agent, a.no_linked, MIN_EVALS[0] = "2", 0.5, 4, True, 8
        a.long_counts, a.long_duration, a.long_per_agent = "2", 1.0, 4
    AGENT_ARGS[:] = a.agent_args.split()
    counts = sorted({int(c) for c in a.counts.split(",")})
    long_counts = sorted({int(c) for c in a.long_counts.split(",")})
    short = run_table(counts, a.duration, a.per_agent, not a.no_linked, a.profile)
    long = run_table(long_counts, a.long_duration, a.long_per_agent, False, False)
    print(f"--- {a.duration:g} s walks (dispatch costs show) ---")
    top = print_table(*short, a.duration, a.verbose)
    print(f"--- {a.long_duration:g} s walks (the walks a user runs; P9 is judged here) ---")
    top_long = print_table(*long, a.long_duration, a.verbose)
    print("busy ms: the agents' evaluating CPU per evaluation in this run; ratio, overhead ms: against it; "
          "T1 ratio, T1 overhead: against a lone agent's evaluation time, measured before and after; agent idle "
          "ms: an agent's wall time between evaluations; extra cpu ms: CPU of agents, routers and optimizer per "
          "evaluation beyond the evaluation's own in-process CPU; idle %, steal %: of the machine's CPU time during "
          "the run, idle, and taken by the hypervisor (wall time in which no process here ran)")
    print(f"targets (P9): overhead <= {TARGET_OVERHEAD_MS:g} ms per evaluation at 32 agents, throughput >= "
          f"{TARGET_RATIO:g} of the cores' ideal ({a.long_duration:g} s walks); extra cpu <= "
          f"{TARGET_EXTRA_CPU_MS:g} ms per evaluation")
    print(f"overhead_ms_at_32={top['overhead_ms']:.2f} throughput_ratio_at_32={top['ratio']:.3f} "
          f"t1_overhead_ms_at_32={top['t1_overhead_ms']:.2f} t1_ratio_at_32={top['t1_ratio']:.3f} "
          f"extra_cpu_ms_at_32={top['extra_ms']:.2f} busy_ms={top['busy_cpu_s'] * 1e3:.2f} t1_ms={top['t1'] * 1e3:.2f} "
          f"beside_share_at_32={top['beside_share']:.3f} throughput_ratio_at_32_10s={top_long['ratio']:.3f} "
          f"overhead_ms_at_32_10s={top_long['overhead_ms']:.2f} extra_cpu_ms_at_32_10s={top_long['extra_ms']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
