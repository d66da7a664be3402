"""The output directory of a new run or experiment: one that does not exist yet, an empty one, or
one that is already ours (it holds the marker file: the caller resumes or refuses it). A directory
of other files, or a regular file, is refused before anything is written: nothing in it changes."""

from __future__ import annotations

import os
from pathlib import Path

from common.errors import UserError

NAMES_SHOWN = 5  # of a refused directory's entries, in the message


class OutDirError(UserError):
    """--out cannot hold a new run or experiment (bad input: exit status 2)."""

    def __init__(self, message: str):
        super().__init__(message, exit_code=2)


def make_out_dir(path, marker: str, what: str, option: str = "--out") -> Path:
    """Path(path), created if missing, after checking that it may hold a new `what` (see the module).

    marker: the file that makes a directory ours (run.sqlite, experiment.json). Raises
    OutDirError naming the path, what is there and what to do.
    """
    path = Path(path)
    choose = f"choose a new or empty directory for {option}"
    if not path.exists():
        if path.is_symlink():
            raise OutDirError(f"{option} {path} is a broken symbolic link; {choose}")
        file = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
        if file is not None:
            raise OutDirError(f"{option} {path}: {file} is a file, not a directory; {choose}")
    elif not path.is_dir():
        raise OutDirError(f"{option} {path} is a file, not a directory; nothing was changed; {choose}")
    elif not (path / marker).exists():
        try:
            names = sorted(os.listdir(path))
        except OSError as e:
            raise OutDirError(f"{option} {path}: cannot list it ({e.strerror or e}); {choose}") from None
        if names:
            shown = ", ".join(names[:NAMES_SHOWN]) + (
                f" and {len(names) - NAMES_SHOWN} more" if len(names) > NAMES_SHOWN else "")
            raise OutDirError(f"{option} {path} is not empty and holds no {what} ({marker}): it holds {shown}; "
                              f"nothing was changed; {choose}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutDirError(f"{option} {path}: cannot create it ({e.strerror or e}); {choose}") from None
    return path
