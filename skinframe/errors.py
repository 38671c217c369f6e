"""The one exception hierarchy of skinframe.

Every error that skinframe raises on purpose derives from :class:`SkinframeError`, so a
program embedding skinframe can catch everything of ours with one ``except`` clause and
let genuine bugs (``TypeError`` and friends) surface::

    SkinframeError
    +-- ConfigError          a layout or scenario file is wrong (every issue, located)
    +-- MappingError         a CAN signal mapping that does not fit its DBC
    +-- PluginError          a plugin failed to load, register or run
    |   +-- PluginOutputError ... handed the core a value it cannot take
    +-- BoardError           a device reported or suffered a failure
    |   +-- BoardTimeout     ... did not answer within its deadline
    |   +-- FrameError       ... sent a CAN frame that cannot be taken
    |   +-- LineError        ... sent a serial line that cannot be taken
    +-- SafetyTrip           the guard refused a request, or put a loop safe
    +-- AlreadyRunning       another process holds this skin's or a board's lock
    +-- ClientError          the daemon refused a request, or could not be reached
    |   +-- DaemonUnreachable ... no daemon answers (not running, or not yet)
    |   +-- DaemonLost       ... a followed stream's daemon went away
    +-- PlotUnavailable      matplotlib is not installed
"""

from __future__ import annotations

from dataclasses import dataclass


class SkinframeError(Exception):
    """Base of every error skinframe raises deliberately."""


@dataclass(frozen=True)
class ConfigIssue:
    """One problem found in a layout: where it is and what is wrong.

    ``line`` and ``column`` are 1-based; ``path`` is the dotted key path
    (``loops.arm.patches[0].target_c``) or empty for a file-level problem.
    """

    file: str
    line: int
    column: int
    path: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}:{self.column}"
        return f"{where}: {self.path}: {self.message}" if self.path else f"{where}: {self.message}"


class ConfigError(SkinframeError):
    """A layout (or scenario) file is wrong.

    Raised with *every* problem found in the file at once, e.g. an unknown key, a value
    out of range, a duplicate key, a patch naming a device that does not exist. Each
    issue carries ``file:line:column`` and the key path.
    """

    def __init__(self, issues: list[ConfigIssue] | ConfigIssue) -> None:
        self.issues: list[ConfigIssue] = [issues] if isinstance(issues, ConfigIssue) else list(issues)
        super().__init__("\n".join(str(i) for i in self.issues))


class PluginError(SkinframeError):
    """A plugin failed to load, register or run.

    Examples: an entry point whose module does not import, a misspelled hook
    (``skinframe_regster_kinds``), two plugins registering the same kind, a controller
    that raises during a tick. The message names the plugin, and where it applies the
    kind and device: ``plugin 'x' (kind 'can', device 'board1'): <what failed>``.
    """


class PluginOutputError(PluginError):
    """A plugin handed the core a value it cannot take (a NaN heat flow, a command that is not
    a number); the message says which and what it should have been."""


class BoardError(SkinframeError):
    """A device (board, simulator, DAQ) reported or suffered a failure.

    Examples: a port that cannot be opened, a frame that cannot be decoded, a board
    reporting a fault flag.
    """


class BoardTimeout(BoardError):
    """A device did not answer or report within its deadline (e.g. no status for 3 ticks)."""


class SafetyTrip(SkinframeError):
    """A loop was put into its safe state by the safety guard.

    Not raised into the tick (the guard handles it there); raised by API calls that the
    guard refuses, e.g. a target outside the safety limits.
    """


class MappingError(SkinframeError):
    """A CAN mapping that does not fit its DBC file, e.g. a role naming a message or signal
    the DBC does not have. ``path`` is where in the mapping (e.g. ``command.pump_duty``)."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(message)
        self.path = path


class FrameError(BoardError):
    """A CAN frame that cannot be taken: malformed, or a value outside its signal's range.

    ``kind`` is ``'malformed'`` or ``'out of range'`` (how link problems are counted).
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class LineError(BoardError):
    """A serial line that cannot be taken. ``kind`` counts it (``'checksum'``, ``'garbled'``,
    ``'out of range'``); ``code`` is the board's error code for it (1 checksum, 2 unknown
    command, 3 bad argument, 4 out of range, 5 not allowed now)."""

    def __init__(self, kind: str, code: int, message: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.code = code


class AlreadyRunning(SkinframeError):
    """Another daemon holds the lock of this skin or of one of its boards."""


class ClientError(SkinframeError):
    """The daemon refused a request (its message says why), or could not be reached."""


class DaemonUnreachable(ClientError):
    """No daemon answers at the socket or address (not running, or not yet)."""


class DaemonLost(ClientError):
    """A followed event stream ended because its daemon went away: ``stopped`` says why when
    the daemon stopped cleanly (``None``: it died, or the connection broke); ``last_seq`` is
    the number of the last event the stream had reached (reconnect with ``since=`` it)."""

    def __init__(self, message: str, last_seq: int | None, stopped: str | None) -> None:
        super().__init__(message)
        self.last_seq = last_seq
        self.stopped = stopped


class PlotUnavailable(SkinframeError):
    """matplotlib is not installed (``pip install 'skinframe[plot]'``)."""


def plugin_context(plugin: str, kind: str | None = None, device: str | None = None) -> str:
    """Format the attribution prefix used in every plugin failure message."""
    parts = []
    if kind:
        parts.append(f"kind '{kind}'")
    if device:
        parts.append(f"device '{device}'")
    detail = f" ({', '.join(parts)})" if parts else ""
    return f"plugin '{plugin}'{detail}"


def raised_at(exc: BaseException) -> str:
    """Where ``exc`` was raised, as ``file:line``: the innermost frame outside skinframe's
    core and pluggy (for a plugin's failure, the plugin's own line)."""
    import os
    import traceback
    core = os.path.dirname(os.path.abspath(__file__))
    frames = traceback.extract_tb(exc.__traceback__)
    outside = [f for f in frames if not os.path.abspath(f.filename).startswith(core + os.sep)
               and f"{os.sep}pluggy{os.sep}" not in f.filename]
    chosen = outside or list(frames)
    return f"{chosen[-1].filename}:{chosen[-1].lineno}" if chosen else "?"


class LayoutEditError(SkinframeError, ValueError):
    """A layout's text cannot be edited safely (``skinframe tune --write``); it says where
    and what to do by hand."""
