"""The Zenoh key layout of a served skin (docs/guide/across-hosts.md).

Events and telemetry are published; history, control and the daemon's presence are served
under ``@``-chunks, which wildcards never match (``skin/**`` subscribes to events and
telemetry only)::

    skin/<skin>/<loop>/<patch>/contact   a contact event (the socket's JSON line)
    skin/<skin>/<loop>/fault             a fault of one loop; skin/<skin>/fault: skin-wide
    skin/<skin>/<loop>/control           a control event (a target set, a pause) of a loop
    skin/<skin>/control                  one that is not a loop's
    skin/<skin>/<loop>/state             the loop's telemetry (JSON), at the transport's rate
    skin/<skin>/@daemon/<host>-<pid>     liveliness token: present while the daemon runs
    skin/<skin>/@history                 queryable: stored events (?since=N or ?from=T;to=T)
    skin/<skin>/@control/<op>            queryable: status, set, pause, resume, clear

``skin`` is the default prefix (the transport's ``prefix`` option).
"""

from __future__ import annotations

import os
import re
import socket
from typing import Any

DEFAULT_PREFIX = "skin"
PUBLISHED_KINDS = ("contact", "fault", "control")
"""The event kinds published (and the last chunk of their keys); ``lost`` notices are not."""
HISTORY = "@history"
CONTROL = "@control"
DAEMON = "@daemon"

_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]")


def contact_key(prefix: str, skin: str, loop: str, patch: str) -> str:
    return f"{prefix}/{skin}/{loop}/{patch}/contact"


def event_key(prefix: str, skin: str, event: Any, loop_of_patch: dict[str, str]) -> str | None:
    """Where ``event`` is published (None: not published, e.g. a ``lost`` notice)."""
    kind = event.kind
    if kind == "contact":
        return contact_key(prefix, skin, loop_of_patch.get(event.patch, "_"), event.patch)
    if kind in ("fault", "control"):
        return f"{prefix}/{skin}/{event.loop}/{kind}" if event.loop else f"{prefix}/{skin}/{kind}"
    return None


def state_key(prefix: str, skin: str, loop: str) -> str:
    return f"{prefix}/{skin}/{loop}/state"


def history_key(prefix: str, skin: str) -> str:
    return f"{prefix}/{skin}/{HISTORY}"


def control_key(prefix: str, skin: str, op: str) -> str:
    return f"{prefix}/{skin}/{CONTROL}/{op}"


def daemon_key(prefix: str, skin: str, host: str | None = None) -> str:
    """The liveliness token of a daemon (``host`` is ``<hostname>-<pid>``; None: this process)."""
    return f"{prefix}/{skin}/{DAEMON}/{host or this_host()}"


def this_host() -> str:
    """This process as a key chunk: ``<hostname>-<pid>``."""
    return f"{_UNSAFE.sub('_', socket.gethostname()) or 'host'}-{os.getpid()}"


def split_key(key: str, prefix: str) -> tuple[str, list[str]]:
    """(skin, the chunks after it) of a key under ``prefix``."""
    chunks = str(key).split("/")
    depth = len(prefix.split("/"))
    return chunks[depth], chunks[depth + 1:]
