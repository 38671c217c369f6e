"""The ``can`` device: a board on a CAN bus, described by a DBC file and a role mapping.

A background thread receives every frame and keeps the latest of each channel and of the
board's status, so the tick's ``read`` never waits for the bus. Commands go out when they
change and at least every ``command_period_s``; heartbeats every ``heartbeat_period_s``,
both from the tick, so a host that stops ticking stops the heartbeat and the board's own
watchdog takes it to its safe state. Anything odd on the bus (unknown or malformed
frames, values out of range, another host commanding this board, bus errors, whatever the
bus library raises, a receive thread that died) is counted and reported as a fault event;
none of it raises into the tick.

When the bus stops working (the bus library raised something other than a ``CanError``, so
its state cannot be trusted, or ``RECV_FAILURES_TO_REOPEN`` receives in a row failed: an
adapter unplugged), the device closes it and reopens it with backoff, as the serial device
does; meanwhile readings go stale (the loop goes safe) and writes raise. ``interface: slcan``
uses skinframe's own SLCAN reader (:mod:`.slcan`), which reads in blocks.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import can

from skinframe.errors import BoardError
from skinframe.plugin.interfaces import DeviceContext
from skinframe.records import BoardCommand
from skinframe_plugins._boards.device import BoardDevice, describe_fault

from .codec import CanCodec, FrameError, describe_frame
from .mapping import dbc_path, load_dbc
from .options import CHANNELS, HOST_SENDS
from .slcan import SlcanBus

log = logging.getLogger("skinframe.can")

HOST_RUNNING, HOST_SAFE = 1, 2
RECV_POLL_S = 0.05
LATE_WRITE_S = 0.02  # a send that took longer completed, but is counted as late
RECV_FAILURES_TO_REOPEN = 5
class CanDevice(BoardDevice):
    """A loop's board on a CAN bus (python-can), its messages described by a DBC."""

    def __init__(self, context: DeviceContext) -> None:
        super().__init__(context, CHANNELS, log, RECV_POLL_S)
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

    def _open_bus(self) -> can.BusABC:
        o = self.context.options
        options = dict(o["bus_options"] or {})
        if o["interface"] == "slcan":
            return SlcanBus(o["channel"], bitrate=o["bitrate"], **options)
        return can.Bus(interface=o["interface"], channel=o["channel"], bitrate=o["bitrate"], **options)

    def open(self) -> None:
        o = self.context.options
        try:
            self.bus = self._open_bus()
        except Exception as exc:
            raise BoardError(f"cannot open CAN bus {o['interface']} {o['channel']}: "
                             f"{type(exc).__name__}: {exc}") from exc
        self._connected.set()
        self._start_reader()
        status = self.codec.roles["status"]
        self.wait_first_report(self.where, f"no {status.message.name} (0x{status.frame_id:03X}) from the board on "
                                           f"{self.where}", f"is it powered, on this bus, and is its node id "
                                                            f"{o['node']}?")
        self.clear_stale_heartbeat_loss(self.where)

    def send_startup_clear(self) -> None:
        self._send(self.codec.encode("heartbeat", {"counter": self.heartbeat_counter, "state": HOST_RUNNING}))
        self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFF
        self._send(self.codec.encode("command", {**self._command_values(BoardCommand(0.0, False, 0.0, 0, True)),
                                                 "sequence": self.sequence}))
        self.sequence = (self.sequence + 1) & 0xFF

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
        self._drop_bus()

    def _drop_bus(self) -> None:
        self._connected.clear()
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:
                log.warning("%s: bus shutdown failed: %s", self.where, exc)

    def _lost(self, why: str) -> None:
        self._drop_bus()
        self.report_fault(f"CAN bus {self.where} lost ({why}); reopening")
        log.error("%s lost (%s); reopening", self.where, why)

    def _reconnect(self) -> None:
        channel = str(self.context.options["channel"])
        bus = self.reopen(self._open_bus, channel if channel.startswith("/") else None, f"CAN bus {self.where}")
        if bus is not None:
            self.bus = bus
            self._connected.set()

    # --- receiving ----------------------------------------------------------------------

    def _start_reader(self) -> None:
        self._reader = threading.Thread(target=self._receive, name=f"can-rx {self.name}", daemon=True)
        self._reader.start()

    def _receive(self) -> None:
        failures = 0
        wait_s = RECV_POLL_S
        while not self._stop.is_set():
            bus = self.bus
            if bus is None or not self._connected.is_set():
                self._reconnect()
                failures = 0
                continue
            try:
                # after a frame, look again without waiting: "nothing there" is when the queue is drained
                msg = bus.recv(timeout=wait_s)
            except Exception as exc:  # python-can's backends raise more than CanError on bad input
                failures += 1
                trusted = isinstance(exc, can.CanError)
                detail = f"{exc}" if trusted else f"{type(exc).__name__}: {exc}"
                self.problems.add("bus errors" if trusted else "receive errors",
                                  f"CAN bus {self.where}: receive failed: {detail}")
                if not trusted or failures >= RECV_FAILURES_TO_REOPEN:
                    self._lost(f"{failures} receive(s) failed, the last with {type(exc).__name__}: {exc}")
                    continue
                self._stop.wait(RECV_POLL_S)
                continue
            self._take_dropped(bus)
            if msg is None:
                self.backlog.drained()
                wait_s = RECV_POLL_S
                continue
            wait_s = 0.0
            failures = 0
            try:
                self.take(msg)
            except Exception as exc:  # a bug in handling one frame must not end reception
                self.problems.add("handler errors", f"frame {describe_frame(msg)} on {self.where} could not be "
                                                    f"handled: {type(exc).__name__}: {exc}")

    def _take_dropped(self, bus: can.BusABC) -> None:
        dropped = getattr(bus, "dropped", None)  # lines the SLCAN reader could not take
        while dropped:
            self.problems.add("malformed SLCAN lines", f"{dropped.popleft()} on {self.where} (dropped)")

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
        bus = self.bus
        if bus is None or not self._connected.is_set():
            raise BoardError(f"CAN bus {self.where} is not open (reopening)" if not self._closed
                             else f"CAN bus {self.where} is not open")
        started = time.monotonic()
        try:
            bus.send(msg, timeout=self.context.options["write_timeout_s"])
        except can.CanError as exc:
            raise BoardError(f"CAN bus {self.where}: send of {describe_frame(msg)} failed: {exc}") from exc
        took = time.monotonic() - started
        if took > LATE_WRITE_S:
            self.note_late_write(took, describe_frame(msg))
