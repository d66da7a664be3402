"""Benchmark of the simulation agent's evaluation core (issue 3). Last line:

    overhead_ratio=<x> realtime_factor=<y> scaling=<z>

P1 overhead_ratio: wall time of one evaluation (mid genome, surface A: plan, reset, settle, walk,
   noise, fitness and traces included) / wall time of raw mj_step of the same model for the same
   N steps from the same start state with the same servo goals (mj_step(nstep=settle), then one
   mj_step(nstep=10) per 50 Hz goal: the physics the evaluation has to do). Target <= 1.05 (the
   walk is rolled out: issue 31; 1.10 before). For reference it also prints raw mj_step(nstep=N) of
   the robot standing still (fewer impacts, so cheaper physics than walking), and the ratio against
   raw mj_step of the evaluation's own walk: its own model (randomized for seed 0,
   randomize.instantiate), start state (placement jitter, start-pose error) and servo latency, so the
   very physics the evaluation steps (another model or start makes other contacts, which cost up to
   20% more or less on the textured surfaces): the evaluation's overhead alone.
P2 realtime_factor: simulated seconds per wall second of that evaluation on one core (target >= 100;
   50 before issue 31).
P3 scaling: throughput of os.cpu_count() evaluating processes / (cpu_count x one process's
   throughput) (target >= 0.9). Best of several repeats each, to shed noise from other load.
P8: resident and peak memory of a `dyret sim` agent process after --rss-evals evaluations submitted
   over a real zenoh session (target <= 300 MB).

With --cpu-time, P1 and P2 time the calling thread's CPU time (time.thread_time) instead of wall
time: the evaluation and the raw loops all run on that thread, so on a machine loaded by others the
waits for a core are left out (the caches they share are not).

Usage: python benchmarks/bench_sim.py [--surface A] [--repeats 5] [--evals 6] [--quick] [--cpu-time]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from typing import Callable


def _one_eval(surface: str, seed: int):
    from common.parameters import mid_parameters
    from sim_agent import model, runner, surfaces

    sim = model.build(surfaces.BUILTIN[surface])
    return runner.evaluate(sim, mid_parameters(), seed=seed)


def p1_p2(surface: str, repeats: int,
          clock: Callable[[], float] = time.perf_counter) -> tuple[float, float, float, float, float]:
    import mujoco
    import numpy as np

    from common.gait import gait_for
    from common.parameters import mid_parameters
    from sim_agent import model, runner, surfaces
    from sim_agent.randomize import instantiate

    sim = model.build(surfaces.BUILTIN[surface])
    steps = _one_eval(surface, 0).sim_steps  # also warms up caches and first-call costs
    gait = gait_for(mid_parameters())
    start, goals = runner.joint_goals(gait, 10.0)
    settle = int(round(runner.RunConfig().settle_s / model.TIMESTEP_S))
    per_tick = runner.STEPS_PER_SAMPLE * runner.SAMPLES_PER_TICK
    n_ticks = (steps - settle) // per_tick
    m, d = sim.model, mujoco.MjData(sim.model)
    inst = instantiate(sim, 0)  # the evaluation's own physics (seed 0)
    lat = inst.latency_steps

    def raw(r: int) -> float:
        runner.reset(sim, d, gait, start, np.random.default_rng(r))
        t = clock()
        mujoco.mj_step(m, d, nstep=settle)
        for k in range(n_ticks):
            d.ctrl[:12] = goals[k]
            mujoco.mj_step(m, d, nstep=per_tick)
        return clock() - t

    def own_walk() -> float:
        """The evaluation's walk as runner.evaluate steps it, as plain mj_step calls."""
        om = inst.sim.model
        od = mujoco.MjData(om)
        runner.reset(inst.sim, od, gait, start, np.random.default_rng(0), pose_error_rad=inst.start_offset_rad)
        t = clock()
        mujoco.mj_step(om, od, nstep=settle)
        for k in range(n_ticks):
            if lat:
                mujoco.mj_step(om, od, nstep=lat)
            od.ctrl[:12] = goals[k]
            mujoco.mj_step(om, od, nstep=per_tick - lat)
        return clock() - t

    best_eval = best_raw = best_own = best_stand = float("inf")
    for r in range(repeats):  # interleaved, so background load hits both sides alike
        t = clock()
        _one_eval(surface, 0)
        best_eval = min(best_eval, clock() - t)
        best_raw = min(best_raw, raw(r))
        best_own = min(best_own, own_walk())
        runner.reset(sim, d, gait, start, np.random.default_rng(r))
        t = clock()
        mujoco.mj_step(m, d, nstep=steps)
        best_stand = min(best_stand, clock() - t)
    print(f"raw mj_step of the robot standing for the same {steps} steps: {best_stand * 1e3:.1f} ms")
    sim_s = steps * model.TIMESTEP_S
    return best_eval / best_raw, sim_s / best_eval, best_eval, best_raw, best_eval / best_own


def _worker(args) -> float:
    surface, n, seed0 = args
    t = time.perf_counter()
    for i in range(n):
        _one_eval(surface, seed0 + i)
    return time.perf_counter() - t


def _raw_worker(args) -> float:
    """The machine's own scaling: raw mj_step replaying the walk's servo goals (the same physics as
    an evaluation, without our controller, sensors or fitness) `repeats` times (reference)."""
    import mujoco
    import numpy as np

    from common.gait import gait_for
    from common.parameters import mid_parameters
    from sim_agent import model, runner, surfaces

    surface, repeats = args
    sim = model.build(surfaces.BUILTIN[surface])
    gait = gait_for(mid_parameters())
    start, goals = runner.joint_goals(gait, 10.0)
    per_tick = runner.STEPS_PER_SAMPLE * runner.SAMPLES_PER_TICK
    m, d = sim.model, mujoco.MjData(sim.model)
    t = time.perf_counter()
    for r in range(repeats):
        runner.reset(sim, d, gait, start, np.random.default_rng(r))
        for k in range(len(goals)):
            d.ctrl[:12] = goals[k]
            mujoco.mj_step(m, d, nstep=per_tick)
    return time.perf_counter() - t


def raw_scaling(surface: str, repeats: int = 6) -> float:
    n = os.cpu_count() or 1
    with mp.get_context("spawn").Pool(n) as pool:
        pool.map(_raw_worker, [(surface, 1)] * n)
        one = repeats / pool.map(_raw_worker, [(surface, repeats)])[0]
        many = sum(repeats / t for t in pool.map(_raw_worker, [(surface, repeats)] * n))
    return many / (n * one)


def p3(surface: str, evals: int) -> float:
    n = os.cpu_count() or 1
    ctx = mp.get_context("spawn")
    with ctx.Pool(n) as pool:
        pool.map(_worker, [(surface, 1, 0)] * n)  # warm up every process
        t = time.perf_counter()
        pool.map(_worker, [(surface, evals, 0)])
        one = evals / (time.perf_counter() - t)
        t = time.perf_counter()
        pool.map(_worker, [(surface, evals, 100 * k) for k in range(n)])
        many = n * evals / (time.perf_counter() - t)
    return many / (n * one)


def p8_agent_rss(evals: int, ack: bool = True) -> tuple[float, float]:
    """RSS and peak RSS (MB) of a `dyret sim` agent process after `evals` evaluations over the bus,
    each result acknowledged (ack=True) or all kept by the agent, traces included (ack=False)."""
    import subprocess
    import sys

    from common import keys
    from common import messages as m
    from common.edge.bus import BusOptions, free_tcp_port, open_session, request
    from common.parameters import mid_parameters

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "dyret.cli", "sim", "--id", "bench-rss", "--listen", endpoint,
                             "--no-multicast-scouting"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    session = open_session(BusOptions(mode="peer", connect=[endpoint], multicast_scouting=False))
    try:
        for k in range(evals):
            eid = f"rss-{k}"
            req = m.EvaluationRequest(eval_id=eid, run_id="bench", individual_id=f"i{k}",
                                      parameters=mid_parameters(), seed=k)
            request(session, keys.eval_submit("bench-rss"), req, m.SubmitReply, 30.0)
            while request(session, keys.eval_result("bench-rss", eid), None, m.ResultReply, 30.0).state != "done":
                time.sleep(0.05)
            if ack:  # as the optimizer does once it has committed the result
                request(session, keys.eval_result("bench-rss", eid), m.ResultQuery(ack=True), m.ResultReply, 30.0)
        fields = {}
        with open(f"/proc/{proc.pid}/status") as f:
            for line in f:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    fields[line.split(":")[0]] = int(line.split()[1]) / 1024
        return fields["VmRSS"], fields["VmHWM"]
    finally:
        session.close()
        proc.terminate()
        proc.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--surface", default="A")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--evals", type=int, default=6, help="evaluations per process for P3")
    ap.add_argument("--rss-evals", type=int, default=20, help="evaluations of the agent whose memory P8 reads")
    ap.add_argument("--quick", action="store_true", help="a smoke-test size (seconds): one repeat, one evaluation per process, 2 for P8")
    ap.add_argument("--cpu-time", action="store_true", help="P1 and P2 in this thread's CPU time, not wall time")
    a = ap.parse_args()
    if a.quick:
        a.repeats, a.evals, a.rss_evals = 1, 1, 2
    clock = time.thread_time if a.cpu_time else time.perf_counter
    ratio, rtf, t_eval, t_raw, own_ratio = p1_p2(a.surface, a.repeats, clock)
    if a.cpu_time:
        print("P1 and P2 in CPU time of this thread")
    print(f"P1: evaluation {t_eval * 1e3:.1f} ms vs raw mj_step {t_raw * 1e3:.1f} ms ({own_ratio:.3f} against raw "
          f"mj_step of the evaluation's own walk: its model, start and latency)")
    print(f"P2: {rtf:.0f}x real time on one core")
    scaling = p3(a.surface, a.evals)
    print(f"P3: {os.cpu_count()} processes at {scaling:.2f} of linear scaling")
    raw = raw_scaling(a.surface)
    print(f"reference: raw mj_step in {os.cpu_count()} processes scales at {raw:.2f} on this machine "
          f"(so agents reach {scaling / raw:.2f} of what the machine allows)")
    rss, peak = p8_agent_rss(a.rss_evals)
    print(f"P8: `dyret sim` agent after {a.rss_evals} acknowledged evaluations over the bus: RSS {rss:.0f} MB, "
          f"peak {peak:.0f} MB (target <= 300 MB: ratio {peak / 300:.2f}x)")
    rss, peak = p8_agent_rss(a.rss_evals, ack=False)
    print(f"    the same with every result kept unacknowledged (an optimizer gone away): peak {peak:.0f} MB")
    print(f"overhead_ratio={ratio:.3f} realtime_factor={rtf:.1f} scaling={scaling:.2f} "
          f"overhead_ratio_own_walk={own_ratio:.3f}")


if __name__ == "__main__":
    main()
