"""Figures and a summary for runs, or a report across experiments.

A course's run directory (`dyret course`): summary.md (the walk against its baselines, the
switches) and course.png in DIR/report/. Run directories only: the Pareto front (speed vs stability), the hypervolume against
evaluations and (when the results carry them) the best individuals' commanded vs measured foot
paths as PNG, and summary.md (also printed), in the first run's RUN_DIR/report/.

With experiment directories (`dyret experiment exp1|exp2 --out DIR`): each experiment's analysis is
brought up to date, then report.md and report.html (figures embedded) with the figures, the tables
(Mann-Whitney U per parameter, the distance matrix) and the verdicts on H1 and H2 in plain words
next to the paper's findings, in the first directory's report/.
"""

from __future__ import annotations

import sys

from studies.course import course_report, is_course_dir
from studies.experiments.summary import make_any_report
from studies.report import Report
from optimizer_agent.store import RunStoreError

EXAMPLES = """examples:
  dyret report runs/course1                     # runs/course1/report/{summary.md,course.png}
  dyret report runs/a1                          # runs/a1/report/{pareto,hypervolume,foot_paths}.png, summary.md
  dyret report runs/a1 runs/b1 --out figures/   # two runs in one figure, each its colour
  dyret report experiments/exp1 experiments/exp2 --out report/   # report.md, report.html: H1 and H2
"""


def configure(parser) -> None:
    parser.add_argument("run_dirs", metavar="DIR", nargs="+",
                        help="run directories (hold run.sqlite) or experiment directories (hold experiment.json)")
    parser.add_argument("--out", metavar="DIR", default=None, help="output directory (default: first DIR/report)")
    parser.add_argument("--no-reanalyse", action="store_true",
                        help="use the experiments' stored analysis as it is (default: redo it first)")


def run(args) -> int:
    if any(is_course_dir(d) for d in args.run_dirs):
        return _course(args)
    try:
        rep = make_any_report(args.run_dirs, args.out, reanalyse=not args.no_reanalyse)
    except (RunStoreError, OSError, ValueError) as e:
        print(f"dyret report: {e}", file=sys.stderr)
        return 1
    if isinstance(rep, Report):
        print(rep.summary)
        figures = [rep.pareto_png, rep.hypervolume_png] + ([rep.foot_paths_png] if rep.foot_paths_png else [])
        print(f"wrote {', '.join(map(str, figures))}, {rep.summary_md}", file=sys.stderr)
        return 0
    print(rep.text)
    print(f"wrote {rep.markdown}, {rep.html}", file=sys.stderr)
    return 0


def _course(args) -> int:
    """A `dyret course` run directory: summary.md and course.png in DIR/report."""
    if len(args.run_dirs) != 1:
        print("dyret report: a course's run directory is reported alone; give one DIR", file=sys.stderr)
        return 2
    try:
        rep = course_report(args.run_dirs[0], args.out)
    except (OSError, ValueError) as e:
        print(f"dyret report: {e}", file=sys.stderr)
        return 1
    print(rep.summary)
    print(f"wrote {rep.figure}, {rep.summary_md}", file=sys.stderr)
    return 0
