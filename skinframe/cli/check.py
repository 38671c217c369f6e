"""``skinframe check`` and ``skinframe plugins``: a layout's summary, the kinds on offer."""

from __future__ import annotations

import argparse

from skinframe.config.reader import load_layout
from skinframe.config.scenario import load_scenario
from skinframe.plugin.manager import load_plugins
from skinframe.plugin.schema import describe
from skinframe.spec import Layout, PatchGeometry

from .main import EXIT_OK


def check(args: argparse.Namespace) -> int:
    layout = load_layout(args.layout)
    scenario = load_scenario(args.scenario, layout) if args.scenario else None
    print(summarize(layout))
    if scenario is not None:
        print(f"scenario {args.scenario}: {len(scenario.touches)} touch(es), {len(scenario.faults)} fault(s), "
              f"{len(scenario.targets)} target change(s)")
    for line in detection_warnings(layout):
        print(line)
    print("layout OK" if scenario is None else "layout and scenario OK")
    return EXIT_OK


def detection_warnings(layout: Layout) -> list[str]:
    """What the layout's observers would warn about at start-up (patches they see poorly),
    from the observers alone: no device, sink or file is made or opened."""
    from skinframe.engine.skin import observer_groups, untimed_patches
    from skinframe.safety.guard import SafetyGuard

    lines = []
    try:
        registry = load_plugins(layout.plugins).registry
        groups = [(loop, group) for loop in layout.loops.values()
                  for group in observer_groups(loop, registry, layout.tick_s)]
    except Exception as exc:  # the run will say so with its own error; check's is the layout
        return [f"detection: not assessed ({type(exc).__name__}: {exc})"]
    for loop, group in groups:
        try:
            lines += [f"detection: {text}" for _, text in group.observer.startup_warnings()]
        except Exception as exc:
            lines.append(f"detection: the observer of loop '{loop.name}' ({group.kind}) could not say "
                         f"({type(exc).__name__}: {exc})")
    guard = SafetyGuard(layout)
    for loop in layout.loops.values():
        guard.hold_untimed(loop.name, untimed_patches(loop, [g for spec, g in groups if spec is loop]))
        lines += [f"safety: {text}" for _, text in guard.untimed_notices(loop)]
    return lines


def plugins(args: argparse.Namespace) -> int:
    plugins = load_plugins()
    rows = [(k.name, k.label, k.plugin, k.version or "-", k.doc) for k in plugins.registry]
    widths = [max(len(r[i]) for r in rows + [("kind", "category", "plugin", "version", "")]) for i in range(4)]
    head = ("kind", "category", "plugin", "version")
    print("  ".join(h.ljust(w) for h, w in zip(head, widths)) + "  description")
    for r, kind in zip(rows, plugins.registry):
        print("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4])
        if args.options:
            for name, field in kind.schema.items():
                default = "required" if field.required else f"default {field.default!r}"
                print(f"      {name}: {describe(field)}, {default}" + (f" -- {field.doc}" if field.doc else ""))
    return EXIT_OK


def _place(g: PatchGeometry) -> str:
    """``, at l_forearm (0.06, 0, 0.035) normal (0, 0, 1)``: what the layout says of where a patch is."""
    if not g.fields():
        return ""
    parts = [g.link or "(no link)"]
    if g.position_m is not None:
        parts.append("(" + ", ".join(f"{x:g}" for x in g.position_m) + ") m")
    if g.normal is not None:
        parts.append("normal (" + ", ".join(f"{x:.3g}" for x in g.normal) + ")")
    if g.area_m2 is not None:
        parts.append(f"{g.area_m2 * 1e4:g} cm2")
    if g.body_part:
        parts.append(f"on {g.body_part}")
    return ", at " + " ".join(parts)


def summarize(layout: Layout) -> str:
    """A one-screen summary of a valid layout, as ``skinframe check`` prints it."""
    lines = [f"skin '{layout.skin}' from {layout.source}: tick {layout.tick_s:g} s, "
             f"{len(layout.devices)} device(s), {len(layout.loops)} loop(s), "
             f"{sum(len(l.patches) for l in layout.loops.values())} patch(es)"]
    for d in layout.devices.values():
        opts = ", ".join(f"{k}={val}" for k, val in d.options.items() if val is not None)
        lines.append(f"  device {d.name}: {d.kind}" + (f" ({opts})" if opts else ""))
    for loop in layout.loops.values():
        lines.append(f"  loop {loop.name}: actuator {loop.actuator}, controller {loop.controller.kind} "
                     f"every {loop.controller.period_s:g} s, Peltier {loop.peltier.min_c:g}..{loop.peltier.max_c:g} degC, "
                     f"pump {loop.pump.flow_ml_min:g} mL/min" + (f", tank {loop.tank}" if loop.tank else ""))
        for b in loop.branches:
            lines.append(f"    branch {b.name} (valve {b.valve}):")
            for pname in b.patches:
                p = next(x for x in loop.patches if x.name == pname)
                sens = ", ".join(f"{role} {ref}" for role, ref in p.sensor_refs())
                obs = f", observer {p.observer.kind}" if p.observer else ""
                lines.append(f"      {p.name}: target {p.target_c:g} degC, model {p.model.name}, {sens}{obs}"
                             + _place(p.geometry))
    s = layout.safety
    lines.append(f"  safety: targets {s.target_min_c:g}..{s.target_max_c:g}, covers {s.cover_min_c:g}.."
                 f"{s.cover_max_c:g}, trip outside {s.trip_min_c:g}..{s.trip_max_c:g} degC, "
                 f"stale after {s.stale_ticks} ticks")
    if layout.sinks:
        lines.append("  sinks: " + ", ".join(f"{k} ({x.kind})" for k, x in layout.sinks.items()))
    if layout.transports:
        lines.append("  transports: " + ", ".join(f"{k} ({x.kind})" for k, x in layout.transports.items()))
    sc = layout.scenario
    if sc.touches or sc.faults or sc.targets:
        lines.append(f"  scenario: {len(sc.touches)} touch(es), {len(sc.faults)} fault(s), "
                     f"{len(sc.targets)} target change(s)")
    return "\n".join(lines)
