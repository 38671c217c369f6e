"""Telemetry: one CSV row per tick (time, every reading, commands, estimates).

Load it in one line: ``pandas.read_csv(path)`` or ``numpy.genfromtxt(path, delimiter=",",
names=True)``. Columns are ``t_s``, then per loop ``<loop>.<quantity>``, then per patch
``<patch>.<quantity>``; units are in the names.
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING, Sequence

import numpy as np

from skinframe.errors import SkinframeError

if TYPE_CHECKING:
    from .skin import LoopRuntime

LOOP_COLUMNS = ("peltier_setpoint_c", "peltier_enable", "pump_duty_pct", "valve_mask", "peltier_c", "tank_c",
                "flow_ml_min", "fault_flags", "tripped")
PATCH_COLUMNS = ("pipe_c", "surface_c", "inlet_c", "target_c", "valve_duty", "heat_flow_w", "contact", "valid")


def rotated(path: Path, index: int) -> Path:
    """The ``index``-th older file of ``path``: ``run.csv`` -> ``run.1.csv``."""
    return path.with_name(f"{path.stem}.{index}{path.suffix}")


FLUSH_S = 1.0
"""Rows are written out at least this often (wall time): a crash loses at most this much."""


class TelemetryRecorder:
    """Writes one CSV row per tick; buffered, written out every ``flush_rows`` rows, at least
    every ``flush_s`` seconds of wall time, and on close.

    A file already at ``path`` is never overwritten (unless ``overwrite``): it is rotated
    out of the way first. With ``max_bytes``, a file that grows past it is rotated too:
    ``run.csv`` becomes ``run.1.csv`` (``run.1.csv`` becomes ``run.2.csv``, ...), ``keep``
    old files are kept, and each file starts with the header, so each loads on its own.
    """

    def __init__(self, path: str | Path, loops: Sequence["LoopRuntime"], flush_rows: int = 200,
                 max_bytes: int | None = None, keep: int = 5, *, flush_s: float = FLUSH_S,
                 overwrite: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_s = flush_s
        header = ["t_s"]
        for lr in loops:
            header += [f"{lr.spec.name}.{c}" for c in LOOP_COLUMNS]
        for lr in loops:
            header += [f"{p.name}.{c}" for p in lr.spec.patches for c in PATCH_COLUMNS]
        self.columns = header
        self.max_bytes = max_bytes
        self.keep = max(keep, 0)
        self.rotations = 0
        if self.path.exists() and not overwrite:
            self._shift_older()  # the file of an earlier run becomes run.1.csv
        self._file: IO[str] | None = self._open()
        self._rows: list[np.ndarray] = []
        self.flush_rows = flush_rows
        self.rows_written = 0
        self._next_flush = time.monotonic() + flush_s

    def _open(self) -> IO[str]:
        f = self.path.open("w", encoding="utf-8", newline="")
        f.write(",".join(self.columns) + "\n")
        return f

    def _shift_older(self) -> None:
        """``run.csv`` -> ``run.1.csv`` -> ``run.2.csv`` ...; beyond ``keep``, the oldest goes."""
        if self.keep == 0:
            self.path.unlink()
            return
        for i in range(self.keep, 0, -1):
            older = self.path if i == 1 else rotated(self.path, i - 1)
            if older.exists():
                older.replace(rotated(self.path, i))

    def _rotate(self) -> None:
        assert self._file is not None
        self._file.close()
        self._shift_older()
        self.rotations += 1
        self._file = self._open()

    def record(self, t: float, loops: Sequence["LoopRuntime"]) -> None:
        """Add the row of the tick at ``t``."""
        parts: list[np.ndarray] = [np.array([t])]
        for lr in loops:
            s, c, b = lr.state, lr.command, lr.board_command
            parts.append(np.array([c.peltier_setpoint_c if c.peltier_enable else np.nan, float(c.peltier_enable),
                                   c.pump_duty_pct, float(b.valve_mask), s.peltier_c if s else np.nan,
                                   s.tank_c if s else np.nan, s.flow_ml_min if s else np.nan,
                                   float(s.fault_flags) if s else np.nan, float(lr.tripped)]))
        for lr in loops:
            s = lr.state
            n = len(lr.spec.patches)
            if s is None:
                parts.append(np.full(n * len(PATCH_COLUMNS), np.nan))
                continue
            duty = lr.command.valve_duty[lr.branch_of]
            block = np.stack([s.pipe_c, s.surface_c, s.inlet_c, s.target_c, duty, s.heat_flow_w,
                              s.contact.astype(float), s.valid.astype(float)], axis=1)
            parts.append(block.ravel())
        self._rows.append(np.concatenate(parts))
        if len(self._rows) >= self.flush_rows or time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows out to the file (the OS has them; a crash keeps them)."""
        self._next_flush = time.monotonic() + self.flush_s
        if self._file is None or not self._rows:
            return
        block = np.vstack(self._rows)
        np.savetxt(self._file, block, delimiter=",", fmt="%.6g")
        self.rows_written += len(self._rows)
        self._rows.clear()
        self._file.flush()
        if self.max_bytes is not None and self._file.tell() >= self.max_bytes:
            self._rotate()

    def close(self) -> None:
        if self._file is None:
            return
        self.flush()
        self._file.close()
        self._file = None


def read_telemetry(path: str | Path) -> dict[str, np.ndarray]:
    """A telemetry CSV as columns by name. A last row cut short (the writer was killed while
    writing it) is left out, with a warning; any other malformed row is an error naming it."""
    with open(path, encoding="utf-8", newline="", errors="replace") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if not header or header[0] != "t_s":
            raise SkinframeError(f"{path} is not a skinframe telemetry file (its first column is not t_s)")
        rows = list(reader)
    values = []
    for number, row in enumerate(rows, start=2):
        try:
            if len(row) != len(header):
                raise ValueError(f"{len(row)} values, the header names {len(header)}")
            values.append([float(x) for x in row])
        except ValueError as exc:
            if number == len(rows) + 1:
                print(f"warning: {path}:{number}: the last row is cut short ({exc}); left out", file=sys.stderr)
                break
            raise SkinframeError(f"{path}:{number}: not a telemetry row: {exc}") from None
    if not values:
        raise SkinframeError(f"{path} has no rows")
    data = np.array(values, dtype=float)
    return {name: data[:, i] for i, name in enumerate(header)}
