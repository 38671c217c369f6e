"""The plugin manager: built-ins by dotted name, entry points, modules named in a layout.

Order of loading: built-in plugins (:data:`BUILTIN_PLUGINS`), then third-party plugins
from the entry-point group ``skinframe`` (unless the environment variable
:data:`DISABLE_AUTOLOAD_ENV` is set, as the tests do), then modules listed under
``plugins:`` in the layout. After loading, ``check_pending()`` makes a misspelled hook
fail at start, then every plugin registers its kinds.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import logging
import os
import traceback
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Iterable

import pluggy

from skinframe import __version__
from skinframe.errors import PluginError

from . import hookspecs
from .registry import KindRegistry

log = logging.getLogger("skinframe.plugin.manager")
_WARNED: set[str] = set()

BUILTIN_PLUGINS: tuple[str, ...] = (
    "skinframe_plugins.sim",
    "skinframe_plugins.bangbang",
    "skinframe_plugins.mpc",
    "skinframe_plugins.heatflow",
    "skinframe_plugins.jsonl",
    "skinframe_plugins.sqlite",
    "skinframe_plugins.can",
    "skinframe_plugins.serial",
    "skinframe_plugins.zenoh",
    "skinframe.lab.commands",
)
ESSENTIAL_PLUGINS: tuple[str, ...] = ("skinframe.engine.stages:CoreStages",)
"""The core's own hook implementations (the tick's stages), registered before anything else
and always: ``"module:Class"`` names, so this layer does not import the engine."""
ENTRY_POINT_GROUP = "skinframe"
DISABLE_AUTOLOAD_ENV = "SKINFRAME_DISABLE_PLUGIN_AUTOLOAD"


@dataclass(frozen=True)
class PluginInfo:
    """Where a loaded plugin came from: ``builtin``, ``entry point <dist>`` or ``layout``."""

    name: str
    source: str
    version: str


@dataclass
class Plugins:
    """The loaded plugins: pluggy's manager, the registry of kinds, and their origins."""

    pm: pluggy.PluginManager
    registry: KindRegistry
    info: dict[str, PluginInfo] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    """Installed plugins (entry points) that failed to import: name -> why (each one warning)."""

    def name_of(self, plugin: object) -> str:
        """The name a plugin object was registered under."""
        return self.pm.get_name(plugin) or repr(plugin)

    def call_isolated(self, hook: str, **kwargs: Any) -> list[tuple[str, str]]:
        """Call every (non-wrapper) implementation of ``hook`` on its own.

        Failures are logged and returned as ``(plugin name, message)``; they never stop the
        other implementations from being called.
        """
        errors = []
        for impl in reversed(getattr(self.pm.hook, hook).get_hookimpls()):
            if impl.hookwrapper or impl.wrapper:
                continue
            try:
                impl.function(**{k: v for k, v in kwargs.items() if k in impl.argnames})
            except Exception as exc:
                msg = f"plugin '{impl.plugin_name}': {hook} raised {type(exc).__name__}: {exc}"
                log.error(msg)
                errors.append((impl.plugin_name, msg))
        return errors

    def raised_in(self, hook: str, exc: BaseException) -> str:
        """The name of the plugin whose implementation of ``hook`` is deepest in the traceback
        of ``exc`` (``?`` if none is): who to blame when a hook call as a whole raised."""
        codes = {impl.function.__code__: impl.plugin_name for impl in getattr(self.pm.hook, hook).get_hookimpls()
                 if hasattr(impl.function, "__code__")}
        tb = exc.__traceback__
        found = "?"
        while tb is not None:
            found = codes.get(tb.tb_frame.f_code, found)
            tb = tb.tb_next
        return found


def new_manager() -> pluggy.PluginManager:
    """A plugin manager with skinframe's hook specifications."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    return pm


def _import(dotted: str, what: str) -> ModuleType:
    try:
        return importlib.import_module(dotted)
    except Exception as exc:  # a plugin's import error must name the plugin
        last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" at {last.filename}:{last.lineno}" if last else ""
        raise PluginError(f"plugin '{dotted}' ({what}): import failed: {type(exc).__name__}: {exc}{where}") from exc


def _register(plugins: Plugins, obj: object, info: PluginInfo) -> None:
    if plugins.pm.has_plugin(info.name) or plugins.pm.is_registered(obj):
        return
    try:
        plugins.pm.register(obj, name=info.name)
    except pluggy.PluginValidationError as exc:
        raise PluginError(f"plugin '{info.name}' ({info.source}): {exc}") from exc
    except ValueError as exc:
        raise PluginError(f"plugin '{info.name}' ({info.source}): {exc}") from exc
    plugins.info[info.name] = info


def autoload_enabled() -> bool:
    """False when :data:`DISABLE_AUTOLOAD_ENV` is set to anything but empty or ``0``."""
    return os.environ.get(DISABLE_AUTOLOAD_ENV, "") in ("", "0")


def load_plugins(layout_modules: Iterable[str] = (), *, extra: Iterable[tuple[str, object]] = (),
                 autoload: bool | None = None) -> Plugins:
    """Load every plugin and let each register its kinds.

    :param layout_modules: dotted module names from a layout's ``plugins:`` list.
    :param extra: ``(name, object)`` plugins given directly by a program (or a test).
    :param autoload: load entry points; default: unless :data:`DISABLE_AUTOLOAD_ENV` is set.
    :raises PluginError: naming the plugin that failed to import, validate or register.
    """
    plugins = Plugins(new_manager(), KindRegistry())
    for name in ESSENTIAL_PLUGINS:
        module, _, attr = name.partition(":")
        _register(plugins, getattr(_import(module, "essential"), attr)(), PluginInfo(name, "essential", __version__))
    for dotted in BUILTIN_PLUGINS:
        _register(plugins, _import(dotted, "builtin"), PluginInfo(dotted, "builtin", __version__))
    if autoload_enabled() if autoload is None else autoload:
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            dist = ep.dist.name if ep.dist else "?"
            version = ep.dist.version if ep.dist else ""
            try:
                obj = ep.load()
            except Exception as exc:  # one broken installed plugin must not break every layout
                reason = (f"plugin '{ep.name}' (entry point {ep.value} of the installed distribution {dist}) "
                          f"failed to import: {type(exc).__name__}: {exc}; its kinds are not available")
                if reason not in _WARNED:  # plugins are loaded more than once in a process (commands, layout)
                    _WARNED.add(reason)
                    log.warning("%s", reason)
                plugins.failed[ep.name] = reason
                continue
            _register(plugins, obj, PluginInfo(ep.name, f"entry point of {dist}", version))
    for dotted in layout_modules:
        _register(plugins, _import(dotted, "named in the layout"), PluginInfo(dotted, "layout", _version_of(dotted)))
    for name, obj in extra:
        _register(plugins, obj, PluginInfo(name, "api", ""))
    try:
        plugins.pm.check_pending()
    except pluggy.PluginValidationError as exc:
        name = plugins.name_of(exc.plugin)
        raise PluginError(f"plugin '{name}': {exc} (a misspelled hook? every hook is named skinframe_*)") from exc
    _register_kinds(plugins)
    return plugins


def _register_kinds(plugins: Plugins) -> None:
    for impl in plugins.pm.hook.skinframe_register_kinds.get_hookimpls():
        info = plugins.info.get(impl.plugin_name, PluginInfo(impl.plugin_name, "?", ""))
        plugins.registry.set_origin(info.name, info.version)
        try:
            impl.function(registry=plugins.registry)
        except PluginError:
            raise
        except Exception as exc:
            raise PluginError(f"plugin '{info.name}': skinframe_register_kinds failed: "
                              f"{type(exc).__name__}: {exc}") from exc
    plugins.registry.set_origin("<api>", "")


def _version_of(dotted: str) -> str:
    top = dotted.split(".")[0]
    try:
        return importlib.metadata.version(top)
    except importlib.metadata.PackageNotFoundError:
        module: Any = importlib.import_module(dotted)
        return str(getattr(module, "__version__", ""))
