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

from collections.abc import Mapping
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


def kept_samples(signals: Mapping[str, Any], rate_hz: float = REDUCED_RATE_HZ) -> dict[str, np.ndarray | None]:
    """For each signal (name -> samples, a row per sample): the indices a reduced record keeps, or
    None to keep it whole. Only a signal of a group with a time base here (TIME_FIELDS), and with
    one row per time sample, is reduced."""
    times = {group: signals[tname] or [] for group, tname in TIME_FIELDS.items() if tname in signals}
    slots = {group: slot_indices(t, rate_hz) for group, t in times.items()}
    out: dict[str, np.ndarray | None] = {}
    for name, values in signals.items():
        group = name.split("_", 1)[0]
        rows = len(values) if hasattr(values, "__len__") else 0
        out[name] = slots[group] if group in times and rows == len(times[group]) > 0 else None
    return out


def for_request(traces: m.Traces | None, mode: str) -> m.Traces | None:
    """The traces an agent sends for a request in `mode`: all of them, the reduced samples
    (unchanged values), or none."""
    if traces is None or check_mode(mode) == "none":
        return None
    if mode == "full":
        return traces
    signals = {name: getattr(traces, name) for name in m.Traces.__struct_fields__}
    kept = kept_samples(signals)
    return m.Traces(**{name: list(values) if kept[name] is None else [values[i] for i in kept[name].tolist()]
                       for name, values in signals.items()})
