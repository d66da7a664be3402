"""P12, the twin experiment of `dyret calibrate --from-runs`: does fitting a floor to observed walks
make the simulation predict individuals it never saw?

1. A hidden truth: the built-in surface --truth-base (D) with its contact stiffness, friction,
   knot height, texture stiffness and texture friction changed by a perturbation drawn from --seed
   (printed; the calibration never sees it).
2. The observed run: `dyret evolve --surfaces-config truth.toml --surface truth` (population 8,
   --walks / 8 generations), in a process tree of its own, as a lab's run on its floor.
3. `dyret calibrate --from-runs RUN --surface truth --start C` with its default free parameters.
4. Held-out individuals (a seeded Latin hypercube, in no observed run) walked --heldout-seeds times
   each on the truth, and the same number of times (other seeds, the same for both) on the fit, on
   the start surface and on the truth again (its own floor).

The figure, `prediction_error_ratio`, is the error of the simulation's expected outcome of each
held-out individual against the truth's, the fit's over the start's: per individual
studies.calibration.prediction.bias_squared (per term of the prediction error, the squared
difference of the two sides' mean walks less what the walks' scatter alone gives it), and over the
individuals its RMS (prediction.rms_bias). Why not the raw error of the means (the mean over the
individuals of prediction.walk_error of the means' residuals, also printed): two sets of 8 walks
of the same individual on the same floor differ by about half of what a wrong floor adds (the
truth itself scored 0.515 of the start's raw error with 8 walks a side), a floor no fit can go
under, and halving it takes four times the walks. What a simulation can predict of an individual
is its expected outcome, not the luck of one walk; the noise-corrected figure estimates the error
of that expectation with each side's scatter taken out (0 for the truth itself in expectation),
so P12's 0.3 is within a fit's reach; what is left of the scatter is the estimate's own, which
shrinks with more individuals and walks (16 x 16: the truth itself scored -0.32). Beside it the bench prints its floor, the truth itself scored the same way
(prediction.signed_rms_bias over the start's: how far the estimate strays either side of 0 from
the scatter alone), and a 90% interval of the ratio from resampling the individuals. The held-out
individuals and seeds are fixed by --seed alone, before any result.

Prints the truth, the recovery error of each perturbed parameter (|fitted - truth| / |start - truth|
in the fit's own scale: log for stiffnesses), the calibration's own k-fold figure, the raw held-out
errors with the truth's own raw floor, the noise-corrected errors with their floor, and last
`prediction_error_ratio=X walks=N` (P12: <= 0.3 with 64 walks). --quick: a few seconds' smoke run
(8 walks of 2 s, a 2-candidate fit), figures meaningless.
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
from optimizer_agent.store import RunStore  # noqa: E402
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


def run_finished(run_dir: Path) -> bool:
    with RunStore.open(run_dir, readonly=True) as store:
        return store.finished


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
    ap.add_argument("--budget", type=int, default=40, help="CMA-ES candidates per fold (calibrate's own default)")
    ap.add_argument("--repeats", type=int, default=1, help="replays of each observed walk per candidate")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--heldout", type=int, default=16, help="held-out individuals")
    ap.add_argument("--heldout-seeds", type=int, default=16,
                    help="walks of each held-out individual on each surface (at least 2)")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="each walk's time limit (s)")
    ap.add_argument("--agents", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--keep", metavar="DIR", default=None, help="keep the run, the fit and its report here")
    ap.add_argument("--resume", action="store_true",
                    help="with --keep DIR of a bench killed or done: a finished observed run and a finished fit "
                         "taken as they are, an unfinished one continued (evolve --resume, calibrate --resume), "
                         "then the held-out walks")
    ap.add_argument("--quick", action="store_true", help="a smoke run of a few seconds (figures meaningless)")
    a = ap.parse_args()
    if a.resume and not a.keep:
        ap.error("--resume needs --keep DIR (where the killed bench kept its run and fit)")
    if a.heldout_seeds < 2:
        ap.error("--heldout-seeds must be >= 2 (the noise-corrected error needs each side's scatter)")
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
        journal = work / "fit-progress.jsonl"  # the calibration's, until it finishes
        t_run = time.perf_counter()
        if not (a.resume and run_dir.exists()):
            dyret("evolve", "--surfaces-config", str(truth_toml), "--surface", TRUTH, "--population",
                  str(population), "--generations", str(generations), "--seed", str(a.seed), "--agents",
                  str(a.agents), "--duration", repr(a.duration), "--no-rrd", "--no-report", "--out", str(run_dir))
        elif not run_finished(run_dir):
            dyret("evolve", "--resume", str(run_dir), "--agents", str(a.agents), "--no-rrd", "--no-report")
        t_fit = time.perf_counter()
        if not (a.resume and fit_toml.exists() and not journal.exists()):
            cal = ["calibrate", "--from-runs", str(run_dir), "--surface", TRUTH, "--start", a.start, "--out",
                   str(fit_toml), "--budget", str(a.budget), "--repeats", str(a.repeats), "--folds", str(a.folds),
                   "--seed", str(a.seed), "--agents", str(a.agents),
                   "--resume" if a.resume and journal.exists() else "--force"]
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
        sides = {"fit": on_fit, "start": on_start, "truth": on_truth}
        err = {k: prediction.mean_error([prediction.walk_error(prediction.mean_residuals(o, p)) for o, p in zip(obs, side)])
               for k, side in sides.items()}
        b2 = {k: np.array([prediction.bias_squared(o, p) for o, p in zip(obs, side)]) for k, side in sides.items()}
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
    fixed = [f.name for f in dataclasses.fields(truth) if isinstance(getattr(truth, f.name), (int, float))
             and f.name not in scales and f.name not in PERTURBATION and getattr(truth, f.name) != getattr(start, f.name)]
    print("fields not free in which the truth and the start differ (what the free ones can only make up for): "
          + (", ".join(f"{k} {getattr(truth, k):.4g} (start {getattr(start, k):.4g})" for k in fixed) or "none"))
    print(f"raw held-out error (means of {a.heldout_seeds} walks a side): start {err['start']:.3f}, fit "
          f"{err['fit']:.3f} (ratio {err['fit'] / err['start']:.3f}); the truth itself {err['truth']:.3f} "
          f"(the walks' scatter: a perfect fit's raw ratio {err['truth'] / err['start']:.3f})")
    start_bias = max(prediction.rms_bias(b2["start"]), 1e-12)  # 0 only in a smoke run's few walks
    ratio = prediction.rms_bias(b2["fit"]) / start_bias
    floor = prediction.signed_rms_bias(b2["truth"]) / start_bias
    rng = np.random.default_rng([12, a.seed, 1])  # a stream of its own, not the perturbation's
    picks = rng.integers(0, a.heldout, size=(2000, a.heldout))  # the individuals resampled
    boot = [prediction.rms_bias(b2["fit"][k]) / max(prediction.rms_bias(b2["start"][k]), 1e-12) for k in picks]
    lo, hi = np.nanpercentile(boot, [5, 95])
    print(f"held-out error of the expected outcome (RMS bias over {a.heldout} individuals): start {start_bias:.3f}, "
          f"fit {prediction.rms_bias(b2['fit']):.3f}, the truth itself {prediction.signed_rms_bias(b2['truth']):+.3f}; "
          f"ratio {ratio:.3f} (90% over the individuals {lo:.3f}-{hi:.3f}), floor (the truth itself) {floor:+.3f}")
    print(f"prediction_error_ratio={ratio:.3f} walks={n_walks} floor={floor:+.3f}")


if __name__ == "__main__":
    main()
