"""Experiment 1 (the paper's "evolutionary runs"): runs on surfaces A and B, alternating, each a
normal run directory under OUT/runs/ (A1, B1, A2, B2, ...), then the analysis into OUT/analysis/.

In simulation, every run goes at once (one thread and dispatcher per run), the runs of a surface
sharing its agents fairly: embedded agents (split evenly between the surfaces) and/or agents
already on a bus, so that all of them are busy. On the robot (`kind="robot"`) the runs go one after the other in the alternating
order, each waiting for a robot agent on its surface: between runs the lab changes the floor and
restarts the robot agent with the new surface, and the waiting run says so.
Re-running the same command on the same OUT continues unfinished runs and skips finished ones (each
run's store is crash-safe, so a killed experiment loses nothing).

The analysis (`analyse`) pools each run's final Pareto front per surface ("the Pareto-optimal
individuals" of that surface), and writes: pareto.png (with lowess lines and each surface's global
front), hypervolume.png (mean and 95% band), mann_whitney.csv (per parameter, Holm corrected, on
the pooled members as in the paper), mann_whitney_runs.csv (the same on per-run medians, since the
members of one run's front are not independent),
parameters.png (box plots), rainclouds.png, trajectory.png (mean foot path and control-point KDEs),
pareto_fronts.csv, hypervolume.csv and summary.json (with the H1 verdict).
"""

from __future__ import annotations

import csv
import json
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from common import objectives as obj
from common import run_defaults
from common.fitness import non_dominated
from common.gait import gait_for
from common.parameters import PARAMETER_BY_NAME, PARAMETER_NAMES

from optimizer_agent.bus_run import zenoh_run
from optimizer_agent.run import RunSettings
from optimizer_agent.store import RunStore, synchronous_for
from optimizer_agent.traces import MODE_OF_OLD_RUNS, default_mode
from . import figures, stats
from .layout import ADDED_LATER, ExperimentOptions, open_experiment, read_experiment

FIGURE_LOCK = threading.Lock()  # pyplot is not thread-safe: one figure at a time in this process
RAINCLOUD_PARAMETERS = ("air_back_cranial", "air_back_dorsal", "femur_length", "tibia_length")


@dataclass(frozen=True)
class Exp1Options(ExperimentOptions):
    runs_per_surface: int = 5
    population: int = run_defaults.POPULATION
    generations: int = run_defaults.GENERATIONS
    seed: int = run_defaults.SEED
    surfaces: tuple[str, ...] = ("A", "B")
    distance_m: float = run_defaults.DISTANCE_M
    duration_s: float = run_defaults.DURATION_S
    kind: str = "sim"  # the agents that evaluate: "sim" or "robot"
    objectives: str = obj.DEFAULT_TEXT  # every run's (common.objectives)

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "objectives", obj.text(obj.parse(self.objectives)))  # ObjectivesError: a ValueError

    @classmethod
    def from_dict(cls, d: dict) -> "Exp1Options":
        d = dict(d)
        d["surfaces"] = tuple(d.get("surfaces", ("A", "B")))
        return cls(**d)


@dataclass(frozen=True)
class RunPlan:
    name: str  # A1, B1, ...
    surface: str
    order: int  # position in the alternating order
    seed: int
    run_id: str
    run_dir: Path


def plan_runs(out, options: Exp1Options, exp_id: str) -> list[RunPlan]:
    """The runs in the paper's alternating order (A1, B1, A2, B2, ...); run k's seed is seed + k."""
    plans = []
    for i in range(options.runs_per_surface):
        for s in options.surfaces:
            k = len(plans)
            name = f"{s}{i + 1}"
            plans.append(RunPlan(name, s, k, options.seed + k, f"e1-{exp_id}-{name.lower()}",
                                 Path(out) / "runs" / name))
    return plans


def _open_run(plan: RunPlan, options: Exp1Options, traces: str | None = None):
    """The run's store: continued (its frozen config wins, traces mode included), or created with
    `traces` (default: the kind's, optimizer_agent.traces)."""
    from optimizer_agent.algorithm import AlgorithmConfig

    sync = synchronous_for(options.kind)  # a robot's evaluations are too dear to lose to a power cut
    if (plan.run_dir / "run.sqlite").exists():
        return RunStore.open(plan.run_dir, synchronous=sync)
    algorithm = AlgorithmConfig(population=options.population, generations=options.generations,
                                seed=plan.seed, objectives=options.objectives)
    config = {"algorithm": algorithm.to_dict(), "kind": options.kind, "surface": plan.surface,
              "distance_m": options.distance_m, "duration_s": options.duration_s,
              "traces": traces or default_mode(options.kind),
              "experiment": {"kind": "exp1", "run": plan.name}}
    return RunStore.create(plan.run_dir, config, run_id=plan.run_id, synchronous=sync)


def run_finished(plan: RunPlan) -> bool:
    """Whether the planned run exists and is finished (or aborted: never continued)."""

    if not (plan.run_dir / "run.sqlite").exists():
        return False
    with RunStore.open(plan.run_dir, readonly=True) as s:
        return s.finished


@dataclass
class RunOutcome:
    plan: RunPlan
    state: str = "pending"  # finished | skipped (finished before) | aborted | failed
    error: str = ""
    seconds: float = 0.0


class Exp1Runner:
    """Runs the planned runs on a session. In simulation every run goes at once, in its own thread
    with its own dispatcher, all the runs of a surface sharing that surface's agents (the
    dispatchers share them fairly: optimizer_agent.dispatcher); each run is seeded, so its results
    do not depend on which agent evaluates what. On the robot, the runs go one after the other."""

    def __init__(self, session, out, options: Exp1Options, exp_id: str, *, eval_timeout_s: float = run_defaults.EVAL_TIMEOUT_S["sim"],
                 agents_timeout_s: float | None = None, write_run_outputs: bool = True,
                 traces: str | None = None,
                 on_progress: Callable[[str, int, int, str], None] | None = None,
                 on_message: Callable[[str], None] | None = None):
        self.session = session
        self.out = Path(out)
        self.options = options
        self.plans = plan_runs(out, options, exp_id)
        self.eval_timeout_s = eval_timeout_s
        self.agents_timeout_s = agents_timeout_s
        self.write_run_outputs = write_run_outputs
        self.traces = traces
        self.on_progress = on_progress or (lambda surface, done, total, note: None)
        self.on_message = on_message or (lambda text: None)
        self.outcomes = {p.name: RunOutcome(p) for p in self.plans}
        self._done: dict[str, int] = dict.fromkeys((p.name for p in self.plans), 0)  # evaluations per run
        self._progress_lock = threading.Lock()

    @property
    def per_run(self) -> int:
        return self.options.population * self.options.generations

    def execute(self) -> dict[str, RunOutcome]:
        if self.options.kind == "robot":  # one robot: the runs in the alternating order
            groups = [self.plans]
        else:  # simulation: every run at once
            groups = [[p] for p in self.plans]
        threads = []
        for plans in groups:
            t = threading.Thread(target=self._worker, args=(plans,), name=f"exp1-{plans[0].name}", daemon=True)
            t.start()
            threads.append(t)
        for t in threads:
            while t.is_alive():  # join with a timeout so Ctrl-C reaches the main thread
                t.join(0.5)
        return self.outcomes

    def _progress(self, plan: RunPlan, done: int, note: str) -> None:
        """The surface's progress: the evaluations of all its runs."""
        with self._progress_lock:
            self._done[plan.name] = done
            total = sum(1 for p in self.plans if p.surface == plan.surface) * self.per_run
            surface_done = sum(n for name, n in self._done.items() if self.outcomes[name].plan.surface == plan.surface)
        self.on_progress(plan.surface, surface_done, total, note)

    def _worker(self, plans: Sequence[RunPlan]) -> None:
        for plan in plans:
            outcome = self.outcomes[plan.name]
            t0 = time.monotonic()
            try:
                outcome.state = self._one(plan)
            except Exception as e:  # noqa: BLE001 - one failed run must not stop the others
                outcome.state, outcome.error = "failed", f"{type(e).__name__}: {e}"
                self.on_message(f"run {plan.name} failed: {outcome.error}")
            outcome.seconds = time.monotonic() - t0
            self._progress(plan, self.per_run, f"{plan.name} {outcome.state}")

    def _one(self, plan: RunPlan) -> str:
        surface = plan.surface
        store = _open_run(plan, self.options, self.traces)
        try:
            if store.finished:
                return "skipped" if store.state == "finished" else store.state
            settings = RunSettings(kind=self.options.kind, surface=surface, distance_m=self.options.distance_m,
                                   duration_s=self.options.duration_s, eval_timeout_s=self.eval_timeout_s,
                                   agents_timeout_s=self.agents_timeout_s,
                                   traces=store.config.get("traces", MODE_OF_OLD_RUNS))

            def on_update(run):
                st = run.status()
                note = f"{plan.name}: gen {min(st.generation + 1, st.generations)}/{st.generations}, HV {st.hypervolume:.2f}"
                if st.waiting_for:
                    note += f" (waiting for {st.waiting_for})"
                self._progress(plan, st.evaluations_done, note)

            def on_message(text: str):
                if ": ok," not in text:
                    self.on_message(f"{plan.name}: {text}")

            run = zenoh_run(self.session, store, settings, on_update=on_update, on_message=on_message)
            if self.options.kind == "robot":
                self.on_message(f"run {plan.name} ({plan.run_id}) needs the robot on surface {surface}; "
                                f"operator: dyret operator ready|pause|status --run {plan.run_id}")
            state = run.execute()
            if state == "finished" and self.write_run_outputs:
                with FIGURE_LOCK:
                    import io

                    from ..outputs import write_outputs

                    write_outputs(store, console_file=io.StringIO())
            return state
        finally:
            store.close()


# --- analysis ----------------------------------------------------------------------------------
@dataclass
class RunFront:
    name: str
    surface: str
    run_id: str
    state: str
    front: list[dict]  # the run's non-dominated evaluations with parameters
    hypervolume: list[float]  # after each counting evaluation


def load_runs(out) -> tuple[dict, list[RunFront]]:
    """The experiment's meta and each run's front and hypervolume history (runs in plan order)."""

    out = Path(out)
    meta = read_experiment(out)
    if meta is None or meta.get("experiment") != "exp1":
        raise FileNotFoundError(f"{out} is not an Experiment 1 directory (no experiment.json of kind exp1)")
    options = Exp1Options.from_dict(meta["options"])
    fronts = []
    for plan in plan_runs(out, options, meta["id"]):
        if not (plan.run_dir / "run.sqlite").exists():
            continue
        with RunStore.open(plan.run_dir, readonly=True) as s:
            fronts.append(RunFront(plan.name, plan.surface, s.run_id, s.state, s.best_front(),
                                   [hv for _, hv in s.hypervolume_history()]))
    return meta, fronts


def pareto_individuals(fronts: Sequence[RunFront], surface: str, finished_only: bool = True) -> list[dict]:
    """The Pareto-optimal individuals of a surface: every member of each (finished) run's front."""
    rows = []
    for r in fronts:
        if r.surface != surface or (finished_only and r.state != "finished"):
            continue
        for e in r.front:
            rows.append({"surface": surface, "run": r.name, "run_id": r.run_id, "individual_id": e["individual_id"],
                         "speed": float(e["speed_m_per_min"]), "stability": float(e["stability"]),
                         "parameters": dict(e["parameters"])})
    return rows


def control_points(p: dict) -> np.ndarray:
    """(5, 2) (cranial, dorsal) in mm: ground front, ground back, air front, air top, air back."""
    return np.array([[p["ground_front_cranial"], 0.0], [p["ground_back_cranial"], 0.0],
                     [p["air_front_cranial"], p["air_front_dorsal"]], [p["air_top_cranial"], p["air_top_dorsal"]],
                     [p["air_back_cranial"], p["air_back_dorsal"]]])


def mean_trajectory(parameter_sets: Sequence[dict], n: int = 200) -> np.ndarray:
    """The mean (cranial, dorsal) foot path over individuals, averaging each time step of the period."""

    paths = [gait_for(p).trajectory(n)[:, 1:3] for p in parameter_sets]
    return np.mean(paths, axis=0)


@dataclass
class Exp1Analysis:
    out_dir: Path
    table: list
    h1: stats.Verdict
    n: dict
    figures: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    run_level: list = field(default_factory=list)  # stats.RunLevelRow per parameter
    h1_run_level: stats.Verdict | None = None


def analyse(out, finished_only: bool = True) -> Exp1Analysis:
    """Write Experiment 1's analysis into OUT/analysis/ and return it."""

    out = Path(out)
    meta, fronts = load_runs(out)
    options = Exp1Options.from_dict(meta["options"])
    surfaces = list(options.surfaces)
    adir = out / "analysis"
    adir.mkdir(parents=True, exist_ok=True)
    pooled = {s: pareto_individuals(fronts, s, finished_only) for s in surfaces}

    # global front of each surface (non-dominated among the pooled run fronts)
    global_rows: dict[str, list[dict]] = {}
    for s, rows in pooled.items():
        pts = np.array([[r["speed"], r["stability"]] for r in rows]).reshape(-1, 2)
        mask = non_dominated(pts) if len(pts) else np.zeros(0, bool)
        for r, g in zip(rows, mask):
            r["global_front"] = bool(g)
        global_rows[s] = [r for r in rows if r["global_front"]]
    with open(adir / "pareto_fronts.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["surface", "run", "individual_id", "speed_m_per_min", "stability", "global_front", *PARAMETER_NAMES])
        for s in surfaces:
            for r in pooled[s]:
                w.writerow([s, r["run"], r["individual_id"], repr(r["speed"]), repr(r["stability"]),
                            int(r["global_front"]), *(repr(r["parameters"][n]) for n in PARAMETER_NAMES)])

    # Mann-Whitney U per parameter between the first two surfaces (A vs B)
    groups = {s: {n: [r["parameters"][n] for r in pooled[s]] for n in PARAMETER_NAMES} for s in surfaces}
    sa, sb = surfaces[0], surfaces[1]
    table = stats.mann_whitney_table(groups[sa], groups[sb], PARAMETER_NAMES)
    with open(adir / "mann_whitney.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["parameter", "U", "p", "p_holm", "significant", "n_a", "n_b", "median_a", "median_b"])
        for r in table:
            w.writerow([r.parameter, repr(r.U), repr(r.p), repr(r.p_holm), str(r.significant).lower(),
                        r.n_a, r.n_b, repr(r.median_a), repr(r.median_b)])
    h1 = stats.h1_verdict(table)

    # the same test with the run as the unit: per-run medians (a front's members are not independent)
    by_run = {s: {} for s in surfaces}
    for s in (sa, sb):
        for r in pooled[s]:
            by_run[s].setdefault(r["run"], {n: [] for n in PARAMETER_NAMES})
            for n in PARAMETER_NAMES:
                by_run[s][r["run"]][n].append(r["parameters"][n])
    run_table = stats.run_level_table(by_run[sa], by_run[sb], PARAMETER_NAMES)
    with open(adir / "mann_whitney_runs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["parameter", "U", "p", "p_holm", "significant", "runs_a", "runs_b", "median_a", "median_b",
                    "min_p"])
        for r in run_table:
            w.writerow([r.parameter, repr(r.U), repr(r.p), repr(r.p_holm), str(r.significant).lower(),
                        r.runs_a, r.runs_b, repr(r.median_a), repr(r.median_b), repr(r.min_p)])
    h1_runs = stats.h1_run_level_verdict(run_table)

    # hypervolume: mean and 95% confidence band per surface
    hv = {}
    with open(adir / "hypervolume.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["surface", "evaluations", "mean", "ci_low", "ci_high", "runs"])
        for s in surfaces:
            curves = [r.hypervolume for r in fronts if r.surface == s and r.hypervolume
                      and (r.state == "finished" or not finished_only)]
            mean, lo, hi = stats.mean_ci(curves)
            hv[s] = (mean, lo, hi, len(curves))
            for k in range(len(mean)):
                w.writerow([s, k + 1, repr(float(mean[k])), repr(float(lo[k])), repr(float(hi[k])), len(curves)])

    sig = {r.parameter for r in table if r.significant}
    units = {n: PARAMETER_BY_NAME[n].unit for n in PARAMETER_NAMES}
    figs = {}
    with FIGURE_LOCK:
        figs["pareto"] = figures.pareto_fronts(
            {s: [(r["speed"], r["stability"]) for r in pooled[s]] for s in surfaces},
            {s: [(r["speed"], r["stability"]) for r in global_rows[s]] for s in surfaces}, adir / "pareto.png")
        figs["hypervolume"] = figures.hypervolume_band(hv, adir / "hypervolume.png")
        figs["parameters"] = figures.parameter_boxes(groups, PARAMETER_NAMES, units, sig, adir / "parameters.png")
        figs["rainclouds"] = figures.rainclouds(groups, RAINCLOUD_PARAMETERS, units, sig, adir / "rainclouds.png")
        with_points = {s: rows for s, rows in pooled.items() if rows}
        figs["trajectory"] = figures.trajectories(
            {s: mean_trajectory([r["parameters"] for r in rows]) for s, rows in with_points.items()},
            {s: np.array([control_points(r["parameters"]) for r in rows]) for s, rows in with_points.items()},
            adir / "trajectory.png")

    summary = {
        "experiment": "exp1", "id": meta["id"], "options": options.to_dict(),
        "runs": [{"name": r.name, "surface": r.surface, "run_id": r.run_id, "state": r.state,
                  "front_size": len(r.front), "final_hypervolume": r.hypervolume[-1] if r.hypervolume else 0.0,
                  "evaluations": len(r.hypervolume),
                  "in_global_front": any(g["run"] == r.name for g in global_rows.get(r.surface, []))}
                 for r in fronts],
        "pareto_individuals": {s: len(pooled[s]) for s in surfaces},
        "global_front_size": {s: len(global_rows[s]) for s in surfaces},
        "final_hypervolume_mean": {s: (float(hv[s][0][-1]) if len(hv[s][0]) else 0.0) for s in surfaces},
        "final_hypervolume_ci": {s: ([float(hv[s][1][-1]), float(hv[s][2][-1])] if len(hv[s][0]) else None)
                                 for s in surfaces},
        "significant": [r.parameter for r in table if r.significant],
        "mann_whitney": [asdict(r) for r in table],
        "h1": {"supported": h1.supported, "text": h1.text},
        "significant_run_level": [r.parameter for r in run_table if r.significant],
        "mann_whitney_runs": [asdict(r) for r in run_table],
        "h1_run_level": {"supported": h1_runs.supported, "text": h1_runs.text},
        "figures": {k: str(Path(v).name) for k, v in figs.items()},
    }
    (adir / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    return Exp1Analysis(adir, table, h1, summary["pareto_individuals"], figs, summary, run_table, h1_runs)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float):
        return None
    raise TypeError(type(o))


def start(out, options: Exp1Options) -> dict:
    """Create or continue the experiment directory (raises ExperimentError on other options)."""
    return open_experiment(out, "exp1", options.to_dict(), added_later=ADDED_LATER)
