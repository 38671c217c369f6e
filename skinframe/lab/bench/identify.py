"""Step-test identification: fit a first-order-plus-dead-time model to a step response.

``y(t) = y0 + K * du * (1 - exp(-(t - t_step - L) / tau))`` for ``t > t_step + L``, the
model of the prototype's MPC (docs/explanation/control.md, eq. 5-7), fitted by nonlinear least squares.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares

from skinframe.records import BoardCommand

if TYPE_CHECKING:
    from skinframe.spec import Layout
    from skinframe.tune.fopdt import FOPDTFit


@dataclass(frozen=True)
class FOPDT:
    """A fitted first-order-plus-dead-time model and how well it fits (RMSE in the data's units)."""

    gain: float
    tau_s: float
    dead_time_s: float
    rmse: float


def fopdt_response(t: np.ndarray, y0: float, du: float, t_step: float, gain: float, tau_s: float,
                   dead_time_s: float) -> np.ndarray:
    """The model's response to a step of ``du`` at ``t_step``."""
    s = np.maximum(t - t_step - dead_time_s, 0.0)
    return y0 + gain * du * (1.0 - np.exp(-s / tau_s))


def fit_fopdt(t: np.ndarray, y: np.ndarray, du: float, t_step: float) -> FOPDT:
    """Fit gain, time constant and dead time to the response ``y(t)`` to a step ``du`` at ``t_step``."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if du == 0 or len(t) < 10:
        raise ValueError("need a non-zero step and at least 10 samples")
    y0 = float(np.mean(y[t <= t_step])) if np.any(t <= t_step) else float(y[0])
    k0 = (float(y[-1]) - y0) / du
    rise = np.abs(y - y0) >= 0.632 * abs(k0 * du)
    tau0 = max(float(t[np.argmax(rise)] - t_step), 1.0) if rise.any() else float(t[-1] - t_step) / 3

    def residual(x: np.ndarray) -> np.ndarray:
        return fopdt_response(t, y0, du, t_step, x[0], x[1], x[2]) - y

    span = float(t[-1] - t_step)
    fit = least_squares(residual, x0=[k0, 0.8 * tau0, 0.2 * tau0],
                        bounds=([-np.inf, 1e-3, 0.0], [np.inf, 10 * span, span]))
    gain, tau, dead = fit.x
    return FOPDT(float(gain), float(tau), float(dead), float(np.sqrt(np.mean(fit.fun ** 2))))


def reference_fits(layout: "Layout", loop: str, du_c: float, duration_s: float = 4000.0,
                   rest_s: float = 60.0) -> dict[str, "FOPDTFit"]:
    """What a noiseless long step test gives on a simulated loop: the setpoint steps by
    ``du_c`` from the tank's starting temperature (slewed at the loop's rate, as the guard
    slews it), pump at its run duty, every valve open, held ``duration_s``; each patch's
    true controlled node (cover where it has a surface sensor, else pipe) is fitted over
    the whole record. The yardstick ``skinframe tune`` is judged against."""
    from skinframe.engine.skin import Skin
    from skinframe.tune.fopdt import StepInput, fit_step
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
