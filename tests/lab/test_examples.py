"""The example layouts are package data: the benchmarks find them from a wheel too."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile

import pytest

from skinframe.lab.examples import CONFIGS
from tests.helpers.common import REPO


def test_the_examples_are_found_through_the_package():
    import skinframe.examples
    assert (CONFIGS / "forearm.yaml").is_file() and (CONFIGS / "scenarios" / "experiment1.yaml").is_file()
    assert CONFIGS.resolve() == (REPO / "configs").resolve()  # an editable install: the checkout's own
    assert skinframe.examples.__name__ == "skinframe.examples"


@pytest.mark.slow
def test_a_wheel_carries_the_examples_and_the_dbc(tmp_path):
    source = tmp_path / "src"  # a copy: building leaves build/ and egg-info behind
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "__pycache__",
                                                               ".mypy_cache", ".pytest_cache", ".hypothesis"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp_path), str(source)], check=True, capture_output=True)
    names = zipfile.ZipFile(next(tmp_path.glob("skinframe-*.whl"))).namelist()
    for example in ("forearm.yaml", "paper.yaml", "scenarios/experiment2.yaml", "systemd/skinframe@.service"):
        assert f"skinframe/examples/{example}" in names, example
    assert "skinframe_plugins/can/reference_board.dbc" in names
    assert "skinframe/lab/bench/sim.py" in names and "skinframe/py.typed" in names
