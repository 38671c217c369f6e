"""Grey-box fit of the observer's lumped network (:class:`~skinframe.thermal.LumpedNetwork`)
to a tune's record.

Per patch the network has a pipe node and a cover node. The fit simulates every tuned
patch of a loop with one shared parameter set, from what the record measured: the water
feeding each patch (its inlet sensor, else the pipe of the patch before it on its branch,
else the tank through the supply tube), the pump's duty and the valves, ambient as the
observer assumes it. It matches the pipe readings and, where a patch has one, the
surface readings, in 1 s means, by least squares on the logarithms of the parameters
(scipy), from the observer's current network.

What fixes the scale: temperatures alone fix only ratios of conductances to capacities.
With ``advective`` coupling the known heat input is the water's: ``flow x c_p`` (the
pump's ``flow_ml_min``, shared by the open branches) times the temperature drop across the
patch, which gives the conductances in W/K and from them the capacities in J/K. With
``conductive`` coupling nothing measured is a heat, so ``r_w_k_w`` stays as told and
every other value is relative to it (the report says so).

Which parameters the record determines: the pump-off phase (the pipe exchanging heat
with its cover and ambient alone) tells the pipe's capacity and losses; the steps tell the
cover's. A parameter whose standard error (from the Jacobian, widened by the residuals'
correlation time) exceeds :data:`DETERMINED_REL` of its value, or that ends on its bound,
is reported undetermined: it keeps its old value if the record allows that (the fit's
chi-square rises by at most :data:`HOLD_CHI2`), else it is written as fitted, with the
reason. Without a pump-off phase an advective pipe's own values are kept
(:func:`_unresolved_pipe`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sla
import scipy.optimize as so
import scipy.signal as ss

from skinframe.plugin.interfaces import Observer
from skinframe.plugin.registry import KindRegistry
from skinframe.spec import LoopSpec
from skinframe.thermal import LumpedNetwork, conductance_w_k, flow_capacity_w_k

from .analysis import REST_S, resample

DETERMINED_REL = 0.10
"""A parameter is determined when its standard error is at most this share of its value."""
RESIDUAL_LIMIT = 10.0
"""A network that leaves more than this many times the sensor noise unexplained (RMS of 1 s
means, on some patch) is not written."""
HOLD_CHI2 = 6.6
"""An undetermined parameter is held at its old value if the fit's chi-square rises by at
most this (1 % for one degree of freedom); else it is written as fitted."""
BOUND_FACTOR = 30.0
"""The fit searches within this factor of the old value, either way."""
DT_S = 1.0
TUBE = ("tube_c_j_k", "tube_r_amb_k_w")
PIPE_SIDE = ("c_pipe_j_k", "r_pipe_amb_k_w", *TUBE)
"""What only a pump-off phase tells on an advective network (see :func:`_unresolved_pipe`)."""
PUMP_OFF_MIN_S = 60.0
FITTED = {
    "advective": ("c_pipe_j_k", "c_cover_j_k", "r_pipe_cover_k_w", "r_pipe_amb_k_w", "r_cover_amb_k_w", *TUBE),
    "conductive": ("c_pipe_j_k", "c_cover_j_k", "r_pipe_cover_k_w", "r_pipe_cover_cool_k_w", "r_pipe_amb_k_w",
                   "r_cover_amb_k_w", "r_w_cool_k_w"),
}
"""What the fit adjusts per coupling (an advective network's pipe-cover resistance is one
for heating and cooling: ``r_pipe_cover_cool_k_w`` is written equal to it)."""
NO_LOSS_K_W = 1e5
"""A resistance to ambient the old network gives as infinite starts the fit here."""


@dataclass(frozen=True)
class NetworkValue:
    """One parameter of the fit: its value, standard error, old value and whether the
    record determines it (``why`` says why not)."""

    name: str
    value: float
    se: float
    old: float
    determined: bool
    why: str = ""
    written: bool | None = None
    """Whether ``skinframe tune --write`` writes it (None: if it is determined)."""

    @property
    def writes(self) -> bool:
        return self.determined if self.written is None else self.written


@dataclass
class NetworkFit:
    """A loop's fitted network: per parameter, its value and standing; per patch, the RMS
    of what the fitted network leaves unexplained (degC) on its pipe and surface."""

    loop: str
    coupling: str
    values: list[NetworkValue]
    residual_c: dict[str, tuple[float, float]]
    notes: list[str] = field(default_factory=list)
    error: str | None = None
    old_residual_c: dict[str, tuple[float, float]] = field(default_factory=dict)
    """The same RMS with the old network."""
    trace: "NetworkTrace | None" = None
    """What was measured and what the fitted network predicts, for a plot."""

    def to_write(self) -> dict[str, float]:
        """The parameters to write: those the record determines, and those it does not
        determine but whose old value it rules out (written as fitted); none if the fit
        failed or was rejected (:attr:`error`)."""
        if self.error:
            return {}
        out = {v.name: v.value for v in self.values if v.writes}
        if self.coupling == "advective" and "r_pipe_cover_k_w" in out:
            out["r_pipe_cover_cool_k_w"] = out["r_pipe_cover_k_w"]
        return out


@dataclass(frozen=True)
class NetworkTrace:
    """Per 1 s bin (rows) and tuned patch (columns, :attr:`names`), the pipe as measured and
    as the fitted network predicts it."""

    t_s: np.ndarray
    names: tuple[str, ...]
    measured_pipe_c: np.ndarray
    predicted_pipe_c: np.ndarray


@dataclass(frozen=True)
class _Data:
    """One loop's record in 1 s means: per bin the pump's water coupling per patch, the
    heating flag, the feed of each patch and the measured pipe and surface."""

    t: np.ndarray
    duty: np.ndarray  # (K,) share of full pump duty
    share: np.ndarray  # (K,) each open branch's share of the flow (advective)
    heating: np.ndarray  # (K,) bool
    tank: np.ndarray  # (K,)
    feed: np.ndarray  # (K, N) measured feed, NaN where the tube feeds the patch
    tube_fed: np.ndarray  # (N,) bool
    pipe: np.ndarray  # (K, N)
    surface: np.ndarray  # (K, N), NaN columns without a surface sensor
    names: tuple[str, ...]


def observed_network(loop: LoopSpec, tuned: tuple[int, ...], registry: KindRegistry
                     ) -> tuple[LumpedNetwork, tuple[int, ...]] | None:
    """The network the observer of the first tuned patch assumes, with the tuned patches it
    observes; None if the patch has no observer or its kind assumes no such network."""
    observer = loop.patches[tuned[0]].observer
    if observer is None:
        return None
    kind: type[Observer] = registry.get("observer", observer.kind).factory
    old = kind.assumed_network(observer.options)
    if old is None:
        return None
    return old, tuple(i for i in tuned if loop.patches[i].observer == observer)


def fit_network(rec: dict[str, np.ndarray], loop: LoopSpec, tuned: tuple[int, ...], old: LumpedNetwork,
                noise_c: float) -> NetworkFit:
    """The network of ``loop`` fitted to a tune's record (see the module's docstring)."""
    try:
        data = _data(rec, loop, tuned)
    except ValueError as exc:
        return NetworkFit(loop.name, old.coupling, [], {}, error=str(exc))
    m_nominal = flow_capacity_w_k(loop.pump.flow_ml_min)
    unresolved = _unresolved_pipe(data, old, m_nominal)
    held = {n: NetworkValue(n, _start_value(old, n), math.nan, float(getattr(old, n)), False, unresolved, False)
            for n in (PIPE_SIDE if unresolved else ())}
    pre_held = set(held)
    names = [n for n in FITTED[old.coupling] if n not in held and
             (n not in TUBE or (data.tube_fed.any() and old.tube_c_j_k > 0))]
    scale = max(noise_c, 1e-3)
    best = _fit(data, old, names, m_nominal, scale, old)
    first = best
    loose: set[str] = set()
    while True:  # hold at its old value, one at a time, what the record does not determine, while the record allows
        undetermined = sorted((v for v in best.values if not v.determined and v.name not in loose),
                              key=lambda v: -v.se / v.value if math.isfinite(v.se) else -math.inf)
        if not undetermined:
            break
        v = undetermined[0]
        free = [n for n in names if n not in held and n != v.name]
        trial = _fit(data, replace(best.network, **{v.name: getattr(old, v.name)}), free, m_nominal, scale, old) \
            if free else None
        if trial is not None and trial.chi2 - best.chi2 <= HOLD_CHI2:
            held[v.name] = replace(v, value=float(getattr(old, v.name)), old=float(getattr(old, v.name)),
                                   why=v.why + "; kept as it was", written=False)
            best = trial
        else:
            loose.add(v.name)
    by_name = {v.name: replace(v, old=float(getattr(old, v.name))) for v in best.values}
    values = []
    for n in [n for n in FITTED[old.coupling] if n in held or n in names]:
        if n in held:
            values.append(held[n])
        elif n in loose:
            values.append(replace(by_name[n], why=by_name[n].why + "; written as fitted (the old value does not "
                                                                  "fit the record)", written=True))
        elif (later := [h for h in held if h not in pre_held]) and \
                not next(v for v in first.values if v.name == n).determined:
            values.append(replace(by_name[n], determined=False, written=True,
                                  why=f"determined only with {', '.join(later)} kept as it was; written as fitted"))
        else:
            values.append(by_name[n])
    values = _unresolved_tube(values, data, m_nominal)
    fitted = replace(best.network, **{v.name: getattr(old, v.name) for v in values if not v.writes})
    model = _Simulation(data, old, names, m_nominal)
    notes = _time_constants(first.values, first.cov)
    if old.coupling == "conductive":
        notes.append(f"r_w_k_w kept at {old.r_w_k_w:g} K/W: with a conductive coupling nothing measured is a heat, "
                     "so capacities and resistances are relative to it")
    if not data.tube_fed.any() and old.coupling == "advective":
        notes.append("the supply tube was not fitted: every tuned patch's feed is measured")
    predicted = model.simulate(fitted)
    residual = model.patch_rms(predicted)
    trace = NetworkTrace(data.t, data.names, data.pipe, predicted[:, :, 0])
    out = NetworkFit(loop.name, old.coupling, values, residual, notes,
                     old_residual_c=model.patch_rms(model.simulate(old)), trace=trace)
    worst = max(residual, key=lambda p: np.nanmax(residual[p]))
    if np.nanmax(residual[worst]) > RESIDUAL_LIMIT * scale:
        out.error = (f"the fitted network leaves {np.nanmax(residual[worst]):.3f} degC RMS on patch '{worst}', "
                     f"more than {RESIDUAL_LIMIT:g} times the noise ({scale:g} degC): it does not describe the "
                     "cover (was it touched, or a sensor off its patch?); nothing written")
    return out


@dataclass(frozen=True)
class _Result:
    network: LumpedNetwork
    values: list[NetworkValue]
    cov: np.ndarray
    chi2: float
    """Twice the robust cost, over the residuals' correlation time: comparable to a chi-square."""


def _fit(data: _Data, start: LumpedNetwork, names: list[str], m_nominal: float, scale: float,
         old: LumpedNetwork) -> _Result:
    """One least-squares fit of ``names`` from ``start`` (the rest held as in it), within
    :data:`BOUND_FACTOR` of ``old``."""
    model = _Simulation(data, start, names, m_nominal)
    centre = np.log([_start_value(old, n) for n in names])
    lo, hi = centre - math.log(BOUND_FACTOR), centre + math.log(BOUND_FACTOR)
    x0 = np.clip(np.log([_start_value(start, n) for n in names]), lo + 1e-9, hi - 1e-9)
    # plain least squares first (it finds the valley from far away), then a robust loss from
    # there (the steps' edges, where the pure-delay tube misses the first second, weigh less)
    x = x0
    for loss in ("linear", "soft_l1"):
        result = so.least_squares(lambda v: model.residuals(v) / scale, x, bounds=(lo, hi), x_scale=1.0,
                                  diff_step=1e-3, loss=loss, f_scale=5.0, max_nfev=200)
        x = result.x
    values, cov, correlation = _standing(names, result, model, start, lo, hi, scale)
    return _Result(model.network(result.x), values, cov, 2.0 * float(result.cost) / correlation)


def _start_value(old: LumpedNetwork, name: str) -> float:
    v = float(getattr(old, name))
    return NO_LOSS_K_W if math.isinf(v) else v


def _standing(names: list[str], result: so.OptimizeResult, model: "_Simulation", old: LumpedNetwork,
              lo: np.ndarray, hi: np.ndarray, scale: float) -> tuple[list[NetworkValue], np.ndarray, float]:
    """Each parameter's value, standard error and whether it is determined; and the
    covariance of the parameters' logarithms."""
    x = result.x
    jac = result.jac
    series = model.residual_series(x)
    r = _flat(series) / scale
    dof = max(len(r) - len(x), 1)
    correlation = _correlation_time(series)
    s2 = float(r @ r) / dof * correlation
    try:
        cov = np.linalg.pinv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        cov = np.full((len(x), len(x)), np.inf)
    rel = np.sqrt(np.maximum(np.diag(cov), 0.0))
    out = []
    for k, name in enumerate(names):
        value = float(np.exp(x[k]))
        old_value = float(getattr(old, name))
        if x[k] - lo[k] < 0.02 or hi[k] - x[k] < 0.02:
            no_loss = name.endswith("amb_k_w") and hi[k] - x[k] < 0.02
            why = (f"ended at its bound ({BOUND_FACTOR:g}x the old value): "
                   + ("no loss to ambient measurable" if no_loss else "the record does not hold it"))
            out.append(NetworkValue(name, value, float("nan"), old_value, False, why))
        elif not rel[k] <= DETERMINED_REL:
            out.append(NetworkValue(name, value, value * float(rel[k]), old_value, False,
                                    f"standard error {rel[k]:.0%} of the value"))
        else:
            out.append(NetworkValue(name, value, value * float(rel[k]), old_value, True))
    return out, cov, correlation


def _unresolved_pipe(data: _Data, old: LumpedNetwork, m_nominal_w_k: float) -> str:
    """Why the pipe's own values (:data:`PIPE_SIDE`) cannot come from this record, or "":
    with the pump on the water settles an advective pipe within a second or so, which 1 s
    bins do not resolve, so without a pump-off phase a fit would trade the pipe's capacity
    for the supply tube's delay."""
    off = int(np.sum(data.duty <= 0))
    if old.coupling != "advective" or off * DT_S >= PUMP_OFF_MIN_S:
        return ""
    pumping = data.duty > 0
    m = float(np.median(data.duty[pumping] * data.share[pumping])) * m_nominal_w_k if pumping.any() else 0.0
    settle = old.c_pipe_j_k / (m + 1.0 / old.r_pipe_cover_k_w + conductance_w_k(old.r_pipe_amb_k_w))
    if settle >= 2 * DT_S:
        return ""
    return (f"with the pump on the water settles the pipe in about {settle:.1f} s, under two of the fit's {DT_S:g} s "
            f"bins, and the record has {off * DT_S:.0f} s with the pump off (at least {PUMP_OFF_MIN_S:.0f} s needed: "
            "tune with the pump-off phase, the default); kept as it was")


def _unresolved_tube(values: list[NetworkValue], data: _Data, m_nominal_w_k: float) -> list[NetworkValue]:
    """The supply tube's values, not written where its transport delay is under two of the
    fit's bins: fitted as a pure delay they still let the other values come out right, but
    the bins do not resolve the delay itself (a tube's capacity is better measured: 4.186
    J/K per mL it holds)."""
    pumping = data.duty > 0
    m_total = float(np.median(data.duty[pumping])) * m_nominal_w_k if pumping.any() else 0.0
    tube = next((v for v in values if v.name == "tube_c_j_k"), None)
    if tube is None or m_total <= 0 or tube.value / m_total >= 2 * DT_S:
        return values
    why = (f"the supply tube's delay ({tube.value / m_total:.1f} s) is under two of the fit's {DT_S:g} s bins: "
           "kept as it was (set tube_c_j_k from the tube's volume, 4.186 J/K per mL)")
    return [replace(v, written=False, why=why) if v.name in TUBE and v.writes else v for v in values]


def _time_constants(values: list[NetworkValue], cov: np.ndarray) -> list[str]:
    """Notes on products capacity x resistance (time constants) that the record determines
    where neither factor alone is."""
    notes = []
    for i, c in enumerate(values):
        for j, r in enumerate(values):
            if not (c.name.startswith("c_") and r.name.startswith("r_")) or c.determined or r.determined:
                continue
            se = math.sqrt(max(cov[i, i] + cov[j, j] + 2 * cov[i, j], 0.0))
            if se <= DETERMINED_REL and c.name.split("_")[1] in r.name:
                notes.append(f"{c.name} x {r.name} = {c.value * r.value:.3g} s (± {se:.0%}) is determined, its "
                             "factors are not on their own")
    return notes


def _correlation_time(series: list[np.ndarray]) -> float:
    """How many 1 s bins one independent residual spans (1 for white residuals): the sum of
    the residuals' autocorrelation up to where it first falls below 0.05."""
    taus = []
    for r in series:
        r = r[np.isfinite(r)]
        if len(r) < 50:
            continue
        r = r - r.mean()
        n = len(r)
        spec = np.fft.rfft(r, 2 * n)
        acf = np.fft.irfft(spec * np.conj(spec))[:n]
        if acf[0] <= 0:
            continue
        acf = acf / acf[0]
        below = np.nonzero(acf < 0.05)[0]
        cut = int(below[0]) if below.size else n
        taus.append(max(1.0, 1.0 + 2.0 * float(acf[1:cut].sum())))
    return float(np.mean(taus)) if taus else 1.0


def _data(rec: dict[str, np.ndarray], loop: LoopSpec, tuned: tuple[int, ...]) -> _Data:
    """The record in 1 s means, from the last rest before the first setpoint step to its end."""
    t_raw = rec["t_s"]
    cols = {k: rec.get(f"{loop.name}.{k}") for k in ("peltier_setpoint_c", "pump_duty_pct", "valve_mask", "peltier_c",
                                                         "tank_c")}
    if cols["peltier_setpoint_c"] is None or cols["tank_c"] is None:
        raise ValueError(f"the record has no columns of loop '{loop.name}'")
    sp = cols["peltier_setpoint_c"]
    moves = np.nonzero(np.isfinite(sp[1:]) & np.isfinite(sp[:-1]) & (np.abs(np.diff(sp)) > 1e-6))[0]
    first = float(t_raw[moves[0]]) if moves.size else float(t_raw[0]) + REST_S
    keep = t_raw >= first - REST_S
    if keep.sum() < 100:
        raise ValueError("the record holds less than 100 samples after its rest")

    def means(col: np.ndarray | None) -> np.ndarray:
        return resample(t_raw[keep], (col if col is not None else np.full(len(t_raw), np.nan))[keep], DT_S)[1]

    t, _ = resample(t_raw[keep], t_raw[keep], DT_S)
    duty = np.clip(np.nan_to_num(means(cols["pump_duty_pct"])), 0.0, 100.0) / 100.0
    n_branch = len(loop.branches)
    mask = cols["valve_mask"]
    if mask is None:
        open_count = np.full(len(t), float(n_branch))
    else:
        bits = np.nan_to_num(mask).astype(np.int64)
        kinds, index = np.unique(bits, return_inverse=True)
        counts = np.array([bin(int(b) & ((1 << n_branch) - 1)).count("1") for b in kinds], dtype=float)
        open_count = means(counts[index.reshape(bits.shape)])
    pumping = duty > 0
    if np.any(pumping & (open_count < n_branch)):
        raise ValueError("a valve was closed while the pump ran: the network fit needs every valve open, as "
                         "skinframe tune runs it")
    share = 1.0 / np.maximum(open_count, 1.0)
    peltier, tank = means(cols["peltier_c"]), means(cols["tank_c"])
    heating = np.where(np.isfinite(peltier) & np.isfinite(tank), peltier >= tank, True)
    by_position = {(p.branch, p.position): p for p in loop.patches}
    feed, tube_fed, pipe, surface, names = [], [], [], [], []
    for i in tuned:
        p = loop.patches[i]
        names.append(p.name)
        pipe.append(means(rec.get(f"{p.name}.pipe_c")))
        surface.append(means(rec.get(f"{p.name}.surface_c")))
        upstream = by_position.get((p.branch, p.position - 1))
        inlet = means(rec.get(f"{p.name}.inlet_c")) if p.inlet is not None else None
        if inlet is not None and np.isfinite(inlet).mean() > 0.9:
            feed.append(inlet)
        elif upstream is not None:
            feed.append(means(rec.get(f"{upstream.name}.pipe_c")))
        else:
            feed.append(np.full(len(t), np.nan))
        tube_fed.append(not np.isfinite(feed[-1]).any())
    if not np.isfinite(np.array(pipe)).any():
        raise ValueError("no pipe reading of a tuned patch in the record")
    return _Data(t, duty, share, heating, _filled(tank), np.array(feed).T, np.array(tube_fed), np.array(pipe).T,
                 np.array(surface).T, tuple(names))


def _filled(x: np.ndarray) -> np.ndarray:
    """``x`` with gaps filled by the last value before them (the first value before the first)."""
    ok = np.isfinite(x)
    if not ok.any():
        return x
    idx = np.where(ok, np.arange(len(x)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = x[idx]
    out[: int(np.argmax(ok))] = x[int(np.argmax(ok))]
    return out


class _Simulation:
    """The tuned patches of one loop simulated on a candidate network, in 1 s steps with
    the inputs of each bin held (exact discretisation per pump and heating state, each
    run of constant state filtered in its modal coordinates)."""

    def __init__(self, data: _Data, old: LumpedNetwork, names: list[str], m_nominal_w_k: float) -> None:
        self.data, self.old, self.names, self.m_nominal = data, old, names, m_nominal_w_k
        d = data
        # a run of constant coupling and heating set (an advective network's pipe-cover resistance is one for both)
        state = np.round(d.duty * d.share, 6) * 2 + (d.heating if old.coupling == "conductive" else 0)
        edges = np.nonzero(np.diff(state))[0] + 1
        self.runs = list(zip(np.r_[0, edges], np.r_[edges, len(d.t)]))
        self.feed = d.feed.copy()
        for k in range(self.feed.shape[1]):
            self.feed[:, k] = _filled(self.feed[:, k]) if not d.tube_fed[k] else np.nan

    def network(self, x: np.ndarray) -> LumpedNetwork:
        given = {n: float(np.exp(v)) for n, v in zip(self.names, x)}
        if self.old.coupling == "advective" and "r_pipe_cover_k_w" in given:
            given["r_pipe_cover_cool_k_w"] = given["r_pipe_cover_k_w"]
        return replace(self.old, **given)  # type: ignore[arg-type]

    def simulate(self, net: LumpedNetwork) -> np.ndarray:
        """Predicted (pipe, cover) per bin and patch, shape (K, N, 2): each bin's mean."""
        d = self.data
        feed = self._feed(net)
        ambient = net.ambient_c
        x = np.empty((len(d.feed[0]), 2))
        p0, s0 = _column_means(d.pipe[: int(REST_S)]), _column_means(d.surface[: int(REST_S)])
        g_pc, g_ca = 1.0 / net.r_pipe_cover_k_w, conductance_w_k(net.r_cover_amb_k_w)
        x[:, 0] = p0
        x[:, 1] = np.where(np.isfinite(s0), s0, (g_pc * p0 + g_ca * ambient) / (g_pc + g_ca))
        out = np.empty((len(d.t), x.shape[0], 2))
        u_all = np.stack([feed, np.full(feed.shape, ambient)], axis=-1)  # (K, N, 2)
        discrete: dict[tuple[float, bool], _Step] = {}
        for a, b in self.runs:
            key = (self._coupling(net, a), bool(d.heating[a]))
            step = discrete.get(key)
            if step is None:
                step = discrete[key] = _Step.of(*_discrete(net, *key))
            if b - a == 1:  # the commonest short run (the heating set flickering while the Peltier is off)
                new = x @ step.phi.T + u_all[a] @ step.gamma.T
                out[a] = 0.5 * (x + new)
                x = new
                continue
            states = _run(step, x, u_all[a:b])  # (L, N, 2): state after each bin
            out[a] = 0.5 * (x + states[0])
            out[a + 1:b] = 0.5 * (states[:-1] + states[1:])
            x = states[-1]
        return out

    def _coupling(self, net: LumpedNetwork, k: int) -> float:
        d = self.data
        if net.coupling == "advective":
            return float(d.duty[k] * d.share[k] * self.m_nominal)
        return float(d.duty[k]) / (net.r_w_k_w if d.heating[k] else net.r_w_cool_k_w)

    def _feed(self, net: LumpedNetwork) -> np.ndarray:
        """The water feeding each patch per bin: measured, else (advective) the tank's water
        after the supply tube's delay and loss, (conductive) the tank."""
        d = self.data
        feed = self.feed.copy()
        if not d.tube_fed.any():
            return feed
        if net.coupling == "conductive" or net.tube_c_j_k <= 0:
            supplied = d.tank
        else:
            m_total = np.maximum(d.duty * self.m_nominal, 1e-9)
            delay = np.minimum(net.tube_c_j_k / m_total, 60.0)
            supplied = np.interp(d.t - delay, d.t, d.tank)
            supplied = net.ambient_c + (supplied - net.ambient_c) * np.exp(-1.0 / (net.tube_r_amb_k_w * m_total))
        feed[:, d.tube_fed] = supplied[:, None]
        return feed

    def residual_series(self, x: np.ndarray) -> list[np.ndarray]:
        """Predicted minus measured, per patch and sensor (NaN where nothing was measured)."""
        pred = self.simulate(self.network(x))
        d = self.data
        out = [pred[:, k, 0] - d.pipe[:, k] for k in range(d.pipe.shape[1])]
        out += [pred[:, k, 1] - d.surface[:, k] for k in range(d.pipe.shape[1]) if np.isfinite(d.surface[:, k]).any()]
        return out

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return _flat(self.residual_series(x))

    def patch_rms(self, pred: np.ndarray) -> dict[str, tuple[float, float]]:
        """Per patch, the RMS of a prediction (:meth:`simulate`) against its pipe and surface."""
        d = self.data
        out = {}
        for k, name in enumerate(d.names):
            rms = [float(np.sqrt(np.nanmean((pred[:, k, j] - meas[:, k]) ** 2))) if np.isfinite(meas[:, k]).any()
                   else float("nan") for j, meas in enumerate((d.pipe, d.surface))]
            out[name] = (rms[0], rms[1])
        return out


def _flat(series: list[np.ndarray]) -> np.ndarray:
    """Residual series end to end, a missing reading's residual 0 (what the fit minimises)."""
    return np.nan_to_num(np.concatenate(series))


def _column_means(x: np.ndarray) -> np.ndarray:
    """Each column's mean over its finite values (NaN for a column without one)."""
    ok = np.isfinite(x)
    count = ok.sum(axis=0)
    return np.where(count > 0, np.where(ok, x, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan)


def _discrete(net: LumpedNetwork, m: float, heating: bool) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of one patch over a bin, inputs [feed, ambient] held."""
    g_pc = 1.0 / (net.r_pipe_cover_k_w if heating or net.coupling == "advective" else net.r_pipe_cover_cool_k_w)
    g_pa, g_ca = conductance_w_k(net.r_pipe_amb_k_w), conductance_w_k(net.r_cover_amb_k_w)
    cp, cc = net.c_pipe_j_k, net.c_cover_j_k
    block = np.zeros((4, 4))
    block[0, :] = [-(m + g_pc + g_pa) / cp, g_pc / cp, m / cp, g_pa / cp]
    block[1, :] = [g_pc / cc, -(g_pc + g_ca) / cc, 0.0, g_ca / cc]
    e = sla.expm(block * DT_S)
    return e[:2, :2], e[:2, 2:]


@dataclass(frozen=True)
class _Step:
    """One bin's update x <- phi x + gamma u, and phi's modes where it has two distinct real ones."""

    phi: np.ndarray
    gamma: np.ndarray
    modes: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # eigenvalues, eigenvectors, their inverse

    @classmethod
    def of(cls, phi: np.ndarray, gamma: np.ndarray) -> "_Step":
        lam, vec = np.linalg.eig(phi)
        if np.iscomplexobj(lam) or np.linalg.cond(vec) > 1e8:
            return cls(phi, gamma, None)
        return cls(phi, gamma, (lam, vec, np.linalg.inv(vec)))


MODAL_FROM = 8
"""Runs of at least this many bins are filtered in modal coordinates; shorter ones stepped."""


def _run(step: _Step, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """States after each of ``len(u)`` steps of x <- phi x + gamma u, for every patch at once
    (a long run in phi's modal coordinates: two first-order filters)."""
    if step.modes is None or len(u) < MODAL_FROM:
        out = np.empty((len(u), *x0.shape))
        x = x0
        for k in range(len(u)):
            x = x @ step.phi.T + u[k] @ step.gamma.T
            out[k] = x
        return out
    lam, vec, inv = step.modes
    w = (u @ step.gamma.T) @ inv.T  # (L, N, 2) in modal coordinates
    z0 = x0 @ inv.T
    z = np.empty_like(w)
    for j in range(2):
        z[..., j] = ss.lfilter([1.0], [1.0, -lam[j]], w[..., j], axis=0, zi=(lam[j] * z0[:, j])[None, :])[0]
    return z @ vec.T
