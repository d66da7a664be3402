"""One calibration, composed: the fixed individuals, the candidates' Experiment-2-style walks on
sim_agent.batch, their objective (studies.calibration.objective) and CMA-ES, with a rich
progress bar; returns the fit report and the surfaces config text (dyret/calibrate.py writes them).
Resumable as --from-runs is: every batch of walks goes through a Journal beside OUT, and the same
deterministic fit run again takes from it the walks it already holds."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from studies.calibration import free as freemod
from studies.calibration import individuals as indmod
from studies.calibration import objective
from studies.calibration.fit import cmaes
from studies.experiments import stats
from studies.experiments.exp2 import evaluation_seed
from sim_agent import batch, overrides
from sim_agent.surfaces import SurfaceError

from .calibration_from_runs import Journal

SCREEN_SURFACES = ("A", "B")  # the training surfaces: where a screened individual must walk


class _Journalled:
    """An evaluator whose walks go through the journal (those it holds are not walked again)."""

    def __init__(self, journal: Journal, ev: batch.Evaluator):
        self.journal, self.ev = journal, ev

    def run(self, tasks):
        return self.journal.run(self.ev, tasks)


@dataclass
class Calibration:
    observations: object
    free: tuple
    table: dict
    config: object
    surfaces: list
    limits: object
    k: int
    repeats: int
    seed: int
    workers: int
    source: str | None
    cma_seed: int | None = None  # CMA-ES's own seed (None: `seed`): restarts on the same individuals and walks
    patience: int = 0
    tolerance: float = 0.01

    def _tasks(self, table, config, individuals, surfaces, repeats) -> list[batch.Task]:
        return [batch.Task(table[s], ind["parameters"],
                           tuple(evaluation_seed(self.seed, ind["name"], s, r) for r in range(repeats)),
                           self.limits.distance_m, self.limits.duration_s, config)
                for ind in individuals for s in surfaces]

    def _rows(self, individuals, surfaces, results) -> list[dict]:
        rows, it = [], iter(results)
        for ind in individuals:
            for s in surfaces:
                for res in next(it):
                    rows.append({"individual": ind["name"], "surface": s, "status": res.status,
                                 "speed": res.speed_m_per_min, "stability": res.stability})
        return rows

    def _individuals(self, ev, progress: Progress) -> list[dict]:
        if self.source:
            return indmod.from_experiment1(self.source, self.k, self.seed)
        screen = [s for s in SCREEN_SURFACES if s in self.table] or list(self.surfaces[:1])
        task = progress.add_task("screening", total=1, note=f"{indmod.POOL_FACTOR * self.k} genomes on {', '.join(screen)}")

        def mean_speed(pool: Sequence[dict]) -> list[float | None]:
            named = [{"name": f"screen{i}", "parameters": p} for i, p in enumerate(pool)]
            res = ev.run(self._tasks(self.table, self.config, named, screen, 1))
            out, it = [], iter(res)
            for _ in named:
                rs = [r for s in screen for r in next(it)]
                out.append(float(np.mean([r.speed_m_per_min for r in rs])) if all(r.status == "ok" for r in rs)
                           else None)
            progress.update(task, completed=1)
            return out

        return indmod.screened(self.k, self.seed, mean_speed)

    def run(self, start: dict, budget: int, popsize: int | None, sigma0: float, command: str, console,
            journal: Journal):
        t0 = time.perf_counter()
        walks = [0]
        with batch.Evaluator(self.workers) as pool, Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[note]}"),
                TimeElapsedColumn(), console=console, transient=False) as progress:
            ev = _Journalled(journal, pool)
            inds = self._individuals(ev, progress)

            def evaluate(points_values: Sequence[dict]) -> list[objective.Score]:
                prepared, tasks = [], []
                for vals in points_values:
                    try:
                        table, config = overrides.apply(vals, self.table, self.config)
                    except (SurfaceError, ValueError) as e:
                        prepared.append(objective.invalid(str(e)))
                        continue
                    ts = self._tasks(table, config, inds, self.surfaces, self.repeats)
                    prepared.append((len(tasks), len(ts)))
                    tasks += ts
                results = ev.run(tasks)
                walks[0] += sum(len(r) for r in results)
                out = []
                for p in prepared:
                    if isinstance(p, objective.Score):
                        out.append(p)
                    else:
                        rows = self._rows(inds, self.surfaces, results[p[0]:p[0] + p[1]])
                        out.append(objective.score(rows, self.observations, self.surfaces))
                return out

            task = progress.add_task("calibrating", total=budget + 1, note="start point")
            start_score = evaluate([start])[0]
            progress.update(task, advance=1, note=f"start {start_score.total:.4g}")
            scores: dict[tuple, objective.Score] = {}

            def batch_objective(points) -> list[float]:
                vals = [freemod.values(self.free, p) for p in points]
                res = evaluate(vals)
                for p, s in zip(points, res):
                    scores[tuple(np.round(p, 15))] = s
                best_seen[0] = min([best_seen[0], *(s.total for s in res)])
                progress.update(task, advance=len(points), note=f"best {best_seen[0]:.4g}")
                return [s.total for s in res]

            best_seen = [start_score.total]
            x0 = freemod.unit(self.free, start)
            fit = cmaes(batch_objective, x0, budget, self.seed if self.cma_seed is None else self.cma_seed,
                        sigma0=sigma0, popsize=popsize, start_value=start_score.total, patience=self.patience,
                        tolerance=self.tolerance)
        if fit.best < start_score.total:
            best_vals = freemod.values(self.free, fit.best_unit)
            best_score = scores[tuple(np.round(fit.best_unit, 15))]
        else:  # nothing beat the start: keep it
            best_vals, best_score = dict(start), start_score
        table, config = overrides.apply(best_vals, self.table, self.config)
        report = self._report(start, start_score, best_vals, best_score, fit, inds, command, walks[0])
        report["timing"] = {"wall_s": time.perf_counter() - t0, "workers": self.workers,
                            # an individual's walks on one surface taken from the journal: those a resumed fit
                            # had walked, and those of a candidate that left that surface as one before it
                            "tasks_from_journal": journal.reused}
        header = (f"Surfaces calibrated by `dyret calibrate` (objective {start_score.total:.6g} -> "
                  f"{best_score.total:.6g}).\nReproduce: {command}\n"
                  "Load with --surfaces-config FILE (dyret sim, dyret experiment ...).")
        run_fields = {k: v for k, v in best_vals.items() if k.startswith(overrides.RUN + ".")}
        if run_fields:
            header += "\nRun settings fitted too (not part of a surfaces config; see the report): " + ", ".join(
                f"{k} = {v!r}" for k, v in run_fields.items())
        return report, overrides.surfaces_toml(table, self.surfaces, header)

    def _report(self, start, start_score, best_vals, best_score, fit, inds, command, walks) -> dict:
        o = self.observations
        return {
            "command": command,
            "objective": "Experiment-2-style evaluations only: Experiment 1's H1 outcome is the validation, never a target",
            "observations": {"path": o.path, "source": o.source, "distance_scale": o.distance_scale,
                             "distances": [{"pair": t.pair, "value": t.value, "weight": t.weight} for t in o.distances],
                             "speeds": [{"kind": s.kind, "surfaces": list(s.surfaces), "threshold_m_per_min":
                                         s.threshold_m_per_min, "weight": s.weight, "note": s.note} for s in o.speeds]},
            "surfaces": list(self.surfaces),
            "options": {"individuals": self.k, "repeats": self.repeats, "seed": self.seed, "from": self.source,
                        "cma_seed": self.seed if self.cma_seed is None else self.cma_seed,
                        "patience": self.patience, "tolerance": self.tolerance,
                        "distance_m": self.limits.distance_m, "duration_s": self.limits.duration_s},
            "free": [{"name": f.name, "low": f.low, "high": f.high, "scale": f.scale, "note": f.note,
                      "start": start[f.name], "fitted": best_vals[f.name],
                      "at_bound": bool(np.isclose(best_vals[f.name], f.low) or np.isclose(best_vals[f.name], f.high))}
                     for f in self.free],
            "start": start_score.to_dict(),
            "best": best_score.to_dict(),
            "paper_distances": {f"{a}-{b}": v for (a, b), v in stats.PAPER_DISTANCES.items()},
            "history": [vars(h) for h in fit.history],
            "candidates": [{"values": freemod.values(self.free, u), "objective": f} for u, f in fit.candidates],
            "stop": fit.stop,
            "simulations": walks,
            "individuals": [{"name": i["name"], "origin": i["origin"], "source": i["source"],
                             "parameters": i["parameters"]} for i in inds],
        }
