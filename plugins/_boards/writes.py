"""Writes to a serial port that tell a slow write from a failed one.

pyserial's ``Serial.write`` raises ``SerialTimeoutException`` whenever the call took longer
than ``write_timeout``, even when every byte was written; on a busy machine that happens to
healthy links. :func:`write_all` writes without pyserial's timeout and bounds the wait itself:
a write that completed, however late, succeeded (and says it was late); one that could not
put its bytes out within its time failed.
"""

from __future__ import annotations

import os
import select
import time
from typing import Any


def write_timeout_for(port: str) -> float | None:
    """pyserial's ``write_timeout`` to open ``port`` with for :func:`write_all`: 0 (writes that
    return what they wrote) for a device; none for a URL handler (``loop://``), which would
    refuse every write at 0."""
    return None if "://" in port else 0


class WriteIncomplete(OSError):
    """The port took only part of a write within its time (or nothing of it)."""


def write_all(port: Any, data: bytes, timeout_s: float | None) -> float:
    """Write all of ``data`` to the pyserial ``port`` (opened as :func:`write_timeout_for` says) within
    ``timeout_s`` (``None``: as long as it takes); returns how long it took.

    :raises WriteIncomplete: when the port took not all of it in time.
    :raises OSError: (or pyserial's ``SerialException``) when the port failed.
    """
    start = time.monotonic()
    try:
        fd: int | None = port.fileno()
    except Exception:  # URL handlers (loop://) have no file descriptor
        fd = None
    left = memoryview(data)
    while True:
        if fd is None:
            n = port.write(bytes(left)) or 0
        else:
            try:
                n = os.write(fd, left)
            except BlockingIOError:
                n = 0
        left = left[n:]
        elapsed = time.monotonic() - start
        if not left:
            return elapsed
        if timeout_s is not None and elapsed >= timeout_s:
            raise WriteIncomplete(f"{len(data) - len(left)} of {len(data)} bytes written in {timeout_s:g} s "
                                  "(the port takes no more)")
        wait = None if timeout_s is None else timeout_s - elapsed
        if fd is None:
            time.sleep(min(0.001, wait or 0.001))
        else:
            select.select([], [fd], [], wait)
