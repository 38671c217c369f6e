"""The ``zenoh`` transport's options (light: imported to validate a layout, without Zenoh)."""

from __future__ import annotations

from skinframe.plugin.schema import Field
from skinframe.service.zenoh.keys import DEFAULT_PREFIX
from skinframe.service.zenoh.session import check_endpoint


def _prefix(text: str) -> str:
    chunks = text.split("/")
    if not all(c and not set(c) & set("*$?#@") for c in chunks):
        raise ValueError("key chunks without '*', '$', '?', '#' or '@', joined by '/', e.g. skin or lab/skin")
    return text


SCHEMA = {
    "mode": Field(str, None, nullable=True, choices=("peer", "client"),
                  doc="Zenoh session mode (default peer, or the config file's)"),
    "listen": Field("list", (), item=Field(str, parse=check_endpoint),
                    doc="endpoints to listen on, e.g. [tcp/0.0.0.0:7447]"),
    "connect": Field("list", (), item=Field(str, parse=check_endpoint),
                     doc="endpoints (peers or a router) to connect to, e.g. [tcp/192.168.1.10:7447]"),
    "scouting": Field(bool, None, nullable=True, doc="Zenoh's multicast and gossip discovery (default off: "
                                                     "only the endpoints given)"),
    "config_file": Field(str, None, nullable=True, doc="a Zenoh JSON5 config file; the options above override it"),
    "prefix": Field(str, DEFAULT_PREFIX, parse=_prefix, doc="the first chunks of every key"),
    "telemetry_hz": Field(float, 1.0, min=0, max=50, doc="how often each loop's state is published (0: never)"),
}
