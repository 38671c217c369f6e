"""The ``can`` device: a board on a CAN bus, described by a DBC file and a role mapping.

A background thread receives every frame and keeps the latest of each channel and of the
board's status, so the tick's ``read`` never waits for the bus. Commands go out when they
change and at least every ``command_period_s``; heartbeats every ``heartbeat_period_s``,
both from the tick, so a host that stops ticking stops the heartbeat and the board's own
watchdog takes it to its safe state. Anything odd on the bus (unknown or malformed
frames, values out of range, another host commanding this board, bus errors, a receive
thread that died) is counted and reported as a fault event; none of it raises into the tick.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any

import can

from skinframe.errors import BoardError
from skinframe.plugin.interfaces import DeviceContext
from skinframe.records import BoardCommand
from skinframe_plugins._boards.device import BoardDevice, describe_fault

from .codec import CanCodec, FrameError, describe_frame
from .mapping import dbc_path, load_dbc
from .options import CHANNELS, HOST_SENDS

log = logging.getLogger("skinframe.can")

HOST_RUNNING, HOST_SAFE = 1, 2
RECV_POLL_S = 0.05
SEND_TIMEOUT_S = 0.02
class CanDevice(BoardDevice):
    """A loop's board on a CAN bus (python-can), its messages described by a DBC."""

    def __init__(self, context: DeviceContext) -> None:
        super().__init__(context, CHANNELS, log)
        o = context.options
        self.where = f"{o['interface']} {o['channel']} node {o['node']}"
        self.problems.link = self.where
        self.codec = CanCodec(load_dbc(dbc_path(context.layout, o["dbc"])), o["mapping"], o["node"])
        self.bus: can.BusABC | None = None
        self.sequence = 0
        self._reader_restarts = 0

    # --- connection -------------------------------------------------------------------

    def claims(self) -> list[str]:
        o = self.context.options
        return [f"can-{o['interface']}-{o['channel']}-node{o['node']}"]

    def open(self) -> None:
        o = self.context.options
        try:
            self.bus = can.Bus(interface=o["interface"], channel=o["channel"], bitrate=o["bitrate"],
                               **dict(o["bus_options"] or {}))
        except Exception as exc:
            raise BoardError(f"cannot open CAN bus {o['interface']} {o['channel']}: "
                                  f"{type(exc).__name__}: {exc}") from exc
        self._start_reader()
        status = self.codec.roles["status"]
        self.wait_first_report(self.where, f"no {status.message.name} (0x{status.frame_id:03X}) from the board on "
                                           f"{self.where}", f"is it powered, on this bus, and is its node id "
                                                            f"{o['node']}?")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.bus is not None:
            try:  # the session sent the safe state already; say it once more on the way out
                self._send(self.codec.encode("command", {**self._command_values(BoardCommand.safe()),
                                                         "sequence": self.sequence}))
                self._send(self.codec.encode("heartbeat", {"counter": self.heartbeat_counter, "state": HOST_SAFE}))
            except Exception as exc:
                log.warning("%s: final safe command not sent: %s", self.where, exc)
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as exc:
                log.warning("%s: bus shutdown failed: %s", self.where, exc)
            self.bus = None

    # --- receiving ----------------------------------------------------------------------

    def _start_reader(self) -> None:
        self._reader = threading.Thread(target=self._receive, name=f"can-rx {self.name}", daemon=True)
        self._reader.start()

    def _receive(self) -> None:
        bus = self.bus
        assert bus is not None
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=RECV_POLL_S)
            except can.CanError as exc:
                self.problems.add("bus errors", f"CAN bus {self.where}: receive failed: {exc}")
                self._stop.wait(RECV_POLL_S)
                continue
            if msg is None:
                continue
            try:
                self.take(msg)
            except Exception as exc:  # a bug in handling one frame must not end reception
                self.problems.add("handler errors", f"frame {describe_frame(msg)} on {self.where} could not be "
                                                    f"handled: {type(exc).__name__}: {exc}")

    def take(self, msg: can.Message) -> None:
        """Handle one received frame (the receive thread calls this)."""
        if msg.is_error_frame:
            self.problems.add("bus errors", f"error frame on {self.where}: {describe_frame(msg)}")
            return
        role = self.codec.role_of(msg)
        if role is None:
            if not self.codec.is_known(msg):
                self.problems.add("unknown frames", f"unknown frame {describe_frame(msg)} on {self.where} "
                                                    "(not in the DBC)")
            return  # other boards' traffic, or messages the mapping does not use
        if role in HOST_SENDS:
            if not self.codec.roles[role].per_node:
                return  # a bus-wide message (the heartbeat): other hosts' devices on this bus send it too
            name = self.codec.roles[role].message.name
            self.problems.add("foreign host", f"another host sends {name} on {self.where}: "
                                              f"{describe_frame(msg)} (two hosts must not drive one board)")
            return
        try:
            role, v = self.codec.decode(msg)
        except FrameError as exc:
            self.problems.add(f"{exc.kind} frames", f"{exc} on {self.where} (dropped)")
            return
        if role == "status":
            self.mirror.board_status(v["peltier_temp"], v.get("tank_temp", math.nan), v["pump_duty"],
                                     v.get("flow", math.nan), int(v["fault_flags"]))
        elif role == "thermo":
            channel = int(v["channel"])
            if channel >= self.mirror.channels:
                self.problems.add("out of range frames", f"ThermoData for channel {channel} on {self.where} "
                                                         f"(at most {self.mirror.channels - 1}; dropped)")
                return
            self.mirror.channel(channel, int(v.get("status", 0)), v["temperature"])
        elif role == "fault":
            index = int(v["index"]) if "index" in v else None
            self.report_fault(f"board on {self.where} reports {describe_fault(int(v['code']), index)}")

    def upkeep(self) -> None:
        self._watch_reader()

    def _watch_reader(self) -> None:
        """A receive thread that ended on its own is reported and restarted (its data goes stale meanwhile)."""
        if self._closed or self._reader is None or self._reader.is_alive() or self._stop.is_set():
            return
        self._reader_restarts += 1
        self.report_fault(f"CAN receive thread of {self.where} died; restarted (restart {self._reader_restarts})")
        log.error("%s: receive thread died; restarting", self.where)
        self._start_reader()

    # --- the tick's side ------------------------------------------------------------------

    @staticmethod
    def _command_values(command: BoardCommand) -> dict[str, Any]:
        setpoint = command.peltier_setpoint_c if command.peltier_enable else 0.0
        return {"setpoint": round(setpoint, 2), "enable": int(command.peltier_enable),
                "pump_duty": int(round(command.pump_duty_pct)), "valve_mask": int(command.valve_mask),
                "clear_fault": int(command.clear_fault)}

    def write(self, command: BoardCommand, now: float) -> None:
        if self._closed:
            return
        values = self._command_values(command)
        key = tuple(values.values())
        if not self.command_pacer.due(key, now):
            return
        values["sequence"] = self.sequence
        msg = self.codec.encode("command", values)  # FrameError (out of range): nothing is sent
        self._send(msg)
        self.sequence = (self.sequence + 1) & 0xFF
        self.command_pacer.sent(key, now)

    def heartbeat(self, now: float, running: bool) -> None:
        if self._closed:
            return
        state = HOST_RUNNING if running else HOST_SAFE
        if not self.heartbeat_pacer.due(state, now):
            return
        self._send(self.codec.encode("heartbeat", {"counter": self.heartbeat_counter, "state": state}))
        self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFF
        self.heartbeat_pacer.sent(state, now)

    def _send(self, msg: can.Message) -> None:
        if self.bus is None:
            raise BoardError(f"CAN bus {self.where} is not open")
        try:
            self.bus.send(msg, timeout=SEND_TIMEOUT_S)
        except can.CanError as exc:
            raise BoardError(f"CAN bus {self.where}: send of {describe_frame(msg)} failed: {exc}") from exc
