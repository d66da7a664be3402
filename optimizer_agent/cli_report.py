"""Figures and a summary for one or more runs: the Pareto front (speed vs stability) and the
hypervolume against evaluations as PNG, and summary.md (also printed).

The files go to the first run's RUN_DIR/report/ unless --out is given.
"""

from __future__ import annotations

import sys

EXAMPLES = """examples:
  dyret report runs/a1                          # runs/a1/report/{pareto,hypervolume}.png, summary.md
  dyret report runs/a1 runs/b1 --out figures/   # two runs in one figure, each its colour
"""


def configure(parser) -> None:
    parser.add_argument("run_dirs", metavar="RUN_DIR", nargs="+", help="run directories (hold run.sqlite)")
    parser.add_argument("--out", metavar="DIR", default=None, help="output directory (default: first RUN_DIR/report)")


def run(args) -> int:
    from .report import make_report
    from .store import RunStoreError

    try:
        rep = make_report(args.run_dirs, args.out)
    except (RunStoreError, OSError, ValueError) as e:
        print(f"dyret report: {e}", file=sys.stderr)
        return 1
    print(rep.summary)
    print(f"wrote {rep.pareto_png}, {rep.hypervolume_png}, {rep.summary_md}", file=sys.stderr)
    return 0
