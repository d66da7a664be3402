"""Benchmark of many walks in one process (sim_agent.batch on threads). Last line:

    batch_ratio=<x> serial_s=<a> threaded_s=<b> raw_ratio=<r>

batch_ratio: wall time of --walks evaluations (mid genome on --surface, seeds 0.., the default
limits: 10 s walks) on --threads threads of one process / the same evaluations one after another
in it (target at most 0.55 with 2 threads on 2 cores). The results are checked equal. Best of
--repeats, interleaved, to shed noise from other load. For reference, raw_ratio: the same ratio for
the walks' physics alone (mj_step of as many steps as each walk took, on its thread's own MjData, the
GIL released throughout): what the machine allows now (on a loaded machine the threads do not get a
core each, and neither figure reaches 0.5).

Usage: python benchmarks/bench_batch.py [--walks 64] [--threads 2] [--surface A] [--repeats 2] [--quick]
"""

from __future__ import annotations

import argparse
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from common.gait import gait_for
from common.messages import EvaluationLimits
from common.parameters import mid_parameters
from sim_agent import batch, model, runner, surfaces


def raw_physics(surface: str, steps: list[int], threads: int) -> float:
    """Wall time of mj_step(nstep=n) for each n of steps from the mid genome's start pose, standing,
    on `threads` threads, each with its own MjData."""
    sim = model.build(surfaces.BUILTIN[surface])
    gait = gait_for(mid_parameters())
    start, _ = runner.joint_goals(gait, 1.0)
    local = threading.local()

    def one(n: int) -> None:
        d = getattr(local, "d", None)
        if d is None:
            d = local.d = mujoco.MjData(sim.model)
        runner.reset(sim, d, gait, start, np.random.default_rng(0))
        mujoco.mj_step(sim.model, d, nstep=n)

    t = time.perf_counter()
    if threads == 1:
        for n in steps:
            one(n)
    else:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(one, steps))
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--walks", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--surface", default="A")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="a smoke run: 8 walks of 1 s, once")
    a = ap.parse_args()
    limits = EvaluationLimits()
    walks, repeats = a.walks, a.repeats
    if a.quick:
        walks, repeats, limits = 8, 1, EvaluationLimits(duration_s=1.0)
    tasks = [batch.Task(surfaces.BUILTIN[a.surface], mid_parameters(), (seed,), limits.distance_m, limits.duration_s)
             for seed in range(walks)]
    best = {1: float("inf"), a.threads: float("inf")}
    results = {}
    with batch.Evaluator() as one, batch.Evaluator(threads=a.threads) as many:
        one.run(tasks[:1])  # first-call costs (compiling the model)
        for _ in range(repeats):
            for n, ev in ((1, one), (a.threads, many)):
                t = time.perf_counter()
                results[n] = ev.run(tasks)
                best[n] = min(best[n], time.perf_counter() - t)
    if results[1] != results[a.threads]:
        raise SystemExit("the threaded results differ from the serial ones")
    serial, threaded = best[1], best[a.threads]
    steps = [runner.evaluate(model.build(surfaces.BUILTIN[a.surface]), mid_parameters(), limits=limits,
                             seed=0).sim_steps] * walks  # about each walk's
    raw = {1: float("inf"), a.threads: float("inf")}
    for _ in range(repeats):
        for n in raw:
            raw[n] = min(raw[n], raw_physics(a.surface, steps, n))
    print(f"{walks} walks on surface {a.surface}: one after another {serial:.2f} s, on {a.threads} threads "
          f"{threaded:.2f} s; their physics alone (raw mj_step) {raw[1]:.2f} s and {raw[a.threads]:.2f} s")
    print(f"batch_ratio={threaded / serial:.3f} serial_s={serial:.3f} threaded_s={threaded:.3f} "
          f"raw_ratio={raw[a.threads] / raw[1]:.3f}")


if __name__ == "__main__":
    main()
