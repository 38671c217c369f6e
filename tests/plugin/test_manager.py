"""Plugins: built-ins, entry points (installed as a user would), layout modules, hooks, attribution."""

from __future__ import annotations

import inspect
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from skinframe import hookimpl
from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.errors import ConfigError, PluginError
from skinframe.events.bus import FaultEvent
from skinframe.plugin.interfaces import Controller
from skinframe.plugin.manager import BUILTIN_PLUGINS, load_plugins
from skinframe.records import BoardCommand
from tests.helpers.common import ONE_PATCH, wait_until
from tests.helpers.kinds import plugins_with

EXTERNAL_PLUGIN = '''
"""A lab's own controller, shipped as a package with an entry point."""
from skinframe import hookimpl
from skinframe.plugin.interfaces import Controller
from skinframe.plugin.schema import Field
from skinframe.records import LoopCommand
import numpy as np

class Hold(Controller):
    """Holds the Peltier at a fixed setpoint with the pump on."""
    def plan(self, state):
        return LoopCommand(self.context.options["setpoint_c"], True, 100.0, np.ones(len(self.context.loop.branches)))

@hookimpl
def skinframe_register_kinds(registry):
    registry.add_controller("lab-hold", Hold, {"setpoint_c": Field(float, 30.0, min=10, max=40)})
'''


def pip_installed(tmp_path_factory, package: str, source: str, dist: str, version: str, entry: str) -> Path:
    """A real package ``package`` (``source`` as its ``__init__``) of distribution ``dist``
    with an entry point ``entry`` in group 'skinframe', pip-installed into a folder."""
    src = tmp_path_factory.mktemp(f"{package}_src")
    (src / package).mkdir()
    (src / package / "__init__.py").write_text(source)
    (src / "pyproject.toml").write_text(textwrap.dedent(f"""
        [build-system]
        requires = ["setuptools>=64"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "{dist}"
        version = "{version}"
        [project.entry-points.skinframe]
        {entry} = "{package}"
        [tool.setuptools]
        packages = ["{package}"]
    """))
    target = tmp_path_factory.mktemp(f"{package}_site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(src)], check=True, capture_output=True)
    return target


@pytest.fixture(scope="module")
def installed_plugin(tmp_path_factory) -> Path:
    """A lab's package with an entry point, pip-installed into a folder."""
    return pip_installed(tmp_path_factory, "lab_skin", EXTERNAL_PLUGIN, "lab-skin", "1.2.3", "lab")


def _cli(args: list[str], site: Path, autoload: bool = True) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("SKINFRAME_DISABLE_PLUGIN_AUTOLOAD", None)
    if not autoload:
        env["SKINFRAME_DISABLE_PLUGIN_AUTOLOAD"] = "1"
    return subprocess.run([sys.executable, "-m", "skinframe.cli", *args], env=env, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.realtime
def test_installed_plugin_is_listed_and_usable_from_a_layout(installed_plugin, tmp_path):
    out = _cli(["plugins"], installed_plugin)
    assert out.returncode == 0, out.stderr
    line = next(l for l in out.stdout.splitlines() if l.startswith("lab-hold"))
    assert "controller" in line and " lab " in f" {line} " and "1.2.3" in line
    assert "Holds the Peltier" in line
    layout = tmp_path / "lab.yaml"
    layout.write_text(ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: lab-hold, setpoint_c: 33"))
    out = _cli(["run", str(layout), "--duration", "60s", "--speed", "max", "--quiet"], installed_plugin)
    assert out.returncode == 0, out.stderr
    assert "ran without trips" in out.stdout
    # with autoloading disabled the kind is unknown, and the message says why
    out = _cli(["check", str(layout)], installed_plugin, autoload=False)
    assert out.returncode == 2 and "unknown controller kind 'lab-hold'" in out.stderr and "Traceback" not in out.stderr


def test_builtins_are_loaded_by_dotted_name():
    plugins = load_plugins()
    assert set(BUILTIN_PLUGINS) <= set(plugins.info)
    assert plugins.registry.get("device", "sim").plugin == "skinframe_plugins.sim"
    assert {"sim"} <= set(plugins.registry.names("device"))
    assert plugins.registry.get("device", "sim").provides == {"actuator", "sensors"}


def test_misspelled_hook_fails_at_start():
    class Typo:
        @hookimpl
        def skinframe_regster_kinds(self, registry):
            pass

    with pytest.raises(PluginError, match=r"plugin 'typo'.*skinframe_regster_kinds"):
        load_plugins(extra=[("typo", Typo())])


def test_layout_plugin_module_that_fails_to_import_is_located(tmp_path, monkeypatch):
    (tmp_path / "bad_lab.py").write_text("import no_such_module_here\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    text = ONE_PATCH.replace("tick_s: 0.1\n", "tick_s: 0.1\nplugins: [bad_lab]\n")
    with pytest.raises(ConfigError) as info:
        parse_layout(text, "lay.yaml")
    issue = info.value.issues[0]
    assert (issue.line, issue.path) == (3, "plugins[0]")
    assert "plugin 'bad_lab' (named in the layout): import failed: ModuleNotFoundError" in issue.message


def test_layout_plugin_module_provides_kinds(tmp_path, monkeypatch):
    (tmp_path / "good_lab.py").write_text(EXTERNAL_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    text = ONE_PATCH.replace("tick_s: 0.1\n", "tick_s: 0.1\nplugins: [good_lab]\n").replace(
        "kind: bangbang, period_s: 1.0", "kind: lab-hold")
    layout = parse_layout(text)
    assert layout.loops["arm"].controller.kind == "lab-hold"
    assert layout.plugins == ("good_lab",)


def test_two_plugins_registering_one_kind_are_both_named():
    class Again:
        @hookimpl
        def skinframe_register_kinds(self, registry):
            from tests.helpers.kinds import FullHeat
            registry.add_controller("bangbang", FullHeat, {})

    with pytest.raises(PluginError, match=r"plugin 'again': controller kind 'bangbang' is already registered by "
                                          r"plugin 'skinframe_plugins.bangbang'"):
        load_plugins(extra=[("again", Again())])


class Exploding(Controller):
    """Raises on its third plan."""

    def __init__(self, context):
        super().__init__(context)
        self.calls = 0

    def plan(self, state):
        self.calls += 1
        if self.calls == 3:
            raise ZeroDivisionError("gain / 0")
        from tests.helpers.kinds import FullHeat
        return FullHeat.plan(self, state)


class ExplodingKinds:
    @hookimpl
    def skinframe_register_kinds(self, registry):
        registry.add_controller("exploding", Exploding, {})


@pytest.mark.faults
def test_plugin_raising_in_a_tick_is_attributed_and_its_loop_goes_safe():
    lines, first = inspect.getsourcelines(Exploding.plan)
    raise_line = first + next(i for i, line in enumerate(lines) if "raise ZeroDivisionError" in line)  # the plugin's
    plugins = plugins_with(("lab.exploding", ExplodingKinds()))
    layout = parse_layout(ONE_PATCH.replace("kind: bangbang", "kind: exploding"), plugins=plugins)
    skin = Skin(layout, plugins)
    events: list = []
    skin.bus.subscribe(events.append)
    applied = []
    skin.run(10.0, on_tick=lambda info: applied.append(skin.devices["board1"].applied))
    assert skin.guard.trips["arm"].reason == ("plugin 'lab.exploding' (kind 'exploding'): controller of loop 'arm' "
                                              f"failed: ZeroDivisionError: gain / 0 (at {__file__}:{raise_line})")
    assert applied[15].pump_duty_pct == 100.0  # running before the failure (plans at 0 s and 1 s) ...
    assert all(a == BoardCommand.safe() for a in applied[21:])  # ... safe from the failing plan at 2 s on
    wait_until(lambda: any(isinstance(e, FaultEvent) and e.latched for e in events))
    fault = [e for e in events if isinstance(e, FaultEvent) and e.latched]  # FullHeat's 100 degC is also told
    assert fault and fault[0].source == "plugin 'lab.exploding'"


@pytest.mark.faults
def test_tick_wrapper_sees_every_tick_and_a_raising_one_trips_every_loop():
    seen = []

    class Timer:
        @hookimpl(wrapper=True)
        def skinframe_tick(self, tick):
            result = yield
            seen.append((tick.index, set(tick.states), set(tick.timings)))
            return result

    class Broken:
        @hookimpl(wrapper=True)
        def skinframe_tick(self, tick):
            if tick.index == 5:
                raise RuntimeError("wrapper bug")
            return (yield)

    plugins = plugins_with(("timer", Timer()), ("broken-wrapper", Broken()))
    skin = Skin(parse_layout(ONE_PATCH, plugins=plugins), plugins)
    skin.run(2.0)
    assert seen[0][1] == {"arm"} and "publish" in seen[0][2]
    assert len(seen) == 20  # every tick but the broken one
    assert skin.guard.trips["arm"].reason == "plugin 'broken-wrapper': skinframe_tick raised RuntimeError: wrapper bug"


def test_lifecycle_hooks_are_called_and_a_raising_stop_hook_is_isolated():
    calls = []

    class Watcher:
        @hookimpl
        def skinframe_configure(self, layout):
            calls.append(("configure", layout.skin))

        @hookimpl
        def skinframe_start(self, skin):
            calls.append(("start", len(skin.loops)))

        @hookimpl
        def skinframe_fault(self, event):
            calls.append(("fault", event.seq))

        @hookimpl
        def skinframe_stop(self, skin, reason):
            calls.append(("stop", reason))

    class BadStop:
        @hookimpl
        def skinframe_stop(self, skin, reason):
            raise RuntimeError("stop bug")

    plugins = plugins_with(("watcher", Watcher()), ("bad-stop", BadStop()))
    text = ONE_PATCH + "scenario:\n  faults: [{channel: board1/ch1, kind: open, at_s: 1}]\n"
    skin = Skin(parse_layout(text, plugins=plugins), plugins)
    skin.run(2.0)
    assert calls == [("configure", "test"), ("start", 1), ("fault", 1), ("stop", "duration reached")]
    assert skin.devices["board1"].applied == BoardCommand.safe()


def test_sensor_only_device_feeds_a_loop():
    plugins = plugins_with()
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}",
                             "  board1: {kind: sim, seed: 3}\n  daq: {kind: fixed-daq, value_c: 26.5}")
    text = text.replace("surface: board1/ch2", "surface: daq/ch5")
    skin = Skin(parse_layout(text, plugins=plugins), plugins)
    skin.run(1.0)
    state = skin.loops[0].state
    assert state.surface_c[0] == 26.5 and state.controlled_c[0] == 26.5 and state.valid[0]
    assert 21.5 < state.pipe_c[0] < 23.0  # the pipe still comes from the simulated board


@pytest.mark.faults
def test_raising_event_hook_is_attributed_and_trips_every_loop():
    class BadListener:
        @hookimpl
        def skinframe_fault(self, event):
            raise KeyError("no such dashboard")

    plugins = plugins_with(("lab.dashboard", BadListener()))
    text = ONE_PATCH + "scenario:\n  faults: [{channel: board1/ch1, kind: open, at_s: 1}]\n"
    skin = Skin(parse_layout(text, plugins=plugins), plugins)
    skin.run(2.0)
    assert skin.guard.trips["arm"].reason.startswith("pipe sensor")  # the first trip stays the reason
    skin2 = Skin(parse_layout(ONE_PATCH, plugins=plugins), plugins)
    skin2.guard.events.append(FaultEvent(0.0, "test", "injected"))
    skin2.run(1.0)
    assert skin2.guard.trips["arm"].reason == ("plugin 'lab.dashboard': skinframe_fault raised KeyError: "
                                               "'no such dashboard' (event 1)")


@pytest.mark.faults
def test_failing_sink_gets_one_fault_event_and_the_tick_goes_on():
    from skinframe.plugin.interfaces import Sink

    class Broken(Sink):
        def handle(self, event):
            raise OSError("disk full")

    class Kinds:
        @hookimpl
        def skinframe_register_kinds(self, registry):
            registry.add_sink("broken", Broken, {})

    plugins = plugins_with(("lab.sinks", Kinds()))
    text = ONE_PATCH + "sinks: {store: {kind: broken}}\n"
    text += "scenario:\n  faults: [{channel: board1/ch1, kind: open, at_s: 1, duration_s: 1}]\n"
    skin = Skin(parse_layout(text, plugins=plugins), plugins)
    events: list = []
    skin.open()
    skin.subscribe(events.append)
    summary_sched = skin.scheduler()
    summary_sched.run(3.0)
    wait_until(lambda: any(isinstance(e, FaultEvent) and "sink 'store' failed" in e.reason for e in events))
    skin.close()
    sink_faults = [e for e in events if isinstance(e, FaultEvent) and "sink 'store' failed" in e.reason]
    assert len(sink_faults) == 1 and "OSError: disk full" in sink_faults[0].reason
    assert sink_faults[0].source == "plugin 'lab.sinks' (kind 'broken')" and not sink_faults[0].latched
    assert summary_sched.ticks == 31


BROKEN_PLUGIN = '''
"""An installed plugin whose import fails (a missing dependency, say)."""
import lab_driver_that_is_not_installed  # noqa: F401
'''


@pytest.fixture(scope="module")
def broken_plugin(tmp_path_factory) -> Path:
    """A pip-installed package whose entry point fails to import."""
    return pip_installed(tmp_path_factory, "lab_broken", BROKEN_PLUGIN, "lab-broken", "0.1", "broken")


@pytest.mark.realtime
def test_an_installed_plugin_that_fails_to_import_is_one_warning_not_a_broken_layout(broken_plugin, tmp_path):
    layout = tmp_path / "layout.yaml"
    layout.write_text(ONE_PATCH)
    out = _cli(["check", str(layout)], broken_plugin)
    assert out.returncode == 0, out.stderr
    assert out.stderr.count("failed to import") == 1 and "installed distribution lab-broken" in out.stderr
    assert "No module named 'lab_driver_that_is_not_installed'" in out.stderr
    layout.write_text(ONE_PATCH.replace("kind: bangbang", "kind: broken-hold"))  # a layout that wanted its kinds
    out = _cli(["check", str(layout)], broken_plugin)
    assert out.returncode == 2 and "unknown controller kind 'broken-hold'" in out.stderr
    assert "plugin 'broken' (entry point lab_broken of the installed distribution lab-broken) failed to import" \
        in out.stderr


def test_a_schema_entry_that_is_not_a_field_is_refused_at_registration_naming_the_plugin():
    class Sloppy:
        @hookimpl
        def skinframe_register_kinds(self, registry):
            registry.add_controller("sloppy", "my_lab.sloppy:Sloppy", {"gain": 1.0})

    with pytest.raises(PluginError, match=r"plugin 'sloppy': controller kind 'sloppy': option 'gain' is 1.0, "
                                          r"not a Field"):
        load_plugins(extra=[("sloppy", Sloppy())])
