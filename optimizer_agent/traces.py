"""What a run keeps of each evaluation's raw traces (`--traces full|reduced|none`, P10).

Each request names the run's mode, and the agents send no more than it keeps (common.traces); the
optimizer reduces what it receives before storing all the same (an agent may send more). `full`
keeps them as received (about 130 KB per simulated evaluation), `reduced` keeps every signal at
REDUCED_RATE_HZ as float32 (what the reports, the viewer and a replay of a walk need; a few KB),
`none` keeps no traces. The mode is frozen in the run's config (a resume keeps it); a run without
one (made before the option existed) kept full traces.

A reduced record is stored as {"reduced": {...}, field: {"shape", "f4"}} and read back (`expand`)
as the same plain structure as a full one (lists of floats per field), only with fewer samples.
"""

from __future__ import annotations

from typing import Any

import msgspec
import numpy as np

from common.traces import REDUCED_RATE_HZ, check_mode, kept_samples

MODE_OF_OLD_RUNS = "full"  # runs stored before the option existed


def default_mode(kind: str) -> str:
    """Simulated evaluations are cheap to repeat: reduced; the robot's are dear: full."""
    return "full" if kind == "robot" else "reduced"


def for_store(traces: Any, mode: str) -> Any:
    """What to store of `traces` (a common.messages.Traces, a dict of lists, or None) in `mode`."""
    if traces is None or mode == "none":
        return None
    if mode == "full":
        return traces
    check_mode(mode)
    return reduce(traces)


def foot_paths_for_store(foot_paths: Any, mode: str) -> Any:
    """A result's foot paths as the run store keeps them: whole (full), at REDUCED_RATE_HZ as
    float32 like the traces (reduced: what the report's foot-path figure needs), or not at all (none)."""
    if foot_paths is None or mode == "none":
        return None
    if mode == "full":
        return foot_paths
    check_mode(mode)
    plain = foot_paths if isinstance(foot_paths, dict) else msgspec.to_builtins(foot_paths)
    return reduce({"foot_t": plain.get("t") or [], "foot_commanded": plain.get("commanded") or [],
                   "foot_measured": plain.get("measured") or []})


def reduce(traces: Any, rate_hz: float = REDUCED_RATE_HZ) -> dict:
    """Every signal at `rate_hz` (the first sample of each 1/rate_hz slot of its group's time base)
    as float32 bytes; fields without a time base are kept whole, as float32."""
    plain = traces if isinstance(traces, dict) else msgspec.to_builtins(traces)
    kept = kept_samples(plain, rate_hz)
    out: dict[str, Any] = {"reduced": {"rate_hz": rate_hz, "dtype": "float32"}}
    for name, values in plain.items():
        a = np.asarray(values, dtype=np.float32)
        if kept[name] is not None:
            a = a[kept[name]]
        out[name] = {"shape": list(a.shape), "f4": np.ascontiguousarray(a).tobytes()}
    return out


def expand(plain: Any) -> Any:
    """A stored traces record as plain data: a reduced one back to lists of floats per field."""
    if not isinstance(plain, dict):
        return plain
    if "reduced" not in plain:  # full traces (or none), perhaps with reduced foot paths beside them
        return {**plain, "foot_paths": _expand_foot_paths(plain["foot_paths"])} if "foot_paths" in plain else plain
    out: dict[str, Any] = {"reduced": dict(plain["reduced"])}
    for name, v in plain.items():
        if name == "reduced":
            continue
        if name == "foot_paths":  # kept beside the traces, reduced the same way
            out[name] = _expand_foot_paths(v)
            continue
        a = np.frombuffer(v["f4"], dtype="<f4").reshape(v["shape"])
        out[name] = a.astype(np.float64).tolist()
    return out


def _expand_foot_paths(v: Any) -> Any:
    if not isinstance(v, dict) or "reduced" not in v:
        return v
    e = expand(v)
    return {"t": e.get("foot_t", []), "commanded": e.get("foot_commanded", []), "measured": e.get("foot_measured", [])}
