"""YAML with source positions.

PyYAML's constructed objects forget where they came from. Layout errors must name
``file:line:column``, so we compose the node graph and convert it into small located
values ourselves: :class:`LMap`, :class:`LSeq` and :class:`LScalar`. Duplicate keys are
reported here (PyYAML silently keeps the last one).

Numbers are read as YAML 1.2 writes them: PyYAML follows YAML 1.1, where ``1e-3`` and
``1.0e308`` (no dot, or no sign in the exponent) are strings. A document is converted
within a budget of :data:`MAX_NODES` values, so that a few lines of aliases that expand
into billions (an "alias bomb") are refused at once instead of eating the machine.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import yaml

from skinframe.errors import ConfigError, ConfigIssue

_MERGE_TAG = "tag:yaml.org,2002:merge"
_BOOL_TAG = "tag:yaml.org,2002:bool"
_STR_TAG = "tag:yaml.org,2002:str"
_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"
# YAML 1.2's core schema numbers that YAML 1.1 (PyYAML) leaves as strings
_YAML12_INT = re.compile(r"[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+")
_YAML12_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")

MAX_NODES = 100_000
"""The most values one document may expand into (a layout of 500 patches has about 10 000)."""


@dataclass(frozen=True)
class Mark:
    """A position in a source file (1-based line and column)."""

    file: str
    line: int
    column: int


@dataclass
class LScalar:
    """A scalar with its constructed value, its raw text and its YAML tag."""

    value: Any
    raw: str
    tag: str
    mark: Mark

    @property
    def is_yaml11_bool(self) -> bool:
        """True if YAML resolved this scalar to a boolean from a word like ``off``/``yes``."""
        return self.tag == _BOOL_TAG


@dataclass
class LSeq:
    """A sequence of located nodes."""

    items: list["LNode"]
    mark: Mark


@dataclass
class LMap:
    """A mapping with string keys; ``key_marks`` gives where each key is written."""

    items: dict[str, "LNode"]
    mark: Mark
    key_marks: dict[str, Mark] = field(default_factory=dict)

    def key_mark(self, key: str) -> Mark:
        """Where ``key`` is written, or the mapping's own mark if it is not present."""
        return self.key_marks.get(key, self.mark)


LNode = Union[LScalar, LSeq, LMap]


def _mark(node: yaml.Node, file: str) -> Mark:
    m = node.start_mark
    return Mark(file, m.line + 1, m.column + 1)


def _yaml12_number(text: str) -> int | float | None:
    """``text`` as YAML 1.2's core schema reads it, if it is a number there."""
    if _YAML12_INT.fullmatch(text):
        return int(text[2:], 8) if text.startswith("0o") else int(text, 16) if text.startswith("0x") else int(text)
    if _YAML12_FLOAT.fullmatch(text):
        return float(text)
    return None


class _Converter:
    def __init__(self, file: str) -> None:
        self.file = file
        self.issues: list[ConfigIssue] = []
        self.nodes = 0
        self.too_big: Mark | None = None  # where the document went over MAX_NODES
        self._constructor = yaml.SafeLoader("")

    def issue(self, mark: Mark, message: str) -> None:
        self.issues.append(ConfigIssue(mark.file, mark.line, mark.column, "", message))

    def convert(self, node: yaml.Node, depth: int = 0) -> LNode:
        self.nodes += 1
        if self.nodes > MAX_NODES:  # over budget: convert nothing more (the caller refuses the document)
            if self.too_big is None:
                self.too_big = _mark(node, self.file)
            return LScalar(None, "", "tag:yaml.org,2002:null", self.too_big)
        if depth > 64:
            self.issue(_mark(node, self.file), "nesting deeper than 64 levels (a recursive alias?)")
            return LScalar(None, "", "tag:yaml.org,2002:null", _mark(node, self.file))
        if isinstance(node, yaml.MappingNode):
            return self._mapping(node, depth)
        if isinstance(node, yaml.SequenceNode):
            return LSeq([self.convert(n, depth + 1) for n in node.value], _mark(node, self.file))
        assert isinstance(node, yaml.ScalarNode)
        if node.tag == _STR_TAG and node.style is None:  # plain, resolved as a string by YAML 1.1
            number = _yaml12_number(node.value)
            if number is not None:
                return LScalar(number, str(node.value), _INT_TAG if isinstance(number, int) else _FLOAT_TAG,
                               _mark(node, self.file))
        try:
            value = self._constructor.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            reason = getattr(exc, "problem", None) or " ".join(str(exc).split())  # one line: the mark says where
            self.issue(_mark(node, self.file), f"cannot read value {node.value!r}: {reason}")
            value = node.value
        return LScalar(value, str(node.value), node.tag, _mark(node, self.file))

    def _mapping(self, node: yaml.MappingNode, depth: int) -> LMap:
        result = LMap({}, _mark(node, self.file))
        merged: list[tuple[str, LNode, Mark]] = []
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE_TAG:
                sources = value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
                for src in sources:
                    converted = self.convert(src, depth + 1)
                    if isinstance(converted, LMap):
                        merged.extend((k, v, converted.key_mark(k)) for k, v in converted.items.items())
                    else:
                        self.issue(_mark(src, self.file), "'<<' merges only mappings")
                continue
            key_mark = _mark(key_node, self.file)
            if not isinstance(key_node, yaml.ScalarNode):
                self.issue(key_mark, "a key must be a plain word, not a list or mapping")
                continue
            key = str(key_node.value)
            if key in result.items:
                first = result.key_marks[key]
                self.issue(key_mark, f"duplicate key '{key}' (first given at line {first.line})")
                continue
            result.items[key] = self.convert(value_node, depth + 1)
            result.key_marks[key] = key_mark
        for key, value, mark in merged:  # explicit keys win over merged ones
            if key not in result.items:
                result.items[key] = value
                result.key_marks[key] = mark
        return result


def read_source(path: str | Path, what: str) -> str:
    """The text of a YAML file (``what``: ``'layout'``, ``'scenario'``), or :class:`ConfigError`
    saying why it cannot be read: not there, not readable, not UTF-8 (with where)."""
    file = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(ConfigIssue(file, 1, 1, "", f"cannot read {what}: {exc.strerror or exc}")) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ConfigError(ConfigIssue(file, line, column, "", f"not UTF-8 text: byte 0x{data[exc.start]:02x} "
                                                              f"({exc.reason})")) from None


def load_located(text: str, file: str) -> LNode | None:
    """Parse YAML ``text`` into located nodes; ``None`` for an empty document.

    Raises :class:`ConfigError` for syntax errors, multiple documents and duplicate keys.
    """
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark else (1, 1)
        problem = " ".join((exc.problem or str(exc)).split())
        context = f" ({' '.join(exc.context.split())})" if exc.context else ""
        raise ConfigError(ConfigIssue(file, line, col, "", f"YAML syntax: {problem}{context}")) from None
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        col = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        raise ConfigError(ConfigIssue(file, line, col, "", f"character #x{exc.character:04x} is not allowed "
                                                           f"in YAML ({exc.reason})")) from None
    except yaml.YAMLError as exc:
        raise ConfigError(ConfigIssue(file, 1, 1, "", "YAML: " + " ".join(str(exc).split()))) from None
    except RecursionError:
        raise ConfigError(ConfigIssue(file, 1, 1, "", "YAML nested too deeply")) from None
    if node is None:
        return None
    converter = _Converter(file)
    located = converter.convert(node)
    if converter.too_big is not None:
        big = converter.too_big
        raise ConfigError(ConfigIssue(file, big.line, big.column, "", f"the document expands into more than "
                                      f"{MAX_NODES} values (aliases that repeat each other: an alias bomb?); "
                                      "refused"))
    if converter.issues:
        raise ConfigError(converter.issues)
    return located


def plain(node: LNode | None) -> Any:
    """Strip positions: the ordinary Python value of a located node."""
    if node is None:
        return None
    if isinstance(node, LScalar):
        return node.value
    if isinstance(node, LSeq):
        return [plain(n) for n in node.items]
    return {k: plain(v) for k, v in node.items.items()}
