"""Frames to role values and back, through the DBC and the mapping, for either side of the bus."""

from __future__ import annotations

from typing import Any, Mapping

import can
from cantools.database.can import Database

from skinframe.errors import FrameError

from .mapping import bind


def describe_frame(msg: can.Message) -> str:
    """``0x181 [8] 10 27 ...`` as a candump-like line for messages; an extended (29-bit)
    identifier is written with eight digits and says so: ``0x00000181 (extended) [8] ...``."""
    ident = f"0x{msg.arbitration_id:08X} (extended)" if msg.is_extended_id else f"0x{msg.arbitration_id:03X}"
    return f"{ident} [{msg.dlc}] {msg.data.hex(' ').upper()}"


class CanCodec:
    """Encodes and decodes the mapped roles of one board (node) on a bus."""

    def __init__(self, db: Database, mapping: Mapping[str, Any] | None, node: int) -> None:
        self.node = node
        self.roles = bind(db, mapping, node)
        self._by_id = {r.frame_id: r for r in self.roles.values()}
        self._known: set[int] = {m.frame_id for m in db.messages}
        for r in self.roles.values():
            self._known.update(r.ids_of_every_node())

    def has(self, role: str) -> bool:
        return role in self.roles

    def encode(self, role: str, values: Mapping[str, float | int]) -> can.Message:
        """The frame of ``role`` carrying ``values`` (by part name); signals the mapping does
        not use are sent as 0. Raises :class:`FrameError` for a value outside a signal's range."""
        r = self.roles[role]
        data = {s.name: 0 for s in r.message.signals}
        for part, value in values.items():
            signal = r.parts.get(part)
            if signal is not None:
                data[signal] = value
        try:
            payload = r.message.encode(data, scaling=True, strict=True)
        except Exception as exc:  # cantools' EncodeError, or a value of the wrong type
            raise FrameError("out of range", f"{r.message.name} cannot carry {dict(values)}: {exc}") from None
        return can.Message(arbitration_id=r.frame_id, data=payload, is_extended_id=False)

    def role_of(self, msg: can.Message) -> str | None:
        """The role of this node that ``msg`` carries, or None."""
        r = self._by_id.get(msg.arbitration_id)
        return r.role if r is not None and not msg.is_extended_id else None

    def is_known(self, msg: can.Message) -> bool:
        """Whether ``msg`` is traffic the DBC describes (of this or another node)."""
        return not msg.is_extended_id and msg.arbitration_id in self._known

    def decode(self, msg: can.Message, check_range: bool = True) -> tuple[str, dict[str, float]]:
        """The role of this node's frame ``msg`` and its values by part name.

        Raises :class:`FrameError` for a frame of the wrong length, a remote or error frame,
        or (with ``check_range``) a value outside its signal's range, and ``KeyError`` if it
        is not this node's frame.
        """
        if msg.is_error_frame or msg.is_remote_frame:
            raise FrameError("malformed", f"{'error' if msg.is_error_frame else 'remote'} frame "
                                          f"{describe_frame(msg)}")
        role = self.role_of(msg)
        if role is None:
            raise KeyError(msg.arbitration_id)
        r = self.roles[role]
        if len(msg.data) != r.message.length:
            raise FrameError("malformed", f"{r.message.name} frame {describe_frame(msg)} has {len(msg.data)} "
                                          f"bytes, expected {r.message.length}")
        try:
            raw = r.message.decode(bytes(msg.data), decode_choices=False, scaling=True, allow_excess=False)
        except Exception as exc:
            raise FrameError("malformed", f"{r.message.name} frame {describe_frame(msg)}: {exc}") from None
        out: dict[str, float] = {}
        for part, signal_name in r.parts.items():
            value = float(raw[signal_name])  # type: ignore[arg-type]
            signal = r.message.get_signal_by_name(signal_name)
            low, high = signal.minimum, signal.maximum
            if check_range and ((low is not None and value < low - 1e-9) or (high is not None and value > high + 1e-9)):
                raise FrameError("out of range", f"{r.message.name} frame {describe_frame(msg)}: {signal_name} "
                                                 f"{value:g} outside {low:g}..{high:g}")
            out[part] = value
        return role, out
