"""A board's port that goes away and comes back (an adapter pulled out and plugged in again)
is reopened as soon as its device file is back, not when the backoff next tries."""

from __future__ import annotations

import threading
import time

import can
import pytest

from skinframe.config.reader import parse_layout
from skinframe.errors import BoardError
from skinframe.lab.bench.links import reconnect_times
from skinframe.lab.emulator import emulate_can
from skinframe.plugin.interfaces import DeviceContext
from skinframe.records import BoardCommand
from skinframe_plugins.can.device import CanDevice
from tests.helpers.boards import bus_name, can_patch
from tests.helpers.common import wait_until

AWAY_S = 3.3  # the default backoff (0.1 s doubling to 2 s) would next try 1.8 s after it comes back


@pytest.mark.slow  # real time, with a second of slack: it needs no turn in the real-time group
@pytest.mark.parametrize("kind", ["serial", "slcan"])
def test_a_port_that_comes_back_is_reopened_without_waiting_out_the_backoff(kind):
    (took,) = reconnect_times(kind, (AWAY_S,))
    assert took < 1.0, f"the first report came {took:.2f} s after the port was back"


class InterfaceDownBus(can.BusABC):
    """A virtual bus that behaves as socketcan does when its interface is set down (``ip link
    set can0 down``): receives fail with ``CanOperationError`` (ENETDOWN), and so does opening
    it, until :data:`INTERFACE_UP` is set again."""

    def __init__(self, channel: str, **kwargs) -> None:
        if not INTERFACE_UP.is_set():
            raise can.CanOperationError(f"{channel}: Network is down [Error Code 100]")
        self._bus = can.Bus(interface="virtual", channel=channel)
        super().__init__(channel=channel, **kwargs)

    def _recv_internal(self, timeout):
        if not INTERFACE_UP.is_set():
            time.sleep(0.005)
            raise can.CanOperationError("Failed to receive: Network is down [Error Code 100]")
        return self._bus.recv(timeout), False

    def send(self, msg, timeout=None):
        if not INTERFACE_UP.is_set():
            raise can.CanOperationError("Failed to transmit: Network is down [Error Code 100]")
        self._bus.send(msg, timeout)

    def shutdown(self) -> None:
        super().shutdown()
        self._bus.shutdown()


INTERFACE_UP = threading.Event()


@pytest.mark.realtime
def test_a_can_interface_set_down_and_up_again_is_reopened(monkeypatch):
    INTERFACE_UP.set()
    # registered as a plugin package would register its interface (python-can's entry points)
    monkeypatch.setitem(can.interfaces.BACKENDS, "interface-down-test", (__name__, "InterfaceDownBus"))
    monkeypatch.setattr(can.util, "VALID_INTERFACES", can.util.VALID_INTERFACES | {"interface-down-test"})
    channel = bus_name()
    layout = parse_layout(can_patch(channel).replace("interface: virtual", "interface: interface-down-test"))
    board = emulate_can(layout, "board1", channel=channel)
    device = CanDevice(DeviceContext("board1", "can", layout.devices["board1"].options, layout, now=time.monotonic))
    try:
        device.open()
        INTERFACE_UP.clear()
        assert wait_until(lambda: any("lost" in f and "reopening" in f for f in device.pending_faults), 5.0)
        with pytest.raises(BoardError, match="not open"):
            device.write(BoardCommand(25.0, True, 50.0, 1), time.monotonic())
        time.sleep(0.5)
        INTERFACE_UP.set()
        back = time.monotonic()
        assert wait_until(lambda: device.reconnects == 1 and device.status().stamp > back, 5.0)
        assert any("reopened (reconnect 1)" in f for f in device.pending_faults)
        device.write(BoardCommand(25.0, True, 50.0, 1), time.monotonic())  # and commands go out again
        assert wait_until(lambda: board.board.commands >= 1)
    finally:
        device.close()
        board.stop()
