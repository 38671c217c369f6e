"""The emulated board behind an SLCAN adapter: CAN frames as SLCAN lines on a pseudo-terminal.

The pty's slave end is the adapter's port (a host opens it with ``interface: slcan``); the
board answers on the master end through :class:`PtySlcanBus`, a python-can bus, so the
board side is the same :class:`~.can_link.CanBoardLink` as on any other CAN bus. With a
``link``, :meth:`PtySlcanBus.unplug` and :meth:`~PtySlcanBus.replug` take the port away and
bring a new one back under the same name, as a USB adapter does when it is pulled out and
plugged in again. :meth:`PtySlcanBus.inject` writes raw bytes to the host (line noise).
"""

from __future__ import annotations

import threading
from collections import deque
from pathlib import Path
from typing import Any

import can

from skinframe_plugins.can.slcan import LineCodec

from .pty_port import PtyPort


class PtySlcanBus(can.BusABC):
    """The adapter's side of an SLCAN port: frames in and out as SLCAN lines on a pty."""

    def __init__(self, link: str | Path | None = None, **kwargs: Any) -> None:
        self.pty = PtyPort(link)
        self._codec = LineCodec()
        self._frames: deque[can.Message] = deque()
        self.channel_info = f"SLCAN pty {self.pty.link or self.pty.port}"
        super().__init__(channel=self.pty.port, **kwargs)

    def replug(self) -> None:
        """Open a new pty as the adapter's port (and point the link at it)."""
        if self.pty.replug():
            self._codec = LineCodec()

    def unplug(self) -> None:
        """Take the port away: the host's reads and writes fail until :meth:`replug`."""
        self.pty.unplug()

    def inject(self, data: bytes) -> None:
        """Raw bytes to the host, as line noise would bring them."""
        self.pty.write(data, drop=False)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._frames:
            data = self.pty.read(timeout)
            if data is None:
                threading.Event().wait(timeout or 0.05)
                return None, False
            frames, _ = self._codec.feed(data)  # the host's commands ("C", "S6", "O") are no frames
            self._frames.extend(frames)
        return (self._frames.popleft() if self._frames else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.pty.write(LineCodec.encode(msg))  # dropped if the host is not reading, as an adapter drops it

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.unplug()
