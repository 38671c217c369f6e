"""Prometheus metrics: they parse, follow the naming conventions, and say what the skin says."""

from __future__ import annotations

import json
import re
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

from skinframe.config.reader import parse_layout
from skinframe.engine.clocks import SimulatedClock
from skinframe.engine.skin import Skin
from skinframe.service.client import Client
from skinframe.service.history import SkinHistory
from skinframe.service.metrics import Metrics
from tests.helpers.common import REPO, wait_until
from tests.helpers.daemons import burst_layout, daemon_thread
from tests.service.test_history import TWO_BRANCHES

TOUCH = "scenario:\n  touches: [{patch: arm.front, onset_s: 60, duration_s: 20, kind: grasp}]\n"


def families(text: bytes) -> dict:
    return {f.name: f for f in text_string_to_metric_families(text.decode())}


def value(fams: dict, name: str, **labels) -> float:
    """The sample ``name`` with ``labels`` (a family's name may differ from its samples' by _total)."""
    for fam in fams.values():
        for s in fam.samples:
            if s.name == name and all(s.labels.get(k) == v for k, v in labels.items()):
                return s.value
    raise KeyError(f"no sample {name} {labels}")


@pytest.fixture(scope="module")
def ticked():
    """A skin run 100 s on the simulator with a grasp, its metrics read after the last tick."""
    skin = Skin(parse_layout(TWO_BRANCHES + TOUCH))
    clock = SimulatedClock(skin.layout.tick_s)
    skin.open(clock)
    scheduler = skin.scheduler(clock)
    history = SkinHistory(skin)
    metrics = Metrics(skin, history, scheduler)
    starts = []
    sub = skin.subscribe(lambda e: starts.append(e) if e.kind == "contact" and e.phase == "start" else None)
    scheduler.run(100.0, on_tick=lambda info: history.sample(info.t))
    assert wait_until(lambda: sum(metrics.events.by_kind.values()) >= skin.bus.published, 10)
    sub.close(1)
    yield skin, scheduler, metrics, families(metrics.text()), starts
    metrics.close()
    skin.close()


def test_the_metrics_say_what_status_says(ticked):
    skin, _, _, fams, _ = ticked
    status = skin.status()
    loop = status["loops"]["arm"]
    for name, patch in loop["patches"].items():
        labels = {"skin": "test", "loop": "arm", "patch": name}
        assert value(fams, "skinframe_patch_temperature_celsius", **labels) == patch["controlled_c"]
        assert value(fams, "skinframe_patch_target_celsius", **labels) == patch["target_c"]
        assert value(fams, "skinframe_patch_heat_flow_watts", **labels) == patch["heat_flow_w"]
        assert value(fams, "skinframe_patch_contact", **labels) == float(patch["contact"])
    labels = {"skin": "test", "loop": "arm"}
    assert value(fams, "skinframe_loop_tank_celsius", **labels) == loop["tank_c"]
    assert value(fams, "skinframe_loop_peltier_celsius", **labels) == loop["peltier_c"]
    assert value(fams, "skinframe_loop_pump_duty_ratio", **labels) == loop["pump_duty_pct"] / 100
    assert value(fams, "skinframe_loop_tripped", **labels) == 0.0
    assert value(fams, "skinframe_loop_trips_total", **labels) == 0.0
    assert 0 <= value(fams, "skinframe_branch_valve_duty_ratio", branch="upper", **labels) <= 1
    assert value(fams, "skinframe_run_time_seconds", skin="test") == status["t"]


def test_ticks_contacts_and_events_are_counted(ticked):
    skin, scheduler, _, fams, starts = ticked
    assert value(fams, "skinframe_ticks_total", skin="test") == scheduler.ticks == 1001
    assert value(fams, "skinframe_tick_duration_seconds_count", skin="test") == scheduler.ticks
    assert value(fams, "skinframe_tick_duration_seconds_bucket", skin="test", le="+Inf") == scheduler.ticks
    assert value(fams, "skinframe_tick_duration_seconds_sum", skin="test") == pytest.approx(
        scheduler.tick_time.total_s)
    buckets = [s for s in fams["skinframe_tick_duration_seconds"].samples if s.name.endswith("_bucket")]
    assert [s.value for s in buckets] == sorted(s.value for s in buckets)  # cumulative
    assert starts, "the grasp was not detected: nothing to count"
    for name in skin.layout.loops["arm"].patch_names():
        expected = sum(1 for e in starts if e.patch == name)
        assert value(fams, "skinframe_patch_contacts_total", patch=name) == expected
    published = sum(value(fams, "skinframe_events_published_total", kind=k) for k in ("contact", "fault", "control"))
    assert published == skin.bus.published
    assert value(fams, "skinframe_events_dropped_total", skin="test") == 0


def test_names_follow_the_prometheus_conventions(ticked):
    *_, fams, _ = ticked
    units = ("_celsius", "_watts", "_seconds", "_ratio", "_total", "_info")
    for fam in fams.values():
        assert fam.name.startswith("skinframe_"), fam.name
        assert set().union(*(s.labels for s in fam.samples)) <= {"skin", "loop", "branch", "patch", "le", "version",
                                                                  "python", "kind"}, fam.name
        if fam.type == "counter":
            assert all(s.name.endswith(("_total", "_created")) for s in fam.samples), fam.name
        elif fam.type == "gauge" and fam.name not in ("skinframe_patch_contact", "skinframe_loop_tripped",
                                                      "skinframe_loop_paused"):
            assert fam.name.endswith(units), fam.name
    assert value(fams, "skinframe_build_info", skin="test") == 1.0


@pytest.mark.realtime
def test_a_daemon_serves_metrics_that_match_its_status(tmp_path):
    sock = tmp_path / "skin.sock"
    with daemon_thread(burst_layout(tmp_path / "e.db", per_tick=1), sock, metrics=("127.0.0.1", 0)) as daemon:
        assert wait_until(lambda: daemon.history.count >= 2)
        url = f"http://127.0.0.1:{daemon.metrics.port}/metrics"
        status = Client(sock).status()
        with urllib.request.urlopen(url, timeout=5) as reply:
            assert reply.headers["Content-Type"].startswith("text/plain")
            fams = families(reply.read())
        patch = status["loops"]["arm"]["patches"]["arm.front"]
        labels = {"skin": "test", "loop": "arm", "patch": "arm.front"}
        assert value(fams, "skinframe_patch_target_celsius", **labels) == patch["target_c"]
        # sampled once a second, the status a moment apart: the cover moves little in that time
        assert value(fams, "skinframe_patch_temperature_celsius", **labels) == pytest.approx(
            patch["controlled_c"], abs=0.3)
        assert wait_until(lambda: value(families(urllib.request.urlopen(url, timeout=5).read()),
                                        "skinframe_events_stored_total", skin="test") > 0)


def test_the_grafana_dashboard_asks_only_for_metrics_that_exist(ticked):
    *_, fams, _ = ticked
    dashboard = json.loads((REPO / "docs" / "guide" / "grafana-dashboard.json").read_text(encoding="utf-8"))
    exprs = [t["expr"] for panel in dashboard["panels"] for t in panel["targets"]]
    asked = {name for e in exprs for name in re.findall(r"skinframe_\w+", e)}
    samples = {s.name for fam in fams.values() for s in fam.samples}
    with_a_store = {"skinframe_events_stored_total"}  # this skin has none (the daemon's test has one)
    assert len(asked) >= 15 and asked - with_a_store <= samples, asked - samples
