"""Layout checks every board kind makes: channels and valves the board has, a tick fast
enough for its heartbeat."""

from __future__ import annotations

from skinframe.spec import Layout

Problem = tuple[str, str]


def channel_uses(layout: Layout, device: str) -> list[tuple[str, int]]:
    """(what reads it, channel) for every channel of ``device`` the layout reads."""
    uses: list[tuple[str, int]] = []
    for loop in layout.loops.values():
        if loop.tank is not None and loop.tank.device == device:
            uses.append((f"tank of loop '{loop.name}'", loop.tank.channel))
        for p in loop.patches:
            uses.extend((f"{role} of patch '{p.name}'", ref.channel) for role, ref in p.sensor_refs()
                        if ref.device == device)
    return uses


def check_board(layout: Layout, name: str, heartbeat_s: float, bounds: tuple[int, int, str] | None = None
                ) -> list[Problem]:
    """A tick slower than the board's heartbeat, and with ``bounds`` (channels, valves,
    where they come from) channels and valves the board does not have. The layout loader
    checks the kind's registered bounds already; ``bounds`` are narrower ones (a DBC's)."""
    problems: list[Problem] = []
    loop = layout.loop_of_actuator(name)
    if bounds is not None:
        channels, valves, what = bounds
        for user, channel in channel_uses(layout, name):
            if channel >= channels:
                problems.append((f"devices.{name}", f"the {user} is {name}/ch{channel}, but {what} carries "
                                                    f"channels 0..{channels - 1}"))
        for branch in loop.branches if loop is not None else ():
            if branch.valve >= valves:
                problems.append((f"devices.{name}", f"branch '{branch.name}' of loop '{loop.name}' uses valve "
                                                    f"{branch.valve}, but {what} has valves 0..{valves - 1}"))
    if loop is not None:
        if layout.tick_s > heartbeat_s + 1e-9:
            problems.append(("tick_s", f"board '{name}' needs a heartbeat every {heartbeat_s:g} s, but the skin "
                                       f"ticks every {layout.tick_s:g} s (expected tick_s <= {heartbeat_s:g})"))
    return problems
