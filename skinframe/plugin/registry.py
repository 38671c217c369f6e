"""The registry of kinds: every device, controller, observer, sink and transport a plugin provides.

A kind is registered with its option schema and its class, or the class's dotted name
(``"package.module:Class"``), which is imported only when the kind is first built: so
``skinframe --help`` and ``skinframe check`` of a layout pay only for the kinds it uses
(python-can's ``BACKENDS`` map is the model). A kind registered by name says what it
provides; when its class is imported, that and its base class are checked.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Callable, Iterable, Iterator, Mapping, Union

from skinframe.errors import PluginError

from .schema import Field, Schema

CATEGORIES = ("device", "controller", "observer", "sink", "transport")

CheckFn = Callable[[Any, str], list[tuple[str, str]]]
"""``check(layout, name) -> [(key path, message)]``: extra layout checks of a device kind."""

Factory = Union[type, str]
"""A kind's class, or its dotted name ``"package.module:Class"`` (imported on first use)."""
Check = Union[CheckFn, str]
"""A check function, or its dotted name ``"package.module:function"`` (imported on first use)."""

PROVIDES = ("actuator", "sensors")


@dataclass(frozen=True)
class Kind:
    """One kind of one category, with the plugin that registered it.

    For devices, ``provides`` says whether it actuates a loop, delivers sensor channels or
    both, and ``channels``/``valves`` bound the references a layout may make to it.
    ``target`` is the class or its dotted name; :attr:`factory` imports it when needed.
    """

    category: str
    name: str
    target: Factory
    schema: Schema
    given_doc: str
    plugin: str
    version: str
    provides: frozenset[str] = frozenset()
    channels: int = 0
    valves: int = 0
    check_target: Check | None = None
    simulated: bool = False

    @property
    def label(self) -> str:
        """The category as listed by ``skinframe plugins`` (e.g. ``device (actuator+sensors)``)."""
        if self.category != "device":
            return self.category
        return f"device ({'+'.join(sorted(self.provides))})"

    @cached_property
    def factory(self) -> type:
        """The kind's class, imported now if it was registered by name, and checked: a
        subclass of its category's interface that provides what it was registered with."""
        cls = _resolve(self.target, self.plugin, f"{self.category} kind '{self.name}'")
        _check_class(cls, self.category, self.name, self.plugin)
        if self.category == "device" and _provides(cls) != self.provides:
            raise PluginError(f"plugin '{self.plugin}': device kind '{self.name}' was registered as providing "
                              f"{'+'.join(sorted(self.provides))}, but {_dotted(cls)} provides "
                              f"{'+'.join(sorted(_provides(cls))) or 'neither'}")
        return cls

    @property
    def check(self) -> CheckFn | None:
        """The kind's extra layout check, imported now if it was registered by name."""
        if self.check_target is None:
            return None
        fn: CheckFn = _resolve(self.check_target, self.plugin,
                               f"the layout check of {self.category} kind '{self.name}'")
        return fn

    @property
    def doc(self) -> str:
        """One line saying what the kind is (the class's first docstring line if none was given)."""
        return self.given_doc or _doc(self.factory)

    @property
    def module(self) -> str:
        """The module that implements the kind (without importing it)."""
        return self.target.partition(":")[0] if isinstance(self.target, str) else self.target.__module__


def _base(category: str) -> type:
    # imported here: the interfaces pull in numpy, and registering kinds by name must not
    from . import interfaces
    return {"device": interfaces.Device, "controller": interfaces.Controller, "observer": interfaces.Observer,
            "sink": interfaces.Sink, "transport": interfaces.Transport}[category]


@dataclass
class KindRegistry:
    """Kinds by category and name. Plugins add to it from ``skinframe_register_kinds``."""

    _kinds: dict[tuple[str, str], Kind] = field(default_factory=dict)
    _origin: tuple[str, str] = ("<api>", "")

    def set_origin(self, plugin: str, version: str) -> None:
        """Attribute the kinds registered from now on to ``plugin`` (the plugin manager calls this)."""
        self._origin = (plugin, version)

    def add_device(self, name: str, factory: Factory, schema: Schema, doc: str = "", *,
                   provides: Iterable[str] | None = None, channels: int = 64, valves: int = 16,
                   check: Check | None = None, simulated: bool = False) -> None:
        """Register a device kind. ``factory`` is a :class:`Device` subclass that also derives
        from :class:`SensorSource`, :class:`LoopActuator` or both, or its dotted name; a kind
        registered by name says what it ``provides`` (``actuator``, ``sensors`` or both).

        ``channels`` and ``valves`` bound what a layout may reference; ``check(layout, name)``
        (or its dotted name) returns extra layout problems as ``(key path, message)``;
        ``simulated`` kinds may run faster than real time."""
        if isinstance(factory, str):
            if provides is None:
                raise PluginError(f"plugin '{self._origin[0]}': device kind '{name}' registered by name "
                                  f"({factory}) must say what it provides (provides=['actuator', 'sensors'])")
            found = frozenset(provides)
            unknown = found - set(PROVIDES)
            if unknown or not found:
                raise PluginError(f"plugin '{self._origin[0]}': device kind '{name}' provides "
                                  f"{sorted(found)}; expected one or both of {list(PROVIDES)}")
        else:
            _check_class(factory, "device", name, self._origin[0])
            found = _provides(factory)
            if not found:
                raise PluginError(f"plugin '{self._origin[0]}': device kind '{name}' must derive from "
                                  "SensorSource, LoopActuator or both")
        self._add(Kind("device", name, factory, schema, doc, *self._origin, provides=found, channels=channels,
                       valves=valves if "actuator" in found else 0, check_target=check, simulated=simulated))

    def add_controller(self, name: str, factory: Factory, schema: Schema, doc: str = "") -> None:
        """Register a controller kind (a :class:`Controller` subclass, or its dotted name)."""
        self._add(Kind("controller", name, factory, schema, doc, *self._origin))

    def add_observer(self, name: str, factory: Factory, schema: Schema, doc: str = "") -> None:
        """Register an observer kind (an :class:`Observer` subclass, or its dotted name)."""
        self._add(Kind("observer", name, factory, schema, doc, *self._origin))

    def add_sink(self, name: str, factory: Factory, schema: Schema, doc: str = "") -> None:
        """Register an event sink kind (a :class:`Sink` subclass, or its dotted name)."""
        self._add(Kind("sink", name, factory, schema, doc, *self._origin))

    def add_transport(self, name: str, factory: Factory, schema: Schema, doc: str = "") -> None:
        """Register a transport kind (a :class:`Transport` subclass, or its dotted name)."""
        self._add(Kind("transport", name, factory, schema, doc, *self._origin))

    def _add(self, kind: Kind) -> None:
        where = f"plugin '{kind.plugin}': {kind.category} kind '{kind.name}'"
        if not isinstance(kind.schema, Mapping):
            raise PluginError(f"{where}: its schema is a {type(kind.schema).__name__}, expected a mapping of "
                              "option names to Field(...)")
        for option, spec in kind.schema.items():
            if not isinstance(spec, Field):
                raise PluginError(f"{where}: option '{option}' is {spec!r}, not a Field (write "
                                  f"'{option}': Field(float, 1.0) for a number with its default, say)")
        if isinstance(kind.target, str):
            if kind.target.count(":") != 1 or not all(kind.target.partition(":")[::2]):
                raise PluginError(f"plugin '{kind.plugin}': {kind.category} kind '{kind.name}': "
                                  f"'{kind.target}' is not a dotted name of the form 'package.module:Class'")
        else:
            _check_class(kind.target, kind.category, kind.name, kind.plugin)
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


def _resolve(target: Any, plugin: str, what: str) -> Any:
    if not isinstance(target, str):
        return target
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise PluginError(f"plugin '{plugin}': {what}: cannot import {module_name}: "
                          f"{type(exc).__name__}: {exc}") from exc
    try:
        return getattr(module, attr)
    except AttributeError:
        raise PluginError(f"plugin '{plugin}': {what}: module {module_name} has no '{attr}'") from None


def _check_class(cls: Any, category: str, name: str, plugin: str) -> None:
    base = _base(category)
    if not (inspect.isclass(cls) and issubclass(cls, base)):
        raise PluginError(f"plugin '{plugin}': {category} kind '{name}' must be a subclass of "
                          f"skinframe.plugin.{base.__name__}")


def _provides(cls: type) -> frozenset[str]:
    from .interfaces import LoopActuator, SensorSource
    found = set()
    if issubclass(cls, SensorSource):
        found.add("sensors")
    if issubclass(cls, LoopActuator):
        found.add("actuator")
    return frozenset(found)


def _dotted(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"

