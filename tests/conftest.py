"""Shared fixtures. Entry-point autoloading is off so that plugins installed on the
machine cannot change what the tests see (tests that need it turn it on explicitly)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.helpers.common import dedent

os.environ["SKINFRAME_DISABLE_PLUGIN_AUTOLOAD"] = "1"


@pytest.fixture(autouse=True)
def private_state_dir(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Daemons started by a test (in this process or another) keep their state, such as event
    numbers, in a folder of the test's own, never in the user's; and their sockets and locks
    in a runtime folder of its own, so that two tests running at once on skins of the same
    name do not take each other for a daemon already driving it."""
    folder = tmp_path_factory.mktemp("state")
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(folder))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path_factory.mktemp("run")))
    return folder / "skinframe"


@pytest.fixture
def write_layout(tmp_path: Path):
    """Write layout text to a file and return its path."""
    def write(text: str, name: str = "layout.yaml") -> Path:
        path = tmp_path / name
        path.write_text(dedent(text), encoding="utf-8")
        return path
    return write


BOARD_LANE_MODULES = ("tests/lab/test_emulator.py", "tests/lab/test_load.py", "tests/lab/test_bench_links.py")
"""Real-time modules of the emulated boards and their links (with everything under
tests/plugins/): one of the two real-time lanes. The daemons, the fault suite and the rest
are the other."""


def realtime_lane(item: pytest.Item) -> str:
    """Which of the two real-time lanes a real-time test runs in (a whole module in one, so
    that its module fixtures are made once)."""
    module = Path(str(item.fspath)).resolve().relative_to(Path(__file__).resolve().parent.parent).as_posix()
    return "realtime-boards" if module.startswith("tests/plugins/") or module in BOARD_LANE_MODULES \
        else "realtime-host"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Real-time tests run in two xdist groups (``--dist loadgroup``), each on one worker,
    one test after the other: the emulated boards and links in one, the daemons and the rest
    in the other. Two real-time tests at a time mostly wait; more would fight over the
    deadlines they measure. Between them they keep about one core busy; the third worker
    takes the simulated runs. Real-time tests must still pass on a busy machine. The browser tests (real time too) are a group of
    their own: they wait on a page more than they tick."""
    for item in items:
        if item.get_closest_marker("browser") is not None:
            item.add_marker(pytest.mark.xdist_group("browser"))
        elif item.get_closest_marker("realtime") is not None:
            item.add_marker(pytest.mark.xdist_group(realtime_lane(item)))
