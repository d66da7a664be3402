"""Issue 15's benchmark: `dyret adapt` from a terrain archive against NSGA-II from scratch, on surfaces
the archive never saw.

1. the archive: one `dyret evolve` run per surface A-D (--archive-population x --archive-generations),
   gathered by `dyret archive build`;
2. held-out surfaces (benchmarks/heldout_surfaces.toml: other parameters than A-D; the simulation's
   per-evaluation randomization on, as always);
3. on each, for each seed: `dyret adapt --budget MAX(--adapt-budgets)` (its hypervolume read after
   each budget: the same run's first 16, 32, 64 evaluations) and `dyret evolve` from scratch
   (--population x --generations; its hypervolume after --nsga-small and after all evaluations).

Prints one row per surface and budget, then the ratios adapt@B / NSGA-II@N (mean over seeds), and
writes benchmarks/out/bench_adapt.json and a figure of hypervolume against real evaluations
(--figure). The issue's goal: adapt@32 >= 0.95 x NSGA-II@256. Everything is real processes and
real MuJoCo; --quick runs a small version (minutes on two cores).

Usage: python benchmarks/bench_adapt.py [--quick] [--seeds 3] [--agents 2] [--figure FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import run_defaults as defaults
from optimizer_agent.store import RunStore

HERE = Path(__file__).resolve().parent
SURFACES = HERE / "heldout_surfaces.toml"


def dyret(*args) -> None:
    p = subprocess.run([sys.executable, "-m", "dyret.cli", *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"dyret {' '.join(map(str, args[:2]))} failed ({p.returncode}):\n{p.stdout[-2000:]}{p.stderr[-2000:]}")


def hv_curve(run_dir: Path) -> list[float]:
    """Hypervolume after each counting result, in commit order."""
    with RunStore.open(run_dir, readonly=True) as s:
        return [hv for _, hv in s.hypervolume_history()]


def at(curve: list[float], n: int) -> float:
    return curve[min(n, len(curve)) - 1] if curve else 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a small version: archive 8 x 4, NSGA-II 8 x 8, budgets 16/32")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--agents", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--archive-population", type=int, default=defaults.POPULATION)
    ap.add_argument("--archive-generations", type=int, default=defaults.GENERATIONS)
    ap.add_argument("--population", type=int, default=defaults.POPULATION)
    ap.add_argument("--generations", type=int, default=defaults.GENERATIONS)
    ap.add_argument("--nsga-small", type=int, default=32, help="NSGA-II's small budget (evaluations)")
    ap.add_argument("--adapt-budgets", default="16,32,64")
    ap.add_argument("--duration", type=float, default=defaults.DURATION_S, help="each walk's duration (s)")
    ap.add_argument("--heldout", default="E,F")
    ap.add_argument("--work", default=None, help="keep the runs here (default: a temporary directory)")
    ap.add_argument("--out", default=str(HERE / "out" / "bench_adapt.json"))
    ap.add_argument("--figure", default=None, help="write the hypervolume-against-evaluations figure here")
    a = ap.parse_args()
    if a.quick:
        a.archive_generations, a.generations, a.adapt_budgets = 4, 8, "16,32"
    budgets = [int(b) for b in a.adapt_budgets.split(",")]
    nsga_total = a.population * a.generations
    work = Path(a.work or tempfile.mkdtemp(prefix="bench-adapt-"))
    common = ["--agents", a.agents, "--duration", a.duration, "--no-report"]
    t0 = time.time()
    archive = work / "archive.sqlite"
    if not archive.exists():
        for s in "ABCD":
            dyret("evolve", "--surface", s, "--population", a.archive_population, "--generations",
                  a.archive_generations, "--seed", 100, "--out", work / "archive-runs" / s, "--no-rrd", *common)
        dyret("archive", "build", work / "archive-runs", "--out", archive)
    print(f"archive: {4 * a.archive_population * a.archive_generations} evaluations on A-D "
          f"({time.time() - t0:.0f} s)", flush=True)
    results: dict = {"config": vars(a), "surfaces": {}}
    for surface in a.heldout.split(","):
        rows = {"adapt": [], "nsga2": []}
        for seed in range(1, a.seeds + 1):
            ad, ev = work / f"adapt-{surface}-{seed}", work / f"nsga2-{surface}-{seed}"
            if not (ad / "run.sqlite").exists():
                dyret("adapt", "--archive", archive, "--surface", surface, "--surfaces-config", SURFACES,
                      "--budget", max(budgets), "--seed", seed, "--out", ad, *common)
            if not (ev / "run.sqlite").exists():
                dyret("evolve", "--surface", surface, "--surfaces-config", SURFACES, "--population", a.population,
                      "--generations", a.generations, "--seed", seed, "--out", ev, "--no-rrd", *common)
            rows["adapt"].append(hv_curve(ad))
            rows["nsga2"].append(hv_curve(ev))
        adapt = {b: float(np.mean([at(c, b) for c in rows["adapt"]])) for b in budgets}
        nsga = {n: float(np.mean([at(c, n) for c in rows["nsga2"]])) for n in (a.nsga_small, nsga_total)}
        results["surfaces"][surface] = {"adapt": adapt, "nsga2": nsga, "curves": rows}
        print(f"surface {surface}: " + ", ".join(f"adapt@{b} {v:.3f}" for b, v in adapt.items()) + ", "
              + ", ".join(f"nsga2@{n} {v:.3f}" for n, v in nsga.items()), flush=True)
        for b, v in adapt.items():
            print(f"  ratio adapt@{b}/nsga2@{nsga_total} = {v / nsga[nsga_total]:.3f}   "
                  f"adapt@{b}/nsga2@{a.nsga_small} = {v / nsga[a.nsga_small]:.3f}", flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(results, indent=1))
    if a.figure:
        figure(results, a.figure)
    print(f"total {time.time() - t0:.0f} s; results in {a.out}")
    return 0


def figure(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    surfaces = list(results["surfaces"])
    fig, axes = plt.subplots(1, len(surfaces), figsize=(5 * len(surfaces), 3.6), squeeze=False)
    for ax, s in zip(axes[0], surfaces):
        for method, colour in (("adapt", "tab:orange"), ("nsga2", "tab:blue")):
            curves = results["surfaces"][s]["curves"][method]
            n = min(len(c) for c in curves)
            C = np.array([c[:n] for c in curves])
            x = np.arange(1, n + 1)
            ax.plot(x, C.mean(axis=0), color=colour, label="dyret adapt" if method == "adapt" else "NSGA-II from scratch")
            ax.fill_between(x, C.min(axis=0), C.max(axis=0), color=colour, alpha=0.2)
        ax.set_xscale("log")
        ax.set_xlabel("real evaluations")
        ax.set_ylabel("hypervolume")
        ax.set_title(f"held-out surface {s}")
        ax.legend(loc="lower right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
