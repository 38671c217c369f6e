"""Talk to a running skinframe daemon from another program.

Events come as :class:`~skinframe.events.bus.ContactEvent`, :class:`~skinframe.events.bus.FaultEvent`
and :class:`~skinframe.events.bus.EventsLost`, from a blocking iterator (:meth:`Client.events`)
or an async one (:meth:`AsyncClient.events`); the control API is methods::

    from skinframe.service.client import Client
    client = Client()                      # the only daemon running, or Client(skin="forearm")
    for event in client.events(since=last_seen, patch="arm.*", follow=True):
        print(event.seq, event.kind, getattr(event, "patch", ""))
    client.set_target("arm.wrist.top", 30.0)

Reconnect with ``since`` = the last ``seq`` you handled, and you get every event you
missed, then the live ones, with no gap and no duplicate. A followed stream whose daemon
goes away raises :class:`~skinframe.errors.DaemonLost`; with ``reconnect=True`` the iterator
reconnects by itself instead (with backoff, from the last event it gave you), so a program
can follow a skin across daemon restarts.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path
from typing import Any, AsyncIterator, Callable, Generator

from skinframe.errors import ClientError, DaemonLost, DaemonUnreachable
from skinframe.events.bus import Delivered
from skinframe.events.wire import event_from_dict
from skinframe.records import DELIVERED_TYPES

from .paths import find_socket


def _events_request(since: int | None, patch: str, phase: Any, label: Any, kinds: Any, follow: bool) -> dict:
    req: dict[str, Any] = {"op": "events", "patch": patch, "follow": follow}
    for key, value in (("since", since), ("phase", phase), ("label", label), ("kinds", kinds)):
        if value is not None:
            req[key] = value
    return req


RECONNECT_MIN_S, RECONNECT_MAX_S = 0.2, 5.0


def _decode(line: bytes) -> Delivered | dict[str, Any] | None:
    """An event; the stream's last reply (a dict); or ``None`` when the connection closed.
    Raises :class:`ClientError` on a refusal."""
    if not line:
        return None
    msg = json.loads(line)
    if "kind" in msg:
        return event_from_dict(msg)
    if not msg.get("ok"):
        raise ClientError(msg.get("error", "the daemon refused the request"))
    return msg


def _seq_of(event: Delivered) -> int:
    return event.last_seq if event.kind == "lost" else event.seq  # type: ignore[union-attr]


def _lost(end: dict[str, Any] | None, last: int | None) -> DaemonLost:
    """What a followed stream's end (its last reply, or ``None``: the connection closed) says."""
    after = f" after event #{last}" if last is not None else ""
    if end is not None and "stopped" in end:
        return DaemonLost(f"the daemon stopped ({end['stopped']}){after}", end.get("last_seq", last), end["stopped"])
    return DaemonLost(f"lost the daemon{after}: the stream ended without its last line (the daemon was killed, or "
                      "the connection broke)", last, None)


class Client:
    """A blocking client. ``socket`` (a path) or ``skin`` (a name) or ``tcp`` ((host, port)
    with ``token``); none of them: the only daemon running on this machine for this user."""

    def __init__(self, socket_path: str | Path | None = None, *, skin: str | None = None,
                 tcp: tuple[str, int] | None = None, token: str | None = None, timeout_s: float = 10.0) -> None:
        self.tcp = tcp
        self.token = token
        self.timeout_s = timeout_s
        self.socket_path = None if tcp else Path(socket_path) if socket_path else None
        self._skin = skin

    @staticmethod
    def zenoh(**options: Any) -> Any:
        """Every daemon on a Zenoh network as one (a
        :class:`~skinframe.service.zenoh.client.ZenohClient`; ``options`` are its: ``connect``,
        ``listen``, ``skin`` (a glob), ``token``, ...). Needs the ``zenoh`` extra."""
        from .zenoh.client import ZenohClient
        return ZenohClient(**options)

    def _connect(self) -> socket.socket:
        try:
            if self.tcp is not None:
                sock = socket.create_connection(self.tcp, timeout=self.timeout_s)
            else:
                path = self.socket_path or find_socket(self._skin)
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                sock.settimeout(self.timeout_s)
                sock.connect(str(path))
        except (OSError, FileNotFoundError) as exc:
            raise DaemonUnreachable(f"cannot reach the daemon: {exc}") from exc
        if self.tcp is not None:
            sock.sendall(json.dumps({"op": "auth", "token": self.token or ""}).encode() + b"\n")
            _decode(self._readline(sock.makefile("rb")))
        return sock

    @staticmethod
    def _readline(f: Any) -> bytes:
        line = f.readline()
        if not line:
            raise ClientError("the daemon closed the connection")
        return line

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        """One control request; the reply, or :class:`ClientError` with the daemon's reason."""
        with self._connect() as sock:
            sock.sendall(json.dumps({"op": op, **fields}).encode() + b"\n")
            reply = json.loads(self._readline(sock.makefile("rb")))
        if not reply.get("ok"):
            raise ClientError(reply.get("error", f"{op} refused"))
        return reply

    def status(self) -> dict[str, Any]:
        """Per loop and patch: temperatures, target, estimate, contact, trip and pause."""
        return self.request("status")["status"]

    def set_target(self, patch: str, target_c: float) -> None:
        """Set a patch's target (or every patch a glob matches); refused outside the safety limits."""
        self.request("set", patch=patch, target_c=target_c)

    def pause(self, loop: str) -> None:
        """Hold a loop in its safe state until :meth:`resume`."""
        self.request("pause", loop=loop)

    def resume(self, loop: str) -> None:
        self.request("resume", loop=loop)

    def clear(self, loop: str) -> None:
        """Clear a loop's latched trip (refused while its readings are unhealthy)."""
        self.request("clear", loop=loop)

    def events(self, since: int | None = None, patch: str = "*", phase: Any = None, label: Any = None,
               kinds: Any = None, follow: bool = False, reconnect: bool = False,
               notify: Callable[[str], None] | None = None) -> Generator[Delivered, None, None]:
        """Events after ``since`` (none: only new ones), then with ``follow`` the live ones
        until the iterator is closed.

        A followed stream whose daemon goes away raises :class:`~skinframe.errors.DaemonLost`
        (its ``stopped`` says why, if the daemon stopped cleanly). With ``reconnect`` the
        iterator reconnects instead, with backoff, asking for the events after the last one
        it gave (so nothing stored is lost, and nothing comes twice); ``notify`` is told each
        loss and reconnection, in words."""
        last = since
        delay = RECONNECT_MIN_S
        while True:
            try:
                for event in self._stream(last, patch, phase, label, kinds, follow):
                    last = _seq_of(event)
                    delay = RECONNECT_MIN_S
                    yield event
                return
            except DaemonLost as exc:
                if not reconnect:
                    raise
                last = exc.last_seq if exc.last_seq is not None else last
                if notify:
                    notify(f"{exc}; reconnecting")
            except DaemonUnreachable:  # not (yet) back: the daemon is restarting
                if not reconnect or not follow:
                    raise
            time.sleep(delay)
            delay = min(2 * delay, RECONNECT_MAX_S)

    def _stream(self, since: int | None, patch: str, phase: Any, label: Any, kinds: Any,
                follow: bool) -> Generator[Delivered, None, None]:
        sock = self._connect()
        if follow:
            sock.settimeout(None)
        last = since
        try:
            try:
                sock.sendall(json.dumps(_events_request(since, patch, phase, label, kinds, follow)).encode() + b"\n")
                f = sock.makefile("rb")
                while isinstance(item := _decode(f.readline()), DELIVERED_TYPES):
                    last = _seq_of(item)
                    yield item
            except (ConnectionError, OSError) as exc:
                if not follow:
                    raise ClientError(f"the daemon closed the connection: {exc}") from exc
                item = None
            if follow:
                raise _lost(item if isinstance(item, dict) else None, last)
            if item is None:
                raise ClientError("the daemon closed the connection before the stream's end")
        finally:
            sock.close()


def answers(socket_path: str | Path, timeout_s: float = 1.0) -> bool:
    """Whether a daemon answers on ``socket_path`` now (a killed one may have left the file)."""
    try:
        Client(socket_path, timeout_s=timeout_s).status()
        return True
    except ClientError:
        return False


class AsyncClient:
    """The same as :class:`Client`, for asyncio programs."""

    def __init__(self, socket_path: str | Path | None = None, *, skin: str | None = None,
                 tcp: tuple[str, int] | None = None, token: str | None = None) -> None:
        self.tcp = tcp
        self.token = token
        self.socket_path = None if tcp else Path(socket_path) if socket_path else None
        self._skin = skin

    async def _connect(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        try:
            if self.tcp is not None:
                reader, writer = await asyncio.open_connection(*self.tcp)
            else:
                reader, writer = await asyncio.open_unix_connection(str(self.socket_path or find_socket(self._skin)))
        except (OSError, FileNotFoundError) as exc:
            raise DaemonUnreachable(f"cannot reach the daemon: {exc}") from exc
        if self.tcp is not None:
            writer.write(json.dumps({"op": "auth", "token": self.token or ""}).encode() + b"\n")
            _decode(await reader.readline() or b'{"ok": false, "error": "closed"}')
        return reader, writer

    async def request(self, op: str, **fields: Any) -> dict[str, Any]:
        reader, writer = await self._connect()
        try:
            writer.write(json.dumps({"op": op, **fields}).encode() + b"\n")
            line = await reader.readline()
        finally:
            writer.close()
        if not line:
            raise ClientError("the daemon closed the connection")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise ClientError(reply.get("error", f"{op} refused"))
        return reply

    async def status(self) -> dict[str, Any]:
        return (await self.request("status"))["status"]

    async def set_target(self, patch: str, target_c: float) -> None:
        await self.request("set", patch=patch, target_c=target_c)

    async def pause(self, loop: str) -> None:
        await self.request("pause", loop=loop)

    async def resume(self, loop: str) -> None:
        await self.request("resume", loop=loop)

    async def clear(self, loop: str) -> None:
        await self.request("clear", loop=loop)

    async def events(self, since: int | None = None, patch: str = "*", phase: Any = None, label: Any = None,
                     kinds: Any = None, follow: bool = False) -> AsyncIterator[Delivered]:
        """``async for event in client.events(...)``: as :meth:`Client.events`."""
        reader, writer = await self._connect()
        last = since
        try:
            writer.write(json.dumps(_events_request(since, patch, phase, label, kinds, follow)).encode() + b"\n")
            while isinstance(item := _decode(await reader.readline()), DELIVERED_TYPES):
                last = _seq_of(item)
                yield item
            if follow:
                raise _lost(item if isinstance(item, dict) else None, last)
            if item is None:
                raise ClientError("the daemon closed the connection before the stream's end")
        finally:
            writer.close()
