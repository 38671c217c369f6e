"""A pseudo-terminal as an emulated device's port, which can be pulled out and plugged back in.

The slave end is the port a host opens; with ``link`` a symbolic link names it, so that a
new pty after :meth:`PtyPort.replug` is found under the same name, as a USB board or adapter
is when its cable is pulled and put back. The emulated side reads and writes the master end.
"""

from __future__ import annotations

import os
import select
import threading
import tty
from pathlib import Path


class PtyPort:
    """The master end of a pty whose slave end is a host's port."""

    def __init__(self, link: str | Path | None = None) -> None:
        self.link = Path(link) if link is not None else None
        self.port = ""
        self.lock = threading.Lock()
        self._master = -1
        self._slave = -1
        self.replug()

    @property
    def plugged(self) -> bool:
        return self._master >= 0

    def replug(self) -> bool:
        """Open a new pty as the port (and point the link at it); False if one is open already."""
        with self.lock:
            if self._master >= 0:
                return False
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._master, self._slave = master, slave
            self.port = os.ttyname(slave)
            if self.link is not None:
                tmp = self.link.with_name(self.link.name + ".new")
                tmp.unlink(missing_ok=True)
                tmp.symlink_to(self.port)
                tmp.replace(self.link)
            return True

    def unplug(self) -> None:
        """Take the port away: the host's reads and writes fail until :meth:`replug`."""
        with self.lock:
            if self._master < 0:
                return
            if self.link is not None:
                self.link.unlink(missing_ok=True)
            for fd in (self._master, self._slave):
                os.close(fd)
            self._master = self._slave = -1

    def read(self, timeout_s: float | None) -> bytes | None:
        """What the host wrote, waiting up to ``timeout_s``; ``None`` when unplugged or unreadable."""
        master = self._master
        if master < 0:
            return None
        try:
            ready, _, _ = select.select([master], [], [], timeout_s)
            return os.read(master, 4096) if ready else b""
        except (OSError, ValueError):  # unplugged under us, or nobody has the port open
            return None

    def write(self, data: bytes, *, drop: bool = True) -> None:
        """Bytes to the host. With ``drop``, bytes the host does not read (a full buffer, no host)
        are dropped, as a real UART drops them; otherwise that raises ``OSError``."""
        with self.lock:
            if self._master < 0:
                return
            try:
                os.write(self._master, data)
            except OSError:
                if not drop:
                    raise
