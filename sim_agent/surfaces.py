"""Surfaces A-D as one parametrised family, as data (the one table), extensible from TOML/JSON.

The paper's surfaces are carpets. A surface is
- its base contact, applied through explicit foot-floor contact pairs: direct-format compliance
  (solref = -contact_stiffness -contact_damping with a constant impedance contact_impedance, so the
  sinkage grows with the load on the foot), a stiff friction constraint (friction_timeconst, so
  stance feet grip instead of creeping) and a friction that may differ along the contact frame's
  two tangent axes (friction, friction_cross: "strands");
- pile drag: a foot below the surface feels a small force against its horizontal velocity,
  pile_drag N s/m at pile_depth m of penetration or deeper (scaled down above), never Coulomb;
- an optional texture (coarse surfaces): a height field of knots (paraboloid caps on a jittered grid
  knot_spacing m apart, radius knot_radius_min..max, protruding knot_height_min..max above the
  surface), drawn from (texture_seed, the evaluation's seed), so every evaluation meets different
  ground. Between the knots the field lies texture_depth below the surface (out of the feet's reach),
  and the knots have their own contact (texture_stiffness, texture_damping, texture_friction,
  texture_friction_cross): harder than a soft base, as D's strands are.
Lengths in m, times in s, stiffness in the direct solref format. `Surface.parameters()` is the flat
dict recorded with every evaluation result (the evaluation adds what its randomization drew).

User surfaces come from a config file (`--surfaces-config FILE`, .toml or .json):

    [surfaces.E]                 # JSON: {"surfaces": {"E": {...}}}
    base = "B"                   # start from B's values (optional)
    description = "wet sand"
    contact_stiffness = 300.0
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
    """One surface (see the module docstring for what each group of fields means)."""

    name: str
    description: str = ""
    hardness: str = "hard"  # label only: hard | soft
    texture: str = "fine"  # label only: fine | coarse
    # Base contact (foot-floor pairs): direct solref (-stiffness, -damping), constant impedance.
    contact_stiffness: float = 20000.0
    contact_damping: float = 300.0
    contact_impedance: float = 0.95  # solimp d0 = dwidth
    friction: float = 1.2  # along the contact frame's first tangent
    friction_cross: float = 0.0  # along the second tangent; 0 = same as friction (isotropic)
    friction_timeconst: float = 0.004  # s, solreffriction: stiff grip (>= 2 x timestep)
    # Pile drag on a foot below the surface (N s/m at pile_depth or deeper).
    pile_drag: float = 0.0
    pile_depth: float = 0.01
    # Texture: a seeded height field of knots (knot_spacing 0 = flat, no field).
    knot_spacing: float = 0.0
    knot_radius_min: float = 0.01
    knot_radius_max: float = 0.025
    knot_height_min: float = 0.004
    knot_height_max: float = 0.015
    texture_depth: float = 0.002  # m below the surface where there is no knot
    texture_cell: float = 0.01  # m, height-field resolution
    texture_stiffness: float = 20000.0
    texture_damping: float = 300.0
    texture_friction: float = 1.2
    texture_friction_cross: float = 0.0  # 0 = same as texture_friction
    texture_seed: int = 0
    # Area covered by the texture (m, world frame; the robot starts at the origin walking +y).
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
        for f in ("contact_stiffness", "contact_damping", "texture_stiffness", "texture_damping", "friction",
                  "texture_friction", "pile_depth", "texture_cell"):
            need(getattr(self, f) > 0, f"{f} must be > 0, got {getattr(self, f)}")
        for f in ("friction_cross", "texture_friction_cross", "pile_drag"):
            need(getattr(self, f) >= 0, f"{f} must be >= 0, got {getattr(self, f)}")
        need(0.0 < self.contact_impedance < 1.0, f"contact_impedance must be in (0, 1), got {self.contact_impedance}")
        need(self.friction_timeconst >= 0.004,
             f"friction_timeconst must be >= 0.004 s (2 x timestep), got {self.friction_timeconst}")
        need(self.knot_spacing == 0 or self.knot_spacing >= 0.03,
             f"knot_spacing must be 0 (flat) or >= 0.03 m, got {self.knot_spacing}")
        need(0 < self.knot_radius_min <= self.knot_radius_max, "need 0 < knot_radius_min <= knot_radius_max")
        need(0 < self.knot_height_min <= self.knot_height_max, "need 0 < knot_height_min <= knot_height_max")
        need(self.texture_depth > 0, f"texture_depth must be > 0 m, got {self.texture_depth}")
        need(self.texture_cell <= self.knot_radius_min, "texture_cell must be <= knot_radius_min (knots need cells)")
        need(self.area_x_min < self.area_x_max and self.area_y_min < self.area_y_max, "the texture area is empty")

    @property
    def textured(self) -> bool:
        return self.knot_spacing > 0

    @property
    def solref(self) -> tuple[float, float]:
        """The base contact's solref, direct format."""
        return (-self.contact_stiffness, -self.contact_damping)

    def pair_friction(self, texture: bool = False) -> tuple[float, float, float, float, float]:
        """Five-coefficient friction of a foot contact pair (tangent 1, tangent 2, torsion, roll, roll)."""
        mu, cross = (self.texture_friction, self.texture_friction_cross) if texture else (self.friction,
                                                                                          self.friction_cross)
        return (mu, cross or mu, 0.005, 0.0001, 0.0001)

    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """The height field's cell centres: xs (ncol,), ys (nrow,), m."""
        nx = int(round((self.area_x_max - self.area_x_min) / self.texture_cell)) + 1
        ny = int(round((self.area_y_max - self.area_y_min) / self.texture_cell)) + 1
        return np.linspace(self.area_x_min, self.area_x_max, nx), np.linspace(self.area_y_min, self.area_y_max, ny)

    def knots(self, seed: int = 0) -> np.ndarray:
        """The texture of an evaluation with this seed: rows (x, y, radius, height) in m; empty if flat."""
        if not self.textured:
            return np.zeros((0, 4))
        rng = np.random.default_rng([self.texture_seed, seed])
        xs = np.arange(self.area_x_min, self.area_x_max, self.knot_spacing)
        ys = np.arange(self.area_y_min, self.area_y_max, self.knot_spacing)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        n = gx.size
        jitter = (rng.random((n, 2)) - 0.5) * self.knot_spacing * 0.8  # irregular, never overlapping cells
        radius = rng.uniform(self.knot_radius_min, self.knot_radius_max, n)
        height = rng.uniform(self.knot_height_min, self.knot_height_max, n)
        return np.column_stack([gx.ravel() + jitter[:, 0], gy.ravel() + jitter[:, 1], radius, height])

    def heights(self, seed: int = 0) -> np.ndarray:
        """The height field (nrow = len(ys), ncol = len(xs)) of that texture, m relative to the surface:
        each knot a paraboloid cap, texture_depth below the surface elsewhere."""
        xs, ys = self.grid()
        z = np.full((len(ys), len(xs)), -self.texture_depth)
        k = self.knots(seed)
        if not len(k):
            return z
        x, y, r, h = (c[:, None] for c in k.T)
        # Every knot at once over a window of cells wide enough for the largest knot: a cell beyond a
        # knot's radius gets a cap <= 0, i.e. the floor, as it would untouched (the same values as
        # knot by knot, to the bit: each cell's cap is the same float expression, and max is exact).
        c0 = np.searchsorted(xs, k[:, 0] - k[:, 2])[:, None]
        r0 = np.searchsorted(ys, k[:, 1] - k[:, 2])[:, None]
        w = int(np.ceil(2 * self.knot_radius_max / self.texture_cell)) + 2
        cols, rows = c0 + np.arange(w), r0 + np.arange(w)  # (n, w) each
        inx, iny = cols < len(xs), rows < len(ys)
        cols, rows = np.minimum(cols, len(xs) - 1), np.minimum(rows, len(ys) - 1)
        dx = xs[cols] - x  # (n, w)
        dy = ys[rows] - y
        cap = h[:, :, None] * (1.0 - (dx[:, None, :] * dx[:, None, :] + dy[:, :, None] * dy[:, :, None])
                               / (r * r)[:, :, None])  # (n, row, col)
        on = (cap > 0) & iny[:, :, None] & inx[:, None, :]
        at = (np.broadcast_to(rows[:, :, None] * len(xs), cap.shape)[on]
              + np.broadcast_to(cols[:, None, :], cap.shape)[on])
        np.maximum.at(z.reshape(-1), at, cap[on])
        return z

    def parameters(self) -> dict[str, float | str | bool]:
        """Flat description recorded with every result (str -> float | str | bool)."""
        out: dict[str, float | str | bool] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = float(v) if isinstance(v, int) and not isinstance(v, bool) else v
        out["textured"] = self.textured
        return out


# The one table of built-in surfaces (docs/sim.md "Surfaces A-D"). The starting values were hand-set
# (a soft base sinks a few mm standing, in proportion to the load; knots at centimetre scale); the
# fields marked "calibrated" are the fit of docs/calibration/surfaces-calibrated.toml (report beside
# it), made against the paper's Experiment 2 distance matrix and speed observations only (never
# Experiment 1's H1 outcome): the best of the restarts in docs/calibration/README.md, from the
# previous calibrated table, on 8 Pareto-optimal individuals of an Experiment 1 on that table, by
#   dyret calibrate --from runs/exp1-start --individuals 8 --repeats 2 --budget 50 --patience 4 --cma-seed 1 ...
# (CMA-ES, 51 candidates x 8 individuals x 4 surfaces x 2 repeats; values to 6 digits).
_SOFT = dict(hardness="soft", contact_impedance=0.9, pile_depth=0.01)
_COARSE = dict(texture="coarse", knot_spacing=0.07, knot_radius_min=0.015, knot_radius_max=0.03,
               knot_height_min=0.004)
BUILTIN: dict[str, Surface] = {
    "A": Surface("A", "hard, fine, high friction carpet (concrete)",
                 friction=1.48060),  # calibrated
    "B": Surface("B", "soft, fine pile carpet (sand): feet sink in, in proportion to the load",
                 contact_stiffness=2823.00, contact_damping=292.636, friction=1.38253,  # calibrated
                 pile_drag=2.72636, **_SOFT),  # calibrated
    "C": Surface("C", "hard carpet with large knots (hard-packed soil): seeded height field", texture_seed=3,
                 knot_height_max=0.0130530, **_COARSE),  # calibrated
    "D": Surface("D", "soft carpet with harder strands in many directions (grass): soft base, seeded knots "
                      "harder than the base with direction-dependent friction", texture_seed=4, friction=1.0,
                 friction_cross=0.7, texture_depth=0.015, texture_friction=1.3, texture_friction_cross=0.6,
                 contact_stiffness=3759.86, contact_damping=80.7134, knot_height_max=0.00453192,  # calibrated
                 pile_drag=3.0, **_SOFT, **_COARSE),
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
