"""P9: dispatch at scale. Simulation agents behind one `dyret router` (and behind a second router
linked to the first, as across machines), 1, 2, 4, 8, 16 and 32 of them (`dyret sim --count N`),
fed by the bus Dispatcher with short evaluations (the request's duration limit) so that dispatch
costs show. All on loopback.

For each count, over the steady window (from the moment every agent has started its first timed
evaluation to the moment the first agent runs out of work):
  overhead_ms   = (agents x window - the agents' busy time in it) / evaluations in it: the wall time
                  an agent waits for the dispatcher, per evaluation
  throughput    = evaluations per second in the window
  ratio         = throughput / ideal, ideal = min(agents, cores) / (one evaluation's compute time,
                  measured with one agent alone in the same run)
Last line: overhead_ms_at_32=X throughput_ratio_at_32=Y (targets <= 2 ms and >= 0.9).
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
            logs: Path, tag: str, profile: bool = False) -> dict:
    fleet = _dyret(logs / f"fleet-{tag}.log", "sim", "--count", str(count), "--id-prefix", f"b{tag}",
                   "--connect", agent_endpoint, "--mode", "client", "--no-multicast-scouting")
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
        t0, c0 = time.perf_counter(), time.thread_time()
        if prof:
            prof.enable()
        dispatcher.run(jobs, lambda job, r: results.append(r))
        if prof:
            prof.disable()
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    finally:
        dispatcher.close()
        session.close()
        _stop(fleet)
    window, busy, ended = _window(results, count)
    out = {"agents": count, "evaluations": len(results), "wall_s": wall, "window_s": window, "busy_s": busy,
           "ended": ended, "compute_s": sum(r.compute_s for r in results) / len(results),
           "loop_cpu_ms": cpu * 1e3 / len(results), "counters": dict(dispatcher.counters)}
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
    ap.add_argument("--profile", action="store_true", help="print a profile of the dispatcher at the largest count")
    a = ap.parse_args()
    counts = sorted({int(c) for c in a.counts.split(",")})
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp)
        p1, p2 = free_tcp_port(), free_tcp_port()
        e1, e2 = f"tcp/127.0.0.1:{p1}", f"tcp/127.0.0.1:{p2}"
        routers = [_dyret(logs / "router1.log", "router", "--listen", e1, "--no-multicast-scouting")]
        try:
            _wait_port(p1)
            if not a.no_linked:
                routers.append(_dyret(logs / "router2.log", "router", "--listen", e2, "--connect", e1,
                                      "--no-multicast-scouting"))
                _wait_port(p2)
            single = measure(1, e1, e1, a.duration, a.per_agent, logs, "solo")
            c1 = single["compute_s"]
            print(f"cores: {cores}; one evaluation ({a.duration:g} s simulated): {c1 * 1e3:.1f} ms compute, "
                  f"alone on the machine; ideal = min(agents, cores) / that")
            print(f"{'topology':<18}{'agents':>7}{'evals':>7}{'window s':>10}{'overhead ms':>13}"
                  f"{'evals/s':>9}{'ideal/s':>9}{'ratio':>7}{'loop cpu ms':>13}")
            rows = []
            plan = [("one router", n, e1, e1) for n in counts]
            if not a.no_linked:
                plan.append(("two linked routers", counts[-1], e2, e1))
            for k, (topology, n, agent_ep, opt_ep) in enumerate(plan):
                r = single if (n == 1 and topology == "one router") else measure(
                    n, agent_ep, opt_ep, a.duration, a.per_agent, logs, f"{k}",
                    profile=a.profile and n == counts[-1] and topology == "one router")
                overhead_ms = (n * r["window_s"] - r["busy_s"]) / max(1, r["ended"]) * 1e3
                rate = r["ended"] / r["window_s"] if r["window_s"] > 0 else float("nan")
                ideal = min(n, cores) / c1
                r.update(topology=topology, overhead_ms=overhead_ms, rate=rate, ratio=rate / ideal)
                rows.append(r)
                print(f"{topology:<18}{n:>7}{r['evaluations']:>7}{r['window_s']:>10.2f}{overhead_ms:>13.2f}"
                      f"{rate:>9.1f}{ideal:>9.1f}{rate / ideal:>7.3f}{r['loop_cpu_ms']:>13.2f}", flush=True)
                if "profile" in r:
                    print(r["profile"])
        finally:
            for p in reversed(routers):
                _stop(p)
    print("targets (P9): overhead <= 2 ms per evaluation at 32 agents, throughput >= 0.9 of ideal")
    top = next((r for r in rows if r["topology"] == "one router" and r["agents"] == 32), rows[-1])
    print(f"overhead_ms_at_32={top['overhead_ms']:.2f} throughput_ratio_at_32={top['ratio']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
