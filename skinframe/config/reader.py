"""YAML layouts -> typed, immutable :class:`~skinframe.spec.Layout` objects.

Every option is read when the layout loads and anything nobody read is rejected.
Every problem of a file is reported at once, each as
``file:line:column: key.path: what is wrong (got X; expected Y)``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from skinframe.errors import ConfigError, ConfigIssue, PluginError
from skinframe.plugin.manager import Plugins, load_plugins
from skinframe.plugin.registry import Kind
from skinframe.plugin.schema import Field, Schema, defaults, suggest
from skinframe.spec import (
    NAME_PATTERN,
    BranchSpec,
    ChannelRef,
    ContactLimit,
    ControllerSpec,
    DeviceSpec,
    KindSpec,
    Layout,
    LoopSpec,
    ModelCheckSpec,
    PatchSpec,
    PeltierSpec,
    PumpSpec,
    SafetySpec,
    Scenario,
    SinkSpec,
    TransportSpec,
    WatchSpec,
    frozen_map,
)
from skinframe.thermal import MODEL_SETS, ModelSet, ThermalModel, build_model, for_role

from .geometry import patch_geometry, shared_geometry
from .scenario import read_scenario
from .sections import BRANCH, CONTROLLER_COMMON, DEFAULT_OBSERVER, LOOP, MODEL, MODEL_SET, PATCH, SAFETY, TOP
from .validate import Validator
from .yamlsrc import LMap, LNode, LScalar, LSeq, load_located, read_source


def load_layout(path: str | Path, *, plugins: Plugins | None = None) -> Layout:
    """Read and validate the layout at ``path``.

    :param plugins: the loaded plugins whose kinds the layout may use; by default the
        built-ins, entry points and the layout's own ``plugins:`` modules are loaded.
    :raises ConfigError: with every problem found, each located.
    """
    file = str(path)
    text = read_source(path, "layout")
    return parse_layout(text, file, plugins=plugins)


def parse_layout(text: str, file: str = "<layout>", *, plugins: Plugins | None = None) -> Layout:
    """Validate layout ``text`` (see :func:`load_layout`); ``file`` names it in messages."""
    root = load_located(text, file)
    v = Validator(file)
    if not isinstance(root, LMap):
        got = "an empty file" if root is None else "a list" if isinstance(root, LSeq) else "a single value"
        raise ConfigError(ConfigIssue(file, 1, 1, "", f"a layout is a mapping of keys (got {got}; "
                                                      "expected skin, devices, loops, ...)"))
    top = v.section(root, TOP, "")
    if top is None or v.issues and top.get("devices") is None:
        raise ConfigError(v.issues)
    if plugins is None:
        plugins = _load_layout_plugins(top.get("plugins") or (), v)
        if plugins is None:
            raise ConfigError(v.issues)
    return _LayoutReader(v, root, top, plugins).read()


def _load_layout_plugins(modules: tuple[str, ...], v: Validator) -> Plugins | None:
    try:
        return load_plugins(tuple(m for m in modules if m))
    except PluginError as exc:
        where = "plugins"
        for i, m in enumerate(modules):
            if m and f"'{m}'" in str(exc):
                where = f"plugins[{i}]"
        v.error(v.mark_of(where), where, str(exc))
        return None


def _given(overrides: dict[str, Any] | None) -> dict[str, float]:
    """The overrides a model section gives (its absent parameters left out)."""
    return {k: x for k, x in (overrides or {}).items() if x is not None}


class _LayoutReader:
    """Reads the sections of one layout, then checks references between them."""

    def __init__(self, v: Validator, root: LMap, top: dict[str, Any], plugins: Plugins) -> None:
        self.v = v
        self.root = root
        self.top = top
        self.registry = plugins.registry
        self.failed_plugins = dict(plugins.failed)
        self.plugin_modules = tuple(m for m in (top.get("plugins") or ()) if m)
        self.model_sets: dict[str, ModelSet] = {}

    def node(self, *keys: str | int) -> LNode | None:
        cur: LNode | None = self.root
        for k in keys:
            if isinstance(k, int):
                cur = cur.items[k] if isinstance(cur, LSeq) and k < len(cur.items) else None
            else:
                cur = cur.items.get(k) if isinstance(cur, LMap) else None
            if cur is None:
                return None
        return cur

    def read(self) -> Layout:
        v = self.v
        safety = self._safety()
        devices: dict[str, DeviceSpec] = self._named_kinds("devices", "device", DeviceSpec, required=True)
        self.model_sets = self._model_sets()
        loops = self._loops(devices, safety)
        self._check_model_sets(loops)
        sinks: dict[str, SinkSpec] = self._named_kinds("sinks", "sink", SinkSpec, required=False)
        transports: dict[str, TransportSpec] = self._named_kinds("transports", "transport", TransportSpec,
                                                                 required=False)
        layout = Layout(self.top.get("skin") or "", self.top.get("tick_s") or 0.1, self.plugin_modules,
                        frozen_map(devices), frozen_map(loops), safety, frozen_map(sinks), Scenario(),
                        v.file, frozen_map(transports))
        if self.node("scenario") is not None:
            scenario = read_scenario(self.node("scenario"), v, "scenario", layout, v.file)
            layout = dataclasses.replace(layout, scenario=scenario)
        if not v.issues:
            self._check_devices(layout)
        if v.issues:
            raise ConfigError(v.issues)
        return layout

    # --- sections -----------------------------------------------------------------

    def _kind_section(self, node: LNode | None, category: str, path: str,
                      common: Schema | None = None) -> tuple[Kind, dict[str, Any]] | None:
        v = self.v
        if not isinstance(node, LMap):
            if node is not None:
                v.error(node.mark, path, f"must be a mapping with a 'kind' (got {'a list' if isinstance(node, LSeq) else repr(getattr(node, 'raw', ''))}; "
                                         f"expected {{kind: {'|'.join(self.registry.names(category)) or '...'}, ...}})")
            return None
        kind_node = node.items.get("kind")
        known = self.registry.names(category)
        if not isinstance(kind_node, LScalar) or not isinstance(kind_node.value, str):
            v.error(node.mark if kind_node is None else kind_node.mark, f"{path}.kind",
                    f"missing or not a name (expected one of: {', '.join(known) or 'none registered'})")
            return None
        name = kind_node.value
        if name not in known:
            hint = suggest(name, known)
            v.error(kind_node.mark, f"{path}.kind",
                    f"unknown {category} kind '{name}'{' (' + hint + ')' if hint else ''} "
                    f"(expected one of: {', '.join(known) or 'none registered'}; a plugin kind needs its "
                    "plugin installed or listed under 'plugins:')"
                    + "".join(f"; {reason}" for reason in self.failed_plugins.values()))
            return None
        kind = self.registry.get(category, name)
        schema = dict(kind.schema)
        for key in common or {}:
            schema[key] = common[key]  # type: ignore[index]
        schema["kind"] = Field(str)
        options = v.section(node, schema, path)
        if options is None:
            return None
        options.pop("kind", None)
        return kind, options

    def _named_kinds(self, section: str, category: str, make: Any, *, required: bool) -> dict[str, Any]:
        """A section of named plugin sections (devices, sinks): ``make(name, kind, options)`` each."""
        out: dict[str, Any] = {}
        for name, node in self._named_items(section, required=required):
            got = self._kind_section(node, category, f"{section}.{name}")
            if got is not None:
                out[name] = make(name, got[0].name, frozen_map(got[1]))
        return out

    def _named_items(self, section: str, *, required: bool) -> list[tuple[str, LNode]]:
        node = self.node(section)
        if not isinstance(node, LMap):
            if required and not any(i.path == section for i in self.v.issues):
                self.v.error(node.mark if node else self.root.mark, section,
                             f"missing or empty (expected a mapping of {section} by name)")
            return []
        items = []
        for name, child in node.items.items():
            if not NAME_PATTERN.match(name):
                self.v.error(node.key_mark(name), f"{section}.{name}",
                             "bad name (expected letters, digits, '_', '.' and '-')")
                continue
            items.append((name, child))
        if required and not items and not self.v.issues:
            self.v.error(node.mark, section, f"empty (expected at least one of {section})")
        return items

    def _model_sets(self) -> dict[str, ModelSet]:
        """The layout's ``models:`` section: named sets of a base and overrides."""
        v, out = self.v, {}
        for name, node in self._named_items("models", required=False):
            path = f"models.{name}"
            if name in MODEL_SETS:
                v.error(node.mark, path, f"'{name}' is a built-in model set: give yours another name")
                continue
            raw = v.section(node, MODEL_SET, path, what="model set (base, heat, cool, patches)")
            if raw is None:
                continue
            own = {p: (_given(m.get("heat")), _given(m.get("cool"))) for p, m in (raw.get("patches") or {}).items()}
            out[name] = ModelSet(name, raw["base"], _given(raw.get("heat")), _given(raw.get("cool")), frozen_map(own))
        return out

    def _check_model_sets(self, loops: dict[str, LoopSpec]) -> None:
        names = {p.name for loop in loops.values() for p in loop.patches}
        for set_name, model_set in self.model_sets.items():
            for patch in model_set.patches:
                if names and patch not in names:
                    hint = suggest(patch, sorted(names))
                    self.v.error(self.v.mark_of(f"models.{set_name}.patches.{patch}"), f"models.{set_name}.patches",
                                 f"no patch named '{patch}'{' (' + hint + ')' if hint else ''}")

    def _loops(self, devices: dict[str, DeviceSpec], safety: SafetySpec) -> dict[str, LoopSpec]:
        out: dict[str, LoopSpec] = {}
        patch_seen: dict[str, str] = {}
        channel_seen: dict[ChannelRef, str] = {}
        for name, node in self._named_items("loops", required=True):
            loop = self._loop(name, node, devices, safety, patch_seen, channel_seen)
            if loop is not None:
                out[name] = loop
        return out

    def _loop(self, name: str, node: LNode, devices: dict[str, DeviceSpec], safety: SafetySpec,
              patch_seen: dict[str, str], channel_seen: dict[ChannelRef, str]) -> LoopSpec | None:
        v, path = self.v, f"loops.{name}"
        raw = v.section(node, LOOP, path)
        if raw is None:
            return None
        controller = self._kind_section(self.node("loops", name, "controller"), "controller",
                                        f"{path}.controller", CONTROLLER_COMMON)
        actuator = raw.get("actuator")
        if actuator is not None:
            self._check_device_ref(f"{path}.actuator", actuator, devices, "actuator")
        peltier = raw.get("peltier") or {}
        if peltier.get("min_c") is not None and peltier.get("max_c") is not None and peltier["min_c"] >= peltier["max_c"]:
            v.error(v.mark_of(f"{path}.peltier.max_c"), f"{path}.peltier.max_c",
                    f"must exceed min_c (got min_c {peltier['min_c']:g}, max_c {peltier['max_c']:g})")
        tank = (raw.get("sensors") or {}).get("tank")
        if tank is not None:
            self._check_channel(f"{path}.sensors.tank", tank, devices, f"tank of loop '{name}'", channel_seen)
        default_model = self._model(self.node("loops", name, "model"), f"{path}.model", "default")
        default_observer = self._loop_observer(self.node("loops", name, "observer"), f"{path}.observer")
        geometry = shared_geometry(v, raw.get("geometry"), f"{path}.geometry", {})
        branches = self._branches(name, path, devices, safety, default_model, default_observer, geometry,
                                  patch_seen, channel_seen)
        pump = raw.get("pump") or {}
        needed = (actuator, peltier.get("min_c"), peltier.get("max_c"), pump.get("flow_ml_min"))
        if branches is None or controller is None or actuator is None or None in needed:
            return None
        specs, patches = branches
        return LoopSpec(name, actuator, PeltierSpec(peltier["min_c"], peltier["max_c"], peltier["rate_c_s"],
                                                        peltier["tau_s"]),
                        PumpSpec(pump["flow_ml_min"], pump["run_duty_pct"]),
                        ControllerSpec(controller[0].name, controller[1].pop("period_s"), frozen_map(controller[1])),
                        tank, tuple(specs), tuple(patches), raw["valve_period_s"])

    def _branches(self, loop: str, path: str, devices: dict[str, DeviceSpec], safety: SafetySpec,
                  default_model: ThermalModel | ModelSet | None, default_observer: KindSpec | None,
                  geometry: dict[str, Any],
                  patch_seen: dict[str, str], channel_seen: dict[ChannelRef, str]
                  ) -> tuple[list[BranchSpec], list[PatchSpec]] | None:
        v = self.v
        branches_node = self.node("loops", loop, "branches")
        patches_node = self.node("loops", loop, "patches")
        if (branches_node is None) == (patches_node is None):
            where = branches_node or patches_node or self.node("loops", loop)
            v.error(where.mark if where else None, f"{path}.branches",
                    "give either 'branches' (each a valve and patches in series) or 'patches' "
                    "(each patch with its own valve), not both" if branches_node or patches_node else
                    "missing (expected 'branches' or 'patches')")
            return None
        groups: list[tuple[str, int | None, str, list[LNode], bool, dict[str, Any]]] = []
        if branches_node is not None:
            if not isinstance(branches_node, LSeq) or not branches_node.items:
                v.error(branches_node.mark, f"{path}.branches", "must be a non-empty list of branches")
                return None
            for i, b_node in enumerate(branches_node.items):
                b_path = f"{path}.branches[{i}]"
                b = v.section(b_node, BRANCH, b_path)
                if b is None:
                    continue
                p_node = b_node.items.get("patches") if isinstance(b_node, LMap) else None
                if not isinstance(p_node, LSeq) or not p_node.items:
                    if p_node is not None:
                        v.error(p_node.mark, f"{b_path}.patches", "must be a non-empty list of patches")
                    continue
                b_geometry = shared_geometry(v, b.get("geometry"), f"{b_path}.geometry", geometry)
                groups.append((b.get("name") or f"b{i}", b.get("valve"), f"{b_path}.patches", p_node.items, False,
                               b_geometry))
        else:
            if not isinstance(patches_node, LSeq) or not patches_node.items:
                v.error(patches_node.mark if patches_node else None, f"{path}.patches",
                        "must be a non-empty list of patches")
                return None
            for i, p_node in enumerate(patches_node.items):
                groups.append(("", None, f"{path}.patches", [p_node], True, geometry))
        specs: list[BranchSpec] = []
        patches: list[PatchSpec] = []
        valve_seen: dict[int, str] = {}
        for b_index, (b_name, b_valve, p_path, p_nodes, own_valve, b_geometry) in enumerate(groups):
            names: list[str] = []
            for position, p_node in enumerate(p_nodes):
                i = b_index if own_valve else position
                one = self._patch(p_node, f"{p_path}[{i}]", loop, len(patches), b_index, position,
                                  b_valve, own_valve, devices, safety, default_model, default_observer,
                                  b_geometry, patch_seen, channel_seen)
                if one is not None:
                    patches.append(one)
                    names.append(one.name)
                    b_valve = one.valve
            if b_valve is None or not names:
                continue
            valve_path = f"{p_path}[{b_index}].valve" if own_valve else f"{p_path[:-len('.patches')]}.valve"
            if b_valve in valve_seen:
                v.error(v.mark_of(valve_path), valve_path, f"valve {b_valve} is already used by {valve_seen[b_valve]}")
            valve_seen[b_valve] = f"branch '{names[0] if own_valve else b_name}'"
            specs.append(BranchSpec(names[0] if own_valve else b_name, b_valve, tuple(names)))
        if len(specs) != len(groups):
            return None
        return specs, patches

    def _patch(self, node: LNode, path: str, loop: str, index: int, branch: int, position: int,
               branch_valve: int | None, own_valve: bool, devices: dict[str, DeviceSpec], safety: SafetySpec,
               default_model: ThermalModel | ModelSet | None, default_observer: KindSpec | None,
               geometry: dict[str, Any],
               patch_seen: dict[str, str], channel_seen: dict[ChannelRef, str]) -> PatchSpec | None:
        v = self.v
        raw = v.section(node, PATCH, path)
        if raw is None:
            return None
        name = raw.get("name")
        if name is not None:
            if name in patch_seen:
                v.error(v.mark_of(f"{path}.name"), f"{path}.name", f"patch '{name}' is already declared at {patch_seen[name]}")
            patch_seen[name] = path
        valve = raw.get("valve")
        if own_valve and valve is None and "valve" not in getattr(node, "items", {}):
            v.error(getattr(node, "mark", None), f"{path}.valve",
                    "missing (expected the patch's valve index; or declare 'branches')")
        if not own_valve and valve is not None:
            v.error(v.mark_of(f"{path}.valve"), f"{path}.valve",
                    "a patch in a branch uses its branch's valve (remove it here)")
        target = raw.get("target_c")
        if target is not None and not safety.target_min_c <= target <= safety.target_max_c:
            v.error(v.mark_of(f"{path}.target_c"), f"{path}.target_c",
                    f"outside the safety limits (got {target:g}; expected {safety.target_min_c:g}.."
                    f"{safety.target_max_c:g} degC)")
            target = None
        sensors = raw.get("sensors") or {}
        label = f"patch '{name}'"
        for role in ("pipe", "surface", "inlet"):
            ref = sensors.get(role)
            if ref is not None:
                self._check_channel(f"{path}.sensors.{role}", ref, devices, f"{role} of {label}", channel_seen)
        model_node = node.items.get("model") if isinstance(node, LMap) else None
        chosen = self._model(model_node, f"{path}.model", None) if model_node is not None else default_model
        model = chosen.for_patch(name) if isinstance(chosen, ModelSet) and name is not None else chosen
        if isinstance(model, ThermalModel) and not isinstance(chosen, ModelSet):
            model = for_role(model, sensors.get("surface") is None)
        observer_node = node.items.get("observer") if isinstance(node, LMap) else None
        observer = self._observer(observer_node, f"{path}.observer") if observer_node is not None else default_observer
        valve_index = valve if own_valve else branch_valve
        place = patch_geometry(v, raw.get("geometry"), f"{path}.geometry", geometry)
        if name is None or target is None or sensors.get("pipe") is None or not isinstance(model, ThermalModel) \
                or valve_index is None:
            return None
        return PatchSpec(name, loop, index, branch, position, valve_index,
                         sensors["pipe"], sensors.get("surface"), sensors.get("inlet"), target,
                         raw["weight"], model, observer, place)

    def _model(self, node: LNode | None, path: str, default: str | None) -> ThermalModel | ModelSet | None:
        v = self.v
        if node is None:
            return MODEL_SETS[default] if default else None
        if isinstance(node, LScalar) and isinstance(node.value, str):
            if node.value in self.model_sets:
                return self.model_sets[node.value]
            if node.value not in MODEL_SETS:
                known = [*MODEL_SETS, *self.model_sets]
                hint = suggest(node.value, known)
                v.error(node.mark, path, f"unknown model set '{node.value}'{' (' + hint + ')' if hint else ''} "
                                         f"(expected one of: {', '.join(known)}, or a mapping)")
                return None
            return MODEL_SETS[node.value]
        raw = v.section(node, MODEL, path, what="model mapping (base, heat, cool)")
        if raw is None or raw.get("base") is None:
            return None
        return build_model(raw["base"], _given(raw.get("heat")), _given(raw.get("cool")))

    def _loop_observer(self, node: LNode | None, path: str) -> KindSpec | None:
        """A loop's observer: absent means the default kind with its defaults, if it is registered."""
        if node is None:
            if DEFAULT_OBSERVER not in self.registry.names("observer"):
                return None
            return KindSpec(DEFAULT_OBSERVER, frozen_map(defaults(self.registry.get("observer", DEFAULT_OBSERVER).schema)))
        return self._observer(node, path)

    def _observer(self, node: LNode | None, path: str) -> KindSpec | None:
        if node is None or (isinstance(node, LScalar) and node.value in (None, "none")):
            return None
        got = self._kind_section(node, "observer", path)
        return KindSpec(got[0].name, frozen_map(got[1])) if got else None

    # --- references ---------------------------------------------------------------

    def _check_device_ref(self, path: str, name: str, devices: dict[str, DeviceSpec], role: str) -> bool:
        v = self.v
        if name not in devices:
            if self.node("devices", name) is None:  # not merely a device with its own errors
                hint = suggest(name, list(devices))
                v.error(v.mark_of(path), path, f"no device named '{name}'{' (' + hint + ')' if hint else ''} "
                                               f"(expected one of: {', '.join(devices) or 'none'})")
            return False
        kind = self.registry.get("device", devices[name].kind)
        need = "actuator" if role == "actuator" else "sensors"
        if need not in kind.provides:
            v.error(v.mark_of(path), path, f"device '{name}' (kind '{kind.name}') has no {need} "
                                           f"(it provides: {', '.join(sorted(kind.provides))})")
            return False
        return True

    def _check_channel(self, path: str, ref: ChannelRef, devices: dict[str, DeviceSpec], what: str,
                       seen: dict[ChannelRef, str]) -> None:
        if not self._check_device_ref(path, ref.device, devices, "sensor"):
            return
        kind = self.registry.get("device", devices[ref.device].kind)
        if ref.channel >= kind.channels:
            self.v.error(self.v.mark_of(path), path, f"device '{ref.device}' (kind '{kind.name}') has no channel "
                                                     f"{ref.channel} (got ch{ref.channel}; expected ch0..ch{kind.channels - 1})")
            return
        if ref in seen:
            self.v.error(self.v.mark_of(path), path, f"channel {ref} is already the {seen[ref]}")
            return
        seen[ref] = what

    def _safety(self) -> SafetySpec:
        raw = self.v.section(self.node("safety"), SAFETY, "safety") or {}
        watch = WatchSpec(**{k: val for k, val in (raw.pop("watch", None) or {}).items() if val is not None})
        model_check = ModelCheckSpec(**{k: val for k, val in (raw.pop("model_check", None) or {}).items()
                                        if val is not None})
        limits = raw.pop("contact_limits", None)
        given = {k: val for k, val in raw.items() if val is not None}
        if limits is not None:
            given["contact_limits"] = tuple(ContactLimit(row["after_s"], row["max_c"], row["min_c"])
                                            for row in limits if row and row.get("after_s") is not None)
        safety = SafetySpec(**given, watch=watch, model_check=model_check)
        self._check_safety(safety)
        # A target the cover limits would never let the loop reach is no target: targets lie
        # within the cover limits too (a layout's cover_max_c of 38 makes 38 the highest target).
        low, high = max(safety.target_min_c, safety.cover_min_c), min(safety.target_max_c, safety.cover_max_c)
        if low >= high:
            self.v.error(self.v.mark_of("safety"), "safety", f"the target limits {safety.target_min_c:g}.."
                         f"{safety.target_max_c:g} and the cover limits {safety.cover_min_c:g}..{safety.cover_max_c:g} "
                         "leave no target")
            return safety
        return dataclasses.replace(safety, target_min_c=low, target_max_c=high)

    def _check_safety(self, s: SafetySpec) -> None:
        pairs = [("target_min_c", "target_max_c"), ("cover_min_c", "cover_max_c"), ("trip_min_c", "trip_max_c"),
                 ("trip_min_c", "cover_min_c"), ("cover_max_c", "trip_max_c")]
        for low, high in pairs:
            if getattr(s, low) >= getattr(s, high):
                path = f"safety.{high}"
                self.v.error(self.v.mark_of(path) or self.v.mark_of("safety"), path,
                             f"must exceed {low} (got {low} {getattr(s, low):g}, {high} {getattr(s, high):g})")
        for i, row in enumerate(s.contact_limits):
            path = f"safety.contact_limits[{i}]"
            checks = (("max_c", row.max_c, row.max_c is not None and row.max_c > s.trip_max_c,
                       f"above trip_max_c {s.trip_max_c:g}"),
                      ("min_c", row.min_c, row.min_c is not None and row.min_c < s.trip_min_c,
                       f"below trip_min_c {s.trip_min_c:g}"))
            for key, value, bad, why in checks:
                if bad:
                    self.v.error(self.v.mark_of(f"{path}.{key}") or self.v.mark_of(path), f"{path}.{key}",
                                 f"a contact limit may only narrow the trip limits (got {value:g}, {why})")
            if row.max_c is not None and row.min_c is not None and row.min_c >= row.max_c:
                self.v.error(self.v.mark_of(f"{path}.max_c") or self.v.mark_of(path), f"{path}.max_c",
                             f"must exceed min_c (got min_c {row.min_c:g}, max_c {row.max_c:g})")

    def _check_devices(self, layout: Layout) -> None:
        v = self.v
        actuated: dict[str, str] = {}
        for loop in layout.loops.values():
            path = f"loops.{loop.name}.actuator"
            if loop.actuator in actuated:
                v.error(v.mark_of(path), path, f"device '{loop.actuator}' already drives loop "
                                               f"'{actuated[loop.actuator]}' (a board drives one loop)")
            actuated[loop.actuator] = loop.name
            kind = self.registry.get("device", layout.devices[loop.actuator].kind)
            for b_index, branch in enumerate(loop.branches):
                if branch.valve >= kind.valves:
                    where = self._valve_path(loop, b_index)
                    v.error(v.mark_of(where), where, f"device '{loop.actuator}' (kind '{kind.name}') has no valve "
                                                     f"{branch.valve} (expected 0..{kind.valves - 1})")
        for name, spec in layout.devices.items():
            kind = self.registry.get("device", spec.kind)
            if kind.check_target is None:
                continue
            try:
                check = kind.check
                assert check is not None
                problems = check(layout, name)
            except Exception as exc:  # a plugin's check must not crash `skinframe check`
                v.error(v.mark_of(f"devices.{name}"), f"devices.{name}",
                        f"plugin '{kind.plugin}' (kind '{kind.name}'): layout check failed: {exc}")
                continue
            for where, message in problems:
                v.error(v.mark_of(where) or v.mark_of(f"devices.{name}"), where, message)

    def _valve_path(self, loop: LoopSpec, branch: int) -> str:
        if self.node("loops", loop.name, "branches") is not None:
            return f"loops.{loop.name}.branches[{branch}].valve"
        return f"loops.{loop.name}.patches[{branch}].valve"
