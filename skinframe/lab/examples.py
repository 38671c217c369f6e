"""The example layouts and scenarios shipped with skinframe, found as package data.

They live in the repository's ``configs/`` and install as ``skinframe.examples``, so the
benchmarks and the soak find them from a wheel as well as from a checkout.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

CONFIGS = Path(str(files("skinframe.examples")))
"""The folder of the example layouts (``forearm.yaml``, ``paper.yaml``, ``scenarios/``, ...)."""
