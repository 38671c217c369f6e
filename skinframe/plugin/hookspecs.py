"""Every extension point of skinframe, one documented hook each (pluggy project ``skinframe``).

Hooks are grouped by phase: registration (kinds, commands), configure (and emulate),
start, tick, events, stop. A plugin
implements any of them with ``@skinframe.hookimpl``. Kinds (devices, controllers,
observers, sinks) are what most plugins provide; the lifecycle hooks let a plugin watch
or wrap a run. A hook implementation that raises is attributed to its plugin by name;
in the tick it puts every loop into its safe state.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pluggy

if TYPE_CHECKING:
    from skinframe.records import ContactEvent, FaultEvent, TickInfo
    from skinframe.spec import Layout, Scenario

    from .interfaces import SkinView
    from .registry import KindRegistry

PROJECT = "skinframe"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


# --- registration ------------------------------------------------------------------

@hookspec
def skinframe_register_kinds(registry: "KindRegistry") -> None:
    """Register the kinds this plugin provides.

    Called once per plugin right after all plugins are loaded, before any layout is
    validated (so that layout sections of the plugin's kinds can be checked).

    :param registry: call ``registry.add_device/add_controller/add_observer/add_sink``.
    :returns: nothing.
    """


@hookspec
def skinframe_add_commands(subparsers: Any) -> None:
    """Add subcommands to the ``skinframe`` command.

    Called once when the command line is parsed, after the core's own commands are added
    (the lab's ``bench`` and ``emulate``, the ``can`` plugin's ``dbc`` come this way).
    Import what a command needs when it runs, not here: every ``skinframe`` call pays for
    this hook.

    :param subparsers: the ``argparse`` subparsers action: call ``subparsers.add_parser(...)``
        and give each parser ``set_defaults(handler=fn)``, where ``fn(args) -> int`` runs
        the command and returns its exit code.
    :returns: nothing.
    """


# --- configure ----------------------------------------------------------------------

@hookspec
def skinframe_configure(layout: "Layout") -> None:
    """The layout has been validated and a skin is about to be built from it.

    Called once per run, before any device is opened. Raise to refuse the layout.

    :param layout: the validated, immutable layout.
    :returns: nothing.
    """


@hookspec(firstresult=True)
def skinframe_emulate(layout: "Layout", speed: float, options: dict[str, Any],
                      scenario: "Scenario") -> tuple["Layout", dict[str, Any]] | None:
    """Stand in for a layout's boards with emulated ones (``skinframe run --emulate``).

    The first implementation that returns something wins (the lab's emulated reference
    board is the built-in one).

    :param layout: the validated layout, naming real boards.
    :param speed: times real time the emulated boards run at.
    :param options: options of the emulated boards (``seed``).
    :param scenario: what the emulated boards play (touches, faults).
    :returns: the layout rewritten to reach the emulated boards, and per device name its
        running link (with ``description`` and ``stop()``); ``None`` to leave it to others.
    """


# --- start --------------------------------------------------------------------------

@hookspec
def skinframe_start(skin: "SkinView") -> None:
    """Every device is open and the first tick is about to run.

    :param skin: the running skin (its layout, loops, status, subscriptions to its events).
    :returns: nothing.
    """


# --- tick ---------------------------------------------------------------------------

@hookspec
def skinframe_tick(skin: "SkinView", tick: "TickInfo") -> Any:
    """One tick: read, estimate, control, guard, write, publish.

    The core implements this hook itself to run the stages (``skinframe.engine.stages``,
    registered once as an essential plugin); plugins implement it as a wrapper
    (``@hookimpl(wrapper=True)``, ``yield`` once) to run code around every tick, e.g. to
    time it or to inspect ``tick.states`` after the stages have run. An implementation may
    take only ``tick``. Keep it fast: it runs in the tick.

    :param skin: the skin being ticked.
    :param tick: the tick's index and time; after the stages, its states and timings.
    :returns: whatever the inner call returns (wrappers must return the ``yield`` result).
    """


# --- events -------------------------------------------------------------------------

@hookspec
def skinframe_contact(event: "ContactEvent") -> None:
    """A contact event was published (phase ``start`` or ``end``), with its sequence number.

    Called in the tick's publish stage; must not block. For slow work subscribe to the
    bus instead, which gives each subscriber its own thread and bounded queue.

    :param event: the numbered contact event.
    :returns: nothing.
    """


@hookspec
def skinframe_fault(event: "FaultEvent") -> None:
    """A fault event was published: a trip, a sensor or plugin failure, a board fault.

    Called in the tick's publish stage; must not block.

    :param event: the numbered fault event.
    :returns: nothing.
    """


# --- stop ---------------------------------------------------------------------------

@hookspec
def skinframe_stop(skin: "SkinView", reason: str) -> None:
    """The run is ending; every loop has been put into its safe state, devices not yet closed.

    Each implementation runs isolated: one that raises does not keep the others from
    running, nor the devices from closing.

    :param skin: the skin that ran.
    :param reason: why it stops (``duration reached``, ``interrupted``, an error message).
    :returns: nothing.
    """
