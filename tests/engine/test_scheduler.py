"""The tick: clocks, controller periods, stage timing and overrun accounting."""

from __future__ import annotations

import time

import numpy as np
import pytest

from skinframe import hookimpl
from skinframe.config.reader import load_layout, parse_layout
from skinframe.engine.clocks import RealTimeClock, SimulatedClock
from skinframe.engine.scheduler import STAGES
from skinframe.engine.skin import Skin
from skinframe.plugin.interfaces import Controller, Observer
from skinframe.records import LoopCommand, ObserverOutput
from tests.helpers.common import CONFIGS, ONE_PATCH
from tests.helpers.kinds import plugins_with


def commands(clock) -> tuple[list[tuple], int]:
    """Each tick's board command (its index with it), and how many deadlines the run missed."""
    layout = load_layout(CONFIGS / "forearm.yaml")
    skin = Skin(layout)
    sent: list[tuple] = []
    summary = skin.run(15.0, clock=clock, on_tick=lambda info: sent.extend(
        (info.index, lr.board_command.peltier_setpoint_c, lr.board_command.pump_duty_pct, lr.board_command.valve_mask)
        for lr in skin.loops))
    return sent, summary.missed_ticks


@pytest.mark.realtime
def test_simulated_and_real_time_clocks_give_the_same_commands():
    simulated, _ = commands(SimulatedClock(0.1))
    assert len(simulated) == 151 and any(c[2] > 0 for c in simulated)  # the commands did something
    # A real-time clock skips the ticks it is late for, and counts them; on a busy machine
    # that can happen, and from the first skipped tick on the runs differ by design. Up to
    # there they are the same, and every deadline ran or was counted as missed.
    for _ in range(3):
        real, missed = commands(RealTimeClock(0.1, speed=5.0))
        assert len(real) + missed == 151
        if not missed:
            assert real == simulated
            return
        first_skipped = next((i for i, c in enumerate(real) if c[0] != i), len(real))
        assert real[:first_skipped] == simulated[:first_skipped]


@pytest.mark.realtime
def test_real_time_clock_keeps_time():
    layout = parse_layout(ONE_PATCH)
    skin = Skin(layout)
    start = time.monotonic()
    summary = skin.run(2.0, clock=RealTimeClock(0.1, speed=4.0))
    wall = time.monotonic() - start
    assert wall > 0.45  # it waited for its deadlines (an upper bound would only measure the machine's load)
    # Every one of the 21 deadlines in 2 s at 0.1 s either ran or was counted as missed: a
    # loaded machine may make the clock skip one, and that is accounted, never silent.
    assert summary.ticks + summary.missed_ticks == 21
    assert summary.jitter.count == summary.ticks >= 1


class Counting(Controller):
    """Counts its plans; holds the Peltier off."""

    calls: list[float] = []

    def plan(self, state):
        Counting.calls.append(state.t)
        return LoopCommand.safe(len(self.context.loop.branches))


class Slow(Observer):
    """Takes longer than a tick for the first ``slow_ticks`` updates."""

    def __init__(self, context):
        super().__init__(context)
        self.updates = 0

    def update(self, state):
        self.updates += 1
        if self.updates <= self.context.options["slow_ticks"]:
            time.sleep(0.03)
        n = len(self.context.patches)
        return ObserverOutput(np.zeros(n), np.zeros(n, dtype=bool))


class Kinds:
    @hookimpl
    def skinframe_register_kinds(self, registry):
        from skinframe.plugin.schema import Field
        registry.add_controller("counting", Counting, {})
        registry.add_observer("slow", Slow, {"slow_ticks": Field(int, 3)})


def test_controller_runs_at_its_own_period():
    plugins = plugins_with(("k", Kinds()))
    Counting.calls = []
    layout = parse_layout(ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: counting, period_s: 2.5"),
                          plugins=plugins)
    Skin(layout, plugins).run(10.0)
    assert np.allclose(Counting.calls, [0.0, 2.5, 5.0, 7.5, 10.0])


@pytest.mark.realtime
def test_overrunning_stage_is_counted_and_a_run_of_overruns_trips():
    plugins = plugins_with(("k", Kinds()))
    text = ONE_PATCH.replace("tick_s: 0.1", "tick_s: 0.02").replace("seed: 3}", "seed: 3, sample_hz: 100}").replace(
        "target_c: 30", "target_c: 30\n        observer: {kind: slow, slow_ticks: 3}")
    layout = parse_layout(text, plugins=plugins)
    summary = Skin(layout, plugins).run(1.0, clock=RealTimeClock(0.02))
    assert summary.overruns >= 3 and summary.overruns_by_stage["estimate"] >= 3
    assert summary.stage_stats["estimate"].max_s >= 0.03
    assert "arm" not in summary.trips  # 3 in a row is below the default run of 10

    text = text.replace("slow_ticks: 3", "slow_ticks: 8") + "safety: {overrun_ticks: 5}\n"
    layout = parse_layout(text, plugins=plugins)
    summary = Skin(layout, plugins).run(1.0, clock=RealTimeClock(0.02))
    assert "5 deadline overruns in a row (slowest stage: estimate)" in summary.trips["arm"]


def test_every_stage_is_timed():
    summary = Skin(parse_layout(ONE_PATCH)).run(1.0)
    assert set(summary.stage_stats) == set(STAGES)
    assert all(s.count == summary.ticks == 11 for s in summary.stage_stats.values())


def test_run_ends_with_every_loop_in_its_safe_state():
    layout = load_layout(CONFIGS / "forearm.yaml")
    skin = Skin(layout)
    saw_running = []
    skin.run(30.0, on_tick=lambda info: saw_running.append(skin.devices["board1"].applied.pump_duty_pct))
    board = skin.devices["board1"]
    assert max(saw_running) > 0
    assert board.applied.pump_duty_pct == 0 and not board.applied.peltier_enable and board.applied.valve_mask == 0


def test_device_open_failure_closes_those_already_open():
    import pytest

    from skinframe.errors import PluginError
    from skinframe.plugin.interfaces import Device, SensorSource
    closed = []

    class Broken(Device, SensorSource):
        def open(self):
            raise OSError("port /dev/ttyX busy")

        def read(self, now):
            raise AssertionError

    class Kind:
        @hookimpl
        def skinframe_register_kinds(self, registry):
            registry.add_device("broken", Broken, {}, channels=4)

    plugins = plugins_with(("broken-plugin", Kind()))
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}", "  board1: {kind: sim, seed: 3}\n  daq: {kind: broken}")
    text = text.replace("surface: board1/ch2", "surface: daq/ch2")
    skin = Skin(parse_layout(text, plugins=plugins), plugins)
    skin.devices["board1"].close = lambda: closed.append("board1")  # type: ignore[method-assign]
    with pytest.raises(PluginError, match=r"plugin 'broken-plugin' \(kind 'broken', device 'daq'\): open failed: "
                                          r"OSError: port /dev/ttyX busy"):
        skin.open()
    assert closed == ["board1"]


def test_stop_ends_the_run_after_the_current_tick_and_leaves_it_safe():
    skin = Skin(parse_layout(ONE_PATCH))
    skin.open(SimulatedClock(0.1))
    scheduler = skin.scheduler()
    scheduler.run(3600.0, on_tick=lambda info: scheduler.stop() if info.index == 5 else None)
    assert scheduler.ticks == 6
    skin.close("stopped")
    assert skin.devices["board1"].applied.pump_duty_pct == 0 and not skin.devices["board1"].applied.peltier_enable


# --- start-up: the heavy work before the first heartbeat ------------------------------------------

def _skin_with(controller=None, observer=None):
    class Registers:
        @hookimpl
        def skinframe_register_kinds(self, registry) -> None:
            if controller is not None:
                registry.add_controller("under-test", controller, {})
            if observer is not None:
                registry.add_observer("under-test", observer, {})

    plugins = plugins_with(("lab", Registers()))
    text = ONE_PATCH
    if controller is not None:
        text = text.replace("kind: bangbang", "kind: under-test")
    if observer is not None:
        text = text.replace("    controller:", "    observer: {kind: under-test}\n    controller:")
    return Skin(parse_layout(text, plugins=plugins), plugins)


def test_controllers_and_observers_are_prepared_before_any_device_opens():
    order: list[str] = []

    class Prepared(Controller):
        def prepare(self) -> None:
            order.append("controller prepared")

        def plan(self, state):
            return LoopCommand(20.0, False, 0.0, np.zeros(1))

    skin = _skin_with(controller=Prepared)
    opened = skin.devices["board1"].open
    skin.devices["board1"].open = lambda: (order.append("device opened"), opened())[1]
    skin.open()
    skin.close()
    assert order == ["controller prepared", "device opened"]


def test_a_preparation_that_fails_names_its_plugin_and_opens_nothing():
    from skinframe.errors import PluginError

    class Unprepared(Controller):
        def prepare(self) -> None:
            raise RuntimeError("no solver licence")

        def plan(self, state):
            return LoopCommand(20.0, False, 0.0, np.zeros(1))

    skin = _skin_with(controller=Unprepared)
    with pytest.raises(PluginError, match="plugin 'lab': controller of loop 'arm': prepare failed: "
                                          "RuntimeError: no solver licence"):
        skin.open()
    assert skin.opened == []
    skin.close()


@pytest.mark.parametrize("config", ["forearm.yaml", "paper-pipe.yaml"])
def test_the_first_ticks_build_no_model_the_preparation_did_not(config):
    skin = Skin(load_layout(CONFIGS / config))
    skin.open(SimulatedClock(skin.layout.tick_s))
    banks = [k for lr in skin.loops for g in lr.observers for b in g.observer.banks for k in (b.filters, b.twin)]
    prepared = [len(k._cache) for k in banks]
    assert all(prepared)
    scheduler = skin.scheduler()
    scheduler.run(3.0)  # the pump and the valves switch, the Peltier heats and cools
    skin.close()
    assert [len(k._cache) for k in banks] == prepared


# --- what plugins hand the core is checked where they hand it -------------------------------------

def test_an_observer_that_gives_nan_trips_its_loop_naming_it():
    class NanHeat(Observer):
        def update(self, state):
            return ObserverOutput(np.full(1, np.nan), np.zeros(1, dtype=bool))

    summary = _skin_with(observer=NanHeat).run(2.0)
    reason = summary.trips["arm"]
    assert reason == ("plugin 'lab' (kind 'under-test'): observer of loop 'arm' gave what the core cannot take: "
                      "update() gave a heat flow of nan W (patch 0 of its group)")


def test_a_controller_out_of_range_is_told_once_and_clamped_and_a_nan_one_trips():
    class TooHot(Controller):
        def plan(self, state):
            return LoopCommand(99.0, True, 150.0, np.ones(1))

    skin = _skin_with(controller=TooHot)
    faults = []
    skin.subscribe(faults.append, kinds=("fault",))
    summary = skin.run(5.0)
    assert not summary.trips
    skin.bus.close()
    told = [f.reason for f in faults if "proposed" in f.reason]
    assert told == ["controller of loop 'arm' proposed a Peltier setpoint of 99 degC, outside 10..40 (clamped)"]
    assert skin.loops[0].board_command.peltier_setpoint_c <= 40.0

    class NotANumber(Controller):
        def plan(self, state):
            return LoopCommand(float("nan"), True, 50.0, np.ones(1))

    summary = _skin_with(controller=NotANumber).run(2.0)
    assert "controller of loop 'arm' gave what the core cannot take: plan() gave a value that is not a number" in \
        summary.trips["arm"]


def test_a_plugin_failure_shows_its_traceback_at_v(tmp_path, capsys, monkeypatch):
    from skinframe.cli.main import main
    (tmp_path / "lab_failing.py").write_text(
        "from skinframe import hookimpl\nfrom skinframe.plugin.interfaces import Controller\n\n"
        "class Failing(Controller):\n    def plan(self, state):\n        return 1 / 0\n\n"
        "@hookimpl\ndef skinframe_register_kinds(registry):\n    registry.add_controller('failing', Failing, {})\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH.replace("tick_s: 0.1\n", "tick_s: 0.1\nplugins: [lab_failing]\n")
                      .replace("kind: bangbang", "kind: failing"))
    assert main(["-v", "run", str(layout), "--speed", "max", "--duration", "2s", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "lab_failing.py\", line 6, in plan" in err
    assert "ZeroDivisionError: division by zero (at " in err and "lab_failing.py:6)" in err
