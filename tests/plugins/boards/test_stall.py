"""A host that stalls for less than the board's watchdog (the board stays on) does not trip:
readings are judged on when the board sent them and on what the receive path has drained,
not on how long the host was away."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from skinframe.service.client import Client
from skinframe_plugins._boards.backlog import ReceiveBacklog
from tests.helpers.boards import board_and_device
from tests.helpers.daemons import fail_with_stderr, host_on_board

STALL_S = 0.3  # well inside the board's 500 ms watchdog


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["serial", "can"])
def test_a_host_stopped_for_0_3_s_does_not_trip_a_board_that_stayed_on(kind, tmp_path):
    with host_on_board(tmp_path, kind) as (host, board, socket):
        client = Client(socket)
        time.sleep(1.0)
        for _ in range(3):
            os.kill(host.pid, signal.SIGSTOP)
            time.sleep(STALL_S)
            os.kill(host.pid, signal.SIGCONT)
            time.sleep(1.0)
        if board.sim.watchdog_fired_s is not None:
            pytest.skip("the board's watchdog fired (this machine stalled the board too)")
        loop = client.status()["loops"]["arm"]
        if loop["tripped"] is not None:
            fail_with_stderr(host, f"a {STALL_S} s host stall tripped the loop: {loop['tripped']}")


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
