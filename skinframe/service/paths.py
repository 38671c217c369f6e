"""Where a running daemon keeps its socket and locks, and what it keeps across restarts.

``$XDG_RUNTIME_DIR/skinframe`` when the session has one (systemd user sessions do),
else ``/tmp/skinframe-<uid>``; created private (0700). A skin's socket is
``<dir>/<skin>.sock``, its lock ``<dir>/<skin>.lock`` (holding the daemon's pid), and
each board's lock ``<dir>/boards/<board>.lock``.

What outlives a reboot (the event numbers a skin has used) is under :func:`state_dir`:
``$STATE_DIRECTORY`` (systemd's ``StateDirectory=``), else ``$XDG_STATE_HOME/skinframe``,
else ``~/.local/state/skinframe``.
"""

from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path


def runtime_dir() -> Path:
    """The folder for sockets and locks (not created)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    return Path(base) / "skinframe" if base else Path(f"/tmp/skinframe-{os.getuid()}")


def ensure_runtime_dir() -> Path:
    """:func:`runtime_dir`, created 0700 if missing; refuses one that others can write."""
    path = runtime_dir()
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = path.stat()
    if st.st_uid != os.getuid() or st.st_mode & 0o022:
        raise PermissionError(f"{path} must belong to you and not be writable by others (it holds the "
                              "daemon's control socket)")
    return path


def state_dir() -> Path:
    """The folder for what a daemon keeps across restarts and reboots (not created)."""
    systemd = os.environ.get("STATE_DIRECTORY")
    if systemd:
        return Path(systemd.split(":")[0])
    base = os.environ.get("XDG_STATE_HOME")
    return (Path(base) if base else Path.home() / ".local" / "state") / "skinframe"


def safe_name(text: str) -> str:
    """A file name for a skin or board identity (``can:socketcan:can0:1`` -> ``can_socketcan_can0_1``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "skin"


def socket_path(skin: str) -> Path:
    return runtime_dir() / f"{safe_name(skin)}.sock"


def is_live(sock: Path) -> bool:
    """Whether a daemon holds the lock beside ``sock`` (a daemon killed with SIGKILL leaves
    its socket file behind, but the kernel releases its lock)."""
    lock = sock.with_suffix(".lock")
    try:
        with lock.open("a") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
            return False
    except OSError:
        return False


def find_socket(skin: str | None = None) -> Path:
    """The socket of ``skin``, or of the only daemon running; ``FileNotFoundError`` saying
    which exist otherwise."""
    if skin is not None:
        path = socket_path(skin)
        if not path.is_socket():
            raise FileNotFoundError(f"no daemon of skin '{skin}' ({path} does not exist): is it running?")
        return path
    found = [p for p in sorted(runtime_dir().glob("*.sock")) if is_live(p)] if runtime_dir().is_dir() else []
    if len(found) == 1:
        return found[0]
    if not found:
        raise FileNotFoundError(f"no skinframe daemon is running (no socket in {runtime_dir()}); start one with "
                                "`skinframe run LAYOUT`, or name its socket with --socket")
    names = ", ".join(p.stem for p in found)
    raise FileNotFoundError(f"several daemons are running ({names}): name one with --skin or --socket")
