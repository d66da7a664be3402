"""The default rerun layout: robots in 3-D, signals, the Pareto front, hypervolume and events.

Rebuilt when agents or runs appear, with explicit entity paths (rerun's view contents match a
`/**` suffix only), one tab per agent for its signals and one per run for its front.
"""

from __future__ import annotations

from common import geometry as geo


def default_blueprint(agent_ids=(), run_ids=()):
    import rerun.blueprint as rrb

    agents = sorted(agent_ids)
    runs = sorted(run_ids)
    robots = rrb.Spatial3DView(
        name="robots", origin="/agents",
        contents=[f"+ /agents/{a}/robot/**" for a in agents] or ["+ $origin/**"],
    )
    events = rrb.TextLogView(
        name="events", origin="/",
        contents=["+ /viewer/events"]
        + [f"+ /agents/{a}/{p}" for a in agents for p in ("events", "state", "health/faults")]
        + [f"+ /runs/{r}/{p}" for r in runs for p in ("events", "status")],
    )
    signal_tabs = []
    for a in agents:
        base = f"/agents/{a}"
        signal_tabs.append(rrb.Vertical(
            rrb.TimeSeriesView(name=f"{a} joint position & goal", origin=f"{base}/joints",
                               contents=[f"+ {base}/joints/{j}/{s}" for j in geo.JOINT_NAMES for s in ("position", "goal")]),
            rrb.TimeSeriesView(name=f"{a} current", origin=f"{base}/joints",
                               contents=[f"+ {base}/joints/{j}/current" for j in geo.JOINT_NAMES]),
            rrb.TimeSeriesView(name=f"{a} temperature", origin=f"{base}/joints",
                               contents=[f"+ {base}/joints/{j}/temperature" for j in geo.JOINT_NAMES]
                               + [f"+ {base}/health/max_temperature"]),
            rrb.TimeSeriesView(name=f"{a} power per leg (W)", origin=f"{base}/legs",
                               contents=[f"+ {base}/legs/{leg}/power" for leg in geo.LEGS]),
            rrb.TimeSeriesView(name=f"{a} AHRS", origin=f"{base}/imu"),
            rrb.TimeSeriesView(name=f"{a} legs & health", origin=base,
                               contents=[f"+ {base}/legs/**", f"+ {base}/health/voltage", f"+ {base}/alive"]
                               + [f"- {base}/legs/{leg}/power" for leg in geo.LEGS]),
            name=a,
        ))
    if not signal_tabs:
        signal_tabs.append(rrb.TimeSeriesView(name="signals", origin="/agents"))
    run_tabs = []
    for r in runs:
        base = f"/runs/{r}"
        run_tabs.append(rrb.Vertical(
            rrb.Spatial2DView(name=f"{r} front (x speed m/min, y -stability)", origin=base,
                              contents=[f"+ {base}/front", f"+ {base}/evaluations"]),
            rrb.TimeSeriesView(name=f"{r} hypervolume", origin=base, contents=[f"+ {base}/hypervolume"]),
            rrb.TimeSeriesView(name=f"{r} evaluations", origin=f"{base}/evaluations"),
            rrb.Spatial3DView(name=f"{r} foot paths (commanded blue, measured red)", origin=f"{base}/foot_paths"),
            name=r,
        ))
    if not run_tabs:
        run_tabs.append(rrb.TimeSeriesView(name="runs", origin="/runs"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(robots, events, row_shares=[3, 1]),
            rrb.Tabs(*signal_tabs, name="signals"),
            rrb.Tabs(*run_tabs, name="runs"),
            column_shares=[2, 2, 1.5],
        ),
        collapse_panels=False,
    )
