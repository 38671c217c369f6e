"""The layers stay layers: every import of the framework and the built-in plugins points
down (docs/architecture.md), the facades name what they promise, and the top level of the
repository is what the design fixes."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import pytest

from tests.helpers.common import REPO

LAYERS: dict[str, float] = {
    "skinframe._lazy": 0, "skinframe.errors": 0, "skinframe.arrays": 0, "skinframe.locks": 0.05, "skinframe.thermal": 0.1,
    "skinframe.spec": 0.2, "skinframe.records": 0.3,
    "skinframe.readings": 0.4,
    "skinframe.events": 1,
    "skinframe.plugin": 2,
    "skinframe.config": 3, "skinframe.safety": 3,
    "skinframe.engine": 4,
    "skinframe.service": 5, "skinframe.tune": 5,
    "skinframe.cli": 6,
    "skinframe_plugins": 6,
    "skinframe.lab": 7,
}
"""Each module may import its own layer and those below. Siblings of one rank (config and
safety; the cli and the built-in plugins) may not import each other."""

DEPRECATED = ("skinframe.session", "skinframe.interfaces", "skinframe.schema", "skinframe.types")


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "plugins":
        parts[0] = "skinframe_plugins"
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _layer(module: str) -> str | None:
    best = None
    for name in LAYERS:
        if (module == name or module.startswith(name + ".")) and (best is None or len(name) > len(best)):
            best = name
    return best


def _runtime_imports(path: Path, module: str) -> list[tuple[int, str]]:
    """Every module this file imports at run time (imports under ``if TYPE_CHECKING:`` are
    type-level only and left out), with its line."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    type_only: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            type_only |= {id(n) for child in node.body for n in ast.walk(child)}
    found = []
    for node in ast.walk(tree):
        if id(node) in type_only:
            continue
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names]
    return found


def _sources() -> list[Path]:
    files = sorted((REPO / "skinframe").rglob("*.py")) + sorted((REPO / "plugins").rglob("*.py"))
    return [f for f in files if _module_name(f) not in DEPRECATED]


def violations(path: Path, module: str) -> list[str]:
    """The imports of ``path`` (the module ``module``) that point up or sideways."""
    own = _layer(module)
    if own is None:  # the package roots (skinframe/__init__.py: the facade, imports lazily)
        return []
    wrong = []
    for line, target in _runtime_imports(path, module):
        other = _layer(target)
        if other is not None and other != own and LAYERS[other] >= LAYERS[own]:
            wrong.append(f"{path.name}:{line}: {own} imports {target} ({other})")
    return wrong


def test_every_import_points_down_the_layers():
    wrong = [v for path in _sources() for v in violations(path, _module_name(path))]
    assert not wrong, "imports against the layers:\n" + "\n".join(wrong)


def test_imports_up_or_sideways_are_found(tmp_path):
    source = tmp_path / "example.py"
    source.write_text("from __future__ import annotations\nfrom typing import TYPE_CHECKING\n"
                      "import numpy\nfrom skinframe.records import LoopState\n"
                      "from skinframe.service.daemon import Daemon\n"
                      "if TYPE_CHECKING:\n    from skinframe.cli.main import main\n")
    assert violations(source, "skinframe.engine.example") == [
        "example.py:5: skinframe.engine imports skinframe.service.daemon (skinframe.service)",
        "example.py:5: skinframe.engine imports skinframe.service.daemon.Daemon (skinframe.service)"]
    source.write_text("from skinframe.safety.guard import SafetyGuard\n")
    assert violations(source, "skinframe.config.example")  # siblings of one rank
    source.write_text("from skinframe.lab.examples import CONFIGS\n")
    assert violations(source, "skinframe_plugins.sim.example")


def test_the_facades_name_what_they_promise():
    import skinframe
    import skinframe.plugin
    for name in skinframe.__all__:
        assert getattr(skinframe, name) is not None, name
    for name in ("load_layout", "parse_layout", "Skin", "SimulatedClock", "RealTimeClock", "ContactEvent",
                 "FaultEvent", "EventsLost", "Client", "hookimpl", "SkinframeError", "ConfigError"):
        assert name in skinframe.__all__, name
    for name in skinframe.plugin.__all__:
        assert getattr(skinframe.plugin, name) is not None, name
    for name in ("hookimpl", "Field", "Device", "SensorSource", "LoopActuator", "Controller", "Observer", "Sink",
                 "KindRegistry", "LoopState", "LoopCommand", "SkinView"):
        assert name in skinframe.plugin.__all__, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        skinframe.nope  # noqa: B018


def test_every_error_derives_from_skinframe_error():
    from skinframe import errors
    classes = [v for v in vars(errors).values() if isinstance(v, type) and issubclass(v, Exception)]
    assert len(classes) >= 12
    assert all(issubclass(c, errors.SkinframeError) for c in classes)
    for path in _sources():  # and no error class is defined anywhere else
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and path.name != "errors.py":
                bases = {ast.unparse(b) for b in node.bases}
                assert not bases & {"Exception", "ValueError", "SkinframeError", "BoardError", "RuntimeError"}, \
                    f"{path.relative_to(REPO)}: {node.name} belongs in skinframe/errors.py"


@pytest.mark.parametrize("old", DEPRECATED)
def test_the_old_import_paths_work_and_warn(old):
    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = __import__(old, fromlist=["*"])
    assert any(issubclass(w.category, DeprecationWarning) and old in str(w.message) for w in caught)
    assert module.__all__ and all(hasattr(module, name) for name in module.__all__)


def test_the_old_config_path_still_loads_a_layout():
    from skinframe.config import load_layout
    assert load_layout(REPO / "configs" / "paper.yaml").skin == "paper"


def test_the_top_level_is_the_one_the_design_fixes():
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    top = {line.split("/")[0] for line in tracked.splitlines() if line}
    assert top <= {"pyproject.toml", "skinframe", "plugins", "configs", "tests", "README.md", "docs", ".ci",
                   ".gitignore"}, top


def test_pyproject_lists_every_package_of_the_tree():
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    dirs = {v: k for k, v in config["package-dir"].items()}
    found = set()
    for top in ("skinframe", "plugins", "configs"):
        for init in (REPO / top).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO)
            name = dirs.get(rel.parts[0], rel.parts[0])
            found.add(".".join([name, *rel.parts[1:]]))
    assert found == listed, f"missing: {sorted(found - listed)}, not there: {sorted(listed - found)}"


def test_help_and_check_import_no_plugin_implementation():
    code = ("import sys; from skinframe.cli.main import main\n"
            "try: main(['check', 'configs/forearm.yaml'])\nexcept SystemExit: pass\n"
            "heavy = [m for m in ('scipy.signal', 'cantools', 'can', 'serial', 'qpsolvers') if m in sys.modules]\n"
            "print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
