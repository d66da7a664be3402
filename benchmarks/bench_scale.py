"""P9: dispatch at scale. Simulation agents behind one `dyret router` (and behind a second router
linked to the first, as across machines), 1, 2, 4, 8, 16 and 32 of them (`dyret sim --count N`),
fed by the bus Dispatcher with short evaluations (the request's duration limit) so that dispatch
costs show. All on loopback.

For each count, over the steady window (from the moment every agent has started its first timed
evaluation to the moment the first agent runs out of work):
  idle ms       = (agents x window - the agents' busy time in it) / evaluations in it: the wall time
                  an agent waits for the dispatcher, per evaluation (the overhead)
  evals/s       = throughput in the window; wall ratio = that / (min(agents, cores) / one lone agent's
                  evaluation time): on an idle machine, the throughput against the cores' ideal
  cpu ratio     = one evaluation's own CPU time (measured here, no bus) / the CPU time of all our
                  processes (agents, routers, this optimizer) per evaluation: the throughput against
                  the ideal for the CPU we got (less sensitive to other load on a shared machine than the wall
                  ratio, though contention still inflates CPU time per evaluation)
Last line: overhead_ms_at_32=X throughput_ratio_at_32=Y (targets <= 2 ms and >= 0.9; Y is the cpu
ratio), then the extra CPU per evaluation and the wall ratio.
Usage: python benchmarks/bench_scale.py [--counts 1,2,4,8,16,32] [--duration 1.0] [--per-agent 8]
       [--no-linked] [--profile]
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
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import messages as m  # noqa: E402
from common.bus import BusOptions, free_tcp_port, open_session  # noqa: E402
from common.parameters import mid_parameters  # noqa: E402
from optimizer_agent.dispatcher import Dispatcher, Job  # noqa: E402


AGENT_ARGS: list[str] = []  # extra `dyret sim` options (--agent-args)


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


def _cpu_s(pids) -> float:
    """User + system CPU seconds of these processes so far (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except FileNotFoundError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / tick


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
    return [Job(m.EvaluationRequest(sender="bench", eval_id=f"bench-{tag}-e{k:05d}", run_id=f"bench-{tag}",
                                    individual_id=f"g000-i{k:05d}", parameters=params, surface="A",
                                    limits=limits, seed=k)) for k in range(n)]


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
        jobs = _jobs(tag, max(48, per_agent * count), duration_s)
        prof = cProfile.Profile() if profile else None
        ours = [os.getpid(), fleet.pid, *routers, *_children(fleet.pid)]
        cpu0 = _cpu_s(ours)
        parts0 = {"optimizer": _cpu_s([os.getpid()]), "routers": _cpu_s(routers),
                  "agents": _cpu_s([fleet.pid, *_children(fleet.pid)])}
        t0, c0 = time.perf_counter(), time.thread_time()
        if prof:
            prof.enable()
        dispatcher.run(jobs, lambda job, r: results.append(r))
        if prof:
            prof.disable()
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        used = _cpu_s(ours) - cpu0
        parts = {"optimizer": _cpu_s([os.getpid()]), "routers": _cpu_s(routers),
                 "agents": _cpu_s([fleet.pid, *_children(fleet.pid)])}
    finally:
        dispatcher.close()
        session.close()
        _stop(fleet)
    window, busy, ended = _window(results, count)
    out = {"agents": count, "evaluations": len(results), "wall_s": wall, "window_s": window, "busy_s": busy,
           "ended": ended, "compute_s": sum(r.compute_s for r in results) / len(results),
           "loop_cpu_ms": cpu * 1e3 / len(results), "cpu_s": used, "cpu_parts_ms": {k: (parts[k] - parts0[k]) * 1e3 / len(results) for k in parts},
           "counters": dict(dispatcher.counters)}
    if prof:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(25)
        out["profile"] = s.getvalue()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", default="1,2,4,8,16,32")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated seconds per evaluation")
    ap.add_argument("--per-agent", type=int, default=8, help="timed evaluations per agent (at least 48 in all)")
    ap.add_argument("--no-linked", action="store_true", help="skip the two linked routers")
    ap.add_argument("-v", "--verbose", action="store_true", help="print where the CPU goes, per process kind")
    ap.add_argument("--profile", action="store_true", help="print a profile of the dispatcher at the largest count")
    ap.add_argument("--agent-args", default="", help="extra `dyret sim` options, e.g. '--telemetry-every 25'")
    a = ap.parse_args()
    AGENT_ARGS[:] = a.agent_args.split()
    counts = sorted({int(c) for c in a.counts.split(",")})
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp)
        rows: list[dict] = []
        p1, p2 = free_tcp_port(), free_tcp_port()
        e1, e2 = f"tcp/127.0.0.1:{p1}", f"tcp/127.0.0.1:{p2}"
        routers = [_dyret(logs / "router1.log", "router", "--listen", e1, "--no-multicast-scouting")]
        try:
            _wait_port(p1)
            if not a.no_linked:
                routers.append(_dyret(logs / "router2.log", "router", "--listen", e2, "--connect", e1,
                                      "--no-multicast-scouting"))
                _wait_port(p2)
            cpu1 = evaluation_cpu_s(a.duration)
            single = measure(1, e1, e1, a.duration, a.per_agent, logs, "solo", [p.pid for p in routers])
            c1 = single["compute_s"]
            print(f"cores: {cores}; one evaluation ({a.duration:g} s simulated): {cpu1 * 1e3:.1f} ms CPU alone "
                  f"(no bus), {c1 * 1e3:.1f} ms wall on a lone agent; load average {os.getloadavg()[0]:.1f}")
            print(f"{'topology':<19}{'agents':>6}{'evals':>6}{'window s':>9}{'idle ms':>9}{'evals/s':>8}"
                  f"{'ideal/s':>8}{'wall ratio':>11}{'cpu ms/eval':>12}{'extra cpu ms':>13}{'cpu ratio':>10}"
                  f"{'loop cpu ms':>12}")
            plan = [("one router", n, e1, e1) for n in counts]
            if not a.no_linked:
                plan.append(("two linked routers", counts[-1], e2, e1))
            for k, (topology, n, agent_ep, opt_ep) in enumerate(plan):
                r = single if (n == 1 and topology == "one router") else measure(
                    n, agent_ep, opt_ep, a.duration, a.per_agent, logs, f"{k}", [p.pid for p in routers],
                    profile=a.profile and n == counts[-1] and topology == "one router")
                idle_ms = (n * r["window_s"] - r["busy_s"]) / max(1, r["ended"]) * 1e3
                rate = r["ended"] / r["window_s"] if r["window_s"] > 0 else float("nan")
                ideal = min(n, cores) / c1
                cpu_per_eval = r["cpu_s"] / r["evaluations"]  # agents + routers + optimizer, per evaluation
                extra_ms = (cpu_per_eval - cpu1) * 1e3  # what dispatch, bus and edges add to an evaluation
                cpu_ratio = cpu1 / cpu_per_eval  # throughput / ideal for the CPU our processes got
                r.update(topology=topology, idle_ms=idle_ms, rate=rate, ratio=rate / ideal, extra_ms=extra_ms,
                         cpu_ratio=cpu_ratio)
                rows.append(r)
                print(f"{topology:<19}{n:>6}{r['evaluations']:>6}{r['window_s']:>9.2f}{idle_ms:>9.2f}{rate:>8.1f}"
                      f"{ideal:>8.1f}{rate / ideal:>11.3f}{cpu_per_eval * 1e3:>12.1f}{extra_ms:>13.2f}"
                      f"{cpu_ratio:>10.3f}{r['loop_cpu_ms']:>12.2f}", flush=True)
                if a.verbose:
                    print("   cpu ms per evaluation:", {k: round(v, 1) for k, v in r["cpu_parts_ms"].items()},
                          r["counters"])
                if "profile" in r:
                    print(r["profile"])
        finally:
            for p in reversed(routers):
                _stop(p)
    print("idle ms: an agent's wall time waiting for work, per evaluation; extra cpu ms: CPU of agents, routers "
          "and optimizer per evaluation beyond the evaluation's own; cpu ratio: throughput against the ideal "
          "for the CPU our processes got (less sensitive to other load; on an idle machine the two ratios agree)")
    print("targets (P9): overhead <= 2 ms per evaluation at 32 agents, throughput >= 0.9 of ideal")
    top = next((r for r in rows if r["topology"] == "one router" and r["agents"] == 32), rows[-1])
    print(f"overhead_ms_at_32={top['idle_ms']:.2f} throughput_ratio_at_32={top['cpu_ratio']:.3f} "
          f"extra_cpu_ms_at_32={top['extra_ms']:.2f} wall_ratio_at_32={top['ratio']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
