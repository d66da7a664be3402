"""An experiment directory: OUT/experiment.json (what it is, frozen at the first start), and the
check that a re-run of the same command continues it instead of mixing two experiments."""

from __future__ import annotations

import json
import os
import secrets
import time
from dataclasses import asdict
from pathlib import Path
from typing import Mapping

from optimizer_agent.out_dir import make_out_dir

EXPERIMENT_FILE = "experiment.json"
AGENT_KINDS = ("sim", "robot")  # who evaluates an experiment's individuals
ADDED_LATER = {"kind": "sim", "objectives": "speed,stability"}  # options that experiment files written before them lack, as they were


def check_kind(kind: str) -> None:
    if kind not in AGENT_KINDS:
        raise ValueError(f"kind must be one of {', '.join(AGENT_KINDS)}, got {kind!r}")


class ExperimentOptions:
    """What the options of both experiments (frozen dataclasses) share: their agent kind is checked
    when made, and they are written to experiment.json as a dict, tuples as lists."""

    kind: str

    def __post_init__(self):
        check_kind(self.kind)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


class ExperimentError(RuntimeError):
    """An experiment directory is missing, of another kind, or was started with other options."""


def read_experiment(out) -> dict | None:
    path = Path(out) / EXPERIMENT_FILE
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ExperimentError(f"{path}: not a readable experiment file ({e})") from None


def experiment_kind(path) -> str | None:
    """'exp1', 'exp2' or None (not an experiment directory)."""
    try:
        meta = read_experiment(path)
    except ExperimentError:
        return None
    return meta.get("experiment") if meta else None


def open_experiment(out, kind: str, options: Mapping, added_later: Mapping | None = None) -> dict:
    """The experiment in `out`: created with these options, or the existing one if its options are
    the same (resuming); raises ExperimentError if `out` holds another experiment or other options,
    out_dir.OutDirError if it is a file or a directory of other files.
    `added_later`: options newer than some experiment files, with the value those implicitly had."""
    out = Path(out)
    meta = read_experiment(out)
    if meta is None:
        make_out_dir(out, EXPERIMENT_FILE, "experiment")
        meta = {"experiment": kind, "id": secrets.token_hex(3), "created_at": time.time(), "options": dict(options)}
        tmp = out / f".{EXPERIMENT_FILE}.{os.getpid()}"
        tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, out / EXPERIMENT_FILE)
        return meta
    if meta.get("experiment") != kind:
        raise ExperimentError(f"{out} holds experiment {meta.get('experiment')!r}, not {kind}; choose another --out")
    old = {**(added_later or {}), **meta.get("options", {})}
    diff = {k: (old.get(k), v) for k, v in options.items() if old.get(k) != v}
    if diff:
        what = ", ".join(f"{k} {a!r} (now {b!r})" for k, (a, b) in diff.items())
        raise ExperimentError(f"{out} was started with other options: {what}; re-run with the same options "
                              f"to continue it, or choose another --out")
    return meta
