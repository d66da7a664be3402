"""What a run keeps of each evaluation's raw traces, and so what an agent sends it (P10).

A request names its run's mode (`EvaluationRequest.traces`) and the agent sends no more than that:
- `full`: every sample (the AHRS and the motion capture at 100 Hz, about 37 KB of JSON per simulated
  second);
- `reduced`: of each signal, the first sample of each 1/REDUCED_RATE_HZ slot of its group's time base,
  unchanged (what the reports, the viewer and a replay of a walk need; a tenth of the bytes);
- `none`: no raw traces.

The foot paths are not raw traces: a result carries them whole in every mode (the viewer draws them).
The run store keeps the same samples (optimizer_agent.traces), so what it stores is the same whether
the agent reduced the traces or the store did; an agent that ignores the mode costs only bytes.
"""

from __future__ import annotations

from typing import Any, get_args

import numpy as np

from . import messages as m

MODES: tuple[str, ...] = get_args(m.TracesMode)
REDUCED_RATE_HZ = 10.0
# the time base of each group of signals: the fields named <group>_* (common.messages.Traces, and
# the foot paths as the store keeps them)
TIME_FIELDS = {"imu": "imu_t", "pose": "pose_t", "foot": "foot_t"}


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"traces mode must be one of {', '.join(MODES)}, got {mode!r}")
    return mode


def slot_indices(t: Any, rate_hz: float = REDUCED_RATE_HZ) -> np.ndarray:
    """The indices of the samples a reduced signal keeps: the first sample of each 1/rate_hz slot of
    its time base `t` (seconds). Applied to its own output it keeps everything (idempotent)."""
    t = np.asarray(t, dtype=np.float64)
    return np.unique(np.floor(t * rate_hz), return_index=True)[1] if len(t) else np.zeros(0, dtype=np.intp)


def reduced_rows(n_rows: int, n_times: int) -> bool:
    """Whether a signal of n_rows is reduced with a time base of n_times samples: only one with a
    row per time sample (anything else is kept whole)."""
    return n_rows == n_times > 0


def for_request(traces: m.Traces | None, mode: str) -> m.Traces | None:
    """The traces an agent sends for a request in `mode`: all of them, the reduced samples
    (unchanged values), or none."""
    if traces is None or check_mode(mode) == "none":
        return None
    if mode == "full":
        return traces
    fields = m.Traces.__struct_fields__
    kept: dict[str, list[int]] = {}  # group -> the indices its signals keep
    for group, tname in TIME_FIELDS.items():
        if tname in fields:
            kept[group] = slot_indices(getattr(traces, tname)).tolist()
    out: dict[str, list] = {}
    for name in fields:
        values, group = getattr(traces, name), name.split("_", 1)[0]
        idx = kept.get(group)
        n_times = len(getattr(traces, TIME_FIELDS[group])) if idx is not None else 0
        out[name] = [values[i] for i in idx] if idx is not None and reduced_rows(len(values), n_times) else list(values)
    return m.Traces(**out)
