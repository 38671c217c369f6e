"""Exclusive locks that say who holds them: one daemon per skin, per board, per event store.

A lock is an ``flock`` on a file that holds the owner's pid. The kernel releases it when
the process dies, so a crashed daemon never leaves a stale lock. Locks on hardware live in
one folder for the whole machine (:func:`machine_lock_dir`), whatever the environment of
the process that takes them (two users, or two service instances with their own
``XDG_RUNTIME_DIR``, still see each other's); a store's lock lives beside the store.
"""

from __future__ import annotations

import fcntl
import os
import stat
from pathlib import Path
from typing import IO

from .errors import AlreadyRunning

MACHINE_LOCK_DIRS = (Path("/run/lock/skinframe"), Path("/tmp/skinframe-locks"))
"""Where the machine-wide locks go: the first whose parent exists (``/run/lock`` is the FHS
place, writable by everyone with the sticky bit on most distributions)."""


def machine_lock_dir(sub: str = "boards") -> Path:
    """The machine-wide folder ``sub`` for locks on hardware, created world-writable with the
    sticky bit (like ``/tmp``: anyone may lock, nobody may remove another's lock file)."""
    for base in MACHINE_LOCK_DIRS:
        folder = base / sub
        if not (base.is_dir() or os.access(base.parent, os.W_OK | os.X_OK)):
            continue
        try:
            for part in (base, folder):
                part.mkdir(exist_ok=True)
                if part.stat().st_uid == os.getuid():
                    part.chmod(0o1777)
        except OSError:
            continue
        if not folder.is_symlink() and folder.stat().st_mode & stat.S_ISVTX:
            return folder
    raise PermissionError(f"no folder for machine-wide locks: {' or '.join(map(str, MACHINE_LOCK_DIRS))} "
                          "must be creatable (or exist with the sticky bit set)")


class FileLock:
    """An exclusive lock on ``path`` for ``what`` (in messages: ``"board can0 (device 'b')"``);
    ``taken`` says what a refusal means (``"is driven by another daemon already"``)."""

    def __init__(self, path: Path, what: str, *, taken: str = "is in use by another process already",
                 shared_file: bool = False) -> None:
        self.path = path
        self.what = what
        self.taken = taken
        self.shared_file = shared_file  # others must be able to open it: 0666 in a sticky folder
        self._file: IO[str] | None = None

    def acquire(self) -> None:
        """Take the lock, or raise :class:`AlreadyRunning` naming the holder's pid."""
        self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666 if self.shared_file else 0o600)
            if self.shared_file:
                try:
                    os.fchmod(fd, 0o666)  # the umask took some of it away
                except PermissionError:
                    pass  # another user's file: it is 0666 already, or they do not share it
            f = os.fdopen(fd, "r+", encoding="utf-8")
        except PermissionError:
            f = open(self.path, encoding="utf-8")  # another user's lock that is not writable: flock needs no write
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            owner = f.read().strip() or "?"
            f.close()
            raise AlreadyRunning(f"{self.what} {self.taken} (pid {owner}, lock {self.path})") from None
        if f.writable():
            f.seek(0)
            f.truncate()
            f.write(f"{os.getpid()}\n")
            f.flush()
        self._file = f

    def release(self) -> None:
        """Let go (closing the file releases the flock)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> "FileLock":
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
