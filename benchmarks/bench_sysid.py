"""P12, the twin experiment of `dyret calibrate --from-runs`: does fitting a floor to observed walks
make the simulation predict individuals it never saw?

1. A hidden truth: the built-in surface --truth-base (D) with its contact stiffness, friction,
   knot height, texture stiffness and texture friction changed by a perturbation drawn from --seed
   (printed; the calibration never sees it).
2. The observed run: `dyret evolve --surfaces-config truth.toml --surface truth` (population 8,
   --walks / 8 generations), in a process tree of its own, as a lab's run on its floor.
3. `dyret calibrate --from-runs RUN --surface truth --start C` with its default free parameters.
4. Held-out individuals (a seeded Latin hypercube, in no observed run) walked --heldout-seeds times
   each on the truth, and the same number of times (other seeds, the same for both) on the fit and
   on the start surface. Per individual the prediction error of studies.calibration.prediction
   compares the means of its walks on the two sides; the error is the mean over the individuals.
   The means of 8 walks still differ by the walks' scatter: the truth itself, walked with the
   other seeds, scores about half the start's error. So the bench prints that floor too, and the
   noise-corrected figure: the RMS over the individuals of prediction.bias_squared (the squared
   difference of the means less what the scatter alone gives; about 0 for the truth itself).

Prints the truth, the recovery error of each perturbed parameter (|fitted - truth| / |start - truth|
in the fit's own scale: log for stiffnesses), the calibration's own k-fold figure, the held-out
errors with the truth's own floor, the noise-corrected `bias_ratio=`, and last
`prediction_error_ratio=X walks=N` (held-out error of the fit over the start's; P12: <= 0.3 with
64 walks). --quick: a few seconds' smoke run (8 walks of 2 s, a 2-candidate fit), figures meaningless.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common.run_defaults import DURATION_S  # noqa: E402
from sim_agent import batch, overrides  # noqa: E402
from sim_agent.surfaces import BUILTIN, load_surfaces  # noqa: E402
from studies.calibration import prediction  # noqa: E402
from studies.calibration.individuals import latin_hypercube  # noqa: E402

TRUTH = "truth"
# field -> (kind, spread): "log" multiplies by exp(U(-ln s, ln s)), "rel" by U(1 - s, 1 + s), "abs" draws U(lo, hi)
PERTURBATION = {"contact_stiffness": ("log", 2.5), "friction": ("rel", 0.25), "knot_height_max": ("abs", (0.006, 0.017)),
                "texture_stiffness": ("log", 3.0), "texture_friction": ("rel", 0.25)}


def perturbed(base: str, seed: int):
    rng = np.random.default_rng([12, seed])
    s = BUILTIN[base]
    vals = {}
    for field, (kind, spread) in PERTURBATION.items():
        v = getattr(s, field)
        if kind == "log":
            vals[field] = float(v * math.exp(rng.uniform(-math.log(spread), math.log(spread))))
        elif kind == "rel":
            vals[field] = float(v * rng.uniform(1 - spread, 1 + spread))
        else:
            vals[field] = float(rng.uniform(*spread))
    return dataclasses.replace(s, name=TRUTH, **vals)


def dyret(*args: str, quiet: bool = True) -> None:
    r = subprocess.run([sys.executable, "-m", "dyret.cli", *args], cwd=ROOT, text=True,
                       stdout=subprocess.PIPE if quiet else None, stderr=subprocess.PIPE if quiet else None,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    if r.returncode != 0:
        raise SystemExit(f"dyret {args[0]} failed ({r.returncode}): {(r.stderr or '')[-2000:]}")


def walks_on(ev, surface, individuals, seeds, distance_m, duration_s):
    res = ev.run([batch.Task(surface, p, seeds, distance_m, duration_s) for p in individuals])
    return [[prediction.Replay(x.status, x.speed_m_per_min, x.stability, x.terrain, x.foot_error_mm) for x in r]
            for r in res]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--walks", type=int, default=64, help="observed walks (population 8 x walks/8 generations)")
    ap.add_argument("--seed", type=int, default=0, help="the truth's perturbation, the run's and the fit's seed")
    ap.add_argument("--truth-base", default="D")
    ap.add_argument("--start", default="C", help="the built-in surface the fit starts from")
    ap.add_argument("--budget", type=int, default=30, help="CMA-ES candidates per fold")
    ap.add_argument("--repeats", type=int, default=1, help="replays of each observed walk per candidate")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--heldout", type=int, default=16, help="held-out individuals")
    ap.add_argument("--heldout-seeds", type=int, default=8, help="walks of each held-out individual on each surface")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="each walk's time limit (s)")
    ap.add_argument("--agents", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--keep", metavar="DIR", default=None, help="keep the run, the fit and its report here")
    ap.add_argument("--quick", action="store_true", help="a smoke run of a few seconds (figures meaningless)")
    a = ap.parse_args()
    free = None
    if a.quick:
        a.walks, a.budget, a.folds, a.heldout, a.heldout_seeds, a.duration = 8, 2, 2, 2, 2, 2.0
        free = "friction=0.5:1.8"
    t0 = time.perf_counter()
    truth = perturbed(a.truth_base, a.seed)
    start = dataclasses.replace(BUILTIN[a.start], name=TRUTH)
    population = 8 if a.walks >= 16 else 4
    generations = max(1, a.walks // population)
    with tempfile.TemporaryDirectory(prefix="bench-sysid-") as tmp:
        work = Path(a.keep) if a.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        truth_toml = work / "truth.toml"
        truth_toml.write_text(overrides.surfaces_toml({TRUTH: truth}, [TRUTH], "the hidden truth of bench_sysid.py",
                                                      bases={TRUTH: a.truth_base}))
        run_dir, fit_toml = work / "observed", work / "fit.toml"
        t_run = time.perf_counter()
        dyret("evolve", "--surfaces-config", str(truth_toml), "--surface", TRUTH, "--population", str(population),
              "--generations", str(generations), "--seed", str(a.seed), "--agents", str(a.agents),
              "--duration", repr(a.duration), "--no-rrd", "--no-report", "--out", str(run_dir))
        t_fit = time.perf_counter()
        cal = ["calibrate", "--from-runs", str(run_dir), "--surface", TRUTH, "--start", a.start, "--out", str(fit_toml),
               "--budget", str(a.budget), "--repeats", str(a.repeats), "--folds", str(a.folds), "--seed", str(a.seed),
               "--agents", str(a.agents), "--force"]
        dyret(*cal, *(["--free", free] if free else []), quiet=a.quick)
        t_held = time.perf_counter()
        fitted = load_surfaces(fit_toml)[TRUTH]
        report = json.loads((work / "fit-report.json").read_text())
        n_walks = report["walks"]
        individuals = latin_hypercube(a.heldout, 1000 + a.seed)  # random genomes: in no evolved run
        truth_seeds = tuple(10_000 + k for k in range(a.heldout_seeds))
        pred_seeds = tuple(20_000 + k for k in range(a.heldout_seeds))
        with batch.Evaluator(a.agents) as ev:
            obs = walks_on(ev, truth, individuals, truth_seeds, 1.0, a.duration)
            on_fit = walks_on(ev, fitted, individuals, pred_seeds, 1.0, a.duration)
            on_start = walks_on(ev, start, individuals, pred_seeds, 1.0, a.duration)
            on_truth = walks_on(ev, truth, individuals, pred_seeds, 1.0, a.duration)
        err = {k: prediction.mean_error([prediction.walk_error(prediction.mean_residuals(o, p)) for o, p in zip(obs, side)])
               for k, side in (("fit", on_fit), ("start", on_start), ("truth", on_truth))}
        bias = {k: prediction.rms_bias([prediction.bias_squared(o, p) for o, p in zip(obs, side)]) if a.heldout_seeds > 1
                else math.nan for k, side in (("fit", on_fit), ("start", on_start), ("truth", on_truth))}
        t_end = time.perf_counter()

    print(f"truth: {a.truth_base} perturbed (seed {a.seed}): " + ", ".join(
        f"{k} {getattr(BUILTIN[a.truth_base], k):.4g} -> {getattr(truth, k):.4g}" for k in PERTURBATION))
    print(f"observed: {n_walks} walks (population {population} x {generations}) in {t_fit - t_run:.0f} s; "
          f"fit from {a.start}: {report['cost']['simulated_walks']} replays in {t_held - t_fit:.0f} s; "
          f"held-out: {a.heldout} individuals x {a.heldout_seeds} walks x 4 surfaces in {t_end - t_held:.0f} s; "
          f"total {(t_end - t0) / 60:.1f} min")
    cv = report["cross_validation"]
    print(f"the calibration's own {a.folds}-fold figure (single observed walks): {cv['before']:.3f} -> "
          f"{cv['after']:.3f} (ratio {cv['ratio']:.3f})")
    print("recovery (remaining = |fitted - truth| / |start - truth|, log scale for stiffnesses; the perturbed "
          "fields, then the other free ones, where D and C differ):")
    scales = {p["name"].split(".", 1)[1]: p["scale"] for p in report["free"]}
    for k in dict.fromkeys([*PERTURBATION, *scales]):  # the perturbed fields, then every other free one
        t, s0, f = getattr(truth, k), getattr(start, k), getattr(fitted, k)
        g = (lambda v: math.log(v)) if scales.get(k) == "log" else (lambda v: v)
        left = abs(g(f) - g(t)) / abs(g(s0) - g(t)) if g(s0) != g(t) else math.nan
        print(f"  {k}: truth {t:.4g}, start {s0:.4g}, fitted {f:.4g}, remaining {left:.2f}"
              f"{'' if k in scales else ' (not free)'}")
    print(f"held-out prediction error: start {err['start']:.3f}, fit {err['fit']:.3f}; the truth itself "
          f"{err['truth']:.3f} (the walks' scatter: a perfect fit's ratio {err['truth'] / err['start']:.3f})")
    print(f"noise-corrected (RMS bias): start {bias['start']:.3f}, fit {bias['fit']:.3f}, the truth itself "
          f"{bias['truth']:.3f}: bias_ratio={bias['fit'] / bias['start']:.3f}")
    print(f"prediction_error_ratio={err['fit'] / err['start']:.3f} walks={n_walks}")


if __name__ == "__main__":
    main()
