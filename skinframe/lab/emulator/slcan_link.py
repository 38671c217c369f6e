"""The emulated board behind an SLCAN adapter: CAN frames as SLCAN lines on a pseudo-terminal.

The pty's slave end is the adapter's port (a host opens it with ``interface: slcan``); the
board answers on the master end through :class:`PtySlcanBus`, a python-can bus, so the
board side is the same :class:`~.can_link.CanBoardLink` as on any other CAN bus. With a
``link``, :meth:`PtySlcanBus.unplug` and :meth:`~PtySlcanBus.replug` take the port away and
bring a new one back under the same name, as a USB adapter does when it is pulled out and
plugged in again. :meth:`PtySlcanBus.inject` writes raw bytes to the host (line noise).
"""

from __future__ import annotations

import os
import select
import threading
import tty
from collections import deque
from pathlib import Path
from typing import Any

import can

from skinframe_plugins.can.slcan import LineCodec


class PtySlcanBus(can.BusABC):
    """The adapter's side of an SLCAN port: frames in and out as SLCAN lines on a pty."""

    def __init__(self, link: str | Path | None = None, **kwargs: Any) -> None:
        self.link = Path(link) if link is not None else None
        self.port = ""
        self._master = -1
        self._slave = -1
        self._io = threading.Lock()
        self._codec = LineCodec()
        self._frames: deque[can.Message] = deque()
        self.replug()
        self.channel_info = f"SLCAN pty {self.link or self.port}"
        super().__init__(channel=self.port, **kwargs)

    def replug(self) -> None:
        """Open a new pty as the adapter's port (and point the link at it)."""
        with self._io:
            if self._master >= 0:
                return
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._master, self._slave = master, slave
            self.port = os.ttyname(slave)
            self._codec = LineCodec()
            if self.link is not None:
                tmp = self.link.with_name(self.link.name + ".new")
                tmp.unlink(missing_ok=True)
                tmp.symlink_to(self.port)
                tmp.replace(self.link)

    def unplug(self) -> None:
        """Take the port away: the host's reads and writes fail until :meth:`replug`."""
        with self._io:
            if self._master < 0:
                return
            if self.link is not None:
                self.link.unlink(missing_ok=True)
            for fd in (self._master, self._slave):
                os.close(fd)
            self._master = self._slave = -1

    def inject(self, data: bytes) -> None:
        """Raw bytes to the host, as line noise would bring them."""
        with self._io:
            if self._master >= 0:
                os.write(self._master, data)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._frames:
            master = self._master
            if master < 0:
                threading.Event().wait(timeout or 0.05)
                return None, False
            try:
                ready, _, _ = select.select([master], [], [], timeout)
                data = os.read(master, 4096) if ready else b""
            except OSError:  # unplugged meanwhile, or the host closed its end
                return None, False
            frames, _ = self._codec.feed(data)  # the host's commands ("C", "S6", "O") are no frames
            self._frames.extend(frames)
        return (self._frames.popleft() if self._frames else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self.inject(LineCodec.encode(msg))
        except OSError:  # the host is not reading (a real adapter drops frames too), or is gone
            pass

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.unplug()
