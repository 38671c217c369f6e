"""The docs say what the code does: the generated reference is up to date, every hook, kind
and command is documented, the docs' code runs and their layouts validate, and no file of
the project points outside the repository."""

from __future__ import annotations

import inspect
import re
import subprocess
from pathlib import Path

import pytest

from skinframe.lab import docgen
from skinframe.plugin import hookspecs
from skinframe.plugin.manager import load_plugins
from tests.helpers.common import ONE_PATCH, REPO

DOCS = REPO / "docs"
PAGES = sorted(DOCS.rglob("*.md")) + [REPO / "README.md"]
FENCE = re.compile(r"^```([^\n]*)\n(.*?)^```", re.S | re.M)


def blocks(info: str) -> list[tuple[Path, str]]:
    """Every fenced block of the docs whose info string is exactly ``info``."""
    return [(page, body) for page in PAGES for lang, body in FENCE.findall(page.read_text(encoding="utf-8"))
            if lang.strip() == info]


def test_the_generated_reference_is_up_to_date():
    stale = [str(path.relative_to(REPO)) for path, text in docgen.pages(DOCS).items()
             if not path.exists() or path.read_text(encoding="utf-8") != text]
    assert not stale, f"stale: {stale}; run python -m skinframe.lab.docgen"


def test_a_stale_page_is_found(tmp_path):
    docs = tmp_path / "docs"
    assert docgen.main(["--docs", str(docs)]) == 0
    assert docgen.main(["--docs", str(docs), "--check"]) == 0
    (docs / "reference" / "hooks.md").write_text("# Hooks\n")
    assert docgen.main(["--docs", str(docs), "--check"]) == 1


def test_every_hook_is_documented_with_its_signature():
    page = (DOCS / "reference" / "hooks.md").read_text(encoding="utf-8")
    names = docgen.hook_names()
    assert "skinframe_tick" in names and len(names) >= 9
    for name in names:
        func = getattr(hookspecs, name)
        assert f"## `{name}({', '.join(inspect.signature(func).parameters)})`" in page, name
        assert func.__doc__ and ":returns:" in func.__doc__, f"{name}: its docstring says what it returns"


def test_every_kind_has_a_page_listing_each_option():
    for kind in load_plugins(autoload=False).registry:
        page = DOCS / "reference" / "kinds" / f"{kind.name}.md"
        assert page.exists(), f"kind '{kind.name}' has no page"
        text = page.read_text(encoding="utf-8")
        prose = text.split(docgen.BEGIN)[0]
        assert len(prose.split("\n", 2)[-1].strip()) > 40, f"{page.name}: no hand-written text above the options"
        for option in kind.schema:
            assert f"| `{option}` |" in text, f"{page.name}: option {option}"


def test_every_command_is_in_the_command_reference():
    from skinframe.cli.main import build_parser
    page = (DOCS / "reference" / "cli.md").read_text(encoding="utf-8")
    names = docgen.commands(build_parser())
    assert {"run", "check", "events", "bench", "emulate", "dbc"} <= set(names)
    for name in names:
        assert f"## `skinframe {name}`" in page, name


@pytest.mark.parametrize("page, code", blocks("python"), ids=lambda x: x.name if isinstance(x, Path) else "")
def test_every_python_block_of_the_docs_runs(page, code, tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    exec(compile(code, f"{page.relative_to(REPO)}", "exec"), {"__name__": "docs_example"})


def test_the_plugin_guides_example_works_from_a_layout(tmp_path, monkeypatch):
    code = next(body for page, body in blocks("python") if page.name == "writing-a-plugin.md")
    assert len(code.strip().splitlines()) <= 22
    (tmp_path / "readme_lab.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    layout = tmp_path / "l.yaml"
    layout.write_text(ONE_PATCH.replace("tick_s: 0.1\n", "tick_s: 0.1\nplugins: [readme_lab]\n").replace(
        "kind: bangbang, period_s: 1.0", "kind: hold, setpoint_c: 32"))
    import skinframe
    skin = skinframe.Skin(skinframe.load_layout(layout))
    setpoints = []
    skin.run(300.0, on_tick=lambda info: setpoints.append(skin.loops[0].command.peltier_setpoint_c))
    assert setpoints[-1] == 32.0 and not skin.guard.trips
    assert skin.loops[0].state.controlled_c[0] > 24.0


@pytest.mark.parametrize("page, text", [b for b in blocks("yaml") if b[1].startswith("skin:")],
                         ids=lambda x: x.name if isinstance(x, Path) else "")
def test_every_layout_in_the_docs_validates(page, text, tmp_path, monkeypatch):
    from skinframe import load_layout
    (tmp_path / "my_lab").mkdir()  # the plugin guide's example, as the layouts name it
    (tmp_path / "my_lab" / "__init__.py").write_text("")
    (tmp_path / "my_lab" / "skin.py").write_text(
        next(body for page, body in blocks("python") if page.name == "writing-a-plugin.md"))
    monkeypatch.syspath_prepend(str(tmp_path))
    path = tmp_path / "layout.yaml"
    path.write_text(text)
    assert load_layout(path).loops, page


def test_every_file_the_docs_name_exists():
    named = re.compile(r"`((?:skinframe|plugins|tests|configs|docs)/[\w./-]+\.(?:py|md|yaml|dbc|service))`")
    missing = [f"{page.relative_to(REPO)}: {path}" for page in PAGES
               for path in named.findall(page.read_text(encoding="utf-8")) if not (REPO / path).exists()]
    assert not missing, missing


def test_every_relative_link_of_the_docs_resolves():
    link = re.compile(r"\]\(([^)#:]+)(?:#[^)]*)?\)")
    broken = [f"{page.relative_to(REPO)}: {target}" for page in PAGES
              for target in link.findall(page.read_text(encoding="utf-8")) if not (page.parent / target).exists()]
    assert not broken, broken


def test_the_readme_is_short_and_maps_the_docs():
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert len(readme.encode()) < 6000
    for page in ("guide/layouts.md", "guide/writing-a-plugin.md", "architecture.md", "protocol.md", "benchmarks.md"):
        assert f"docs/{page}" in readme, page


def test_no_file_of_the_project_cites_a_document_outside_the_repository():
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    outside = re.compile(r"DESIGN\.md|PROTOCOL\.md|REDESIGN\.md|\.\./shared|shared/repro")
    citing = [path for path in tracked.split() if (REPO / path).is_file() and path != "tests/test_docs.py"
              and outside.search((REPO / path).read_text(encoding="utf-8", errors="replace"))]
    assert not citing, citing
