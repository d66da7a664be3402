"""P4 and P7: the wall time of `dyret evolve` against the ideal, and the optimizer's own time.

Runs a full evolution (default 8 x 32 = 256 evaluations) with one simulation agent per core, then
reads the run store: ideal = sum of the agents' compute time per evaluation / cores. Prints
  wall_ratio=<process wall / ideal> run_ratio=<first submission..last result / ideal>
  optimizer_ms_per_generation=<median ask + tell + store>
With --objectives speed,stability,cot the run also minimises the cost of transport (three
objectives: NSGA-II, state and hypervolume in 3-D).
Usage: python benchmarks/bench_evolve.py [--population 8] [--generations 32] [--agents N] [--objectives LIST] [--quick]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import run_defaults as defaults


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--population", type=int, default=defaults.POPULATION)
    ap.add_argument("--generations", type=int, default=defaults.GENERATIONS)
    ap.add_argument("--agents", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=defaults.SEED)
    ap.add_argument("--objectives", default="speed,stability", help="the run's objectives (dyret evolve --objectives)")
    ap.add_argument("--quick", action="store_true", help="a smoke-test size (seconds): 4 x 2 evaluations on one agent")
    a = ap.parse_args()
    if a.quick:
        a.population, a.generations, a.agents = 4, 2, 1

    from optimizer_agent.store import COUNTING_STATUSES, RunStore

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "bench"
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "dyret.cli", "evolve", "--population", str(a.population),
                            "--generations", str(a.generations), "--agents", str(a.agents), "--seed", str(a.seed),
                            "--objectives", a.objectives, "--out", str(run_dir), "--no-rrd", "--no-report"],
                           capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            print(p.stdout, p.stderr, file=sys.stderr)
            return 1
        with RunStore.open(run_dir, readonly=True) as store:
            evals = store.evaluations(statuses=COUNTING_STATUSES)
        compute = sum(e["compute_s"] for e in evals)
        cores = min(a.agents, os.cpu_count() or 1)
        ideal = compute / cores
        first = min(e["started_at"] for e in evals)
        last = max(e["started_at"] + e["compute_s"] for e in evals)
        match = re.search(r"median ([0-9.]+) ms wall, ([0-9.]+) ms CPU", p.stderr)
        opt_ms, opt_cpu_ms = (float(match.group(1)), float(match.group(2))) if match else (float("nan"),) * 2
    print(f"evaluations: {len(evals)}, agents: {a.agents}, cores: {cores}, objectives: {a.objectives}")
    print(f"sum of evaluation compute: {compute:.1f} s, ideal wall: {ideal:.1f} s")
    print(f"process wall (agent start-up included): {wall:.1f} s; run wall (first submit to last result): {last - first:.1f} s")
    print(f"P4 target <= 1.2; P7 target <= 10 ms")
    print(f"optimizer per generation: {opt_ms:.1f} ms wall (sharing the cores with the agents), {opt_cpu_ms:.1f} ms CPU")
    print(f"wall_ratio={wall / ideal:.3f} run_ratio={(last - first) / ideal:.3f} "
          f"optimizer_ms_per_generation={opt_ms:.1f} optimizer_cpu_ms_per_generation={opt_cpu_ms:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
