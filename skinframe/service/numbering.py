"""Event numbers that a skin never reuses, with or without an event store.

A daemon's events are numbered by its bus. A client that reconnects asks for the events
after the last number it saw (``since``), so a restarted daemon that numbered from 1 again
would make it skip every new event. The numbers a skin may use are therefore kept in a
small state file (``<state dir>/<skin>.numbering.json``): at start a daemon reserves a block
after the highest number ever reserved (or stored, whichever is higher), asks for another
block before it runs out, and on a clean stop gives back what it did not use. A daemon
killed mid-run leaves a gap in the numbers, never a repeat. Only the daemon that holds the
skin's lock uses the file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from skinframe.errors import SkinframeError

BLOCK = 10_000
"""Numbers reserved at a time (a write to the state file per block, not per event)."""


class Numbering:
    """The state file of one skin's event numbers."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.run_id = ""

    def start(self, after: int, run_id: str) -> tuple[int, int]:
        """Reserve the first block for ``run_id``: its first number (after ``after``, the
        store's last, and after every number reserved before) and its last."""
        self.run_id = run_id
        reserved = self._read()
        first = max(after, reserved) + 1
        return first, self._write(first - 1 + BLOCK)

    def reserve(self, needed: int) -> int:
        """Reserve numbers up to at least ``needed``; returns the new last one."""
        return self._write(needed + BLOCK)

    def finish(self, last_seq: int) -> None:
        """A clean stop: the next run goes on right after ``last_seq``."""
        self._write(last_seq)

    def _read(self) -> int:
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return 0
        except OSError as exc:
            raise SkinframeError(f"cannot read the event numbering state {self.path}: {exc}") from exc
        try:
            reserved = json.loads(text)["reserved"]
            if not isinstance(reserved, int) or isinstance(reserved, bool) or reserved < 0:
                raise ValueError(f"'reserved' is {reserved!r}")
        except (ValueError, KeyError, TypeError) as exc:
            raise SkinframeError(f"{self.path} is not an event numbering state ({exc}); move it away to start "
                                 "numbering after the event store's last event") from None
        return reserved

    def _write(self, reserved: int) -> int:
        """Write ``reserved`` durably (a new file renamed over the old one); returns it."""
        self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump({"reserved": reserved, "run": self.run_id}, f)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        return reserved
