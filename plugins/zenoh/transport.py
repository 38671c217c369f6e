"""The ``zenoh`` transport: what the daemon serves, on Zenoh (key layout in
:mod:`skinframe.service.zenoh.keys`).

- Every stored event is put on its key, reliably and blocking when congested (an event is
  never dropped here; a subscriber that misses one fills the gap from ``@history``).
- Each loop's telemetry is put on ``<loop>/state`` at ``telemetry_hz``, dropped when congested
  (the next one supersedes it).
- A liveliness token says the daemon is there; Zenoh withdraws it when the daemon's session
  ends, cleanly or not.
- ``@history`` answers ``since=N`` (events after N) or ``from=T;to=T`` (Unix times), with
  ``limit`` (default 1000, at most 10000), ``patch`` (a glob) and ``kinds``
  (``contact,fault,control``). The reply is the events' JSON lines, then one line
  ``{"ok": true, "end": true, "last_seq": N, "next": M, "more": bool}``: ask again with
  ``since=M`` while ``more``.
- ``@control/<op>`` answers the socket's control requests (the query's payload is the JSON
  request, with ``token``). ``status`` is open to anyone on the network, as events are; every
  other op needs the daemon's token (``--token-file``), and without one is refused.
"""

from __future__ import annotations

import hmac
import json
import logging
import threading
from typing import Any, Sequence

from skinframe.errors import SkinframeError
from skinframe.events.bus import EventFilter
from skinframe.plugin.interfaces import Transport, TransportContext, TransportHost
from skinframe.records import Delivered
from skinframe.service.control import CONTROL_OPS, jsonable
from skinframe.service.zenoh.keys import (
    CONTROL,
    PUBLISHED_KINDS,
    daemon_key,
    event_key,
    history_key,
    state_key,
)
from skinframe.service.zenoh.session import open_session, require_zenoh, session_config

log = logging.getLogger("skinframe.zenoh")

HISTORY_LIMIT = 1000
HISTORY_MAX = 10000
STATE_SLACK_S = 0.02
"""A state copy this much before this transport's next is due is published (ticks jitter)."""


class ZenohTransport(Transport):
    """Events, telemetry, history and control of the served skin on a Zenoh network."""

    def __init__(self, context: TransportContext) -> None:
        super().__init__(context)
        o = context.options
        self.prefix: str = o["prefix"]
        self.telemetry_hz = float(o["telemetry_hz"])
        self.skin = context.layout.skin
        self._loop_of = {p.name: p.loop for p in context.layout.patches()}
        self._session: Any = None
        self._publishers: dict[str, Any] = {}
        self._declared: list[Any] = []  # held: Zenoh undeclares a queryable whose object is collected
        self._host: TransportHost | None = None
        self._stop = threading.Event()
        self._telemetry: threading.Thread | None = None

    # --- life ----------------------------------------------------------------------------

    def start(self, host: TransportHost) -> None:
        zenoh = require_zenoh()
        o = self.context.options
        config = session_config(mode=o["mode"], listen=o["listen"], connect=o["connect"], scouting=o["scouting"],
                                config_file=o["config_file"])
        self._host = host
        self._session = open_session(config, f"transport '{self.context.name}'")
        try:
            s = self._session
            self._block = zenoh.CongestionControl.BLOCK
            self._declared.append(s.declare_queryable(history_key(self.prefix, self.skin), self._history))
            self._declared.append(s.declare_queryable(f"{self.prefix}/{self.skin}/{CONTROL}/*", self._control))
            self._token = s.liveliness().declare_token(daemon_key(self.prefix, self.skin))
        except Exception as exc:
            self.stop("start failed")
            raise SkinframeError(f"transport '{self.context.name}': {exc}") from None
        if self.telemetry_hz > 0:
            self._telemetry = threading.Thread(target=self._publish_state, name="skinframe-zenoh-state", daemon=True)
            self._telemetry.start()
        log.info("zenoh: skin '%s' on keys %s/%s/** (session %s)", self.skin, self.prefix, self.skin,
                 self._session.info.zid())

    def stop(self, reason: str) -> None:
        self._stop.set()
        if self._telemetry is not None:
            self._telemetry.join(timeout=2)
            self._telemetry = None
        session, self._session = self._session, None
        if session is None:
            return
        try:
            session.close()  # withdraws the liveliness token and every queryable
        except Exception as exc:
            log.warning("zenoh: closing the session: %s", exc)

    # --- events ---------------------------------------------------------------------------

    def deliver(self, batch: Sequence[tuple[Delivered, bytes]]) -> None:
        session = self._session
        if session is None:
            return
        for event, line in batch:
            key = event_key(self.prefix, self.skin, event, self._loop_of)
            if key is None:
                continue
            publisher = self._publishers.get(key)
            if publisher is None:
                publisher = self._publishers[key] = session.declare_publisher(key, congestion_control=self._block)
            publisher.put(line)

    def _publish_state(self) -> None:
        """Each loop's state, once per copy the tick takes (skipping copies that come sooner
        than this transport's period, when another transport asked for a higher rate)."""
        assert self._host is not None
        period = 1.0 / self.telemetry_hz
        seen: float | None = None
        due = -float("inf")
        zenoh = require_zenoh()
        publishers: dict[str, Any] = {}
        while not self._stop.is_set():
            state = self._host.state(seen, timeout_s=0.5)
            session = self._session
            if state is None or session is None:
                continue
            seen, now = state["t"], state.pop("mono")
            if now < due - STATE_SLACK_S:
                continue
            due = due + period if now - due < period else now + period
            for loop, values in state["loops"].items():
                key = state_key(self.prefix, self.skin, loop)
                publisher = publishers.get(key)
                if publisher is None:
                    publisher = publishers[key] = session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.DROP)
                try:
                    publisher.put(json.dumps(jsonable({"t": state["t"], "wall_t": state["wall_t"], **values}),
                                             separators=(",", ":")))
                except Exception as exc:  # the session is closing
                    log.debug("zenoh: state not published: %s", exc)

    # --- queryables -----------------------------------------------------------------------

    def _history(self, query: Any) -> None:
        host = self._host
        assert host is not None
        try:
            params = dict(query.parameters)
            reply = self._history_reply(host, params)
        except ValueError as exc:
            query.reply_err(json.dumps({"ok": False, "error": str(exc)}))
            return
        except Exception as exc:
            log.exception("zenoh: history query failed")
            query.reply_err(json.dumps({"ok": False, "error": f"history failed: {exc}"}))
            return
        query.reply(query.key_expr, reply)

    @staticmethod
    def _history_reply(host: TransportHost, params: dict[str, str]) -> bytes:
        unknown = sorted(set(params) - {"since", "from", "to", "limit", "patch", "kinds"})
        if unknown:
            raise ValueError(f"unknown parameter {unknown[0]!r} (expected since, from, to, limit, patch, kinds)")
        limit = _number(params, "limit", int, HISTORY_LIMIT)
        if not 1 <= limit <= HISTORY_MAX:
            raise ValueError(f"'limit' must be 1..{HISTORY_MAX} (got {limit})")
        if "since" in params and "from" in params:
            raise ValueError("give 'since' (an event number) or 'from' (a Unix time), not both")
        after = _number(params, "since", int, 0)
        if "from" in params:
            after = host.seq_before(_number(params, "from", float, 0.0))
        until = _number(params, "to", float, None)
        kinds = params.get("kinds")
        wanted = frozenset(kinds.split(",")) if kinds else None
        if wanted is not None and not wanted <= set(PUBLISHED_KINDS):
            raise ValueError(f"'kinds': expected some of {', '.join(PUBLISHED_KINDS)} (got {kinds})")
        flt = EventFilter(params.get("patch", "*"), None, None, wanted)
        rows = host.replay(after, flt, limit)
        lines = []
        more = len(rows) >= limit
        last = after
        for seq, line in rows:
            if until is not None and json.loads(line).get("wall_t", 0.0) > until:
                more = False
                break
            if b'"kind":"lost"' in line[:20]:
                continue
            lines.append(line)
            last = seq
        end = {"ok": True, "end": True, "last_seq": host.last_seq(), "next": last, "more": more}
        return b"".join(lines) + json.dumps(end).encode() + b"\n"

    def _control(self, query: Any) -> None:
        host = self._host
        assert host is not None
        op = str(query.key_expr).rsplit("/", 1)[-1]
        reply = self._control_reply(host, op, query.payload.to_bytes() if query.payload is not None else b"")
        query.reply(query.key_expr, json.dumps(reply))

    @staticmethod
    def _control_reply(host: TransportHost, op: str, payload: bytes) -> dict[str, Any]:
        if op not in CONTROL_OPS:
            return {"ok": False, "error": f"unknown op '{op}' (expected {', '.join(CONTROL_OPS)})"}
        try:
            request = json.loads(payload) if payload.strip() else {}
        except ValueError:
            return {"ok": False, "error": "the request is not JSON"}
        if not isinstance(request, dict):
            return {"ok": False, "error": "the request must be a JSON object"}
        token = request.pop("token", None)
        if op != "status":
            if host.token is None:
                return {"ok": False, "error": "control over Zenoh is refused: the daemon has no token "
                                              "(start it with --token-file)"}
            if not isinstance(token, str) or not hmac.compare_digest(token.encode(), host.token.encode()):
                return {"ok": False, "error": "not authorised: a wrong or missing token"}
        return host.control({**request, "op": op}, who="zenoh")


def _number(params: dict[str, str], key: str, kind: type, default: Any) -> Any:
    if key not in params:
        return default
    try:
        return kind(params[key])
    except ValueError:
        raise ValueError(f"'{key}' must be {'a whole number' if kind is int else 'a number'} "
                         f"(got {params[key]!r})") from None
