"""The emulated board on a CAN bus: the reference board's frames, from its DBC."""

from __future__ import annotations

import logging

import can

from skinframe_plugins.can.codec import CanCodec, FrameError, describe_frame
from skinframe_plugins.can.mapping import REFERENCE_DBC, load_dbc

from .board import BoardReport, EmulatedBoard
from .link import BoardLink

log = logging.getLogger("skinframe.emulator")


class CanBoardLink(BoardLink):
    """Answers on ``bus`` as reference board ``node``: LoopStatus and ThermoData every
    100 ms, BoardFault on each new fault; takes HostHeartbeat and LoopCommand."""

    def __init__(self, board: EmulatedBoard, bus: can.BusABC, node: int = 1, *, owns_bus: bool = True) -> None:
        super().__init__(board)
        self.bus = bus
        self.node = node
        self.owns_bus = owns_bus
        self.codec = CanCodec(load_dbc(REFERENCE_DBC), None, node)

    @property
    def description(self) -> str:
        return f"CAN {self.bus.channel_info} node {self.node}"

    def receive(self, timeout_s: float) -> None:
        msg = self.bus.recv(timeout=timeout_s)
        if msg is None:
            return
        role = self.codec.role_of(msg)
        if role not in ("heartbeat", "command"):
            return  # our own kind of traffic, or other boards'
        try:
            _, v = self.codec.decode(msg, check_range=False)
        except FrameError as exc:
            log.warning("%s: dropped %s", self.description, exc)
            return
        if role == "heartbeat":
            self.board.heartbeat(int(v["state"]))
        else:
            self.board.command(v["setpoint"], bool(v["enable"]), v["pump_duty"], int(v["valve_mask"]),
                               bool(v.get("clear_fault", 0)))

    def _send(self, role: str, values: dict[str, float | int]) -> None:
        if self.silent.is_set():
            return
        msg = self.codec.encode(role, values)
        try:
            self.bus.send(msg, timeout=0.02)
        except can.CanError as exc:
            log.warning("%s: send of %s failed: %s", self.description, describe_frame(msg), exc)

    def send_status(self, r: BoardReport) -> None:
        self._send("status", {"peltier_temp": round(r.peltier_c, 2), "tank_temp": round(r.tank_c, 2),
                              "pump_duty": int(round(r.pump_duty_pct)), "flow": round(r.flow_ml_min, 1),
                              "fault_flags": r.fault_flags})
        for c in r.channels:
            self._send("thermo", {"channel": c.channel, "status": c.status, "temperature": round(c.value_c, 4),
                                  "counter": c.counter})

    def send_faults(self, faults: tuple[tuple[int, int], ...]) -> None:
        for code, index in faults:
            self._send("fault", {"code": code, "index": index})

    def close(self) -> None:
        if self.owns_bus:
            self.bus.shutdown()
