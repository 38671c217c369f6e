"""A host that stalls for less than the board's watchdog (the board stays on) does not trip:
readings are judged on what the receive path has drained, not on how long the host was away.
(A daemon SIGSTOPped for 0.3 s over each real link, busy: tests/lab/test_load.py.)"""

from __future__ import annotations

import threading
import time

import pytest

from skinframe_plugins._boards.backlog import ReceiveBacklog
from tests.helpers.boards import board_and_device

STALL_S = 0.3  # well inside the board's 500 ms watchdog


def hold_the_reader(device) -> threading.Event:
    """Block ``device``'s receive thread in its next read until the returned event is set, as
    if the host had not scheduled it (the board goes on sending; the OS queues it)."""
    resume = threading.Event()
    link = device._port if hasattr(device, "_port") else device.bus
    name = "read" if hasattr(device, "_port") else "recv"
    original = getattr(link, name)

    def held(*args, **kwargs):
        resume.wait()
        return original(*args, **kwargs)

    setattr(link, name, held)
    return resume


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["serial", "can"])
def test_the_tick_waits_for_a_receive_thread_that_fell_behind(kind, tmp_path):
    board, new_device = board_and_device(kind, tmp_path)
    device = new_device()
    try:
        device.open()
        resume = hold_the_reader(device)
        time.sleep(STALL_S)
        threading.Timer(0.01, resume.set).start()  # the thread runs again just after the tick began
        frame = device.read(time.monotonic())
        age = time.monotonic() - frame.stamp[1]
        assert age < 0.15, f"the tick copied readings {age:.2f} s old: it did not wait for the backlog"
        assert device.link_counts()["host stalls caught up"] == 1
    finally:
        device.close()
        board.stop()


def test_a_receive_thread_that_does_not_catch_up_is_waited_for_once():
    backlog = ReceiveBacklog(poll_s=0.01)
    backlog.drained()
    time.sleep(0.05)  # the thread stopped saying it drained
    assert backlog.catch_up(0.01) is False
    assert backlog.catch_up(0.01) is False  # given up on: no second wait
    assert (backlog.catch_ups, backlog.gave_up) == (0, 1)
    backlog.drained()  # it came back
    assert backlog.catch_up(0.01) is True
