"""The one-loop, one-patch layout the service and link benchmarks run on."""

from __future__ import annotations


def one_patch(skin: str, device: str, *, tick_s: float = 0.1, observer: str | None = None,
              surface: bool = False, plugins: str | None = None, sinks: str | None = None) -> str:
    """Layout text: loop ``arm`` on ``device`` (a YAML flow mapping) with patch ``arm.front``
    (its pipe on ch1, with ``surface`` its cover on ch2), a ``bangbang`` controller, and the
    ``observer``, ``plugins`` and ``sinks`` (YAML flow text) given."""
    sensors = "{pipe: board1/ch1, surface: board1/ch2}" if surface else "{pipe: board1/ch1}"
    return "".join([
        f"skin: {skin}\ntick_s: {tick_s:g}\n",
        f"plugins: {plugins}\n" if plugins else "",
        f"devices:\n  board1: {device}\n",
        "loops:\n  arm:\n    actuator: board1\n    peltier: {min_c: 10, max_c: 40}\n    pump: {flow_ml_min: 300}\n"
        "    controller: {kind: bangbang, period_s: 1.0}\n    sensors: {tank: board1/ch0}\n",
        f"    observer: {observer}\n" if observer else "",
        f"    patches:\n      - {{name: arm.front, valve: 0, sensors: {sensors}, target_c: 30}}\n",
        f"sinks:\n  {sinks}\n" if sinks else "",
    ])
