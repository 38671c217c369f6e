"""A real browser for the dashboard's tests: headless Chromium from the system's packages,
driven by Playwright (its own browser downloads are never used).

Where no browser can be had the tests are skipped, saying why; with
``SKINFRAME_REQUIRE_BROWSER=1`` (``.ci/run`` sets it, after installing Chromium) they fail
instead, so CI never passes without having run them.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from typing import Any, Iterator

import pytest

from skinframe.lab.bench.web import CHROMIUM_FLAGS  # the flags the benchmark starts Chromium with


def chromium_path() -> str | None:
    """The system's Chromium (``SKINFRAME_CHROMIUM`` overrides), or None."""
    for candidate in (os.environ.get("SKINFRAME_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and os.path.exists(candidate):
            return candidate
    return None


def _unavailable(why: str) -> None:
    if os.environ.get("SKINFRAME_REQUIRE_BROWSER") == "1":
        pytest.fail(f"SKINFRAME_REQUIRE_BROWSER=1 but {why}")
    pytest.skip(f"no browser for the dashboard tests: {why} (apt-get install -y chromium)")


@contextmanager
def chromium() -> Iterator[Any]:
    """A headless Chromium browser (Playwright's sync API)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("playwright is not installed (pip install -e '.[test]')")
    path = chromium_path()
    if path is None:
        _unavailable("no Chromium at /usr/bin/chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=path, args=CHROMIUM_FLAGS)
        try:
            yield browser
        finally:
            browser.close()
