"""The figure of a course walk (`dyret course`): speed and stability per window over the distance
along the course, the segments shaded and named, the adaptive walk's switches marked, the
baselines (if walked) beside it. matplotlib on the Agg backend, imported only when drawing.
Also `course_report`: what `dyret report DIR` makes of a course's run directory."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from common.course import Segment
from common.output_file import write_output

_SHADES = ("#f2f2f2", "#dde6f0", "#f0e6d8", "#e0eedd", "#efdcea", "#e4f0f0")


def course_figure(segments: Sequence[Segment], walks: Mapping[str, Sequence[Mapping]], switches: Sequence[Mapping],
                  path: str | Path, title: str = "") -> Path:
    """walks: name -> timeline rows (y0_m, y1_m, speed_m_per_min, stability), the first drawn
    boldest; switches: the first walk's ({y_m, individual})."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_speed, ax_stab) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax in (ax_speed, ax_stab):
        for i, s in enumerate(segments):
            ax.axvspan(s.start_m, s.end_m, color=_SHADES[i % len(_SHADES)], zorder=0)
        for sw in switches:
            ax.axvline(sw["y_m"], color="crimson", ls="--", lw=0.8, zorder=1)
    for s in segments:
        ax_speed.text((s.start_m + s.end_m) / 2, 1.01, s.surface, transform=ax_speed.get_xaxis_transform(),
                      ha="center", va="bottom")
    for k, (name, rows) in enumerate(walks.items()):
        x = [(r["y0_m"] + r["y1_m"]) / 2 for r in rows]
        style = dict(lw=2.0, marker="o", ms=3, zorder=3) if k == 0 else dict(lw=1.0, alpha=0.8, zorder=2)
        ax_speed.plot(x, [r["speed_m_per_min"] for r in rows], label=name, **style)
        ax_stab.plot(x, [r["stability"] for r in rows], label=name, **style)
    ax_speed.set_ylabel("speed (m/min)")
    ax_stab.set_ylabel("stability")
    ax_stab.set_xlabel("distance along the course (m); dashed: switches of the adaptive walk")
    ax_speed.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = write_output(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return out


def stability_line(c: dict) -> str:
    """The walks' mean stabilities and whether the adaptive walk's is the same or better than each
    baseline's: the speed ratios hold at the same or better stability only where it is."""
    at = c["stability_at_least"]
    h = c["hindsight_pick"]
    of = {"apriori": c["apriori"], "hindsight": c["singles"][h], "oracle": c["oracle"]}
    worse = [n for n in of if not at[n]]
    return (f"stability: adaptive {c['adaptive']['stability']:.3f}, "
            + ", ".join(f"{n} {w['stability']:.3f}" for n, w in of.items())
            + ("; the adaptive walk is as stable or more than every baseline" if not worse else
               f"; the adaptive walk is less stable than {', '.join(worse)} (its ratio there is not at the same stability)"))


# --- `dyret report DIR` on a course's run directory ------------------------------------------
@dataclass
class CourseReport:
    out_dir: Path
    summary_md: Path
    figure: Path
    summary: str


def is_course_dir(path) -> bool:
    """A `dyret course` run directory: its timeline, and no run store."""
    return (Path(path) / "timeline.json").is_file() and not (Path(path) / "run.sqlite").exists()


def _load(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        if not (isinstance(data, dict) and isinstance(data.get("rows"), list) and isinstance(data.get("segments"), list)):
            raise ValueError("no rows or segments")
        return data
    except (OSError, ValueError) as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"{path}: not a course timeline ({e}); walk the course again with `dyret course`") from None


def course_report(course_dir, out_dir=None) -> CourseReport:
    """summary.md (the walk, its switches, the table against the baselines if they were walked) and
    course.png (redrawn from the timelines) of a course run directory, in out_dir (default DIR/report)."""
    d = Path(course_dir)
    main = _load(d / "timeline.json")
    try:
        segments = [Segment(str(s["surface"]), float(s["length_m"]), float(s["start_m"])) for s in main["segments"]]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{d / 'timeline.json'}: its segments are damaged ({e})") from None
    comparison = _load_json(d / "comparison.json")
    walks = {"adaptive": main["rows"]}
    lines = [f"# Course {main.get('course', '?')}", "",
             f"{'agent ' + main['agent'] if main.get('agent') else 'simulation, seed ' + str(main.get('seed'))}, "
             f"prefer {main.get('prefer', 'speed')}, windows of {main.get('window_s', '?')} s", "",
             "| walk | status | distance (m) | time (s) | speed (m/min) | stability | switches |", "|---|---|---|---|---|---|---|"]
    summaries = {"adaptive": main.get("summary", {})}
    for name in ("apriori", "oracle"):
        if (d / f"baseline_{name}.json").is_file():
            b = _load(d / f"baseline_{name}.json")
            walks[name], summaries[name] = b["rows"], b.get("summary", {})
    if comparison:
        h = comparison.get("hindsight_pick")
        summaries[f"hindsight ({h})"] = comparison.get("singles", {}).get(h, {})
    for name, s in summaries.items():
        lines.append(f"| {name} | {s.get('status', '?')} | {s.get('distance_m', 0):.2f} | {s.get('duration_s', 0):.1f} | "
                     f"{s.get('speed_m_per_min', 0):.2f} | {s.get('stability', 0):.3f} | {s.get('switches', 0)} |")
    if comparison:
        if "stability_at_least" in comparison:  # comparisons from before it lack it
            lines += ["", stability_line(comparison)]
        lines += ["", f"vs_apriori={comparison['vs_apriori']:.3f} vs_hindsight={comparison['vs_hindsight']:.3f} "
                      f"vs_oracle={comparison['vs_oracle']:.3f} delay_m={comparison['delay_m']:.3f} "
                      f"(a window is {comparison.get('window_m', 0):.2f} m)"]
    lines += ["", "## Switches", ""] + [
        f"- {s['t_s']:.1f} s, {s['y_m']:.2f} m: {s['individual']}"
        + (f" (legs {s['reconfigure_s']:.1f} s)" if s.get("reconfigure_s") else "") for s in main.get("switches", [])]
    text = "\n".join(lines) + "\n"
    out = Path(out_dir) if out_dir is not None else d / "report"
    out.mkdir(parents=True, exist_ok=True)
    md = write_output(out / "summary.md", lambda tmp: tmp.write_text(text))
    fig = course_figure(segments, walks, main.get("switches", []), out / "course.png",
                        title=f"course {main.get('course', '')}")
    return CourseReport(out, md, fig, text)


def _load_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: unreadable ({e})") from None
    return data if isinstance(data, dict) else None
