"""Surfaces A-D as one parametrised family, as data (the one table), extensible from TOML/JSON.

A surface is the floor's contact (hardness via solref/solimp, the floor has priority 1 so its
values govern every foot contact), its friction and an optional seeded texture of half-buried
sphere "knots" (coarse surfaces) whose friction may vary from knot to knot (D: "strands in many
directions"). Lengths in m, times in s. `Surface.parameters()` is the flat dict recorded with every
evaluation result.

User surfaces come from a config file (`--surfaces-config FILE`, .toml or .json):

    [surfaces.E]                 # JSON: {"surfaces": {"E": {...}}}
    base = "B"                   # start from B's values (optional)
    description = "wet sand"
    solref_timeconst = 0.06
    friction = 0.8
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Mapping

import numpy as np


class SurfaceError(ValueError):
    """A surface name or surface configuration that is not valid; the text says which field."""


@dataclass(frozen=True)
class Surface:
    """One surface. Contact: solref (timeconst s, dampratio), solimp (d0, dwidth, width m,
    midpoint, power). Texture: knots on a jittered grid `knot_spacing` m apart over the walking
    area, radius in [knot_radius_min, knot_radius_max] m, protruding [knot_height_min,
    knot_height_max] m above the floor, friction in [knot_friction_min, knot_friction_max]."""

    name: str
    description: str = ""
    hardness: str = "hard"  # label only: hard | soft
    texture: str = "fine"  # label only: fine | coarse
    solref_timeconst: float = 0.005
    solref_dampratio: float = 1.0
    solimp_d0: float = 0.95
    solimp_dwidth: float = 0.99
    solimp_width: float = 0.001
    solimp_midpoint: float = 0.5
    solimp_power: float = 2.0
    friction: float = 1.2
    knot_spacing: float = 0.0  # 0 = flat floor, no knots
    knot_radius_min: float = 0.01
    knot_radius_max: float = 0.02
    knot_height_min: float = 0.004
    knot_height_max: float = 0.012
    knot_friction_min: float = 1.2
    knot_friction_max: float = 1.2
    texture_seed: int = 0
    # Area covered by knots (m, world frame; the robot starts at the origin walking +y).
    area_x_min: float = -0.6
    area_x_max: float = 0.6
    area_y_min: float = -0.7
    area_y_max: float = 2.0

    def __post_init__(self):
        def need(cond: bool, what: str):
            if not cond:
                raise SurfaceError(f"surface {self.name!r}: {what}")

        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float):
                need(math.isfinite(v), f"{f.name} must be finite, got {v!r}")
        need(self.solref_timeconst >= 0.004, f"solref_timeconst must be >= 0.004 s (2 x timestep), got {self.solref_timeconst}")
        need(self.solref_dampratio > 0, f"solref_dampratio must be > 0, got {self.solref_dampratio}")
        for f in ("solimp_d0", "solimp_dwidth", "solimp_midpoint"):
            need(0.0 < getattr(self, f) < 1.0, f"{f} must be in (0, 1), got {getattr(self, f)}")
        need(self.solimp_width > 0, f"solimp_width must be > 0 m, got {self.solimp_width}")
        need(self.solimp_power >= 1, f"solimp_power must be >= 1, got {self.solimp_power}")
        need(self.friction > 0, f"friction must be > 0, got {self.friction}")
        need(self.knot_spacing == 0 or self.knot_spacing >= 0.03,
             f"knot_spacing must be 0 (flat) or >= 0.03 m, got {self.knot_spacing}")
        need(0 < self.knot_radius_min <= self.knot_radius_max,
             "need 0 < knot_radius_min <= knot_radius_max")
        need(0 <= self.knot_height_min <= self.knot_height_max,
             "need 0 <= knot_height_min <= knot_height_max")
        need(self.knot_height_max < self.knot_radius_min * 2,
             "knot_height_max must be below a knot's diameter")
        need(0 < self.knot_friction_min <= self.knot_friction_max,
             "need 0 < knot_friction_min <= knot_friction_max")
        need(self.area_x_min < self.area_x_max and self.area_y_min < self.area_y_max,
             "the knot area is empty")

    @property
    def solref(self) -> tuple[float, float]:
        return (self.solref_timeconst, self.solref_dampratio)

    @property
    def solimp(self) -> tuple[float, float, float, float, float]:
        return (self.solimp_d0, self.solimp_dwidth, self.solimp_width, self.solimp_midpoint, self.solimp_power)

    def knots(self) -> np.ndarray:
        """The seeded texture: rows (x, y, z_centre, radius, friction) in m; empty if flat."""
        if self.knot_spacing <= 0:
            return np.zeros((0, 5))
        rng = np.random.default_rng(self.texture_seed)
        xs = np.arange(self.area_x_min, self.area_x_max, self.knot_spacing)
        ys = np.arange(self.area_y_min, self.area_y_max, self.knot_spacing)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        n = gx.size
        jitter = (rng.random((n, 2)) - 0.5) * self.knot_spacing * 0.8  # irregular, never overlapping cells
        radius = rng.uniform(self.knot_radius_min, self.knot_radius_max, n)
        height = rng.uniform(self.knot_height_min, self.knot_height_max, n)
        friction = rng.uniform(self.knot_friction_min, self.knot_friction_max, n)
        return np.column_stack([gx.ravel() + jitter[:, 0], gy.ravel() + jitter[:, 1], height - radius, radius, friction])

    def parameters(self) -> dict[str, float | str | bool]:
        """Flat description recorded with every result (str -> float | str | bool)."""
        out: dict[str, float | str | bool] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = float(v) if isinstance(v, int) and not isinstance(v, bool) else v
        out["textured"] = self.knot_spacing > 0
        return out


# The one table of built-in surfaces (method.md "Surfaces", sim.md). Soft values after
# protocols-and-apis.md D.1: low d0 and a wide width give a compliant layer the feet sink into.
_SOFT = dict(hardness="soft", solref_timeconst=0.04, solref_dampratio=1.0, solimp_d0=0.5,
             solimp_dwidth=0.95, solimp_width=0.03)
_COARSE = dict(texture="coarse", knot_spacing=0.07, knot_radius_min=0.01, knot_radius_max=0.025,
               knot_height_min=0.004, knot_height_max=0.015)
BUILTIN: dict[str, Surface] = {
    "A": Surface("A", "hard, fine, high friction (concrete)"),
    "B": Surface("B", "soft, fine (sand): feet sink 1-3 cm", **_SOFT),
    "C": Surface("C", "hard, coarse: seeded knots (hard-packed soil)", texture_seed=3, **_COARSE),
    "D": Surface("D", "soft, coarse: knots of varying friction (grass)", texture_seed=4,
                 knot_friction_min=0.5, knot_friction_max=1.3, friction=1.0, **_SOFT, **_COARSE),
}


def load_surfaces(path: str | Path | None = None) -> dict[str, Surface]:
    """The built-in surfaces plus (overriding) those of a .toml or .json config file."""
    table = dict(BUILTIN)
    if path is None:
        return table
    p = Path(path)
    try:
        text = p.read_text()
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except OSError as e:
        raise SurfaceError(f"cannot read surfaces config {p}: {e}") from None
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise SurfaceError(f"surfaces config {p} is not valid {p.suffix.lstrip('.') or 'TOML'}: {e}") from None
    entries = data.get("surfaces") if isinstance(data, Mapping) else None
    if not isinstance(entries, Mapping):
        raise SurfaceError(f"surfaces config {p}: expected a table 'surfaces' of name -> fields")
    for name, spec in entries.items():
        table[str(name)] = surface_from_dict(str(name), spec, table)
    return table


def surface_from_dict(name: str, spec: Mapping, known: Mapping[str, Surface] = BUILTIN) -> Surface:
    """A Surface from a config entry; `base` names a known surface to start from."""
    if not isinstance(spec, Mapping):
        raise SurfaceError(f"surface {name!r}: expected a table of fields, got {type(spec).__name__}")
    spec = dict(spec)
    base_name = spec.pop("base", None)
    if base_name is not None and base_name not in known:
        raise SurfaceError(f"surface {name!r}: unknown base {base_name!r}; known: {', '.join(known)}")
    base = known[base_name] if base_name is not None else Surface(name)
    types = {f.name: f.type for f in fields(Surface)}
    values = {}
    for key, v in spec.items():
        if key not in types or key == "name":
            raise SurfaceError(f"surface {name!r}: unknown field {key!r}; fields: {', '.join(t for t in types if t != 'name')}")
        want = types[key]
        if want == "str":
            if not isinstance(v, str):
                raise SurfaceError(f"surface {name!r}: field {key!r} must be a string, got {v!r}")
        elif want == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise SurfaceError(f"surface {name!r}: field {key!r} must be an integer, got {v!r}")
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise SurfaceError(f"surface {name!r}: field {key!r} must be a number, got {v!r}")
            v = float(v)
        values[key] = v
    return dataclasses.replace(base, name=name, **values)


def get_surface(name: str, table: Mapping[str, Surface] | None = None) -> Surface:
    table = BUILTIN if table is None else table
    if name not in table:
        raise SurfaceError(f"unknown surface {name!r}; known surfaces: {', '.join(table)}")
    return table[name]
