"""Writing tuned models into a layout, leaving the rest of its text as it was.

The models go into the layout's ``models:`` section as a named set (one entry per tuned
patch); each tuned patch gets ``model: <set>``. Nothing else changes: comments, order,
flow or block style and blank lines outside those spans stay byte for byte. The new
text is read back as a layout before it is written, and the file is replaced in one
step (a crash leaves the old file or the new one, never half of one).
"""

from __future__ import annotations

import difflib
import os
import tempfile
from dataclasses import fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Mapping

import yaml

from skinframe.errors import LayoutEditError
from skinframe.spec import Layout
from skinframe.thermal import MODEL_SETS, ModeParams, ThermalModel

FITTED = ("gain", "tau_s", "dead_time_s")
DECIMALS = {"gain": 4, "tau_s": 1, "dead_time_s": 1}


def patch_entries(layout: Layout, fitted: Mapping[str, Mapping[str, Mapping[str, float]]],
                  base: str) -> dict[str, dict[str, dict[str, float]]]:
    """Per tuned patch, its ``heat`` and ``cool`` entries for a set on ``base``: the fitted
    parameters, and every other parameter where the patch's current model differs from
    the base (so that what the fit does not touch stays what it was)."""
    current = {p.name: p.model for p in layout.patches()}
    out: dict[str, dict[str, dict[str, float]]] = {}
    for patch, modes in fitted.items():
        model: ThermalModel = current[patch]
        entry: dict[str, dict[str, float]] = {}
        for mode in ("heat", "cool"):
            was: ModeParams = getattr(model, mode)
            ref: ModeParams = getattr(MODEL_SETS[base], mode)
            values = {f.name: getattr(was, f.name) for f in fields(ModeParams)
                      if f.name not in FITTED and getattr(was, f.name) != getattr(ref, f.name)}
            values.update({k: round(v, DECIMALS[k]) for k, v in modes.get(mode, {}).items()})
            if values:
                entry[mode] = values
        out[patch] = entry
    return out


def models_block(set_name: str, base: str, entries: Mapping[str, Mapping[str, Mapping[str, float]]],
                 source: str, indent: str = "  ") -> str:
    """The text of one set under ``models:`` (indented by ``indent``)."""
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"{indent}{set_name}:  # skinframe tune, {stamp}, from {source}", f"{indent}  base: {base}",
             f"{indent}  patches:"]
    for patch, modes in entries.items():
        lines.append(f"{indent}    {patch}:")
        for mode, values in modes.items():
            inner = ", ".join(f"{k}: {_number(v)}" for k, v in values.items())
            lines.append(f"{indent}      {mode}: {{{inner}}}")
    return "\n".join(lines) + "\n"


def _number(v: float) -> str:
    return f"{v:g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.6g}"


def edit_layout(text: str, layout: Layout, set_name: str, base: str,
                entries: Mapping[str, Mapping[str, Mapping[str, float]]], source: str,
                observers: Mapping[str, Mapping[str, float]] | None = None) -> str:
    """The layout's text with the set written (replacing a set of that name) and each
    tuned patch naming it, and per loop in ``observers`` those options of its observer
    section set (added or replaced); raises :class:`LayoutEditError` where it cannot."""
    root = yaml.compose(text)
    if not isinstance(root, yaml.MappingNode):
        raise LayoutEditError("the layout is not a mapping")
    edits: list[tuple[int, int, str]] = []
    for loop, values in (observers or {}).items():
        edits += _observer_edits(text, root, layout, loop, values)
    models = _value(root, "models")
    if not entries:
        pass
    elif models is None:
        tail = "" if text.endswith("\n") else "\n"
        edits.append((len(text), len(text), f"{tail}models:\n" + models_block(set_name, base, entries, source)))
    else:
        if not isinstance(models, yaml.MappingNode) or models.flow_style:
            raise LayoutEditError(f"line {models.start_mark.line + 1}: 'models:' is not a block mapping; "
                                  "write it as one (a key per line) and run again")
        indent = " " * (models.value[0][0].start_mark.column if models.value else 2)
        old = _value(models, set_name)
        block = models_block(set_name, base, entries, source, indent)
        if old is not None:
            key = next(k for k, v in models.value if v is old)
            start = _line_start(text, key.start_mark.index)
            edits.append((start, _line_end(text, old.end_mark.index), block))
        else:
            end = _line_end(text, models.end_mark.index)
            edits.append((end, end, block if text[:end].endswith("\n") else "\n" + block))
    for patch in entries:
        edits.append(_model_edit(text, root, layout, patch, set_name))
    out = text
    for start, end, new in sorted(edits, key=lambda e: e[0], reverse=True):
        out = out[:start] + new + out[end:]
    return out


def _observer_edits(text: str, root: yaml.MappingNode, layout: Layout, loop: str,
                    values: Mapping[str, float]) -> list[tuple[int, int, str]]:
    """The edits that set ``values`` as options of ``loop``'s observer section: replaced
    where the key is there, added where not (into its flow mapping, as lines of its block
    mapping, or as a new ``observer:`` line naming the loop's default observer kind)."""
    loop_node = _value(_value(root, "loops"), loop)
    if not isinstance(loop_node, yaml.MappingNode) or loop_node.flow_style:
        raise LayoutEditError(f"loop '{loop}' is not a block mapping in the layout's text")
    own = [p.name for p in layout.loops[loop].patches if _value(_patch_node(root, layout, p.name), "observer")]
    if own:
        raise LayoutEditError(f"patch {', '.join(repr(n) for n in own)} of loop '{loop}' names its own observer: "
                              "the fitted network is for the loop's; set it there by hand from the report")
    kind = next(p.observer.kind for p in layout.loops[loop].patches if p.observer is not None)
    pairs = {k: f"{v:.4g}" for k, v in values.items()}  # four digits: the fits' standard errors are above 0.1 %
    node = _value(loop_node, "observer")
    if node is None:
        last_key, last_value = loop_node.value[-1]
        at = _line_start(text, last_key.start_mark.index) if last_key.value in ("branches", "patches") \
            else _line_end(text, last_value.end_mark.index)
        items = ", ".join(f"{k}: {v}" for k, v in pairs.items())
        return [(at, at, f"{' ' * last_key.start_mark.column}observer: {{kind: {kind}, {items}}}\n")]
    if not isinstance(node, yaml.MappingNode):
        raise LayoutEditError(f"line {node.start_mark.line + 1}: loop '{loop}''s observer is not a mapping")
    edits = []
    for key, new in list(pairs.items()):
        old = _value(node, key)
        if old is not None:
            edits.append((old.start_mark.index, old.end_mark.index, new))
            del pairs[key]
    if not pairs:
        return edits
    if node.flow_style:
        close = text.rfind("}", node.start_mark.index, node.end_mark.index)
        edits.append((close, close, "".join(f", {k}: {v}" for k, v in pairs.items())))
    else:
        last_key, last_value = node.value[-1]
        at = _line_end(text, last_value.end_mark.index)
        indent = " " * last_key.start_mark.column
        edits.append((at, at, "".join(f"{indent}{k}: {v}\n" for k, v in pairs.items())))
    return edits


def _value(node: yaml.Node | None, key: str) -> yaml.Node | None:
    if not isinstance(node, yaml.MappingNode):
        return None
    for k, v in node.value:
        if isinstance(k, yaml.ScalarNode) and k.value == key:
            return v
    return None


def _line_start(text: str, index: int) -> int:
    return text.rfind("\n", 0, index) + 1


def _line_end(text: str, index: int) -> int:
    """The start of the line after the one ``index`` ends on (a node's end mark may sit at
    the next line's start already)."""
    if index > 0 and text[index - 1] == "\n":
        return index
    nl = text.find("\n", index)
    return len(text) if nl < 0 else nl + 1


def _patch_node(root: yaml.MappingNode, layout: Layout, patch: str) -> yaml.MappingNode:
    """The mapping node of ``patch`` in the layout's text."""
    spec = next(p for p in layout.patches() if p.name == patch)
    loop_node = _value(_value(root, "loops"), spec.loop)
    branches = _value(loop_node, "branches")
    if branches is not None:
        patches, at = _value(branches.value[spec.branch], "patches"), spec.position
    else:
        patches, at = _value(loop_node, "patches"), spec.branch
    if patches is None or not isinstance(patches.value[at], yaml.MappingNode):
        raise LayoutEditError(f"patch '{patch}' is not a mapping in the layout's text")
    return patches.value[at]


def _model_edit(text: str, root: yaml.MappingNode, layout: Layout, patch: str, set_name: str) -> tuple[int, int, str]:
    """The edit that makes ``patch`` name the set: its ``model:`` value replaced, or a
    ``model:`` key added (in its flow mapping, or as a line of its block mapping)."""
    node = _patch_node(root, layout, patch)
    old = _value(node, "model")
    if old is not None:
        if not isinstance(old, yaml.ScalarNode):
            raise LayoutEditError(f"line {old.start_mark.line + 1}: patch '{patch}' has a model mapping; "
                                  f"replace it by 'model: {set_name}' by hand, or remove it and run again")
        return old.start_mark.index, old.end_mark.index, set_name
    if node.flow_style:
        close = text.rfind("}", node.start_mark.index, node.end_mark.index)
        return close, close, f", model: {set_name}"
    last_key, last_value = node.value[-1]
    at = _line_end(text, last_value.end_mark.index)
    indent = " " * last_key.start_mark.column
    return at, at, f"{indent}model: {set_name}\n"


def unified_diff(old: str, new: str, path: str) -> str:
    """What the write changes, as a unified diff."""
    return "".join(difflib.unified_diff(old.splitlines(keepends=True), new.splitlines(keepends=True),
                                        fromfile=f"{path} (now)", tofile=f"{path} (tuned)"))


def replace_file(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` in one step (a temporary file beside it, then a rename),
    keeping the file's permissions."""
    mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
