"""The yardstick of identification: what a noiseless long step test on a simulated loop
gives, fitted with :func:`skinframe.tune.fopdt.fit_step` (the FOPDT of the prototype's MPC,
docs/explanation/control.md, eq. 5-7)."""

from __future__ import annotations

import numpy as np

from skinframe.engine.skin import Skin
from skinframe.records import BoardCommand
from skinframe.spec import Layout
from skinframe.tune.fopdt import FOPDTFit, StepInput, fit_step


def reference_fits(layout: Layout, loop: str, du_c: float, duration_s: float = 4000.0,
                   rest_s: float = 60.0) -> dict[str, FOPDTFit]:
    """What a noiseless long step test gives on a simulated loop: the setpoint steps by
    ``du_c`` from the tank's starting temperature (slewed at the loop's rate, as the guard
    slews it), pump at its run duty, every valve open, held ``duration_s``; each patch's
    true controlled node (cover where it has a surface sensor, else pipe) is fitted over
    the whole record. The yardstick ``skinframe tune`` is judged against."""
    spec = layout.loops[loop]
    skin = Skin(layout)
    dev = skin.devices[spec.actuator]
    tick = layout.tick_s
    u0 = float(dev.true_temperatures()["tank"][0])  # type: ignore[attr-defined]
    mask = sum(1 << b.valve for b in spec.branches)
    ts, ys = [], []
    setpoint = u0
    for k in range(int((rest_s + duration_s) / tick) + 1):
        t = k * tick
        if t >= rest_s:
            setpoint = min(setpoint + spec.peltier.rate_c_s * tick, u0 + du_c) if du_c > 0 else \
                max(setpoint - spec.peltier.rate_c_s * tick, u0 + du_c)
        dev.read(t)  # type: ignore[attr-defined]
        dev.write(BoardCommand(setpoint, True, spec.pump.run_duty_pct, mask), t)  # type: ignore[attr-defined]
        dev.heartbeat(t, True)  # type: ignore[attr-defined]
        if k % int(round(1.0 / tick)) == 0:
            true = dev.true_temperatures()  # type: ignore[attr-defined]
            ts.append(t)
            ys.append([true["cover"][p.index] if p.surface is not None else true["pipe"][p.index]
                       for p in spec.patches])
    t_arr, y_arr = np.array(ts), np.array(ys)
    step = StepInput(rest_s - tick, du_c, abs(du_c) / spec.peltier.rate_c_s)
    return {p.name: fit_step(t_arr, y_arr[:, p.index] - y_arr[0, p.index], step, noise_c=1e-4)
            for p in spec.patches}
