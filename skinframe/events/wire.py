"""The JSON-line wire format of events, shared by the store, the endpoint, the client and the
``jsonl`` sink: one JSON object per line, ``kind`` first (``contact``, ``fault``, ``control``, ``lost``)."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from skinframe.records import ContactEvent, ControlEvent, Delivered, EventsLost, FaultEvent

__all__ = ["event_to_dict", "event_line", "event_from_dict"]

_KINDS: dict[str, type] = {"contact": ContactEvent, "fault": FaultEvent, "control": ControlEvent, "lost": EventsLost}
_FIELDS: dict[type, tuple[str, ...]] = {}
GEOMETRY_FIELDS = ("link", "position_m", "normal", "area_m2", "body_part")
"""A contact's place on the robot: on the wire only where the layout gives it."""
_VECTORS = ("position_m", "normal")


def event_to_dict(event: Delivered) -> dict[str, Any]:
    """A JSON-ready dict of an event, ``kind`` first."""
    names = _FIELDS.get(type(event))
    if names is None:
        names = _FIELDS[type(event)] = tuple(f.name for f in dataclasses.fields(event) if f.name != "kind")
    d: dict[str, Any] = {"kind": event.kind}
    for name in names:
        d[name] = getattr(event, name)
    if "patches" in d:
        d["patches"] = list(d["patches"])
    if type(event) is ContactEvent:
        for name in GEOMETRY_FIELDS:
            value = d[name]
            if value is None:
                del d[name]
            elif name in _VECTORS:
                d[name] = list(value)
    return d


_ENCODER = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False)


_string = json.encoder.encode_basestring  # the C escaper json.dumps itself uses (ensure_ascii=False)


def _number(x: float | None) -> str:
    """A number as json.dumps writes it (NaN and Infinity included), or null."""
    if x is None:
        return "null"
    if isinstance(x, int) and not isinstance(x, bool):
        return int.__repr__(x)
    if x != x:
        return "NaN"
    if x == math.inf:
        return "Infinity"
    if x == -math.inf:
        return "-Infinity"
    return float.__repr__(float(x))


_float_repr = float.__repr__
_STRINGS: dict[str, str] = {}


def _quoted(text: str) -> str:
    """``text`` as a JSON string (cached: patch names, phases and labels repeat)."""
    quoted = _STRINGS.get(text)
    if quoted is None:
        quoted = _string(text)
        if len(_STRINGS) < 10000:
            _STRINGS[text] = quoted
    return quoted


def event_line(event: Delivered) -> bytes:
    """An event as one JSON line (what the daemon streams and the store keeps).

    Contact events, the hot kind, are written by hand, byte for byte what
    ``json.dumps(event_to_dict(event), separators=(",", ":"), ensure_ascii=False)`` gives,
    in a third of its time; the other kinds go through ``json``.
    """
    if type(event) is ContactEvent:
        d = event.__dict__
        # finite floats (nearly every value) take the short way; the rest as json writes them
        t, o, en, pk, mn, ej, cf, w = [_float_repr(x) if x.__class__ is float and x - x == 0.0 else _number(x)
                                       for x in (d["t"], d["onset_s"], d["end_s"], d["peak_w"], d["mean_w"],
                                                 d["energy_j"], d["confidence"], d["wall_t"])]
        head = (f'{{"kind":"contact","patch":{_quoted(d["patch"])},"phase":{_quoted(d["phase"])},"t":{t},'
                f'"onset_s":{o},"end_s":{en},"peak_w":{pk},"mean_w":{mn},"energy_j":{ej},'
                f'"label":{_quoted(d["label"])},"confidence":{cf},"seq":{int(d["seq"])},'
                f'"run":{_quoted(d["run"])},"wall_t":{w}')
        if d["link"] is None and d["position_m"] is None and d["normal"] is None and d["area_m2"] is None \
                and d["body_part"] is None:
            return (head + "}\n").encode()
        return (head + _geometry_json(d) + "}\n").encode()
    return (_ENCODER.encode(event_to_dict(event)) + "\n").encode()


def _geometry_json(d: dict[str, Any]) -> str:
    """The geometry fields an event has, as ``,"key":value`` pairs (as json.dumps writes them)."""
    parts = []
    for name in GEOMETRY_FIELDS:
        value = d[name]
        if value is None:
            continue
        if name in _VECTORS:
            parts.append(f',"{name}":[{",".join(_number(x) for x in value)}]')
        elif isinstance(value, str):
            parts.append(f',"{name}":{_quoted(value)}')
        else:
            parts.append(f',"{name}":{_number(value)}')
    return "".join(parts)


_TEMPLATES: dict[type, tuple[dict[str, Any], frozenset[str], frozenset[str]]] = {}


def event_from_dict(d: dict[str, Any]) -> Delivered:
    """The event an :func:`event_to_dict` dict describes (unknown keys are ignored, so a
    newer daemon's extra fields do not break an older client)."""
    cls = _KINDS.get(d.get("kind", ""))
    if cls is None:
        raise ValueError(f"not an event: kind {d.get('kind')!r}")
    template = _TEMPLATES.get(cls)
    if template is None:
        fields = dataclasses.fields(cls)
        required = frozenset(f.name for f in fields if f.init and f.default is dataclasses.MISSING)
        template = _TEMPLATES[cls] = ({f.name: f.default for f in fields if f.default is not dataclasses.MISSING},
                                      frozenset(f.name for f in fields if f.init) | {"kind"}, required)
    defaults, names, required = template
    keys = d.keys()
    if not required <= keys:
        raise ValueError(f"{d['kind']} event without {', '.join(sorted(required - keys))}")
    # Built without __init__ (a frozen dataclass sets each field through object.__setattr__):
    # a client decodes thousands of these a second.
    event: Delivered = object.__new__(cls)
    values = event.__dict__
    values.update(defaults)
    if keys <= names:  # the usual case: exactly the fields this version knows ('kind' is its own)
        values.update(d)
    else:
        values.update((k, v) for k, v in d.items() if k in names)
    if "patches" in values:
        values["patches"] = tuple(values["patches"])
    elif values.get("position_m") is not None or values.get("normal") is not None:
        for name in _VECTORS:
            if values[name] is not None:
                values[name] = tuple(values[name])
    return event


