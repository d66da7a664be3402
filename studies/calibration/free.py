"""The free parameters of a calibration and their bounds, from a spec file or inline, and the map
between their values and the unit cube CMA-ES searches (linear, or logarithmic for quantities that
span decades, such as a contact stiffness). docs/calibration/free-parameters.toml is the default.

    [[free]]
    name = "B.contact_stiffness"    # SURFACE.FIELD, or run.FIELD for a run setting
    low = 0.01
    high = 0.1
    scale = "log"                  # linear (default) | log
    note = "B's contact time constant (stiffness)"

Inline (the --free option): "B.friction=0.6:1.4,B.contact_stiffness=400:8000:log".
Which names exist is the simulation's business (sim_agent.overrides checks them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .errors import CalibrationError
from .tomlfile import check_keys, number, read_table

SCALES = ("linear", "log")


@dataclass(frozen=True)
class FreeParameter:
    name: str
    low: float
    high: float
    scale: str = "linear"
    note: str = ""

    def __post_init__(self):
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise CalibrationError(f"free parameter {self.name}: need finite low < high, got {self.low}, {self.high}")
        if self.scale not in SCALES:
            raise CalibrationError(f"free parameter {self.name}: scale must be one of {', '.join(SCALES)}, "
                                   f"got {self.scale!r}")
        if self.scale == "log" and self.low <= 0:
            raise CalibrationError(f"free parameter {self.name}: a log scale needs low > 0, got {self.low}")

    def value(self, u: float) -> float:
        u = min(1.0, max(0.0, float(u)))
        if self.scale == "log":
            return float(math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low))))
        return float(self.low + u * (self.high - self.low))

    def unit(self, v: float) -> float:
        v = min(self.high, max(self.low, float(v)))
        if self.scale == "log":
            return (math.log(v) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (v - self.low) / (self.high - self.low)


def values(free: Sequence[FreeParameter], u) -> dict[str, float]:
    return {f.name: f.value(x) for f, x in zip(free, np.asarray(u, dtype=float))}


def unit(free: Sequence[FreeParameter], vals: Mapping[str, float]) -> np.ndarray:
    return np.array([f.unit(vals[f.name]) for f in free])


def _check(free: list[FreeParameter], where: str) -> tuple[FreeParameter, ...]:
    if not free:
        raise CalibrationError(f"{where}: no free parameters")
    names = [f.name for f in free]
    dup = [n for n in names if names.count(n) > 1]
    if dup:
        raise CalibrationError(f"{where}: {dup[0]} is given twice")
    return tuple(free)


def parse_inline(text: str) -> tuple[FreeParameter, ...]:
    out = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, eq, rng = item.partition("=")
        parts = rng.split(":")
        if not eq or not name.strip() or len(parts) not in (2, 3):
            raise CalibrationError(f"--free {item!r}: expected NAME=LOW:HIGH or NAME=LOW:HIGH:log "
                                   f"(e.g. B.friction=0.6:1.4), or a spec file")
        try:
            low, high = float(parts[0]), float(parts[1])
        except ValueError:
            raise CalibrationError(f"--free {item!r}: LOW and HIGH must be numbers") from None
        out.append(FreeParameter(name.strip(), low, high, parts[2] if len(parts) == 3 else "linear"))
    return _check(out, "--free")


def load_free(spec) -> tuple[FreeParameter, ...]:
    """The free parameters of a spec file (.toml/.json, table list 'free') or of inline text
    (NAME=LOW:HIGH[:log],...); CalibrationError naming the file or item if bad."""
    p = Path(str(spec))
    if p.suffix.lower() not in (".toml", ".json") and "=" in str(spec):
        return parse_inline(str(spec))
    data = read_table(p, "free-parameter spec")
    check_keys(data, ("free", "note"), str(p))
    raw = data.get("free")
    if not isinstance(raw, list):
        raise CalibrationError(f"{p}: expected a list of [[free]] tables (name, low, high, scale)")
    out = []
    for k, t in enumerate(raw):
        w = f"{p} [[free]] #{k + 1}"
        if not isinstance(t, dict):
            raise CalibrationError(f"{w}: expected a table")
        check_keys(t, ("name", "low", "high", "scale", "note"), w, required=("name", "low", "high"))
        if not isinstance(t["name"], str) or "." not in t["name"]:
            raise CalibrationError(f"{w}: 'name' must be SURFACE.FIELD or run.FIELD, got {t['name']!r}")
        out.append(FreeParameter(t["name"], number(t, "low", w), number(t, "high", w), t.get("scale", "linear"),
                                 str(t.get("note", ""))))
    return _check(out, str(p))


# The default free parameters of a floor fitted from walks (`dyret calibrate --from-runs`): the
# surface's contact, friction and pile drag, and on a textured one its texture (the knots' height,
# the depth between them, their contact and friction); bounds wide enough for any carpet of the
# family, widened to hold the start surface's own value.
FLOOR_FIELDS = (("contact_stiffness", 300.0, 30000.0, "log"), ("contact_damping", 20.0, 1000.0, "log"),
                ("friction", 0.5, 1.8, "linear"), ("pile_drag", 0.0, 10.0, "linear"))
TEXTURE_FIELDS = (("knot_height_max", None, 0.019, "linear"), ("texture_depth", 0.001, 0.02, "linear"),
                  ("texture_stiffness", 1000.0, 50000.0, "log"), ("texture_friction", 0.5, 1.8, "linear"))


def floor_defaults(name: str, surface) -> tuple[FreeParameter, ...]:
    """The default free parameters of surface (a sim_agent.surfaces.Surface) fitted as NAME."""
    fields = FLOOR_FIELDS + (TEXTURE_FIELDS if surface.textured else ())
    out = []
    for field, low, high, scale in fields:
        v = float(getattr(surface, field))
        low = surface.knot_height_min if low is None else low  # a knot's height stays above the lowest's
        low, high = min(low, v), max(high, v)
        out.append(FreeParameter(f"{name}.{field}", low, high, scale, f"{name}'s {field.replace('_', ' ')}"))
    return tuple(out)


def on_surface(free: Sequence[FreeParameter], name: str) -> tuple[FreeParameter, ...]:
    """The spec with a bare FIELD (no SURFACE. prefix) taken as NAME.FIELD."""
    return tuple(f if "." in f.name else FreeParameter(f"{name}.{f.name}", f.low, f.high, f.scale, f.note)
                 for f in free)
