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


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Real-time tests share one xdist group (``--dist loadgroup``): one worker runs them one
    after the other while the others take the simulated runs, so their deadlines are not
    fought over by the suite itself. They must still pass on a busy machine. The browser
    tests (real time too) are a group of their own: they wait on a page more than they tick,
    and a second worker takes them beside the real-time group. (Two real-time lanes would
    halve the group's 250 s of wall, but the suite is bound by its CPU, not by that wall, and
    two lanes beside the simulated runs and two busy loops made a page miss its contact.)"""
    for item in items:
        if item.get_closest_marker("browser") is not None:
            item.add_marker(pytest.mark.xdist_group("browser"))
        elif item.get_closest_marker("realtime") is not None:
            item.add_marker(pytest.mark.xdist_group("realtime"))
