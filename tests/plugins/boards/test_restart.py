"""A host that starts against a board the previous host left: a heartbeat loss latched before
this host ran is cleared at open; any other latched fault is left for a person."""

from __future__ import annotations

import time

import pytest

from tests.helpers.boards import board_and_device
from tests.helpers.common import wait_until

HEARTBEAT_LOST, PUMP_STALLED = 0x01, 0x04


def left_by_a_previous_host(new_device) -> None:
    """A host that ran (heartbeats), then stopped: the board latches heartbeat lost 0.5 s later."""
    previous = new_device()
    previous.open()
    for _ in range(5):
        previous.heartbeat(time.monotonic(), True)
        time.sleep(0.1)
    previous.close()


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["serial", "can"])
def test_a_heartbeat_loss_from_before_this_host_is_cleared_at_open(kind, tmp_path):
    link, new_device = board_and_device(kind, tmp_path)
    try:
        left_by_a_previous_host(new_device)
        assert wait_until(lambda: link.board.sim.fault_flags == HEARTBEAT_LOST, 3.0)
        device = new_device()
        device.open()
        try:
            assert device.status().fault_flags == 0 and link.board.sim.fault_flags == 0
            assert any("had latched heartbeat lost (0x0001) before this host started; cleared at start-up" in f
                       for f in device.pending_faults)
        finally:
            device.close()
    finally:
        link.stop()


@pytest.mark.realtime
def test_any_other_latched_fault_is_left_for_a_person(tmp_path):
    link, new_device = board_and_device("serial", tmp_path)
    try:
        left_by_a_previous_host(new_device)
        assert wait_until(lambda: link.board.sim.fault_flags == HEARTBEAT_LOST, 3.0)
        with link.board.lock:
            link.board.sim.fault_flags |= PUMP_STALLED
        device = new_device()
        device.open()
        try:
            time.sleep(0.3)
            assert device.status().fault_flags == HEARTBEAT_LOST | PUMP_STALLED  # the guard trips on it
            assert not any("start-up" in f for f in device.pending_faults)
        finally:
            device.close()
    finally:
        link.stop()
