"""Validation of located YAML against schemas of :class:`~skinframe.plugin.schema.Field`:
every problem collected as a :class:`~skinframe.errors.ConfigIssue` at its file:line:column,
unknown keys with a did-you-mean suggestion."""

from __future__ import annotations

import math
from typing import Any

from skinframe.errors import ConfigIssue
from skinframe.plugin.schema import Field, Schema, describe, suggest

from .yamlsrc import LMap, LNode, LScalar, LSeq, Mark


class Validator:
    """Collects every issue of one file while sections are read against schemas."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.issues: list[ConfigIssue] = []
        self.marks: dict[str, Mark] = {}

    def mark_of(self, path: str) -> Mark | None:
        """Where the value at ``path`` was written (for cross-reference errors)."""
        return self.marks.get(path)

    def error(self, mark: Mark | None, path: str, message: str) -> None:
        line, col = (mark.line, mark.column) if mark else (1, 1)
        self.issues.append(ConfigIssue(self.file, line, col, path, message))

    def section(self, node: LNode | None, schema: Schema, path: str, *, what: str = "section",
                allow_extra: bool = False) -> dict[str, Any] | None:
        """Read the mapping ``node`` against ``schema``; ``None`` if it is not a mapping.

        Missing optional fields take their defaults; unknown keys are errors unless
        ``allow_extra`` (then they are left for the caller, who must read them).
        """
        if node is None:
            node = LMap({}, Mark(self.file, 1, 1))
        self.marks.setdefault(path, node.mark)
        if not isinstance(node, LMap):
            self.error(node.mark, path, f"must be a mapping (got {_shown(node)}; expected a {what} of keys)")
            return None
        out: dict[str, Any] = {}
        suggested: set[str] = set()
        for key, child in node.items.items():
            sub = _join(path, key)
            if key not in schema:
                if allow_extra:
                    continue
                hint = suggest(key, [k for k in schema if k not in node.items])
                if hint:
                    suggested.add(hint.split("'")[1])
                expected = ", ".join(schema) if schema else "no keys here"
                self.error(node.key_mark(key), sub,
                           f"unknown key{' (' + hint + ')' if hint else ''} (expected one of: {expected})")
                continue
            out[key] = self.value(child, schema[key], sub)
        for key, field in schema.items():
            if key in node.items:
                continue
            if field.required:
                if key not in suggested:  # a misspelling of it was reported already
                    self.error(node.mark, _join(path, key), f"missing (expected {describe(field)})")
                out[key] = None
            else:
                out[key] = field.default
        return out

    def value(self, node: LNode, field: Field, path: str) -> Any:
        """Read one value against ``field``; on error records it and returns ``None``."""
        self.marks[path] = node.mark
        if isinstance(node, LScalar) and node.value is None and (field.nullable or field.type == "any"):
            return None
        if field.type == "any":
            from skinframe.config.yamlsrc import plain
            return plain(node)
        if field.type == "section":
            return self.section(node, field.schema or {}, path)
        if field.type in ("list", "map"):
            return self._collection(node, field, path)
        if not isinstance(node, LScalar):
            self.error(node.mark, path, f"must be a single value (got {_shown(node)}; expected {describe(field)})")
            return None
        return self._scalar(node, field, path)

    def _collection(self, node: LNode, field: Field, path: str) -> Any:
        assert field.item is not None
        if field.type == "list":
            if not isinstance(node, LSeq):
                self.error(node.mark, path, f"must be a list (got {_shown(node)}; expected a list)")
                return None
            return tuple(self.value(n, field.item, f"{path}[{i}]") for i, n in enumerate(node.items))
        if not isinstance(node, LMap):
            self.error(node.mark, path, f"must be a mapping (got {_shown(node)}; expected a mapping of names)")
            return None
        return {k: self.value(v, field.item, _join(path, k)) for k, v in node.items.items()}

    def _scalar(self, node: LScalar, field: Field, path: str) -> Any:
        value = node.value
        kind = field.type
        if kind in (float, int) and node.is_yaml11_bool:
            self.error(node.mark, path, f"'{node.raw}' is a YAML boolean, not a number "
                                        f"(got {node.raw}; expected {describe(field)})")
            return None
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                return self._bad(node, field, path)
            value = float(value)
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                else:
                    return self._bad(node, field, path)
        elif kind is bool:
            if not isinstance(value, bool):
                return self._bad(node, field, path)
        elif kind is str:
            if isinstance(value, (dict, list)) or value is None:
                return self._bad(node, field, path)
            if not isinstance(value, str):
                value = node.raw
        if field.choices is not None and value not in field.choices:
            hint = suggest(str(value), [str(c) for c in field.choices])
            self.error(node.mark, path, f"not allowed{' (' + hint + ')' if hint else ''} "
                                        f"(got {node.raw!r}; expected {describe(field)})")
            return None
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            low_bad = field.min is not None and (value <= field.min if field.min_exclusive else value < field.min)
            high_bad = field.max is not None and value > field.max
            if low_bad or high_bad:
                self.error(node.mark, path, f"out of range (got {node.raw}; expected {describe(field)})")
                return None
        if field.parse is not None:
            try:
                return field.parse(value)
            except ValueError as exc:
                self.error(node.mark, path, f"invalid (got {node.raw!r}; expected {exc})")
                return None
        return value

    def _bad(self, node: LScalar, field: Field, path: str) -> None:
        self.error(node.mark, path, f"wrong type (got {_shown(node)}; expected {describe(field)})")
        return None


def _shown(node: LNode) -> str:
    if isinstance(node, LMap):
        return "a mapping"
    if isinstance(node, LSeq):
        return "a list"
    if node.value is None:
        return "nothing"
    return repr(node.raw) if isinstance(node.value, str) else node.raw


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


