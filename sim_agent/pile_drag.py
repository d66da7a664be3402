"""The pile drag of soft surfaces (surfaces.Surface.pile_drag) as a MuJoCo passive-force plugin.

The force (pile_drag.c) acts every physics step inside mj_step, so a walk on B or D is stepped in
C by mujoco.rollout as on A and C, on any thread, with no Python per sample. The plugin is built
from pile_drag.c with the system's C compiler (`cc`, or $CC) against the installed MuJoCo on first
use, kept in the user's cache directory under a name that says its source and MuJoCo version, and
loaded once per process. A surface without pile drag needs neither.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import subprocess
import tempfile
import threading
from pathlib import Path

import mujoco

from common.errors import UserError

PLUGIN = "dyret.pile_drag"
SOURCE = Path(__file__).with_name("pile_drag.c")
_lock = threading.Lock()
_loaded: list[ctypes.CDLL] = []  # kept for the life of the process (MuJoCo holds its functions)


class PileDragError(UserError):
    """The plugin could not be built or loaded (the message says why and what to do)."""


def _mujoco_library() -> Path:
    here = Path(mujoco.__file__).parent
    found = sorted(here.glob("libmujoco.so*")) + sorted(here.glob("libmujoco*.dylib"))
    if not found:
        raise PileDragError(f"pile drag: no MuJoCo library found beside {mujoco.__file__}")
    return found[0]


def library_path() -> Path:
    """Where the built plugin is kept: the cache directory, named after its source and MuJoCo."""
    lib = _mujoco_library()
    key = hashlib.sha256(SOURCE.read_bytes() + mujoco.__version__.encode() + lib.name.encode()).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dyret"
    return cache / f"pile_drag-{key}.so"


def _build(out: Path) -> None:
    lib = _mujoco_library()
    cc = shlex.split(os.environ.get("CC", "cc"))
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        tmp_out = Path(tmp) / out.name
        cmd = [*cc, "-O2", "-fPIC", "-shared", "-ffp-contract=off", f"-I{lib.parent / 'include'}", str(SOURCE),
               "-o", str(tmp_out), str(lib), f"-Wl,-rpath,{lib.parent}"]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except FileNotFoundError:
            raise PileDragError(f"pile drag: the plugin is built from {SOURCE.name} with a C compiler, and "
                                f"there is none ({cc[0]!r} not found): install one (e.g. apt install gcc) "
                                f"or set CC") from None
        if r.returncode != 0:
            raise PileDragError(f"pile drag: building the plugin failed ({' '.join(cmd)}): {r.stderr.strip()[-500:]}")
        os.replace(tmp_out, out)  # atomic: processes building at once each put a whole file


def load() -> None:
    """Build the plugin if it is not in the cache yet, and load it into this process (once)."""
    with _lock:
        if _loaded:
            return
        out = library_path()
        if not out.exists():
            try:
                _build(out)
            except OSError as e:  # the cache directory cannot be written
                raise PileDragError(f"pile drag: cannot build the plugin into {out.parent}: {e} (set XDG_CACHE_HOME "
                                    f"to a writable directory)") from None
        try:
            _loaded.append(ctypes.CDLL(str(out)))
        except OSError as e:
            raise PileDragError(f"pile drag: cannot load the plugin {out}: {e} (delete it to rebuild)") from None


def add(s: mujoco.MjSpec, sites: list[str], drag: float, depth: float, radius_m: float) -> None:
    """Give the spec's foot sites (spheres of radius_m) the pile drag: drag N s/m at depth m below
    the surface or deeper (the numbers go to the plugin as text that parses back to the same bits)."""
    load()
    s.activate_plugin(PLUGIN)
    p = s.add_plugin(name="pile_drag", plugin_name=PLUGIN, active=True)
    p.config = {"sites": " ".join(sites), "drag": repr(float(drag)), "depth": repr(float(depth)),
                "radius": repr(float(radius_m))}
