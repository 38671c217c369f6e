"""Layout validation: every error class located by file:line:col and key path."""

from __future__ import annotations

import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skinframe.cli.check import summarize
from skinframe.config.reader import load_layout, parse_layout
from skinframe.errors import ConfigError
from skinframe.thermal import MODEL_SETS
from tests.helpers.common import CONFIGS, FUZZ_DERANDOMIZE, ONE_PATCH, dedent, fuzz_cases
from tests.helpers.kinds import plugins_with


def issues(text: str, plugins=None) -> list:
    with pytest.raises(ConfigError) as info:
        parse_layout(dedent(text), "lay.yaml", plugins=plugins)
    return info.value.issues


def only(text: str, plugins=None):
    found = issues(text, plugins)
    assert len(found) == 1, [str(i) for i in found]
    return found[0]


def at(issue, line: int, column: int | None = None) -> None:
    assert issue.file == "lay.yaml"
    assert issue.line == line, str(issue)
    if column is not None:
        assert issue.column == column, str(issue)


def test_shipped_configs_are_valid():
    for path in sorted(CONFIGS.glob("*.yaml")):
        layout = load_layout(path)
        assert layout.loops and "loop" in summarize(layout)


def test_valid_layout_is_typed_and_immutable():
    layout = parse_layout(ONE_PATCH)
    loop = layout.loops["arm"]
    patch = loop.patches[0]
    assert (patch.name, patch.valve, str(patch.pipe), str(patch.surface), patch.target_c) == \
           ("arm.front", 0, "board1/ch1", "board1/ch2", 30.0)
    assert patch.model is MODEL_SETS["default"]
    assert loop.controller.kind == "bangbang" and loop.controller.period_s == 1.0
    with pytest.raises(TypeError):
        layout.loops["other"] = loop  # type: ignore[index]
    with pytest.raises(AttributeError):
        patch.target_c = 20  # type: ignore[misc]


def test_unknown_key_suggests_and_is_located():
    issue = only(ONE_PATCH.replace("pump: {flow_ml_min: 300}", "pump: {flow_ml_mn: 300}"))
    assert issue.path == "loops.arm.pump.flow_ml_mn"
    assert "did you mean 'flow_ml_min'" in issue.message
    at(issue, 9, 12)


def test_misspelled_required_key_reported_once_with_others():
    found = issues(ONE_PATCH.replace("pump: {flow_ml_min: 300}", "pump: {flow_ml_mn: 300}").replace(
        "tick_s: 0.1", "tick_ss: 0.1"))
    paths = {i.path for i in found}
    assert {"tick_ss", "loops.arm.pump.flow_ml_mn"} <= paths and "loops.arm.pump.flow_ml_min" not in paths
    assert any("did you mean 'tick_s'" in i.message for i in found)


def test_duplicate_key():
    issue = only(ONE_PATCH.replace("tick_s: 0.1\n", "tick_s: 0.1\ntick_s: 0.2\n"))
    assert "duplicate key 'tick_s'" in issue.message and "line 2" in issue.message
    at(issue, 3, 1)


def test_yaml11_boolean_where_a_number_belongs():
    issue = only(ONE_PATCH.replace("target_c: 30", "target_c: off"))
    assert issue.path == "loops.arm.patches[0].target_c"
    assert "YAML boolean" in issue.message and "got off" in issue.message
    at(issue, 16, 19)


def test_out_of_range_and_wrong_type_say_what_was_expected():
    found = issues(ONE_PATCH.replace("max_c: 40", "max_c: 80").replace("tick_s: 0.1", "tick_s: fast"))
    by_path = {i.path: i for i in found}
    assert "got 80" in by_path["loops.arm.peltier.max_c"].message
    assert "-10..60" in by_path["loops.arm.peltier.max_c"].message
    assert "got 'fast'" in by_path["tick_s"].message and "a number" in by_path["tick_s"].message
    at(by_path["tick_s"], 2, 9)


def test_dangling_device_reference_names_both_ends():
    issue = only(ONE_PATCH.replace("surface: board1/ch2", "surface: board9/ch2"))
    assert issue.path == "loops.arm.patches[0].sensors.surface"
    assert "no device named 'board9'" in issue.message and "board1" in issue.message
    at(issue, 15, 46)


def test_channel_that_does_not_exist():
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}", "  board1: {kind: sim, seed: 3}\n  daq: {kind: fixed-daq}")
    issue = only(text.replace("surface: board1/ch2", "surface: daq/ch8"), plugins_with())
    assert issue.path == "loops.arm.patches[0].sensors.surface"
    assert "device 'daq' (kind 'fixed-daq') has no channel 8" in issue.message and "ch0..ch7" in issue.message


def test_valve_that_does_not_exist():
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}", "  board1: {kind: sim, seed: 3}\n  box: {kind: valve-box}")
    text = text.replace("actuator: board1", "actuator: box").replace("valve: 0", "valve: 7")
    found = issues(text, plugins_with())
    valve = [i for i in found if i.path == "loops.arm.patches[0].valve"]
    assert valve and "device 'box' (kind 'valve-box') has no valve 7 (expected 0..3)" in valve[0].message


def test_sensor_role_on_a_device_without_sensors():
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}", "  board1: {kind: sim, seed: 3}\n  box: {kind: valve-box}")
    issue = only(text.replace("pipe: board1/ch1", "pipe: box/ch1"), plugins_with())
    assert issue.path == "loops.arm.patches[0].sensors.pipe"
    assert "device 'box' (kind 'valve-box') has no sensors" in issue.message


def test_actuator_on_a_device_that_cannot_actuate():
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}", "  board1: {kind: sim, seed: 3}\n  daq: {kind: fixed-daq}")
    found = issues(text.replace("actuator: board1", "actuator: daq"), plugins_with())
    act = [i for i in found if i.path == "loops.arm.actuator"]
    assert act and "device 'daq' (kind 'fixed-daq') has no actuator" in act[0].message
    at(act[0], 8, 15)


def test_duplicate_patch_channel_and_valve():
    text = ONE_PATCH + dedent("""
          - name: arm.front
            valve: 0
            sensors: {pipe: board1/ch1}
            target_c: 30
    """).replace("- name", "      - name").replace("\n  ", "\n        ")
    found = issues(text)
    messages = " | ".join(str(i) for i in found)
    assert "patch 'arm.front' is already declared" in messages
    assert "channel board1/ch1 is already the pipe of patch 'arm.front'" in messages
    assert "valve 0 is already used" in messages


def test_target_outside_safety_limits_and_safety_cannot_widen_hard_limits():
    found = issues(ONE_PATCH.replace("target_c: 30", "target_c: 45") + "safety: {trip_max_c: 50}\n")
    by_path = {i.path: i for i in found}
    assert "outside the safety limits" in by_path["loops.arm.patches[0].target_c"].message
    assert "15..41" in by_path["loops.arm.patches[0].target_c"].message
    assert "got 50" in by_path["safety.trip_max_c"].message


def test_unknown_kind_with_suggestion():
    issue = only(ONE_PATCH.replace("kind: bangbang", "kind: bangbnag"))
    assert issue.path == "loops.arm.controller.kind"
    assert "unknown controller kind 'bangbnag'" in issue.message and "did you mean 'bangbang'" in issue.message


def test_plugin_sections_are_validated_by_their_schema():
    found = issues(ONE_PATCH.replace("{kind: sim, seed: 3}", "{kind: sim, sead: 3, noise_c: -1}"))
    by_path = {i.path: i for i in found}
    assert "did you mean 'seed'" in by_path["devices.board1.sead"].message
    assert "got -1" in by_path["devices.board1.noise_c"].message
    at(by_path["devices.board1.noise_c"], 4)


def test_all_errors_of_a_file_reported_at_once():
    text = ONE_PATCH.replace("tick_s: 0.1", "tick_s: -1").replace("target_c: 30", "target_c: yes").replace(
        "kind: bangbang", "kind: nope")
    assert len(issues(text)) == 3


def test_syntax_error_is_located():
    issue = only("skin: x\nloops: [a, b\n")
    assert issue.path == "" and "YAML syntax" in issue.message
    assert issue.line >= 2


def test_sim_device_must_actuate_the_loop_that_reads_it():
    text = ONE_PATCH.replace("  board1: {kind: sim, seed: 3}", "  board1: {kind: sim, seed: 3}\n  spare: {kind: sim}")
    issue = only(text)
    assert issue.path == "devices.spare" and "no loop names it as its actuator" in issue.message


def test_branches_and_patches_are_exclusive_and_branch_patches_take_the_branch_valve():
    text = ONE_PATCH.replace("    patches:\n      - name: arm.front\n        valve: 0\n",
                             "    branches:\n      - valve: 0\n        patches:\n        - name: arm.front\n          valve: 1\n")
    text = text.replace("        sensors: {pipe", "          sensors: {pipe").replace("        target_c", "          target_c")
    issue = only(text)
    assert issue.path == "loops.arm.branches[0].patches[0].valve" and "branch's valve" in issue.message


def test_model_by_name_or_overrides():
    layout = parse_layout(ONE_PATCH.replace("target_c: 30", "target_c: 30\n        model: {base: paper, heat: {tau_s: 480}}"))
    model = layout.loops["arm"].patches[0].model
    assert model.heat.tau_s == 480 and model.cool.tau_s == 450 and model.heat.c_w_j_k == pytest.approx(197.41)
    issue = only(ONE_PATCH.replace("target_c: 30", "target_c: 30\n        model: papper"))
    assert issue.path == "loops.arm.patches[0].model" and "did you mean 'paper'" in issue.message


def test_layout_file_that_cannot_be_read(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_layout(tmp_path / "missing.yaml")
    assert "cannot read layout" in str(info.value)


def test_not_a_mapping():
    assert "a layout is a mapping" in only("- a\n- b\n").message
    assert "empty file" in only("").message


LOCATED = re.compile(r"^lay\.yaml:\d+:\d+: ")


def test_an_unknown_yaml_tag_is_one_located_line():
    """Found by the long fuzz run: PyYAML's own message spans lines."""
    text = (CONFIGS / "forearm.yaml").read_text().replace("tick_s: 0.1", "tick_s: !.1")
    with pytest.raises(ConfigError) as info:
        parse_layout(text, "lay.yaml")
    assert str(info.value) == "lay.yaml:6:9: cannot read value '': could not determine a constructor for the tag '!.1'"


@pytest.mark.fuzz
@settings(max_examples=fuzz_cases(300), derandomize=FUZZ_DERANDOMIZE, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzzed_layouts_give_located_errors_never_tracebacks(data):
    name = data.draw(st.sampled_from(["forearm.yaml", "forearm-can.yaml", "forearm-serial.yaml",
                                      "two-loops-faults.yaml"]))
    text = (CONFIGS / name).read_text()
    lines = text.splitlines()
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["delete", "duplicate", "garble", "indent", "value"]))
        i = data.draw(st.integers(0, len(lines) - 1))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "garble":
            pos = data.draw(st.integers(0, max(len(lines[i]) - 1, 0)))
            ch = data.draw(st.sampled_from(list(":{}[]-,'\"*&!%@`|>#") + ["  ", "\t", "off", "1e999", "\x00"]))
            lines[i] = lines[i][:pos] + ch + lines[i][pos + 1:]
        elif op == "indent":
            lines[i] = "  " + lines[i]
        else:
            lines[i] = re.sub(r"\d+(\.\d+)?", data.draw(st.sampled_from(["-5", "yes", "1e9", "nan", "[]", "{}", "~"])),
                              lines[i], count=1)
        if not lines:
            lines = [""]
    try:
        parse_layout("\n".join(lines), "lay.yaml")
    except ConfigError as exc:
        assert exc.issues
        for line in str(exc).splitlines():
            assert LOCATED.match(line), line


@settings(max_examples=100, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=8),
                    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
                    max_leaves=20))
def test_arbitrary_yaml_structures_give_config_errors(value):
    import yaml
    text = yaml.safe_dump(value)
    try:
        parse_layout(text, "lay.yaml")
    except ConfigError as exc:
        assert exc.issues


def test_sim_sampling_slower_than_the_stale_limit_is_refused():
    issue = only(ONE_PATCH.replace("tick_s: 0.1", "tick_s: 0.02"))
    assert issue.path == "devices.board1.sample_hz" and "are stale" in issue.message


def test_shipped_scenarios_are_valid_for_their_layout():
    from skinframe.config.scenario import load_scenario
    scenario = load_scenario(CONFIGS / "scenarios" / "experiment1.yaml", load_layout(CONFIGS / "paper.yaml"))
    assert [t.target_c for t in scenario.targets] == [23, 25, 27, 21.5, 21, 20, 21.5, 23, 24]
    two = load_scenario(CONFIGS / "scenarios" / "experiment2.yaml", load_layout(CONFIGS / "paper-pipe.yaml"))
    assert [(t.label, t.duration_s) for t in two.touches] == [("grasp", 5.0), ("touch", 5.0)]


def test_a_touch_with_a_bad_kind_is_a_located_error(write_layout):
    from tests.helpers.common import ONE_PATCH
    path = write_layout(ONE_PATCH + "scenario:\n  touches:\n    - {patch: arm.front, onset_s: 1, duration_s: 2, kind: }\n")
    with pytest.raises(ConfigError) as err:
        load_layout(path)
    assert "scenario.touches[0].kind" in str(err.value)


# --- layouts that cannot work, and YAML as YAML 1.2 reads it ------------------------------------

def test_numbers_in_every_notation_yaml_1_2_allows():
    layout = parse_layout(ONE_PATCH.replace("tick_s: 0.1", "tick_s: 1e-1").replace(
        "pump: {flow_ml_min: 300}", "pump: {flow_ml_min: 3.0e2}").replace("valve: 0", "valve: 0x0"))
    assert layout.tick_s == 0.1 and layout.loops["arm"].pump.flow_ml_min == 300.0
    assert layout.loops["arm"].patches[0].branch == 0
    issue = only(ONE_PATCH.replace("target_c: 30", "target_c: '3e1'"))  # quoted: a string, as YAML says
    assert "target_c" in issue.path and "wrong type" in issue.message


def test_an_alias_bomb_is_refused_without_expanding_it(tmp_path):
    lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")  # 9^9 values in 10 lines
    issue = only("\n".join(lines) + "\nskin: bomb\n")
    assert "expands into more than 100000 values" in issue.message and "alias bomb" in issue.message


def test_a_name_ending_in_a_newline_is_refused():
    issue = only(ONE_PATCH.replace("name: arm.front", 'name: "arm.front\\n"'))
    assert issue.path == "loops.arm.patches[0].name" and "invalid" in issue.message


def test_targets_lie_within_the_cover_limits_in_the_layout_and_at_run_time():
    from skinframe.engine.skin import Skin
    from skinframe.errors import SafetyTrip
    narrowed = ONE_PATCH + "safety: {cover_max_c: 35}\n"
    issue = only(narrowed.replace("target_c: 30", "target_c: 36"))
    assert issue.path == "loops.arm.patches[0].target_c" and "expected 15..35 degC" in issue.message
    skin = Skin(parse_layout(narrowed))
    with pytest.raises(SafetyTrip, match="outside the safety limits 15..35 degC"):
        skin.set_target("arm.front", 36.0)


def test_a_tick_the_simulated_boards_watchdog_cannot_survive_is_refused():
    issue = only(ONE_PATCH.replace("tick_s: 0.1", "tick_s: 0.5"))
    assert issue.path == "tick_s" and "500 ms heartbeat watchdog" in issue.message
    slow_board = ONE_PATCH.replace("tick_s: 0.1", "tick_s: 0.5").replace("seed: 3}", "seed: 3, watchdog_s: 2}")
    parse_layout(slow_board)  # a board whose watchdog outlasts the tick


def test_a_scenario_fault_on_what_no_loop_reads_or_drives_is_refused(tmp_path):
    from skinframe.cli.main import main
    from skinframe.config.scenario import load_scenario
    layout_file = tmp_path / "layout.yaml"
    layout_file.write_text(ONE_PATCH.replace("devices:\n", "devices:\n  spare: {kind: sim, seed: 9}\n")
                           .replace("loops:\n", "loops:\n  other:\n    actuator: spare\n    peltier: {min_c: 10, "
                                    "max_c: 40}\n    pump: {flow_ml_min: 300}\n    controller: {kind: bangbang}\n"
                                    "    sensors: {tank: spare/ch0}\n    patches:\n      - {name: o.p, valve: 0, "
                                    "sensors: {pipe: spare/ch1}, target_c: 30}\n"))
    layout = load_layout(layout_file)
    scenario = tmp_path / "s.yaml"
    scenario.write_text("faults:\n  - {channel: board1/ch9, kind: open, at_s: 5}\n"
                        "  - {device: board1, valve: 4, kind: valve_stuck_open, at_s: 5}\n"
                        "  - {channel: board1/ch1, kind: open, at_s: 5}\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario, layout)
    found = [(i.line, i.path, i.message) for i in info.value.issues]
    assert found == [(2, "faults[0].channel", "no loop reads board1/ch9: a fault there would test nothing"),
                     (3, "faults[1].valve", "loop 'arm' uses no valve 4 (its valves: 0): a fault there would "
                                            "test nothing")]
    assert main(["check", str(layout_file), "--scenario", str(scenario)]) == 2
    scenario.write_text("faults: [{channel: board1/ch1, kind: open, at_s: 5}]\n")
    assert main(["check", str(layout_file), "--scenario", str(scenario)]) == 0
    scenario.write_bytes(b"faults: [\xff]\n")
    with pytest.raises(ConfigError, match=r"s.yaml:1:10: not UTF-8 text: byte 0xff"):
        load_scenario(scenario, layout)


def test_a_layout_model_set_gives_each_listed_patch_its_own_parameters():
    """A ``models:`` set names a base, set-wide overrides and each patch's own; a patch it
    does not list gets the base with the set-wide ones; the loop or a patch may name it."""
    text = (CONFIGS / "forearm.yaml").read_text().replace(
        "    sensors: {tank: board1/ch0}", "    sensors: {tank: board1/ch0}\n    model: arm-set") + dedent("""\
        models:
          arm-set:
            base: default
            heat: {tau_s: 300}
            patches:
              arm.upper.front: {heat: {gain: 0.8}, cool: {tau_s: 200}}
        """)
    patches = {p.name: p.model for p in parse_layout(text).patches()}
    front, side = patches["arm.upper.front"], patches["arm.upper.side"]
    assert front.name == "arm-set:arm.upper.front"
    assert (front.heat.gain, front.heat.tau_s, front.cool.tau_s) == (0.8, 300.0, 200.0)
    assert side.name == "arm-set" and (side.heat.gain, side.heat.tau_s) == (MODEL_SETS["default"].heat.gain, 300.0)
    assert side.cool == MODEL_SETS["default"].cool


@pytest.mark.parametrize("change, message", [
    (("arm.upper.front: {heat", "arm.upper.frnt: {heat"),
     "models.arm-set.patches: no patch named 'arm.upper.frnt' (did you mean 'arm.upper.front'?)"),
    (("  arm-set:\n", "  default:\n"), "models.default: 'default' is a built-in model set"),
    (("base: default", "base: nope"), "models.arm-set.base"),
    (("heat: {tau_s: 300}", "heat: {tau: 300}"), "models.arm-set.heat.tau"),
])
def test_a_wrong_layout_model_set_is_a_located_error(change, message):
    text = ONE_PATCH + dedent("""\
        models:
          arm-set:
            base: default
            heat: {tau_s: 300}
            patches:
              arm.upper.front: {heat: {gain: 0.8}}
        """)
    text = text.replace("arm.front", "arm.upper.front")
    with pytest.raises(ConfigError) as err:
        parse_layout(text.replace(*change))
    assert message in str(err.value)
