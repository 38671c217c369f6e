"""Shared fixtures. Entry-point autoloading is off so that plugins installed on the
machine cannot change what the tests see (tests that need it turn it on explicitly)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.helpers.common import dedent

os.environ["SKINFRAME_DISABLE_PLUGIN_AUTOLOAD"] = "1"
# Each xdist worker is one process with a share of the cores: a BLAS that starts threads of
# its own oversubscribes the machine (OpenBLAS's threads spin while they wait: a quarter more
# CPU on the tune tests for no gain). Set before numpy is first imported; daemons and boards
# the tests start inherit it.
for _threads in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_threads, "1")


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


BOARD_TEST_FOLDERS = ("lab", "plugins", "engine")  # emulated boards, links, the scheduler's clocks


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Real-time tests run in two xdist groups (``--dist loadgroup``), each on one worker, one
    test after the other, while the simulated runs fill the rest of every worker's time: so
    that the suite's deadlines are not fought over by the suite itself. They must still pass
    on a busy machine. One lane has the emulated boards and links (its tests time a board's
    watchdog and safe state to the millisecond); the other the daemons, the command line and
    the dashboard's pages (they wait on a socket or a page more than they tick). One lane of
    all of them took 240 s of wall alone, the whole suite's budget."""
    here = Path(__file__).parent
    for item in items:
        browser = item.get_closest_marker("browser") is not None
        if not browser and item.get_closest_marker("realtime") is None:
            continue
        boards = not browser and item.path.relative_to(here).parts[0] in BOARD_TEST_FOLDERS
        item.add_marker(pytest.mark.xdist_group("realtime-boards" if boards else "realtime-services"))
