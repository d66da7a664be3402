"""The simulation's config file (`dyret sim --sim-config FILE.toml`): the randomization spreads.

    [randomization]          # any of randomize.Randomization's fields; those left out keep their default
    friction = 0.25          # relative spreads: each factor is drawn uniform in 1 +- spread (0 = off, < 1)
    contact_stiffness = 0.3
    contact_damping = 0.3
    mass = 0.1
    servo_gain = 0.4
    sensor_noise = 0.3
    latency_max_s = 0.016    # s, 0..0.02 (one control tick)
    start_pose_rad = 0.05    # rad

TOML (or JSON of the same shape). Unknown tables and keys are refused by name, and bad values with
the field and the rule, so a typo never silently leaves the default in place.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Mapping

from .randomize import Randomization

TABLES = ("randomization",)


class SimConfigError(ValueError):
    """A simulation config file that cannot be used; the text names the file, the table and the key."""


@dataclass(frozen=True)
class SimConfig:
    """What a simulation config file sets."""

    randomization: Randomization = field(default_factory=Randomization)
    has_randomization: bool = False  # the file had a [randomization] table


def load_sim_config(path: str | Path) -> SimConfig:
    """The simulation config in a .toml (or .json) file; SimConfigError for anything wrong."""
    p = Path(path)
    try:
        text = p.read_text()
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except OSError as e:
        raise SimConfigError(f"cannot read simulation config {p}: {e}") from None
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SimConfigError(f"simulation config {p} is not valid {'JSON' if p.suffix.lower() == '.json' else 'TOML'}: "
                             f"{e}") from None
    if not isinstance(data, Mapping):
        raise SimConfigError(f"simulation config {p}: expected tables ({', '.join(TABLES)}), got {type(data).__name__}")
    unknown = [k for k in data if k not in TABLES]
    if unknown:
        raise SimConfigError(f"simulation config {p}: unknown table {unknown[0]!r}; known: {', '.join(TABLES)} "
                             "(surfaces go in --surfaces-config)")
    if "randomization" not in data:
        return SimConfig()
    return SimConfig(randomization=randomization_from_dict(data["randomization"], where=f"{p} [randomization]"),
                     has_randomization=True)


def randomization_from_dict(table, where: str = "[randomization]") -> Randomization:
    """A Randomization from a config table: the defaults, with the table's keys set."""
    if not isinstance(table, Mapping):
        raise SimConfigError(f"{where}: expected a table of spreads, got {type(table).__name__}")
    known = [f.name for f in fields(Randomization)]
    values = {}
    for key, v in table.items():
        if key not in known:
            raise SimConfigError(f"{where}: unknown key {key!r}; keys: {', '.join(known)}")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SimConfigError(f"{where}: {key} must be a number, got {v!r}")
        values[key] = float(v)
    try:
        return Randomization(**values)
    except ValueError as e:  # names the field and its rule
        raise SimConfigError(f"{where}: {e}") from None


def checked_path(path: str | Path | None) -> str | None:
    """The absolute path of a simulation config that loads (for agents started elsewhere: a bad
    file is refused here, before anything starts), or None; SimConfigError otherwise."""
    if path is None:
        return None
    load_sim_config(path)
    return str(Path(path).resolve())
