"""The built-in ``can`` device kind: a board on a CAN bus through python-can, its frames
described by a DBC file (cantools) and a mapping of roles to signals. The reference
board of docs/protocol.md is the default: ``{kind: can, channel: can0, node: 1}``."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from skinframe.plugin import KindRegistry, hookimpl

from .options import CHANNELS, SCHEMA, VALVES


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_device("can", "skinframe_plugins.can.device:CanDevice", SCHEMA,
                        "A loop's board on a CAN bus (python-can), its messages described by a DBC.",
                        provides=("actuator", "sensors"), channels=CHANNELS, valves=VALVES,
                        check="skinframe_plugins.can.checks:check_layout")


@hookimpl
def skinframe_add_commands(subparsers: Any) -> None:
    dbc = subparsers.add_parser("dbc", help="print the reference board's DBC for a node id")
    dbc.add_argument("--node", type=int, default=1, choices=range(1, 16), metavar="N", help="node id 1..15")
    dbc.set_defaults(handler=_print_dbc)


def _print_dbc(args: argparse.Namespace) -> int:
    from .mapping import reference_dbc_text
    sys.stdout.write(reference_dbc_text(args.node))
    return 0

