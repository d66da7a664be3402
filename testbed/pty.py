"""A pseudo-terminal the emulators serve on, behind a stable symlink (as udev gives real devices).

The emulator reads and writes the master side; the driver opens `path` (a symlink to /dev/pts/N).
The emulator keeps its own slave fd open so the master never sees EIO when the driver closes and
reopens the port. `vanish()` closes both ends and removes the symlink (a USB cable pulled);
`reappear()` makes a new pty behind the same symlink (the device plugged back in).
"""

from __future__ import annotations

import os
import select
import tty


class PtyPort:
    def __init__(self, link_path: str) -> None:
        self.link_path = link_path
        self.master = -1
        self._slave = -1
        self.reappear()

    @property
    def path(self) -> str:
        """The stable name drivers open."""
        return self.link_path

    @property
    def present(self) -> bool:
        return self.master >= 0

    def reappear(self) -> None:
        if self.present:
            return
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        self.master, self._slave = master, slave
        tmp = f"{self.link_path}.tmp{os.getpid()}"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link_path)  # atomic: a driver never sees a half-made link

    def vanish(self) -> None:
        if not self.present:
            return
        if os.path.lexists(self.link_path):
            os.unlink(self.link_path)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = self._slave = -1

    def read(self, timeout_s: float, max_bytes: int = 4096) -> bytes:
        """Bytes the driver wrote, waiting up to `timeout_s`; b"" on timeout or while vanished."""
        if not self.present:
            return b""
        ready, _, _ = select.select([self.master], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self.master, max_bytes)
        except OSError:
            return b""

    def write(self, data: bytes) -> None:
        if not self.present or not data:
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                select.select([], [self.master], [], 0.01)
                continue
            except OSError:
                return
            view = view[n:]

    def discard_input(self) -> None:
        """Drop whatever the driver has written but the emulator has not read."""
        while self.read(0.0):
            pass

    def close(self) -> None:
        self.vanish()
