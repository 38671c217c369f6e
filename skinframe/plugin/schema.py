"""Declarative option schemas: a kind's options, and the core's own layout sections.

The core's sections and every plugin kind's section are described with the same
:class:`Field` objects, so ``skinframe check`` validates plugin sections exactly like core
ones (:mod:`skinframe.config.validate`): every option read when the layout loads,
anything nobody read rejected with a "did you mean", every message located.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any, Callable, Mapping

__all__ = ["REQUIRED", "Field", "Schema", "describe", "suggest", "defaults"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""Sentinel default: the option must be given."""


@dataclass(frozen=True)
class Field:
    """One option of a section.

    ``type`` is one of ``float``, ``int``, ``str``, ``bool``, ``"section"`` (a nested
    mapping described by ``schema``), ``"list"`` (items described by ``item``), ``"map"``
    (free keys, values described by ``item``) or ``"any"`` (kept as plain data).
    ``parse`` may convert a scalar further and raises ``ValueError`` with the
    expectation when it cannot.
    """

    type: Any
    default: Any = REQUIRED
    doc: str = ""
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False
    choices: tuple[Any, ...] | None = None
    schema: Mapping[str, "Field"] | None = None
    item: "Field | None" = None
    parse: Callable[[Any], Any] | None = None
    nullable: bool = False

    @property
    def required(self) -> bool:
        return self.default is REQUIRED


Schema = Mapping[str, Field]


def describe(field: Field) -> str:
    """Human wording of what a field expects (used in messages and ``skinframe plugins``)."""
    names = {float: "a number", int: "a whole number", str: "a string", bool: "true or false",
             "section": "a mapping", "list": "a list", "map": "a mapping of names", "any": "a value"}
    text = names.get(field.type, str(field.type))
    if field.choices:
        text = "one of " + ", ".join(repr(c) for c in field.choices)
    if field.min is not None and field.max is not None and field.min_exclusive:
        text += f" > {field.min:g} and <= {field.max:g}"
    elif field.min is not None and field.max is not None:
        text += f" in {field.min:g}..{field.max:g}"
    elif field.min is not None:
        text += f" {'>' if field.min_exclusive else '>='} {field.min:g}"
    elif field.max is not None:
        text += f" <= {field.max:g}"
    return text


def suggest(word: str, candidates: list[str]) -> str:
    """A ``did you mean`` phrase for ``word`` among ``candidates``, or an empty string."""
    close = difflib.get_close_matches(word, candidates, n=1, cutoff=0.6)
    return f"did you mean '{close[0]}'?" if close else ""


def defaults(schema: Schema) -> dict[str, Any]:
    """The default values of a schema's optional fields (for building kinds in code)."""
    return {k: f.default for k, f in schema.items() if not f.required}
