"""The ``skinframe`` command: ``main`` parses the command line and runs a subcommand."""

from .main import main

__all__ = ["main"]
