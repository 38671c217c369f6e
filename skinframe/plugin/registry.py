"""The registry of kinds: every device, controller, observer and sink a plugin provides."""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

from .errors import PluginError
from .interfaces import Controller, Device, LoopActuator, Observer, SensorSource, Sink
from .schema import Schema

CATEGORIES = ("device", "controller", "observer", "sink")

CheckFn = Callable[[Any, str], list[tuple[str, str]]]
"""``check(layout, name) -> [(key path, message)]``: extra layout checks of a device kind."""


@dataclass(frozen=True)
class Kind:
    """One kind of one category, with the plugin that registered it.

    For devices, ``provides`` says whether it actuates a loop, delivers sensor channels or
    both, and ``channels``/``valves`` bound the references a layout may make to it.
    """

    category: str
    name: str
    factory: Callable[..., Any]
    schema: Schema
    doc: str
    plugin: str
    version: str
    provides: frozenset[str] = frozenset()
    channels: int = 0
    valves: int = 0
    check: CheckFn | None = None
    simulated: bool = False

    @property
    def label(self) -> str:
        """The category as listed by ``skinframe plugins`` (e.g. ``device (actuator+sensors)``)."""
        if self.category != "device":
            return self.category
        return f"device ({'+'.join(sorted(self.provides))})"


_BASES = {"device": Device, "controller": Controller, "observer": Observer, "sink": Sink}


@dataclass
class KindRegistry:
    """Kinds by category and name. Plugins add to it from ``skinframe_register_kinds``."""

    _kinds: dict[tuple[str, str], Kind] = field(default_factory=dict)
    _origin: tuple[str, str] = ("<api>", "")

    def set_origin(self, plugin: str, version: str) -> None:
        """Attribute the kinds registered from now on to ``plugin`` (the plugin manager calls this)."""
        self._origin = (plugin, version)

    def add_device(self, name: str, factory: type[Device], schema: Schema, doc: str = "", *,
                   channels: int = 64, valves: int = 16, check: CheckFn | None = None,
                   simulated: bool = False) -> None:
        """Register a device kind. ``factory`` is a :class:`Device` subclass that also derives
        from :class:`SensorSource`, :class:`LoopActuator` or both.

        ``channels`` and ``valves`` bound what a layout may reference; ``check(layout, name)``
        returns extra layout problems as ``(key path, message)``; ``simulated`` kinds may run
        faster than real time."""
        provides = set()
        if inspect.isclass(factory) and issubclass(factory, SensorSource):
            provides.add("sensors")
        if inspect.isclass(factory) and issubclass(factory, LoopActuator):
            provides.add("actuator")
        if not provides:
            raise PluginError(f"plugin '{self._origin[0]}': device kind '{name}' must derive from "
                              "SensorSource, LoopActuator or both")
        self._add(Kind("device", name, factory, schema, doc or _doc(factory), *self._origin,
                       provides=frozenset(provides), channels=channels,
                       valves=valves if "actuator" in provides else 0, check=check, simulated=simulated))

    def add_controller(self, name: str, factory: type[Controller], schema: Schema, doc: str = "") -> None:
        """Register a controller kind (a :class:`Controller` subclass)."""
        self._add(Kind("controller", name, factory, schema, doc or _doc(factory), *self._origin))

    def add_observer(self, name: str, factory: type[Observer], schema: Schema, doc: str = "") -> None:
        """Register an observer kind (an :class:`Observer` subclass)."""
        self._add(Kind("observer", name, factory, schema, doc or _doc(factory), *self._origin))

    def add_sink(self, name: str, factory: type[Sink], schema: Schema, doc: str = "") -> None:
        """Register an event sink kind (a :class:`Sink` subclass)."""
        self._add(Kind("sink", name, factory, schema, doc or _doc(factory), *self._origin))

    def _add(self, kind: Kind) -> None:
        base = _BASES[kind.category]
        if not (inspect.isclass(kind.factory) and issubclass(kind.factory, base)):
            raise PluginError(f"plugin '{kind.plugin}': {kind.category} kind '{kind.name}' must be a "
                              f"subclass of skinframe.interfaces.{base.__name__}")
        key = (kind.category, kind.name)
        if key in self._kinds:
            other = self._kinds[key]
            raise PluginError(f"plugin '{kind.plugin}': {kind.category} kind '{kind.name}' is already "
                              f"registered by plugin '{other.plugin}'")
        self._kinds[key] = kind

    def get(self, category: str, name: str) -> Kind:
        """The kind ``name`` of ``category``; ``KeyError`` if there is none."""
        return self._kinds[(category, name)]

    def names(self, category: str) -> list[str]:
        """Names of every kind of ``category``, sorted."""
        return sorted(n for c, n in self._kinds if c == category)

    def __iter__(self) -> Iterator[Kind]:
        return iter(sorted(self._kinds.values(), key=lambda k: (CATEGORIES.index(k.category), k.name)))


def _doc(obj: Any) -> str:
    text = inspect.getdoc(obj) or ""
    return text.splitlines()[0] if text else ""
