"""The yardstick of identification: what a noiseless long step test on a simulated loop
gives, fitted with :func:`skinframe.tune.fopdt.fit_step` (the FOPDT of the prototype's MPC,
docs/explanation/control.md, eq. 5-7)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from skinframe.engine.skin import Skin
from skinframe.records import BoardCommand
from skinframe.spec import Layout
from skinframe.tune.fopdt import FOPDTFit, StepInput, fit_step


def true_step_record(device: Any, setpoint_at: Callable[[float], float], pump_pct: float, valve_mask: int,
                     seconds: float, tick_s: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Drive a simulated device directly (no guard, no controller): the setpoint
    ``setpoint_at(t)``, the pump at ``pump_pct``, the valves in ``valve_mask``, every
    ``tick_s`` for ``seconds``. Returns the times of one sample a second and the device's
    true node temperatures then (``tank``, ``pipe``, ``cover``, ...; nodes x patches)."""
    ts: list[float] = []
    rows: dict[str, list[np.ndarray]] = {}
    every = int(round(1.0 / tick_s))
    for k in range(int(seconds / tick_s) + 1):
        t = k * tick_s
        device.read(t)
        device.write(BoardCommand(setpoint_at(t), True, pump_pct, valve_mask), t)
        device.heartbeat(t, True)
        if k % every == 0:
            ts.append(t)
            for node, values in device.true_temperatures().items():
                rows.setdefault(node, []).append(np.array(values, dtype=float))
    return np.array(ts), {node: np.array(v) for node, v in rows.items()}


def reference_fits(layout: Layout, loop: str, du_c: float, duration_s: float = 4000.0,
                   rest_s: float = 60.0) -> dict[str, FOPDTFit]:
    """What a noiseless long step test gives on a simulated loop: the setpoint steps by
    ``du_c`` from the tank's starting temperature (slewed at the loop's rate, as the guard
    slews it), pump at its run duty, every valve open, held ``duration_s``; each patch's
    true controlled node (cover where it has a surface sensor, else pipe) is fitted over
    the whole record. The yardstick ``skinframe tune`` is judged against."""
    spec = layout.loops[loop]
    dev = Skin(layout).devices[spec.actuator]
    tick = layout.tick_s
    u0 = float(dev.true_temperatures()["tank"][0])  # type: ignore[attr-defined]
    slew = spec.peltier.rate_c_s * tick
    setpoint = [u0]

    def setpoint_at(t: float) -> float:  # slewed at the loop's rate, as the guard slews it
        if t >= rest_s:
            setpoint[0] = min(setpoint[0] + slew, u0 + du_c) if du_c > 0 else max(setpoint[0] - slew, u0 + du_c)
        return setpoint[0]

    t_arr, true = true_step_record(dev, setpoint_at, spec.pump.run_duty_pct, sum(1 << b.valve for b in spec.branches),
                                   rest_s + duration_s, tick)
    y_arr = np.stack([true["cover"][:, p.index] if p.surface is not None else true["pipe"][:, p.index]
                      for p in spec.patches], axis=1)
    step = StepInput(rest_s - tick, du_c, abs(du_c) / spec.peltier.rate_c_s)
    return {p.name: fit_step(t_arr, y_arr[:, p.index] - y_arr[0, p.index], step, noise_c=1e-4)
            for p in spec.patches}
