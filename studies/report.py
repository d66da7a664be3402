"""Figures and a Markdown summary of one or more runs (`dyret report`).

- pareto.png: speed (m/min) vs stability of every counting evaluation (grey), each run's
  non-dominated front highlighted in its own colour; for runs that also minimise the cost of
  transport, the three 2-D projections of the front (speed-stability, speed-cost, stability-cost);
- hypervolume.png: hypervolume of the non-dominated set so far against evaluations (reference
  speed 0 m/min, stability -1), one line per run;
- foot_paths.png (when the results carry foot paths): commanded against measured foot paths of the
  best individuals (the fastest, the steadiest and the middle of each run's front), each leg in its
  hip frame seen from the side (forward y against up z, mm);
- summary.md: runs, evaluations by status, best speed, best stability, final hypervolume, and the
  key parameters of the front members.

matplotlib runs on the Agg backend (no display needed) and is imported only when drawing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from common import foot_paths as fp
from common import geometry as geo
from common import objectives as obj
from common.output_file import write_output, write_text

from optimizer_agent.store import COUNTING_STATUSES, STATUSES, RunStore

FOOT_PATH_INDIVIDUALS = 3  # per run: the fastest, the steadiest and the middle of the front
KEY_PARAMETERS = ("frequency", "lift_duration", "ground_front_cranial", "ground_back_cranial",
                  "femur_length", "tibia_length")


@dataclass
class RunData:
    """What a report needs of one run (read once, store closed)."""

    run_dir: Path
    run_id: str
    state: str
    surface: str
    counts: dict[str, int]
    points: list[tuple[float, float]]  # (speed m/min, stability) of every counting evaluation
    front: list[dict] = field(default_factory=list)  # store.best_front()
    hypervolume: list[tuple[int, float]] = field(default_factory=list)  # (evaluations, hv)
    foot_paths: list[tuple[dict, dict]] = field(default_factory=list)  # (front member, traces["foot_paths"])
    cots: list[float] = field(default_factory=list)  # cost of transport of every counting evaluation that has one
    objectives: tuple[str, ...] = obj.DEFAULT  # the run's (common.objectives)
    evaluations: list[dict] = field(default_factory=list)  # every counting evaluation (rows of the store)

    @property
    def lowest_cot(self) -> float | None:
        return min(self.cots) if self.cots else None

    @property
    def final_hypervolume(self) -> float:
        return self.hypervolume[-1][1] if self.hypervolume else 0.0


def load_run(run_dir) -> RunData:
    with RunStore.open(run_dir, readonly=True) as s:
        evals = s.evaluations(statuses=COUNTING_STATUSES)
        surfaces = sorted({e["surface"] for e in evals if e["surface"]})
        return RunData(
            run_dir=Path(run_dir),
            run_id=s.run_id,
            state=s.state,
            surface=",".join(surfaces) or str(s.config.get("surface", "")),
            counts=s.counts(),
            points=[(e["speed_m_per_min"], e["stability"]) for e in evals],
            front=s.best_front(),
            hypervolume=s.hypervolume_history(),
            foot_paths=_best_foot_paths(s, s.best_front()),
            cots=[e["cost_of_transport"] for e in evals if e["cost_of_transport"] is not None],
            objectives=s.objectives_names,
            evaluations=evals,
        )


def _best_foot_paths(store: RunStore, front: list[dict]) -> list[tuple[dict, dict]]:
    """(member, foot paths) of the fastest, the steadiest and the middle front members whose
    stored traces carry foot paths (only their traces are read)."""
    if not front:
        return []
    picks = [front[0], max(front, key=lambda e: e["stability"]), front[len(front) // 2]]
    out, seen = [], set()
    for e in picks:
        if e["eval_id"] in seen or len(out) >= FOOT_PATH_INDIVIDUALS:
            continue
        seen.add(e["eval_id"])
        traces = store.traces(e["eval_id"]) if e.get("has_traces") else None
        paths = traces.get("foot_paths") if isinstance(traces, dict) else None
        if isinstance(paths, dict) and paths.get("t"):
            out.append((e, paths))
    return out


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pareto_figure(runs: Sequence[RunData], path) -> Path:
    """Speed vs stability: all counting evaluations grey, each run's front in its colour; the
    projections of pareto_projections when a run has more objectives."""
    names = obj.parse({n for r in runs for n in r.objectives} or obj.DEFAULT)
    if names != obj.DEFAULT:
        return pareto_projections(runs, names, path)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=120)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, r in enumerate(runs):
        if r.points:
            xs, ys = zip(*r.points)
            ax.scatter(xs, ys, s=10, color="0.75", label="all evaluations" if k == 0 else None, zorder=1)
        if r.front:
            fx = [e["speed_m_per_min"] for e in r.front]
            fy = [e["stability"] for e in r.front]
            c = colours[k % len(colours)]
            ax.step(fx, fy, where="post", color=c, alpha=0.6, zorder=2)
            ax.scatter(fx, fy, s=28, color=c, edgecolor="k", linewidth=0.5, zorder=3,
                       label=f"{r.run_id} ({r.surface or '?'}) front")
    ax.set_xlabel("speed (m/min)")
    ax.set_ylabel("stability")
    ax.set_title("Pareto front")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    path = write_output(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return path


def pareto_projections(runs: Sequence[RunData], names: Sequence[str], path) -> Path:
    """One panel per pair of objectives: every counting evaluation grey, each run's front (in all
    its objectives: a projection shows members that look dominated in two) in its colour."""
    plt = _pyplot()
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.6 * len(pairs), 4.4), dpi=120)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (a, b) in zip(np.atleast_1d(axes), pairs):
        for k, r in enumerate(runs):
            if r.evaluations:
                ax.scatter([obj.value(e, a) for e in r.evaluations], [obj.value(e, b) for e in r.evaluations], s=8,
                           color="0.75", label="all evaluations" if k == 0 else None, zorder=1)
            if r.front:
                ax.scatter([obj.value(e, a) for e in r.front], [obj.value(e, b) for e in r.front], s=24,
                           color=colours[k % len(colours)], edgecolor="k", linewidth=0.5, zorder=3,
                           label=f"{r.run_id} ({r.surface or '?'}) front")
        ax.set_xlabel(obj.OBJECTIVES[a].label)
        ax.set_ylabel(obj.OBJECTIVES[b].label)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize="small")
    fig.suptitle(f"Pareto front of {obj.text(names)}, projected (a cost of transport of "
                 f"{obj.COT_REFERENCE:g}: none measured)")
    fig.tight_layout()
    path = write_output(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return path


def hypervolume_figure(runs: Sequence[RunData], path) -> Path:
    """Hypervolume of the non-dominated set so far against counting evaluations, per run."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=120)
    for r in runs:
        if r.hypervolume:
            n, hv = zip(*r.hypervolume)
            ax.plot(n, hv, label=f"{r.run_id} ({r.surface or '?'})")
    ax.set_xlabel("evaluations")
    names = obj.parse({n for r in runs for n in r.objectives} or obj.DEFAULT)
    ax.set_ylabel("hypervolume (ref. " + ", ".join(f"{n} {v:g}" for n, v in zip(names, obj.reference(names))) + ")")
    ax.set_title("Hypervolume")
    ax.grid(alpha=0.3)
    if runs:
        ax.legend(fontsize="small")
    fig.tight_layout()
    path = write_output(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return path


def foot_paths_figure(runs: Sequence[RunData], path) -> Path | None:
    """foot_paths_layout drawn into path; None (nothing drawn) when no run has foot paths."""
    fig = foot_paths_layout(runs)
    if fig is None:
        return None
    path = write_output(path, lambda tmp: fig.savefig(tmp, format="png"))
    _pyplot().close(fig)
    return path


def foot_paths_layout(runs: Sequence[RunData]):
    """Commanded (solid, the gait itself evaluated densely: common.foot_paths.commanded_from_gait)
    against measured (dashed, the walk's samples) foot paths of the runs' best individuals: one row
    per individual, labelled once above it (run, individual, speed, stability), one column per leg,
    side view of the hip frame (y forward, z up, mm, one scale for all) with each leg's RMS error
    (of the samples). A matplotlib Figure, or None when no run has foot paths."""
    rows = []
    for r in runs:
        for e, paths in r.foot_paths:
            t, _, measured = fp.as_arrays(paths)
            rows.append((r, e, fp.commanded_from_gait(e["parameters"], float(t[-1])), measured, fp.error_mm(paths)))
    if not rows:
        return None
    plt = _pyplot()
    ys = np.concatenate([np.concatenate([c[:, :, 1].ravel(), m[:, :, 1].ravel()]) for _, _, c, m, _ in rows])
    zs = np.concatenate([np.concatenate([c[:, :, 2].ravel(), m[:, :, 2].ravel()]) for _, _, c, m, _ in rows])
    pad = 10.0  # mm around the paths
    ylim, zlim = (ys.min() - pad, ys.max() + pad), (zs.min() - pad, zs.max() + pad)
    # each row as tall as its equal-aspect axes need, plus its label, titles and tick labels: no empty bands
    width, axes_w = 12.0, 2.55
    row_h = axes_w * (zlim[1] - zlim[0]) / (ylim[1] - ylim[0]) + 1.05
    fig = plt.figure(figsize=(width, row_h * len(rows) + 0.75), dpi=110, layout="constrained")
    fig.suptitle("Foot paths from joint angles: commanded (the gait) vs measured (hip frames)")
    for i, (sub, (r, e, commanded, measured, err)) in enumerate(zip(np.atleast_1d(fig.subfigures(len(rows), 1)),
                                                                      rows)):
        sub.suptitle(f"{r.run_id}  {e['individual_id']}:  {e['speed_m_per_min']:.2f} m/min, "
                     f"stability {e['stability']:.3f}", x=0.0, ha="left", fontsize="medium", fontweight="bold")
        axes = sub.subplots(1, 4, sharey=True)
        for j, (ax, leg) in enumerate(zip(axes, geo.LEGS)):
            ax.plot(commanded[:, j, 1], commanded[:, j, 2], color="C0", lw=1.2, label="commanded (gait)")
            ax.plot(measured[:, j, 1], measured[:, j, 2], color="C3", lw=1.0, ls="--", label="measured")
            ax.set_title(f"{leg}: RMS {err[leg]:.1f} mm", fontsize="small")
            ax.set(xlim=ylim, ylim=zlim)
            ax.set_aspect("equal", adjustable="box")
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize="small")
            if j == 0:
                ax.set_ylabel("z up (mm)", fontsize="small")
            if i == len(rows) - 1:
                ax.set_xlabel("y forward (mm)", fontsize="small")
        if i == 0:
            sub.legend(*axes[0].get_legend_handles_labels(), loc="upper right", ncol=2, fontsize="small",
                       frameon=False)
    return fig


_MARKDOWN_SPECIAL = str.maketrans({c: "\\" + c for c in "\\`*[]<>|"} | {"&": "&amp;", "\n": " ", "\r": " "})


def md_text(value) -> str:
    """A stored string shown in Markdown as the text it is: no markup, link, HTML or table cell
    can come from it (a backslash before each Markdown character, & as an entity, one line)."""
    return str(value).translate(_MARKDOWN_SPECIAL)


def summary_markdown(runs: Sequence[RunData]) -> str:
    """A short Markdown summary of the runs."""
    lines = ["# DyRET run report", "", "| run | surface | state | " + " | ".join(STATUSES[1:]) +
             " | pending | best speed (m/min) | best stability | final hypervolume | lowest cost of transport |",
             "|---|---|---|" + "---|" * (len(STATUSES) - 1) + "---|---|---|---|---|"]
    for r in runs:
        best_speed = max((p[0] for p in r.points), default=float("nan"))
        best_stab = max((p[1] for p in r.points), default=float("nan"))
        lines.append(
            f"| {md_text(r.run_id)} | {md_text(r.surface or '-')} | {md_text(r.state)} | "
            + " | ".join(str(r.counts.get(s, 0)) for s in STATUSES[1:])
            + f" | {r.counts.get('pending', 0)} | {best_speed:.3f} | {best_stab:.4f} | {r.final_hypervolume:.4f} | "
            + (f"{r.lowest_cot:.3f} |" if r.lowest_cot is not None else "not measured |")
        )
    for r in runs:
        lines += ["", f"## Front of {md_text(r.run_id)} ({len(r.front)} members)", "",
                  "| individual | speed (m/min) | stability | " + " | ".join(KEY_PARAMETERS) + " |",
                  "|---|---|---|" + "---|" * len(KEY_PARAMETERS)]
        for e in r.front:
            p = e["parameters"]
            lines.append(f"| {md_text(e['individual_id'])} | {e['speed_m_per_min']:.3f} | {e['stability']:.4f} | "
                         + " | ".join(f"{p[k]:.3g}" for k in KEY_PARAMETERS) + " |")
    lines += ["", "Units: frequency Hz, lift_duration fraction of the period, lengths mm.", ""]
    return "\n".join(lines)


@dataclass
class Report:
    out_dir: Path
    pareto_png: Path
    hypervolume_png: Path
    summary_md: Path
    summary: str
    foot_paths_png: Path | None = None  # only when a run's results carry foot paths


def make_report(run_dirs: Sequence, out_dir=None) -> Report:
    """Write pareto.png, hypervolume.png, summary.md and (when the results carry them)
    foot_paths.png for the runs into out_dir (default: the first run's RUN_DIR/report/)."""
    if not run_dirs:
        raise ValueError("no run directories given")
    runs = [load_run(d) for d in run_dirs]
    out = Path(out_dir) if out_dir is not None else Path(run_dirs[0]) / "report"
    out.mkdir(parents=True, exist_ok=True)
    summary = summary_markdown(runs)
    md = write_text(out / "summary.md", summary, "report file")
    return Report(out, pareto_figure(runs, out / "pareto.png"), hypervolume_figure(runs, out / "hypervolume.png"),
                  md, summary, foot_paths_figure(runs, out / "foot_paths.png"))


def is_run_dir(path) -> bool:
    return (Path(path) / "run.sqlite").exists()
