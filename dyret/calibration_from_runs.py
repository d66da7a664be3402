"""`dyret calibrate --from-runs`, composed: the observed walks of some runs (studies.calibration.walks)
replayed on candidate surfaces with sim_agent.batch, their prediction error
(studies.calibration.prediction) and CMA-ES (studies.calibration.fit), with a rich progress bar.

Cross-validated by individual: the individuals are split into k folds, and CMA-ES fits the free
parameters k times, each time on the walks of the other folds' individuals from a different seed
(these are the restarts whose spread the report gives); each fit's error on its held-out fold,
against the start surface's on the same walks, is the report's before/after. The surface written
is, of the k fits and their per-parameter median, the one with the least error on all walks (the
start surface if none beats it). Every candidate is replayed with the same seeds (common random
numbers), so candidates differ by their parameters, not by their luck.

Resumable: every batch of replays is appended to a journal beside OUT (Journal) before the fit
goes on; `--resume` runs the same deterministic fit again, taking from the journal every replay it
already holds, so a killed calibration resumes to the result an uninterrupted one gives."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shlex
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from studies.calibration import free as freemod
from studies.calibration import prediction
from studies.calibration.fit import cmaes
from studies.calibration.objective import INVALID_COST
from studies.experiments.exp2 import evaluation_seed
from sim_agent import batch, overrides
from sim_agent.surfaces import SurfaceError

MIN_WALKS_PER_FREE = 2  # fewer walks than this per free parameter cannot pin the parameters down
DETERMINED_SPREAD = 0.1  # fits that agree within this fraction of a parameter's range pin it down


class JournalError(ValueError):
    """A journal that cannot be resumed (missing, of another calibration, unreadable)."""


# Options that decide only when the fit stops or where it writes, never which walks it makes (each
# walk is journalled under a hash of its task): a resume may change them, e.g. to end a long fit at
# the candidates it has, or to finish a copy of its journal elsewhere.
FREE_ON_RESUME = ("--budget", "--patience", "--tolerance", "--out")


def walks_key(command: str) -> list[str]:
    """The command without the options a resume may change: what a resumed calibration must match."""
    words, out = shlex.split(command), []
    it = iter(words)
    for w in it:
        if w in FREE_ON_RESUME:
            next(it, None)
        else:
            out.append(w)
    return out


class Journal:
    """The replays of one calibration, appended as JSON lines to PATH (the first line: the command
    they belong to), flushed to disk batch by batch."""

    def __init__(self, path: Path, command: str, resume: bool):
        self.path, self.results, self.reused = Path(path), {}, 0
        if resume:
            if not self.path.is_file():
                raise JournalError(f"--resume: no interrupted calibration to continue ({self.path} does not exist)")
            text = self.path.read_text()
            text = text[:text.rfind("\n") + 1]  # a line cut short by a kill: dropped, and written again
            lines = text.splitlines()
            try:
                head = json.loads(lines[0]) if lines else {}
            except json.JSONDecodeError:
                head = {}
            if not isinstance(head.get("command"), str) or walks_key(head["command"]) != walks_key(command):
                raise JournalError(f"--resume: {self.path} is of another calibration "
                                   f"({head.get('command', 'unreadable')!r}); give the same options")
            for n, line in enumerate(lines[1:], 2):
                try:
                    row = json.loads(line)
                    self.results[row["key"]] = [batch.Result(*r[:4], tuple(r[4]) if r[4] is not None else None,
                                                             tuple(r[5]) if r[5] is not None else None)
                                                for r in row["results"]]
                except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                    raise JournalError(f"--resume: {self.path} line {n} is unreadable; start again with --force") \
                        from None
            with open(self.path, "r+") as f:
                f.truncate(len(text.encode()))
            self._f = open(self.path, "a")
        else:
            self._f = open(self.path, "w")
            self._write([{"command": command}])

    @staticmethod
    def key(task) -> str:
        return hashlib.sha256(repr((task.surface, sorted(task.parameters.items()), task.seeds, task.distance_m,
                                    task.duration_s, task.config)).encode()).hexdigest()

    def _write(self, rows) -> None:
        self._f.write("".join(json.dumps(r) + "\n" for r in rows))
        self._f.flush()
        os.fsync(self._f.fileno())

    def run(self, ev, tasks) -> list:
        """ev.run(tasks), taking from the journal what it holds and journalling the rest."""
        keys = [self.key(t) for t in tasks]
        todo = {k: t for k, t in zip(keys, tasks) if k not in self.results}
        self.reused += sum(k in self.results for k in keys)
        new = ev.run(list(todo.values())) if todo else []
        rows = []
        for k, res in zip(todo, new):
            self.results[k] = res
            rows.append({"key": k, "results": [[x.status, x.speed_m_per_min, x.stability, x.reason, x.terrain,
                                                 x.foot_error_mm] for x in res]})
        if rows:
            self._write(rows)
        return [self.results[k] for k in keys]

    def close(self, done: bool) -> None:
        self._f.close()
        if done:
            self.path.unlink(missing_ok=True)


@dataclass
class RunsCalibration:
    observed: object  # studies.calibration.walks.ObservedRuns
    free: tuple
    table: dict  # the surface table, holding `name` (the start surface renamed)
    config: object  # sim_agent.runner.RunConfig
    name: str
    base: str
    repeats: int
    seed: int
    folds: int
    workers: int

    def _seeds(self, w) -> tuple[int, ...]:
        return tuple(evaluation_seed(self.seed, f"{w.individual}/{w.eval_id}", self.name, r) for r in range(self.repeats))

    def run(self, budget: int, popsize: int | None, sigma0: float, command: str, console, journal: Journal):
        t0 = time.perf_counter()
        walks = list(self.observed.walks)
        index = {id(w): k for k, w in enumerate(walks)}
        groups = prediction.folds(self.observed.individuals, self.folds, self.seed)
        n_train = [sum(w.individual not in set(g) for w in walks) for g in groups]
        total = (len(walks) * 2 + sum(n * budget + (len(walks) - n) for n in n_train)) * self.repeats
        simulated = [0]
        with batch.Evaluator(self.workers) as ev, Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("walks"),
                TextColumn("{task.fields[note]}"), TimeElapsedColumn(), console=console, transient=False) as progress:
            bar = progress.add_task("calibrating", total=total, note="the start surface")

            def errors(points: Sequence[dict], subset: Sequence) -> list[list[tuple[dict, float]] | None]:
                """Per candidate (values), the residuals and error of each walk of subset (None: invalid)."""
                prepared, tasks = [], []
                for vals in points:
                    try:
                        table, config = overrides.apply(vals, self.table, self.config)
                    except (SurfaceError, ValueError):
                        prepared.append(None)
                        continue
                    prepared.append(len(tasks))
                    tasks += [batch.Task(table[self.name], w.parameters, self._seeds(w), w.distance_m, w.duration_s,
                                         config) for w in subset]
                results = journal.run(ev, tasks)
                simulated[0] += len(tasks) * self.repeats
                progress.update(bar, advance=len(tasks) * self.repeats)
                out = []
                for p in prepared:
                    if p is None:
                        out.append(None)
                        continue
                    rows = []
                    for w, res in zip(subset, results[p:p + len(subset)]):
                        r = prediction.residuals(w, [prediction.Replay(x.status, x.speed_m_per_min, x.stability,
                                                                        x.terrain, x.foot_error_mm) for x in res])
                        rows.append((r, prediction.walk_error(r)))
                    out.append(rows)
                return out

            start = {f.name: overrides.current_value(f.name, self.table, self.config) for f in self.free}
            start_rows = errors([start], walks)[0]
            start_all = prediction.mean_error([e for _, e in start_rows])
            progress.update(bar, note=f"start error {start_all:.3g}")
            fits = []
            for k, group in enumerate(groups):
                held_set = set(group)
                train = [w for w in walks if w.individual not in held_set]
                held = [w for w in walks if w.individual in held_set]
                start_train = prediction.mean_error([start_rows[index[id(w)]][1] for w in train])
                seen: dict[tuple, list] = {}

                def objective(points, train=train, seen=seen, k=k) -> list[float]:
                    vals = [freemod.values(self.free, p) for p in points]
                    res = errors(vals, train)
                    out = []
                    for p, rows in zip(points, res):
                        f = INVALID_COST if rows is None else prediction.mean_error([e for _, e in rows])
                        seen[tuple(np.round(p, 15))] = rows
                        out.append(f)
                    progress.update(bar, note=f"fold {k + 1}/{len(groups)}: best so far "
                                              f"{min([start_train, *out]):.3g} (start {start_train:.3g})")
                    return out

                fit = cmaes(objective, freemod.unit(self.free, start), budget, self.seed + k, sigma0=sigma0,
                            popsize=popsize, start_value=start_train)
                if fit.best < start_train:
                    vals, train_rows = freemod.values(self.free, fit.best_unit), seen[tuple(np.round(fit.best_unit, 15))]
                else:  # nothing beat the start on these walks: the start is this fold's fit
                    vals, train_rows = dict(start), [start_rows[index[id(w)]] for w in train]
                held_rows = errors([vals], held)[0]
                by_walk = dict(zip(map(id, train), train_rows)) | dict(zip(map(id, held), held_rows))
                fits.append({"fold": k + 1, "held_out": sorted(held_set), "train_walks": len(train),
                             "held_walks": len(held), "values": vals, "unit": freemod.unit(self.free, vals),
                             "train_before": start_train, "train_after": min(fit.best, start_train),
                             "held_before": prediction.mean_error([start_rows[index[id(w)]][1] for w in held]),
                             "held_after": prediction.mean_error([e for _, e in held_rows]),
                             "held_errors": [e for _, e in held_rows], "held_walk_ids": [index[id(w)] for w in held],
                             "all_rows": [by_walk[id(w)] for w in walks],
                             "history": [vars(h) for h in fit.history], "stop": fit.stop,
                             "candidates": len(fit.candidates)})
            median_unit = np.median([f["unit"] for f in fits], axis=0)
            median_vals = freemod.values(self.free, median_unit)
            median_rows = errors([median_vals], walks)[0]
        choices = [(prediction.mean_error([e for _, e in f["all_rows"]]), f"the fit of fold {f['fold']}", f["values"],
                    f["all_rows"]) for f in fits]
        if median_rows is not None:
            choices.append((prediction.mean_error([e for _, e in median_rows]), "the median of the fold fits",
                            median_vals, median_rows))
        best_err, chosen, best_vals, best_rows = min(choices, key=lambda c: c[0])
        if not best_err < start_all:
            best_err, chosen, best_vals, best_rows = start_all, "the start surface (no fit beat it)", dict(start), start_rows
        wall = time.perf_counter() - t0
        report = self._report(start, start_rows, start_all, fits, median_vals, choices, chosen, best_vals, best_rows,
                              best_err, command, simulated[0], wall, journal.reused)
        table, _ = overrides.apply(best_vals, self.table, self.config)
        cv = report["cross_validation"]
        header = (f"Surface {self.name} fitted by `dyret calibrate --from-runs` on {len(walks)} walks on floor "
                  f"{self.observed.floor!r} ({self.observed.kind} runs), from the built-in {self.base}.\n"
                  f"Held-out prediction error (by individual, {self.folds}-fold): {cv['before']:.4g} -> "
                  f"{cv['after']:.4g} (ratio {cv['ratio']:.3g}); see the report beside this file.\n"
                  f"Reproduce: {command}\n"
                  f"Load with: dyret evolve --surfaces-config FILE --surface {self.name}")
        run_fields = {k: v for k, v in best_vals.items() if k.startswith(overrides.RUN + ".")}
        if run_fields:
            header += "\nRun settings fitted too (not part of a surfaces config; see the report): " + ", ".join(
                f"{k} = {v!r}" for k, v in run_fields.items())
        return report, overrides.surfaces_toml(table, [self.name], header, bases={self.name: self.base})

    def _report(self, start, start_rows, start_all, fits, median_vals, choices, chosen, best_vals, best_rows, best_err,
                command, simulated, wall, reused) -> dict:
        walks = self.observed.walks
        held_before = [start_rows[i][1] for f in fits for i in f["held_walk_ids"]]
        held_after = [e for f in fits for e in f["held_errors"]]
        before, after = prediction.mean_error(held_before), prediction.mean_error(held_after)
        params = []
        for j, f in enumerate(self.free):
            vs = [fit["values"][f.name] for fit in fits]
            us = [float(fit["unit"][j]) for fit in fits]
            spread = max(us) - min(us)
            params.append({"name": f.name, "low": f.low, "high": f.high, "scale": f.scale, "note": f.note,
                           "start": start[f.name], "fitted": best_vals[f.name], "folds": vs,
                           "min": min(vs), "max": max(vs), "spread_of_range": spread,
                           "determined": bool(spread <= DETERMINED_SPREAD),
                           "at_bound": bool(np.isclose(best_vals[f.name], f.low) or np.isclose(best_vals[f.name], f.high))})
        return {
            "command": command,
            "surface": self.name, "start": self.base, "floor": self.observed.floor, "kind": self.observed.kind,
            "runs": list(self.observed.runs),
            "walks": len(walks), "individuals": len(self.observed.individuals),
            "options": {"repeats": self.repeats, "seed": self.seed, "folds": self.folds},
            "error": {"definition": prediction.__doc__.split("\n\n")[1].strip(),
                      "scales": {"speed_m_per_min": prediction.SPEED_SCALE_M_PER_MIN,
                                 "stability": prediction.STABILITY_SCALE, "foot_mm": prediction.FOOT_SCALE_MM},
                      "walks_with_terrain": sum(w.terrain is not None for w in walks),
                      "walks_with_foot_paths": sum(w.foot_error_mm is not None for w in walks)},
            "cross_validation": {"before": before, "after": after,
                                 "ratio": after / before if before > 0 else math.nan,
                                 "terms_before": prediction.term_means([start_rows[i][0] for f in fits
                                                                        for i in f["held_walk_ids"]]),
                                 "folds": [{k: v for k, v in f.items() if k not in ("unit", "all_rows", "held_errors",
                                                                                    "held_walk_ids")} for f in fits]},
            "all_walks": {"start": start_all, "fitted": best_err, "chosen": chosen,
                          "terms_start": prediction.term_means([r for r, _ in start_rows]),
                          "terms_fitted": prediction.term_means([r for r, _ in best_rows]),
                          "candidates": [{"what": c[1], "error": c[0]} for c in choices]},
            "free": params,
            "median_of_folds": median_vals,
            "cost": {"observed_walks": len(walks), "simulated_walks": simulated, "wall_min": wall / 60.0,
                     "workers": self.workers, "replays_from_journal": reused},  # a resumed run's, in simulated_walks
        }

