"""Contact events in the terms of robotics middleware: ROS's ``tactile_msgs/TactileContact``
and iCub's ``skinContact`` (docs/guide/across-hosts.md has the field-by-field mapping).

A thermal skin senses where and how much heat a touch exchanges, not force: the wrench is
zero, and the heat flow travels in the extra fields each converter says. The geometry comes
from the layout (a patch's ``geometry``); a field the layout does not give is None here.
"""

from __future__ import annotations

import math
from typing import Any

from skinframe.records import ContactEvent

__all__ = ["tactile_contact", "icub_skin_contact"]

_ZERO = {"x": 0.0, "y": 0.0, "z": 0.0}


def _stamp(t: float) -> dict[str, int]:
    sec = math.floor(t)
    return {"sec": int(sec), "nanosec": min(int(round((t - sec) * 1e9)), 999_999_999)}


def _xyz(v: tuple[float, float, float] | None) -> dict[str, float] | None:
    return None if v is None else {"x": v[0], "y": v[1], "z": v[2]}


def tactile_contact(event: ContactEvent, msg: Any = None, *, stamp_s: float | None = None,
                    name: str | None = None) -> Any:
    """``event`` as a ``tactile_msgs/msg/TactileContact``.

    Without ``msg``, a dict of the message's fields (``header`` with ``frame_id`` and
    ``stamp``, ``name``, ``position``, ``normal``, ``wrench``). With ``msg`` (an instance
    of the ROS message class, from a user's own node), its fields are set and it is returned,
    so no ROS package is needed here::

        from tactile_msgs.msg import TactileContact
        msg = tactile_contact(event, TactileContact(), stamp_s=node.get_clock().now().nanoseconds / 1e9)

    ``stamp_s`` defaults to the event's ``wall_t`` (Unix time when the daemon numbered it);
    ``name`` to the patch. ``frame_id`` is the patch's ``link`` (empty if the layout gives none);
    position and normal are zero vectors where the layout gives none. The wrench is zero: a
    thermal skin measures no force.
    """
    fields = {
        "header": {"frame_id": event.link or "", "stamp": _stamp(event.wall_t if stamp_s is None else stamp_s)},
        "name": name or event.patch,
        "position": _xyz(event.position_m) or dict(_ZERO),
        "normal": _xyz(event.normal) or dict(_ZERO),
        "wrench": {"force": dict(_ZERO), "torque": dict(_ZERO)},
    }
    if msg is None:
        return fields
    _fill(msg, fields)
    return msg


def _fill(obj: Any, fields: dict[str, Any]) -> None:
    for key, value in fields.items():
        if isinstance(value, dict):
            _fill(getattr(obj, key), value)
        else:
            setattr(obj, key, value)


def icub_skin_contact(event: ContactEvent) -> dict[str, Any]:
    """``event`` in the fields of iCub's ``skinContact`` (``iCub::skinDynLib``).

    ``bodyPart`` and ``linkName`` from the layout (iCub numbers its links; a layout names
    them), ``CoP`` (centre of pressure) and ``geoCenter`` the patch's position, ``normalDir``
    its normal, ``activeTaxels`` 1 (a patch is one taxel) with ``taxelList`` naming it.
    ``pressure`` and ``force`` are None (a thermal skin measures no force); the heat flow is
    in ``heatFlow_w`` (peak) and ``energy_j``.
    """
    position = list(event.position_m) if event.position_m is not None else None
    return {
        "bodyPart": event.body_part,
        "linkName": event.link,
        "CoP": position,
        "geoCenter": position,
        "normalDir": list(event.normal) if event.normal is not None else None,
        "activeTaxels": 1,
        "taxelList": [event.patch],
        "pressure": None,
        "force": None,
        "contactId": event.seq,
        "heatFlow_w": event.peak_w,
        "energy_j": event.energy_j,
        "phase": event.phase,
    }
