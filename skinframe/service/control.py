"""The control API's requests, one implementation for every front end (the socket, the web page).

A request is a JSON object with an ``op``: ``status``; ``set`` with ``patch`` (a name or a
glob) and ``target_c``; ``pause``, ``resume`` and ``clear`` with ``loop``. Each runs on the
tick thread (through the scheduler's ``submit``); the reply is ``{"ok": true, ...}`` or
``{"ok": false, "error": ...}`` with the refusal in words (a target outside the safety
limits names the limit).
"""

from __future__ import annotations

import asyncio
import math
from concurrent.futures import Future
from typing import Any, Callable

from skinframe.errors import SafetyTrip

CONTROL_TIMEOUT_S = 5.0
CONTROL_OPS = ("status", "set", "pause", "resume", "clear")

Submit = Callable[[Callable[[], Any]], Future]


def jsonable(value: Any) -> Any:
    """NaN and infinities as ``null``: JSON has no such numbers."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


def control_call(skin: Any, req: dict[str, Any], who: str = "control") -> Callable[[], Any]:
    """What ``req`` asks of ``skin``, as a call for the tick thread; ``ValueError`` naming
    what is wrong with the request."""
    op = req.get("op")
    if op == "status":
        return skin.status
    if op == "set":
        patch, target = req.get("patch"), req.get("target_c")
        if not isinstance(patch, str) or isinstance(target, bool) or not isinstance(target, (int, float)):
            raise ValueError("set needs 'patch' (a name or glob) and 'target_c' (a number)")
        if not math.isfinite(target):
            raise ValueError("'target_c' must be a finite number")
        return lambda: skin.set_target(patch, float(target), who=who)
    if op in ("pause", "resume", "clear"):
        loop_name = req.get("loop")
        if not isinstance(loop_name, str):
            raise ValueError(f"{op} needs 'loop' (a loop's name)")
        if op == "clear":
            return lambda: skin.reset(loop_name)
        action = skin.pause if op == "pause" else skin.resume
        return lambda: action(loop_name, who=who)
    raise ValueError(f"unknown op '{op}' (expected events, {', '.join(CONTROL_OPS)})")


async def perform(skin: Any, submit: Submit, req: dict[str, Any], who: str = "control",
                  timeout_s: float = CONTROL_TIMEOUT_S) -> dict[str, Any]:
    """Run the control request ``req`` on the tick thread; its reply (see the module)."""
    try:
        call = control_call(skin, req, who)
    except ValueError as exc:
        return {"ok": False, "error": str(exc)}
    try:
        result = await asyncio.wait_for(asyncio.wrap_future(submit(call)), timeout_s)
    except asyncio.TimeoutError:
        return {"ok": False, "error": f"the skin did not answer within {timeout_s:g} s"}
    except (SafetyTrip, KeyError, RuntimeError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        return {"ok": False, "error": message}
    reply: dict[str, Any] = {"ok": True}
    if req.get("op") == "status":
        reply["status"] = jsonable(result)
    return reply
