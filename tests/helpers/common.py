"""Paths, the one-patch layout, fuzz settings and polling shared by the tests."""

from __future__ import annotations

import os
import socket
import textwrap
import time
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"


def fuzz_cases(ci_default: int) -> int:
    """How many cases a fuzz test runs: a few hundred in CI; ``SKINFRAME_FUZZ_CASES=10000
    pytest -m fuzz`` is the long target."""
    return int(os.environ.get("SKINFRAME_FUZZ_CASES", ci_default))


FUZZ_DERANDOMIZE = "SKINFRAME_FUZZ_CASES" not in os.environ
"""CI's fuzz cases are the same every run (a landing does not hang on a random find); the
long target draws new ones each time."""


ONE_PATCH = """\
skin: test
tick_s: 0.1
devices:
  board1: {kind: sim, seed: 3}
loops:
  arm:
    actuator: board1
    peltier: {min_c: 10, max_c: 40}
    pump: {flow_ml_min: 300}
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: board1/ch0}
    patches:
      - name: arm.front
        valve: 0
        sensors: {pipe: board1/ch1, surface: board1/ch2}
        target_c: 30
"""


def dedent(text: str) -> str:
    return textwrap.dedent(text).lstrip("\n")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(condition: Callable[[], object], timeout_s: float = 10.0) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes (events arrive on the
    bus's delivery thread, later on a loaded machine); return whether it held."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
