"""The ``heatflow`` observer: Kalman filters on the corrected network, a GLR detector.

Per patch a Kalman filter (:mod:`.kalman`) estimates the heat q entering the cover that
the network does not explain, with a bandwidth set for touch detection: that is the heat
flow the observer reports. Its no-contact twin, with q held at what is known (the
baseline, plus the contact's level while one is on), gives white innovations at rest; a
GLR test (:mod:`.detector`) finds steps of q in them at the false-alarm rate the layout
sets. The contact is segmented: its start is a step away from the baseline, each later
step re-anchors the contact's level, and it ends when a step brings the level back to
within ``end_sigma`` of zero. Onset and end are the test's change-point estimates.

The baseline takes out what the model misses at rest (a resistance a little off, a
sensor offset); it adapts slowly, only while no contact is on, the test is not leaning
towards one, and ``hold_s`` has passed since the last, so a long contact is never
absorbed into it.

Patches with a surface sensor use the ``cover`` model (pump and valves do not enter it);
patches with the pipe sensor alone use the ``pipe`` model, fed with the water entering
the patch: the inlet sensor if the patch has one, else the water of the patch upstream
on its branch, else the tank's after the supply tube. So warm water from a touch
upstream is explained by the model downstream, and is not reported there again. What the
water's switches do to their twin and test is in :mod:`.switches`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from skinframe.arrays import all_set, any_set
from skinframe.events.bus import ContactEvent
from skinframe.plugin.interfaces import Observer, ObserverContext
from skinframe.records import LoopState, ObserverOutput
from skinframe.thermal import LumpedNetwork

from .detectability import poor_patch_warnings
from .detector import GlrDetector, Nuisance, calibrate_threshold, onset_lags
from .events import across_contact_k, contact_event
from .kalman import FilterDesign, KalmanBank
from .network import WaterFeed, heating, network_params
from .segments import ChangePoints, ContactSegments
from .spread import NoiseSpread
from .switches import WaterSwitches

LOST_SIGMA = 25.0  # innovations this large for LOST_AFTER_S with no contact on: the twin has lost the plant
LOST_AFTER_S = 3.0
SIGN_MARGIN_C = 1.5  # skin this much warmer than the cover: contact heat flows into the cover
END_WINDOW_S = 60.0  # how far back a contact's end is looked for
SCALE_EVERY = 10  # ticks between the samples the test's scales are learnt from
SCALE_TAUS = 5.0  # the test's scales are learnt over this many baseline time constants (long lags vary slowly)
TEMPERATURE_WALK_C = 1e-4  # unmodelled temperature change the filters allow, per sqrt(s)
PEAK_SIGMA = 3.0  # a level counts towards a contact's peak once it is this many of its std clear of zero
SPREAD_PRIOR_S = 2.0  # the stated noise weighs as much as this long of innovations at rest


def reading_noise(options: Any) -> float:
    """Std of a reading: its noise and its quantisation (uniform, quantum^2 / 12)."""
    return math.sqrt(options["noise_c"] ** 2 + options["quantum_c"] ** 2 / 12.0)


@dataclass
class Bank:
    """The filters and the test of the watched patches that share one model."""

    members: np.ndarray  # positions among the observer's patches
    filters: KalmanBank  # fast: the reported heat flow
    twin: KalmanBank  # slow: the baseline, and the innovations the tests read
    test: GlrDetector  # onsets
    segments: ContactSegments  # levels and ends


class HeatFlowObserver(Observer):
    """Contact heat flow and contact events for the patches of one loop (the default observer)."""

    @classmethod
    def assumed_network(cls, options: Mapping[str, Any]) -> LumpedNetwork:
        """The preset named by ``params`` with the layout's overrides."""
        p = network_params(options)
        return LumpedNetwork(**{f.name: getattr(p, f.name) for f in fields(LumpedNetwork)})

    def __init__(self, context: ObserverContext) -> None:
        super().__init__(context)
        self.o = o = context.options
        patches = context.patches
        self.dt = dt = context.tick_s
        self.feed = WaterFeed(context.loop, patches, network_params(o), dt)
        self.net = self.feed.net
        self.names = tuple(p.name for p in patches)
        self.loop_index = np.array(context.patch_index, dtype=int)
        self.has_surface = np.array([p.surface is not None for p in patches], dtype=bool)
        self.all_surface = all_set(self.has_surface)
        sigma = reading_noise(o)
        omegas = {"cover": 2 * math.pi * o["bandwidth_hz"], "pipe": 2 * math.pi * o["pipe_bandwidth_hz"]}
        self.min_on = max(1, int(round(o["min_on_s"] / dt)))
        self.banks: list[Bank] = []
        models = (("cover", np.flatnonzero(self.has_surface)), ("pipe", np.flatnonzero(~self.has_surface)))
        for model, members in models:
            if not len(members):
                continue
            capacity = self.net.c_cover if model == "cover" else self.net.c_cover + self.net.c_pipe

            def bank(bandwidth_rad_s: float) -> KalmanBank:
                walk = capacity * bandwidth_rad_s ** 2 * sigma * math.sqrt(dt)  # q walk for that bandwidth
                return KalmanBank(model, self.net, FilterDesign(sigma, walk, TEMPERATURE_WALK_C, dt), len(members),
                                  self.net.ambient_c)

            window = o["window_s"] if model == "cover" else o["pipe_window_s"]
            lags = onset_lags(max(2, int(round(window / dt))))
            end_lags = onset_lags(max(2, int(round(max(window, END_WINDOW_S) / dt))), count=24)
            filters, twin = bank(omegas[model]), bank(1.0 / self._baseline_tau_s(model))
            nominal = twin.discrete(True, self._nominal_coupling())
            signature, lag_key = tuple(np.round(nominal.signature, 12)), tuple(int(j) for j in lags)
            h = calibrate_threshold(signature, lag_key, self.min_on, o["false_alarms_per_h"], dt)
            # where the skin's side is known only steps of one sign count: half the alarms at any h
            h_signed = calibrate_threshold(signature, lag_key, self.min_on, 2.0 * o["false_alarms_per_h"], dt)
            self.banks.append(Bank(members, filters, twin, GlrDetector(nominal.signature, lags, h, self.min_on,
                                                                       len(members), h_signed),
                                   ContactSegments(nominal.frozen_signature, end_lags, h, self.min_on, len(members),
                                                   o["end_sigma"], o["min_contact_w"],
                                                   end_hold=int(round(o["confirm_s"] / dt)))))
        n = len(patches)
        self.baseline = np.zeros(n)
        # the contact's peak: the largest well-determined level of its closed segments (each
        # fitted over its whole length); until one has closed, the level found at its start
        self.peak = np.zeros(n)
        self.peak_std = np.full(n, np.inf)  # how well that level is known (W)
        self.peak_from_start = np.zeros(n, dtype=bool)
        self.onset_cover_c = np.full(n, np.nan)  # the cover's reading as the contact was found
        self.closed_j = np.zeros(n)  # energy of the closed segments of the contact in progress
        self.segment_start = np.zeros(n)
        self.onset = np.zeros(n)
        self.active = np.zeros(n, dtype=bool)
        self.flow = np.zeros(n)
        self.quiet_until = np.where(self.has_surface, float(o["warmup_s"]), float(o["pipe_warmup_s"]))
        self.warmed = np.zeros(n, dtype=bool)  # past the warm-up (at the last tick)
        self.all_warmed = False  # every patch (the warm-up's bookkeeping is then over)
        self.hold_until = np.zeros(n)
        self.tick = 0
        self.t_now = 0.0
        self.pending = np.zeros(n, dtype=bool)  # ended, the end not told yet (it may resume)
        self.pending_until = np.zeros(n)
        self.pending_end = np.zeros(n)
        self.last_end = np.full(n, -np.inf)  # the end of each patch's last contact told
        self.last_sign = np.zeros(n)
        self.p_grasp = np.full(n, np.nan)  # of the contact that ended, where its one segment was weighed
        self.off_ticks = np.zeros(n, dtype=int)
        self.lost_ticks = max(1, int(round(LOST_AFTER_S / dt)))
        # the spread of the twin's normalised innovations at rest, learnt over each model's baseline time
        self.noise = NoiseSpread(n, SPREAD_PRIOR_S / dt, np.where(self.has_surface, self._baseline_tau_s("cover"),
                                                                   self._baseline_tau_s("pipe")) / dt)
        # the pump's and valves' switches, for the pipe-only patches
        self.switches = WaterSwitches(self.net, int((~self.has_surface).sum()), dt, o["switch_settle_s"])
        self.heating = True
        self._started = False

    def prepare(self) -> None:
        """Discretise the models of every water coupling the loop has with the pump at full
        duty (each number of open branches, and none), heating and cooling, for the filters
        and the twins: the first ticks would otherwise build them one by one, at up to
        15 ms each."""
        branches = max(len(self.context.loop.branches), 1)
        for heats in (True, False):
            if self.net.advective:
                couplings = [0.0] + [self.feed.m_nominal / k for k in range(1, branches + 1)]
            else:
                couplings = [0.0, self.net.g_water[0 if heats else 1]]
            for bank in self.banks:
                for kalman in (bank.filters, bank.twin):
                    for m in couplings:
                        kalman.discrete(heats, m)
                if bank.filters.model == "pipe" and self.switches.hidden_cover:
                    for m in couplings:  # a switch's shape at every coupling
                        self.switches.table(bank.twin, heats, float(np.round(m, 6)), bank.test.w)
                    # and the warm-up's end's (no readings ignored), where the loop starts: water everywhere
                    self.switches.table(bank.twin, heats, float(np.round(self._nominal_coupling(), 6)), bank.test.w, 0)

    def _baseline_tau_s(self, model: str) -> float:
        """Time scale of the twin's baseline for patches of ``model``."""
        return float(self.o["baseline_tau_s"] if model == "cover" else self.o["pipe_baseline_tau_s"])

    def _twin_steady(self, bank: Bank, t: float) -> bool:
        """Whether the twin of ``bank`` has settled (three time constants of its baseline after
        the warm-up, which ends at once for every patch of a bank), so it runs at the
        steady-state gain its signatures were computed for."""
        return bool(t >= self.quiet_until[bank.members[0]] + 3 * self._baseline_tau_s(bank.filters.model))

    def _nominal_coupling(self) -> float:
        """Water coupling with the pump at full duty and every branch open (for the signature)."""
        if self.net.advective:
            return self.feed.m_nominal / max(int(self.feed.branch.max()) + 1, 1)
        return self.net.g_water[0]

    @property
    def thresholds(self) -> dict[str, tuple[float, float]]:
        """The GLR thresholds of each model in use, as the false-alarm setting gave them: for
        steps of either sign, and for steps of the one sign a known skin side allows."""
        return {b.filters.model: (b.test.h, b.test.h_signed) for b in self.banks}

    def startup_warnings(self) -> list[tuple[str, str]]:
        """Each patch on which a firm grasp at its target is expected to be found later than
        ``poor_delay_s`` after it begins (:mod:`.detectability`), with what it misses."""
        out = []
        for bank in self.banks:
            patches = [self.context.patches[i] for i in bank.members]
            out += poor_patch_warnings([p.name for p in patches],
                                       "surface sensor" if bank.filters.model == "cover" else "pipe sensor only",
                                       bank.test, self.net, self.dt, np.array([p.target_c for p in patches]),
                                       self.o["skin_c"], self.o["poor_delay_s"])
        return out

    def times_contacts(self) -> np.ndarray:
        """Patches with a surface sensor. Through the pipe alone a contact of minutes comes out
        in pieces, with gaps of minutes, or ends early: the guard must not time it."""
        return self.has_surface.copy()

    def misfit(self) -> np.ndarray:
        """Per patch: the learnt spread of its innovations at rest in units of the stated noise
        (NaN until a baseline time's worth of rest has been learnt)."""
        learnt = self.noise.samples + self.noise.prior >= self.noise.full
        return np.where(learnt, np.sqrt(self.noise.variance), np.nan)

    def update(self, state: LoopState) -> ObserverOutput:
        first = not self._started
        if first:
            self._started = True
            self.quiet_until += state.t
        self.heating = heating(state, self.heating)
        t = state.t
        li = self.loop_index
        pipe, surface = state.pipe_c[li], state.surface_c[li]
        valid = state.valid[li] & np.isfinite(pipe)
        cover = surface if self.all_surface else np.where(self.has_surface, surface, pipe)
        warm = valid if self.all_warmed else valid & (t >= self.quiet_until)
        events: list[ContactEvent] = []

        self.tick += 1
        self.t_now = t
        k = self.tick
        if any_set(self.pending):
            events += self._confirm_end(np.ones(len(li), dtype=bool), cover, t)
            events += self._confirm_end(~valid, cover, certain=False)
        broken = self.active & ~valid
        if any_set(broken):
            for bank in self.banks:
                level = bank.segments.theta_w
                for j in np.flatnonzero(broken[bank.members]):
                    i = bank.members[j]
                    energy = self.closed_j[i] + self._bounded(level[j]) * (t - self.segment_start[i])
                    events.append(self._event(i, "end", t, t, cover[i], energy_j=energy, certain=False))
            for bank in self.banks:
                cut = broken[bank.members]
                bank.segments.stop(cut)
                bank.test.clear(cut)
            self._finish(broken, t)

        held = self.active | (t < self.hold_until)
        for bank in self.banks:
            m = bank.members
            # a bank's patches all have a surface sensor (the cover model) or none has (pipe)
            measured = np.where(valid[m], surface[m] if bank.filters.model == "cover" else pipe[m], np.nan)
            if first:  # start from the first readings, not from ambient
                for b in (bank.filters, bank.twin):
                    b.start_at(measured, pipe[m])
            settling = np.zeros(len(m), dtype=bool)
            nuisance = None
            twin_steady = self._twin_steady(bank, t)
            if bank.filters.model == "cover":
                args: tuple = (state.pipe_c[li[m]], self.net.ambient_c, measured, self.heating)
            else:
                coupling = self.feed.coupling(state, self.heating)[m]
                # the last switch's cover error is over where the water switches again: what
                # it left in the test's window goes, before the new switch's is projected instead
                switching = coupling != self.switches.coupling
                if any_set(switching):  # most ticks: no switch
                    bank.test.fit_out(switching)
                settling = self.switches.update(k, t, coupling, bank.twin, settled=twin_steady)
                if not self.all_warmed:  # the test starts below: the cover's error is a switch's from now
                    self.switches.restart(~self.warmed[m] & (t >= self.quiet_until[m]), k)
                nuisance = self.switches.nuisance(k, bank.twin, self.heating, bank.test.w)
                measured = np.where(settling, np.nan, measured)
                args = (self.feed.inlet(state)[m], self.net.ambient_c, measured, self.heating, coupling)
            # the fast filter settles within seconds: after the warm-up its steady-state gain will do
            bank.filters.step(*args, steady=t >= self.quiet_until[m[0]])
            # once its baseline has settled, the twin too runs at its steady-state gain: the one
            # its signatures were computed for
            bank.twin.step(*args, frozen=held[m], steady=twin_steady)
            self.baseline[m] = bank.twin.q
            self.flow[m] = bank.filters.q - self.baseline[m]
            # the test starts on an empty window once the warm-up is over: what the filters
            # did while they settled is no evidence of contact
            if not self.all_warmed:
                bank.test.clear(~self.warmed[m] & (t >= self.quiet_until[m]))
            events += self._detect(bank, k, t, warm[m] & ~self.active[m] & ~settling, cover, nuisance)
            # innovations far out for seconds with no contact found: the twin no longer
            # follows the plant (e.g. a contact accounted badly); restart it from the fast filter
            off = ~self.active[m] & (np.abs(bank.twin.innovation) > LOST_SIGMA)
            if any_set(off) or any_set(self.off_ticks[m]):  # most ticks: none off now, none counting
                self.off_ticks[m] = np.where(off, self.off_ticks[m] + 1, 0)
                lost = self.off_ticks[m] >= self.lost_ticks
                if any_set(lost):
                    bank.twin.take_over(lost, bank.filters)
                    bank.test.clear(lost)
                    self.off_ticks[m[lost]] = 0
        if not self.all_warmed:
            self.warmed |= t >= self.quiet_until
            self.all_warmed = all_set(self.warmed)
        return ObserverOutput(self.flow.copy(), self.active | self.pending, events)

    def _detect(self, bank: Bank, k: int, t: float, enabled: np.ndarray, cover: np.ndarray,
                nuisance: Nuisance | None = None) -> list[ContactEvent]:
        """Onsets, level changes and ends on one bank's patches this tick, as events."""
        events: list[ContactEvent] = []
        dt, m, seg = self.dt, bank.members, bank.segments
        # the innovations' spread at rest (:mod:`.spread`): noise the model leaves out (a feed
        # it only estimates, sensors noisier than stated) widens it, and the tests then ask
        # for more rather than fire more often. Not during a contact, the hold after it (the
        # twin still settles from what it was told of it) or while the test leans to one
        calm = enabled & ~self.active[m] & (t >= self.hold_until[m]) & (bank.test.llr < 0.5 * bank.test.h)
        sigma = self.noise.sigma(m)  # the tests read innovations of unit spread at rest
        innovation = bank.twin.innovation / sigma
        across = self.o["skin_c"] - cover[m]
        signed = np.abs(across) > SIGN_MARGIN_C  # a step of the other sign will be set aside
        alarm = bank.test.update(innovation, enabled, stricter=(t < self.hold_until[m]) & ~self.pending[m],
                                 signed=signed, nuisance=nuisance, factor=self.noise.threshold_factor(m))
        # learnt after the test, from what its nuisance (a switch's cover error) leaves of the
        # innovation: that error is no noise, and the test takes it out of its window anyway
        explained = bank.test.explained
        self.noise.learn(m, calm, bank.twin.innovation if explained is None else
                         bank.twin.innovation - explained * sigma)
        # the cover model's innovations are white at rest: its scales stay 1. A slow average: a
        # sample a second is as good as every tick's, for a tenth of the work
        if bank.filters.model == "pipe" and k % SCALE_EVERY == 0:
            # at rest (not during a contact or the hold after it, when what the twin was told of
            # it is still settling), but not only when the test is calm: a misfit that keeps it
            # leaning would never be learnt (a contact's first seconds weigh little over this time)
            rest = enabled & ~self.active[m] & ~alarm.fired & (t >= self.hold_until[m]) & self._twin_steady(bank, t)
            bank.test.learn_scale(rest, SCALE_EVERY * dt / (SCALE_TAUS * self._baseline_tau_s("pipe")))
        seg.record(innovation)
        points = seg.update(k, innovation)
        if any_set(alarm.fired):
            step_w = alarm.theta_w * sigma  # the step found, in watts (the test's is per unit of spread)
            # heat flows from the warmer side: a step of the wrong sign for the skin and the
            # cover is what is left of an earlier contact, not a new one; nor is a step of
            # less heat than the lightest touch gives
            wrong = alarm.fired & (np.sign(step_w) != np.sign(across)) & (np.abs(across) > SIGN_MARGIN_C)
            wrong |= alarm.fired & (np.abs(step_w) < self.o["min_contact_w"])  # too little heat for skin
            bank.test.clear(wrong)
            fired = alarm.fired & ~wrong
            # a step found soon after a contact was told over, of its sign and begun before its
            # end, is what the end's estimate left out of it: the twin restarts from the fast filter
            onset_at = t - (alarm.lag - 0.5) * dt
            rest = fired & ~self.pending[m] & (t < self.hold_until[m]) & (onset_at <= self.last_end[m] + 1.0) \
                & (np.sign(step_w) == self.last_sign[m])
            # so is a step of the other sign while an end waits to be told: the cover giving back
            # what the contact's end left in it (a cover warmed to skin temperature cools), not a
            # contact of its own. The contact may still resume, and then goes on as one
            rest |= fired & self.pending[m] & (np.sign(step_w) != np.sign(self.peak[m]))
            if any_set(rest):
                bank.twin.take_over(rest, bank.filters)
                bank.test.clear(rest)
                fired &= ~rest
            if any_set(fired):
                seg.start(fired, k, alarm.lag, sigma)
                theta, theta_std = seg.theta_w, seg.theta_std_w
                # the contact's level, fitted from its onset, must agree with the step the test
                # found and be heat a skin can give; otherwise the twin has lost the plant (a
                # jump of the water at a switch, a reading off): it restarts from the fast filter
                lost = fired & ((np.sign(theta) != np.sign(step_w)) | (np.abs(theta) > self.o["max_contact_w"]))
                if any_set(lost):
                    seg.stop(lost)
                    bank.twin.take_over(lost, bank.filters)
                    bank.test.clear(lost)
                    fired &= ~lost
                for j in np.flatnonzero(fired):
                    i = m[j]
                    self.active[i] = True
                    changed_at = t - (alarm.lag[j] - 0.5) * dt
                    if self.pending[i] and np.sign(theta[j]) == np.sign(self.peak[i]):
                        self.pending[i] = False  # the contact went on: its end was not one
                        self.p_grasp[i] = np.nan  # nor were the odds weighed at it the whole contact's
                        self.segment_start[i] = changed_at
                        continue
                    events += self._confirm_end(np.arange(len(self.active)) == i, cover)
                    self.onset[i] = self.segment_start[i] = changed_at
                    self.onset_cover_c[i] = cover[i]
                    self.p_grasp[i] = np.nan
                    self.closed_j[i] = 0.0
                    self.peak[i] = theta[j]
                    self.peak_std[i] = theta_std[j]
                    self.peak_from_start[i] = True
                    events.append(self._event(i, "start", t, None, cover[i], energy_j=theta[j] * (t - self.onset[i])))
        closing = points.ended | points.changed
        if not any_set(closing):
            return events
        since_onset = k - seg.onset_tick + 1
        # the odds of a grasp, where the model's likelihoods are to be trusted: with a surface
        # sensor (through the pipe alone the water model's misfit outweighs a contact's timing)
        if bank.filters.model == "cover":
            for j in np.flatnonzero(points.ended & (self.closed_j[m] == 0)):
                self._label_odds(bank, j, k, t, points, cover)
        # the closed segments become known to the twin
        bank.twin.account_contact(closing, points.before_w, since_onset, points.lag, self.heating,
                                  self._nominal_coupling())
        for j in np.flatnonzero(closing):
            i = m[j]
            at = t - (points.lag[j] - 0.5) * dt
            # no skin gives more than max_contact_w: a level beyond (a segment of a few ticks,
            # fitted roughly) carries no more energy than that
            self.closed_j[i] += self._bounded(points.before_w[j]) * (at - self.segment_start[i])
            self.segment_start[i] = at
            if self._peak_candidate(points.before_w[j], points.before_std_w[j]) and \
                    (self.peak_from_start[i] or abs(points.before_w[j]) > abs(self.peak[i])):
                self.peak[i] = points.before_w[j]
                self.peak_std[i] = points.before_std_w[j]
                self.peak_from_start[i] = False
            if points.ended[j]:  # told once no contact of the same sign resumes within confirm_s
                self.pending[i] = True
                self.pending_until[i] = t + self.o["confirm_s"]
                self.pending_end[i] = at
        if any_set(points.changed):
            seg.change(points.changed, k, points.lag, points.before_w)
        if any_set(points.ended):
            seg.stop(points.ended)
            bank.test.clear(points.ended)
            self._finish(np.isin(np.arange(len(self.active)), m[points.ended]), t)
        return events

    def _bounded(self, level_w: float) -> float:
        """A level within what a contact can give (``max_contact_w`` either way)."""
        bound = float(self.o["max_contact_w"])
        return min(max(float(level_w), -bound), bound)

    def _peak_candidate(self, level_w: np.ndarray | float, std_w: np.ndarray | float) -> np.ndarray | bool:
        """Whether a segment's level may be its contact's peak: clear of its noise (a segment of
        a few ticks is known only roughly) and heat a skin can give."""
        size = np.abs(level_w)
        return (size > PEAK_SIGMA * std_w) & (size <= self.o["max_contact_w"])

    def _label_odds(self, bank: Bank, j: int, k: int, t: float, points: ChangePoints, cover: np.ndarray) -> None:
        """A contact of one segment has ended on a patch with a surface sensor: how likely it is
        a grasp (:meth:`ContactSegments.grasp_probability`), over ends within the test's window
        of the one found, the onset too, and not before the patch's warm-up ended or its last
        contact did. Not for a contact longer than the segments' window: its onset is out of
        what the odds can weigh, and its label is its mean's."""
        i, dt = bank.members[j], self.dt
        if t - self.onset[i] >= (bank.segments.m - 1) * dt:
            return
        reach = int(round(self.o["window_s"] / dt))
        since = max(self.quiet_until[i], self.last_end[i])
        earliest = int((t - since) / dt) if np.isfinite(since) else bank.segments.m
        self.p_grasp[i] = bank.segments.grasp_probability(
            j, k, int(points.lag[j]), float(np.sign(points.before_w[j])), reach, max(earliest, 1),
            across_contact_k(float(cover[i]), self.o["skin_c"]), self.o["grasp_w_k"], self.o["skin_spread_c"])

    def _confirm_end(self, mask: np.ndarray, cover: np.ndarray, t: float | None = None,
                     certain: bool = True) -> list[ContactEvent]:
        """End events of the pending ends in ``mask`` (all due ones if ``t`` is given)."""
        if not any_set(self.pending):
            return []
        due = mask & self.pending
        if t is not None:
            due &= t >= self.pending_until
        events = [self._event(i, "end", self.t_now, float(self.pending_end[i]), cover[i], energy_j=self.closed_j[i],
                              certain=certain) for i in np.flatnonzero(due)]
        self.last_end[due] = self.pending_end[due]
        self.last_sign[due] = np.sign(self.peak[due])
        self.pending &= ~due
        return events

    def _event(self, i: int, phase: str, t: float, end_s: float | None, cover_c: float, *, energy_j: float,
               certain: bool = True) -> ContactEvent:
        odds = float(self.p_grasp[i]) if phase == "end" else None
        # how well the heat flow a label divides is known: with a surface sensor, the level's
        # std (a start's mean is its level; an end is labelled by its peak). Through the pipe
        # alone not at all: the level is the water model's view of it, whose error is no noise
        # (the bench's energies there are 1.7 to 9 times the truth), so the label is a guess
        heat_std = float(self.peak_std[i]) if self.has_surface[i] else math.inf
        return contact_event(self.names[i], phase, t, float(self.onset[i]), end_s, float(self.peak[i]),
                             float(energy_j), float(cover_c), self.o["skin_c"], self.o["grasp_w_k"], certain,
                             grasp_probability=odds,
                             # through the pipe alone the peak is the water's low-passed view of it
                             onset_cover_c=float(self.onset_cover_c[i]) if phase == "end" and self.has_surface[i]
                             else None, peak_std_w=heat_std, mean_std_w=heat_std,
                             skin_spread_c=self.o["skin_spread_c"])

    def _finish(self, mask: np.ndarray, t: float) -> None:
        """Contacts in ``mask`` are over: back to the baseline, held for ``hold_s`` or half the
        contact's length if longer (a long contact leaves more of its model error behind),
        while new onsets need twice the threshold."""
        self.active &= ~mask
        self.hold_until[mask] = t + np.maximum(self.o["hold_s"], 0.5 * (t - self.onset[mask]))
