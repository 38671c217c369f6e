"""A Zenoh session's configuration from skinframe's options (a layout's ``zenoh`` transport,
or the command line), over an optional Zenoh config file.

skinframe's defaults are explicit: peer mode with multicast and gossip scouting off, so a
session reaches exactly the endpoints it is given (``listen`` and ``connect``), and nothing
else on the network. ``scouting: true`` turns Zenoh's discovery on.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Sequence

from skinframe.errors import SkinframeError

ENDPOINT = re.compile(r"\A(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe)/[^\s]+\Z")
EXTRA = "pip install 'skinframe[zenoh]'"


def require_zenoh() -> Any:
    """The ``zenoh`` module; a clear error if the extra is not installed."""
    try:
        import zenoh
    except ImportError:
        raise SkinframeError(f"Zenoh needs the zenoh extra ({EXTRA}): the eclipse-zenoh package is not installed") \
            from None
    return zenoh


def check_endpoint(text: str) -> str:
    """``text`` if it is a Zenoh endpoint (``tcp/127.0.0.1:7447``, ``unixsock-stream//tmp/z.sock``)."""
    if not ENDPOINT.match(text):
        raise ValueError("a Zenoh endpoint such as tcp/127.0.0.1:7447 or unixsock-stream//run/skin.sock")
    return text


def session_config(*, mode: str | None = None, listen: Sequence[str] = (), connect: Sequence[str] = (),
                   scouting: bool | None = None, config_file: str | Path | None = None) -> Any:
    """A ``zenoh.Config``: ``config_file``'s (JSON5) if given, then what is set here on top of it.

    Without a file, ``mode`` defaults to ``peer``, ``scouting`` to off (no multicast, no
    gossip) and ``listen`` to nowhere (Zenoh's own default, a random port on every interface,
    is not taken: a session that only connects opens no port). ``listen`` and ``connect``
    replace the file's endpoints when given.
    """
    zenoh = require_zenoh()
    if config_file is not None:
        path = Path(config_file).expanduser()
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError for a missing or bad file
            raise SkinframeError(f"Zenoh config file {path}: {exc}") from None
    else:
        config = zenoh.Config()
        mode = mode or "peer"
        scouting = bool(scouting)
        if not listen:
            config.insert_json5("listen/endpoints", "[]")
    if mode is not None:
        config.insert_json5("mode", json.dumps(mode))
    if scouting is not None:
        config.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
        config.insert_json5("scouting/gossip/enabled", json.dumps(scouting))
    for key, endpoints in (("listen/endpoints", listen), ("connect/endpoints", connect)):
        for endpoint in endpoints:
            try:
                check_endpoint(endpoint)
            except ValueError as exc:
                raise SkinframeError(f"Zenoh endpoint {endpoint!r}: expected {exc}") from None
        if endpoints:
            config.insert_json5(key, json.dumps(list(endpoints)))
    return config


def open_session(config: Any, what: str) -> Any:
    """``zenoh.open(config)``, its failure (an endpoint in use, say) as a clear error about ``what``."""
    zenoh = require_zenoh()
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise SkinframeError(f"{what}: could not open a Zenoh session: {exc}") from None
