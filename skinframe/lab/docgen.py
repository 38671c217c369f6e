"""The reference pages of ``docs/reference/``, generated from the code.

- ``layout.md``: every key of the layout's own sections, with type, range, default and unit;
- ``kinds/<kind>.md``: each built-in kind's options (between the markers; the prose
  above them is written by hand and kept);
- ``hooks.md``: every hook with its signature and docstring;
- ``cli.md``: every command with its options.

``python -m skinframe.lab.docgen`` writes them; ``--check`` only says which are stale
(``tests/test_docs.py`` fails then).
"""

from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path
from typing import Iterable, Mapping

from skinframe.config import sections
from skinframe.plugin import hookspecs
from skinframe.plugin.manager import load_plugins
from skinframe.plugin.registry import Kind
from skinframe.plugin.schema import REQUIRED, Field, Schema

BEGIN = "<!-- generated from the code: python -m skinframe.lab.docgen -->"
END = "<!-- end of the generated part -->"

UNITS = {"_s": "s", "_c": "degC", "_w": "W", "_j": "J", "_ml_min": "mL/min", "_hz": "Hz", "_k_w": "K/W",
         "_j_k": "J/K", "_w_k": "W/K", "_c_s": "degC/s", "_c_h": "degC/h", "_pct": "%", "_mb": "MB", "_per_h": "1/h"}

LAYOUT_SECTIONS: tuple[tuple[str, str, Schema], ...] = (
    ("top level", "", sections.TOP),
    ("loops.NAME", "loops.NAME.", sections.LOOP),
    ("loops.NAME.peltier", "peltier.", sections.PELTIER),
    ("loops.NAME.pump", "pump.", sections.PUMP),
    ("loops.NAME.branches[i]", "branches[i].", sections.BRANCH),
    ("patches[i] (of a loop or a branch)", "patches[i].", sections.PATCH),
    ("patches[i].sensors", "sensors.", sections.PATCH_SENSORS),
    ("model (of a loop or a patch)", "model.", sections.MODEL),
    ("models.NAME (a named set of the layout's own)", "models.NAME.", sections.MODEL_SET),
    ("controller (of a loop), besides its kind's options", "controller.", sections.CONTROLLER_COMMON),
    ("safety", "safety.", sections.SAFETY),
)


def unit_of(name: str) -> str:
    """The unit a key's name carries (the longest suffix that names one), or ``-``."""
    for suffix in sorted(UNITS, key=len, reverse=True):
        if name.endswith(suffix):
            return UNITS[suffix]
    return "-"


def _type(field: Field) -> str:
    if isinstance(field.type, type):
        return field.type.__name__
    return str(field.type)


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e12 else f"{x:g}"


def _range(field: Field) -> str:
    if field.choices:
        return ", ".join(f"`{c}`" for c in field.choices)
    low = "" if field.min is None else f"{'>' if field.min_exclusive else '>='} {_number(field.min)}"
    high = "" if field.max is None else f"<= {_number(field.max)}"
    return " and ".join(x for x in (low, high) if x) or "-"


def _default(field: Field) -> str:
    if field.default is REQUIRED:
        return "required"
    if field.type == "section" and field.default in ({}, None) and field.schema:
        return "(section)"
    return f"`{field.default!r}`" if field.default is not None else "none"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def options_table(schema: Schema, prefix: str = "") -> list[str]:
    """A Markdown table of a schema: key, type, range, default, unit, meaning (nested
    sections flattened with dotted keys)."""
    rows = ["| key | type | range | default | unit | meaning |", "|---|---|---|---|---|---|"]

    def add(fields: Mapping[str, Field], path: str) -> None:
        for name, field in fields.items():
            rows.append(f"| `{path}{name}` | {_type(field)} | {_cell(_range(field))} | {_cell(_default(field))} "
                        f"| {unit_of(name)} | {_cell(field.doc) or '-'} |")
            if field.type == "section" and field.schema:
                add(field.schema, f"{path}{name}.")
    add(schema, prefix)
    return rows


def layout_page() -> str:
    """``docs/reference/layout.md``."""
    lines = ["# Layout reference", "",
             "Every key of the layout's own sections. Units are in the key names (`_s` seconds, `_c` degC, "
             "`_w` watts, `_ml_min` mL/min); a device, controller, observer or sink section takes its kind's "
             "options besides `kind` (see [kinds](kinds/)). The guide is [layouts](../guide/layouts.md).", ""]
    for title, _, schema in LAYOUT_SECTIONS:
        lines += [f"## {title}", "", *options_table(schema), ""]
    return "\n".join(lines)


def kind_block(kind: Kind) -> str:
    """The generated part of a kind's page: what it is and every option."""
    lines = [BEGIN, "", f"**{kind.label}** kind `{kind.name}`, from plugin `{kind.plugin}` "
             f"(implemented in `{kind.module}`).", ""]
    if kind.category == "device":
        lines += [f"Channels 0..{kind.channels - 1}" + (f", valves 0..{kind.valves - 1}" if kind.valves else "")
                  + (", simulated (may run faster than real time)" if kind.simulated else "") + ".", ""]
    lines += ["## Options", ""]
    lines += options_table(kind.schema) if kind.schema else ["This kind has no options."]
    return "\n".join(lines + ["", END])


def kind_page(kind: Kind, existing: str | None) -> str:
    """A kind's page: the hand-written text kept, the generated part brought up to date."""
    block = kind_block(kind)
    if existing and BEGIN in existing and END in existing:
        head, rest = existing.split(BEGIN, 1)
        return head + block + rest.split(END, 1)[1]
    return f"# `{kind.name}`\n\n{kind.doc}\n\n{block}\n"


def hook_signature(name: str) -> str:
    """``skinframe_tick(skin, tick)``: a hook's name and parameters."""
    fn = getattr(hookspecs, name)
    return f"{name}({', '.join(inspect.signature(fn).parameters)})"


def hook_names() -> list[str]:
    """Every hook specification, in the order of the hookspecs module (by phase)."""
    return [name for name, fn in vars(hookspecs).items() if name.startswith("skinframe_") and callable(fn)]


def hooks_page() -> str:
    """``docs/reference/hooks.md``."""
    lines = ["# Hook reference", "", "Every hook a plugin may implement (`@skinframe.plugin.hookimpl`), in the "
             "order of a run. The guide is [writing a plugin](../guide/writing-a-plugin.md).", ""]
    for name in hook_names():
        fn = getattr(hookspecs, name)
        opts = getattr(fn, "skinframe_spec", {}) or {}
        lines += [f"## `{hook_signature(name)}`", ""]
        if opts.get("firstresult"):
            lines += ["*firstresult*: the first implementation that returns something other than `None` wins.", ""]
        lines += [inspect.getdoc(fn) or "", ""]
    return "\n".join(lines)


def _actions(parser: argparse.ArgumentParser) -> Iterable[argparse.Action]:
    return (a for a in parser._actions if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)))


def _usage_of(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    names = ", ".join(action.option_strings)
    takes = action.nargs != 0
    return f"`{names}" + (f" {action.metavar or action.dest.upper()}`" if takes else "`")


def commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommands of the ``skinframe`` parser, by name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def cli_page(parser: argparse.ArgumentParser) -> str:
    """``docs/reference/cli.md``."""
    helps = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
    lines = ["# Command-line reference", "", "Every `skinframe` command and its options (`skinframe COMMAND --help` "
             "says the same). The guide is [the command line](../guide/command-line.md).", "",
             "## `skinframe`", "", "| option | meaning |", "|---|---|"]
    lines += [f"| {_usage_of(a)} | {_cell(a.help or '-')} |" for a in _actions(parser)]
    for name, sub in commands(parser).items():
        lines += ["", f"## `skinframe {name}`", "", helps.get(name) or "", "", "| argument | meaning |", "|---|---|"]
        lines += [f"| {_usage_of(a)} | {_cell(str(a.help or '-'))} |" for a in _actions(sub)
                  if a.dest not in ("verbose", "log_format")]
    return "\n".join(lines) + "\n"


def pages(docs: Path) -> dict[Path, str]:
    """Every generated page under ``docs``, with the text it should have."""
    from skinframe.cli.main import build_parser
    plugins = load_plugins(autoload=False)
    reference = docs / "reference"
    out = {reference / "layout.md": layout_page(), reference / "hooks.md": hooks_page(),
           reference / "cli.md": cli_page(build_parser(plugins))}
    for kind in plugins.registry:
        if kind.plugin.startswith("skinframe_plugins."):
            path = reference / "kinds" / f"{kind.name}.md"
            out[path] = kind_page(kind, path.read_text(encoding="utf-8") if path.exists() else None)
    return out


def main(argv: list[str] | None = None) -> int:
    """Write the generated pages (``--check``: only list the stale ones; exit 1 if any)."""
    parser = argparse.ArgumentParser(prog="python -m skinframe.lab.docgen", description=__doc__)
    parser.add_argument("--docs", type=Path, default=Path("docs"), help="the docs folder (default: ./docs)")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a page is stale")
    args = parser.parse_args(argv)
    stale = [path for path, text in pages(args.docs).items()
             if not path.exists() or path.read_text(encoding="utf-8") != text]
    if args.check:
        for path in stale:
            print(f"stale: {path} (run python -m skinframe.lab.docgen)")
        return 1 if stale else 0
    for path, text in pages(args.docs).items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    print(f"{len(stale)} page(s) written under {args.docs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
