"""Prometheus metrics of a running skin (``skinframe run --metrics``, or ``/metrics`` on
the dashboard's server), in the text format, with ``prometheus-client`` (``skinframe[web]``).

Every value is read when scraped: per patch and loop from the history's last sample (at
most ``step_s`` old, 1 s by default), counters from the scheduler, the bus and the event
counter. Labels are ``skin``, ``loop``, ``branch`` and ``patch`` only. The names, their
units and types are listed in ``docs/guide/dashboard.md``.
"""

from __future__ import annotations

import logging
import math
import platform
import threading
from typing import Any, Iterator

from .history import SkinHistory

log = logging.getLogger("skinframe.service.metrics")

try:
    from prometheus_client import CollectorRegistry, generate_latest, start_http_server
    from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, InfoMetricFamily
    from prometheus_client.registry import Collector
except ImportError:  # pragma: no cover - checked by require_prometheus
    Collector = object  # type: ignore[assignment,misc]

INSTALL_HINT = "install the extra: pip install 'skinframe[web]'"


def require_prometheus() -> None:
    """Raise a clear error when ``prometheus-client`` is not installed."""
    try:
        import prometheus_client  # noqa: F401
    except ImportError:
        raise RuntimeError(f"metrics need prometheus-client ({INSTALL_HINT})") from None


class EventCounter:
    """Contacts started per patch, and events by kind, counted from a bus subscription of
    its own (a thread that takes the events in batches)."""

    def __init__(self, skin: Any) -> None:
        self.contacts: dict[str, int] = {p.name: 0 for p in skin.layout.patches()}
        self.by_kind: dict[str, int] = {"contact": 0, "fault": 0, "control": 0}
        self._lock = threading.Lock()
        self._subscription = skin.bus.subscribe(self._take, maxsize=100_000, name="metrics", batch=True)

    def _take(self, events: list[Any]) -> None:
        with self._lock:
            for e in events:
                kind = getattr(e, "kind", None)
                if kind in self.by_kind:
                    self.by_kind[kind] += 1
                if kind == "contact" and e.phase == "start" and e.patch in self.contacts:
                    self.contacts[e.patch] += 1

    def snapshot(self) -> tuple[dict[str, int], dict[str, int]]:
        with self._lock:
            return dict(self.contacts), dict(self.by_kind)

    def close(self) -> None:
        self._subscription.close(0.5)


class SkinCollector(Collector):
    """The metrics of one skin (see the module)."""

    def __init__(self, skin: Any, history: SkinHistory, scheduler: Any, events: EventCounter,
                 stored: Any = None) -> None:
        self.skin = skin
        self.history = history
        self.scheduler = scheduler
        self.events = events
        self.stored = stored
        """A callable giving how many events the store holds from this run, or None without a store."""

    def collect(self) -> Iterator[Any]:
        from skinframe import __version__
        skin_name = self.skin.layout.skin
        info = InfoMetricFamily("skinframe_build", "skinframe's version and the Python running it",
                                labels=["skin"])
        info.add_metric([skin_name], {"version": __version__, "python": platform.python_version()})
        yield info
        yield from self._loops(skin_name)
        yield from self._ticks(skin_name)
        yield from self._events(skin_name)

    def _loops(self, skin_name: str) -> Iterator[Any]:
        rows, flags = self.history.latest()
        patch_labels = ["skin", "loop", "patch"]
        loop_labels = ["skin", "loop"]
        gauges = {
            "temperature": GaugeMetricFamily("skinframe_patch_temperature_celsius", "what control acts on: the "
                                             "surface reading, else the pipe reading", labels=patch_labels),
            "target": GaugeMetricFamily("skinframe_patch_target_celsius", "the patch's target",
                                        labels=patch_labels),
            "heat": GaugeMetricFamily("skinframe_patch_heat_flow_watts", "the observer's estimate of the heat a "
                                      "contact exchanges", labels=patch_labels),
            "contact": GaugeMetricFamily("skinframe_patch_contact", "1 while the observer reports a contact",
                                         labels=patch_labels),
            "peltier": GaugeMetricFamily("skinframe_loop_peltier_celsius", "the Peltier's temperature",
                                         labels=loop_labels),
            "tank": GaugeMetricFamily("skinframe_loop_tank_celsius", "the tank's temperature", labels=loop_labels),
            "setpoint": GaugeMetricFamily("skinframe_loop_peltier_setpoint_celsius", "the Peltier setpoint "
                                          "written (absent while the Peltier is off)", labels=loop_labels),
            "pump": GaugeMetricFamily("skinframe_loop_pump_duty_ratio", "the pump's duty, 0 to 1",
                                      labels=loop_labels),
            "valve": GaugeMetricFamily("skinframe_branch_valve_duty_ratio", "the valve duty commanded, 0 to 1",
                                       labels=["skin", "loop", "branch"]),
            "tripped": GaugeMetricFamily("skinframe_loop_tripped", "1 while the loop is latched in its safe state",
                                         labels=loop_labels),
            "paused": GaugeMetricFamily("skinframe_loop_paused", "1 while the loop is paused", labels=loop_labels),
        }
        trips = CounterMetricFamily("skinframe_loop_trips", "trips of the loop in this run", labels=loop_labels)
        contacts_total = CounterMetricFamily("skinframe_patch_contacts", "contacts started on the patch in this "
                                             "run", labels=patch_labels)
        contacts, _ = self.events.snapshot()
        for hist in self.history.loops:
            key = [skin_name, hist.name]
            flag = flags.get(hist.name)
            for p in hist.patches:
                contacts_total.add_metric([*key, p], contacts.get(p, 0))
            if flag is not None:
                gauges["tripped"].add_metric(key, 1.0 if flag.tripped else 0.0)
                gauges["paused"].add_metric(key, 1.0 if flag.paused else 0.0)
                trips.add_metric(key, flag.trips)
            row = rows.get(hist.name)
            if row is None:
                continue
            for name, value in (("peltier", row[2]), ("tank", row[3]), ("setpoint", row[4]),
                                ("pump", row[5] / 100.0)):
                if math.isfinite(value):
                    gauges[name].add_metric(key, float(value))
            for k, branch in enumerate(hist.branches):
                gauges["valve"].add_metric([*key, branch], float(row[6 + k]))
            for name, field in (("temperature", "controlled_c"), ("target", "target_c"), ("heat", "heat_flow_w"),
                                ("contact", "contact")):
                values = row[hist.column(field)]
                for p, value in zip(hist.patches, values):
                    if math.isfinite(value):
                        gauges[name].add_metric([*key, p], float(value))
        yield from gauges.values()
        yield trips
        yield contacts_total

    def _ticks(self, skin_name: str) -> Iterator[Any]:
        s = self.scheduler
        if s is None:
            return
        h = s.tick_histogram
        buckets = [("+Inf" if math.isinf(b) else repr(b), n) for b, n in h.cumulative()]
        hist = HistogramMetricFamily("skinframe_tick_duration_seconds", "wall time of each tick (every stage)",
                                     labels=["skin"])
        hist.add_metric([skin_name], buckets, sum_value=h.total_s)
        yield hist
        for name, doc, value in (("skinframe_ticks", "ticks run", s.ticks),
                                 ("skinframe_tick_overruns", "ticks that overran their deadline (real time)",
                                  s.overruns),
                                 ("skinframe_ticks_missed", "ticks skipped after overruns (real time)",
                                  s.missed_ticks)):
            c = CounterMetricFamily(name, doc, labels=["skin"])
            c.add_metric([skin_name], value)
            yield c
        g = GaugeMetricFamily("skinframe_run_time_seconds", "the skin's clock: run time since the start",
                              labels=["skin"])
        g.add_metric([skin_name], s.t)
        yield g

    def _events(self, skin_name: str) -> Iterator[Any]:
        bus = self.skin.bus
        _, by_kind = self.events.snapshot()
        published = CounterMetricFamily("skinframe_events_published", "events numbered on the bus in this run",
                                        labels=["skin", "kind"])
        for kind, n in by_kind.items():
            published.add_metric([skin_name, kind], n)
        yield published
        dropped = CounterMetricFamily("skinframe_events_dropped", "events a subscriber's full queue dropped "
                                      "(each subscriber counts its own)", labels=["skin"])
        dropped.add_metric([skin_name], bus.lost_total)
        yield dropped
        if self.stored is not None:
            stored = CounterMetricFamily("skinframe_events_stored", "events of this run in the durable store",
                                         labels=["skin"])
            stored.add_metric([skin_name], self.stored())
            yield stored


class Metrics:
    """A registry holding one :class:`SkinCollector`, its text, and optionally its own HTTP server."""

    def __init__(self, skin: Any, history: SkinHistory, scheduler: Any, stored: Any = None) -> None:
        require_prometheus()
        self.events = EventCounter(skin)
        self.registry = CollectorRegistry(auto_describe=False)
        self.collector = SkinCollector(skin, history, scheduler, self.events, stored)
        self.registry.register(self.collector)
        self._server: Any = None
        self.port: int | None = None

    def text(self) -> bytes:
        """The metrics now, in the Prometheus text format."""
        return generate_latest(self.registry)

    def serve(self, host: str, port: int) -> None:
        """Serve ``/metrics`` on ``host:port`` (port 0: any free one; :attr:`port` says which)."""
        self._server, _ = start_http_server(port, addr=host, registry=self.registry)
        self.port = self._server.server_port

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        self.events.close()
