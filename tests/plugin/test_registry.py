"""Kinds registered by dotted name are imported only when built, checked then, and their
failures named; plugins add commands; the core's stages are registered once, so skins
sharing their plugins each tick their own loops."""

from __future__ import annotations

import subprocess
import sys

import pytest

from skinframe import PluginError, hookimpl
from skinframe.cli.main import build_parser, main
from skinframe.config import parse_layout
from skinframe.engine.skin import Skin
from skinframe.plugin import Field, KindRegistry
from skinframe.plugin.manager import load_plugins
from skinframe.records import TickInfo
from tests.helpers.common import ONE_PATCH, REPO


def registry_with(register) -> KindRegistry:
    registry = KindRegistry()
    registry.set_origin("lab.lazy", "1.0")
    register(registry)
    return registry


def test_a_kind_registered_by_name_is_imported_when_first_built(tmp_path, monkeypatch):
    (tmp_path / "lazy_lab.py").write_text(
        "from skinframe.plugin import Controller, LoopCommand\n"
        "import numpy as np\n"
        "IMPORTED = True\n"
        "class Hold(Controller):\n"
        "    \"\"\"Peltier at 30, pump on.\"\"\"\n"
        "    def plan(self, state):\n"
        "        return LoopCommand(30.0, True, 100.0, np.ones(len(self.context.loop.branches)))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("lazy_lab", None)
    registry = registry_with(lambda r: r.add_controller("hold", "lazy_lab:Hold", {}))
    kind = registry.get("controller", "hold")
    assert "lazy_lab" not in sys.modules and kind.module == "lazy_lab"
    assert kind.factory.__name__ == "Hold" and "lazy_lab" in sys.modules
    assert kind.doc == "Peltier at 30, pump on."


def test_a_device_registered_by_name_must_say_what_it_provides_and_that_is_checked():
    with pytest.raises(PluginError, match=r"plugin 'lab.lazy': device kind 'daq' registered by name .* must say "
                                          r"what it provides"):
        registry_with(lambda r: r.add_device("daq", "skinframe_plugins.sim.device:SimDevice", {}))
    with pytest.raises(PluginError, match=r"provides \['valves'\]; expected one or both of"):
        registry_with(lambda r: r.add_device("daq", "x.y:Z", {}, provides=["valves"]))
    registry = registry_with(lambda r: r.add_device("daq", "skinframe_plugins.sim.device:SimDevice", {},
                                                    provides=["sensors"]))
    with pytest.raises(PluginError, match=r"registered as providing sensors, but "
                                          r"skinframe_plugins.sim.device:SimDevice provides actuator\+sensors"):
        registry.get("device", "daq").factory


def test_a_kind_whose_module_does_not_import_is_one_error_naming_plugin_kind_and_module():
    registry = registry_with(lambda r: r.add_controller("ghost", "no_such_lab.control:Ghost", {}))
    with pytest.raises(PluginError, match=r"plugin 'lab.lazy': controller kind 'ghost': cannot import "
                                          r"no_such_lab.control: ModuleNotFoundError"):
        registry.get("controller", "ghost").factory
    registry = registry_with(lambda r: r.add_controller("ghost", "skinframe_plugins.bangbang:Nothing", {}))
    with pytest.raises(PluginError, match=r"module skinframe_plugins.bangbang has no 'Nothing'"):
        registry.get("controller", "ghost").factory
    with pytest.raises(PluginError, match=r"'nocolon' is not a dotted name of the form 'package.module:Class'"):
        registry_with(lambda r: r.add_controller("bad", "nocolon", {}))
    registry = registry_with(lambda r: r.add_controller("notone", "skinframe.records:LoopState", {}))
    with pytest.raises(PluginError, match=r"controller kind 'notone' must be a subclass of skinframe.plugin.Controller"):
        registry.get("controller", "notone").factory


def test_building_a_skin_with_a_kind_that_does_not_import_names_it():
    class Ghosts:
        @hookimpl
        def skinframe_register_kinds(self, registry):
            registry.add_controller("ghost", "no_such_lab.control:Ghost", {"period_s": Field(float, 1.0)})

    plugins = load_plugins(extra=[("lab.ghosts", Ghosts())], autoload=False)
    layout = parse_layout(ONE_PATCH.replace("kind: bangbang, period_s: 1.0", "kind: ghost"), plugins=plugins)
    with pytest.raises(PluginError, match=r"plugin 'lab.ghosts' \(kind 'ghost'\): controller of loop 'arm' "
                                          r"failed: PluginError: .*cannot import no_such_lab.control"):
        Skin(layout, plugins)


def test_two_skins_sharing_their_plugins_each_tick_their_own_loops():
    """The core's stages are one plugin registered once, given the skin by the hook: a
    second skin (or scheduler) no longer replaces the first's tick."""
    plugins = load_plugins(autoload=False)
    first = Skin(parse_layout(ONE_PATCH, plugins=plugins), plugins)
    second = Skin(parse_layout(ONE_PATCH.replace("target_c: 30", "target_c: 20"), plugins=plugins), plugins)
    first.open()
    second.open()
    for k in range(3):
        first.tick(TickInfo(k, k * 0.1))
        second.tick(TickInfo(k, k * 0.1))
    assert first.loops[0].state.target_c[0] == 30 and second.loops[0].state.target_c[0] == 20
    assert first.loops[0].state.t == second.loops[0].state.t == pytest.approx(0.2)
    assert len([name for name, _ in plugins.pm.list_name_plugin() if "CoreStages" in name]) == 1
    first.close()
    second.close()


class Greeter:
    @hookimpl
    def skinframe_add_commands(self, subparsers):
        hello = subparsers.add_parser("hello", help="say hello")
        hello.add_argument("--name", default="skin")
        hello.set_defaults(handler=lambda args: print(f"hello {args.name}") or 0)


def test_a_plugin_adds_a_command(capsys):
    plugins = load_plugins(extra=[("lab.greeter", Greeter())], autoload=False)
    parser = build_parser(plugins)
    assert "hello" in parser.format_help()
    args = parser.parse_args(["hello", "--name", "arm"])
    assert args.handler(args) == 0 and capsys.readouterr().out == "hello arm\n"


def test_the_lab_and_can_commands_come_through_the_hook(capsys):
    assert main(["dbc", "--node", "3"]) == 0
    assert 'VERSION "skinframe reference board SKB-1, node 3"' in capsys.readouterr().out
    names = [impl.plugin_name for impl in load_plugins(autoload=False).pm.hook.skinframe_add_commands.get_hookimpls()]
    assert set(names) == {"skinframe.lab.commands", "skinframe_plugins.can"}


def test_help_lists_every_command():
    out = subprocess.run([sys.executable, "-m", "skinframe.cli", "--help"], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 0
    for name in ("run", "check", "events", "status", "plugins", "bench", "emulate", "dbc"):
        assert name in out.stdout
