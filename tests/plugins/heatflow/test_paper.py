"""The ``heatflow-paper`` observer: the prototype's eq. 4, checked against the continuous
transfer functions it is discretised from, and its fixed-threshold contact decision."""

from __future__ import annotations

import numpy as np
import scipy.signal as ss

from skinframe.config.reader import parse_layout
from skinframe.engine.skin import Skin
from skinframe.lab.bench.replay import build_observer
from skinframe.records import LoopCommand, LoopState
from skinframe_plugins.heatflow.options import TABLE1
from tests.helpers.common import ONE_PATCH

DT = 0.1


def observer(**options):
    layout = parse_layout(ONE_PATCH, "<one patch>")
    loop = next(iter(layout.loops.values()))
    return build_observer(Skin(layout).plugins.registry, "heatflow-paper", loop, loop.patches, options, DT)


def state(t: float, pipe_c: float, tank_c: float, pump: float, peltier_c: float) -> LoopState:
    return LoopState(t=t, tank_c=tank_c, peltier_c=peltier_c, pump_duty_pct=pump, flow_ml_min=300.0, fault_flags=0,
                     pipe_c=np.array([pipe_c]), surface_c=np.array([np.nan]), inlet_c=np.array([np.nan]),
                     target_c=np.array([25.0]), controlled_c=np.array([pipe_c]), valid=np.array([True]),
                     heat_flow_w=np.zeros(1), contact=np.zeros(1, dtype=bool), last_command=LoopCommand.safe(1),
                     valve_open=np.array([True]))


def eq4_continuous(t: np.ndarray, t_w: np.ndarray, q_in: np.ndarray) -> np.ndarray:
    """Eq. 4 with Table 1's heating set, simulated finely from the continuous transfer functions."""
    c_w, c_c, r_c = TABLE1["c_w_j_k"][0], TABLE1["c_c_j_k"][0], TABLE1["r_c_k_w"][0]
    den = np.polymul([r_c * c_w, 1.0], [r_c * c_c, 1.0])
    y_w = ss.lsim((ss.TransferFunction([r_c * c_w * c_c, c_w + c_c, 0.0], den)), t_w - t_w[0], t)[1]
    y_q = ss.lsim((ss.TransferFunction([-r_c * c_c, -1.0], den)), q_in - q_in[0], t)[1]
    return y_w + y_q - q_in[0]


def test_eq4_is_the_continuous_transfer_function_discretised():
    t = np.arange(0, 600, DT)
    t_w = 25.0 + 0.5 * np.sin(2 * np.pi * t / 120.0) + 0.3 * (t > 200)
    tank, pump = 27.0, np.where((t // 90) % 2 == 0, 100.0, 0.0)  # the pump switches, as bang-bang does
    q_in = np.where(pump > 0, (tank - t_w) / TABLE1["r_w_k_w"][0], 0.0) + (22.0 - t_w) / 2.1
    obs = observer()
    got = np.array([obs.update(state(tk, w, tank, p, 40.0)).heat_flow_w[0] for tk, w, p in zip(t, t_w, pump)])
    want = eq4_continuous(t, t_w, q_in)
    assert np.max(np.abs(got - want)) < 0.02 * np.max(np.abs(want))


def test_the_fixed_threshold_decides_contact():
    obs = observer(threshold_w=0.002)
    t = np.arange(0, 200, DT)
    t_w = 25.0 + np.clip(np.minimum(t - 100, 110 - t) / 2.0, 0, 1) * 0.5  # a warm pulse of the pipe
    tank = 25.0 + 3.0 * TABLE1["r_w_k_w"][0] / 2.1  # at rest the water brings what the pipe loses to ambient
    out = [obs.update(state(tk, w, tank, 100.0, 40.0)) for tk, w in zip(t, t_w)]
    flow = np.array([o.heat_flow_w[0] for o in out])
    contact = np.array([o.contact[0] for o in out])
    assert contact.any() and np.array_equal(contact, np.abs(flow) > 0.002)
    events = [e for o in out for e in o.events]
    assert [e.phase for e in events][:2] == ["start", "end"]
    assert events[0].onset_s == t[np.argmax(contact)]


def test_cooling_uses_table1_cooling_parameters():
    heat, cool = observer(), observer()
    for k in range(50):  # the Peltier warmer than the tank: heating; colder: cooling
        a = heat.update(state(k * DT, 25.0 + 0.01 * k, 25.0, 0.0, 30.0)).heat_flow_w[0]
        b = cool.update(state(k * DT, 25.0 + 0.01 * k, 25.0, 0.0, 20.0)).heat_flow_w[0]
    assert heat.heating and not cool.heating and a != b


def test_its_contacts_are_never_timed_by_the_guard_which_holds_its_patches_to_the_contact_limits():
    """A threshold on the pipe's heat flow lets a long grasp fall under it as the cover warms:
    the guard must not time what it tells."""
    assert observer().times_contacts().tolist() == [False]
    layout = parse_layout(ONE_PATCH.replace("    controller:", "    observer: {kind: heatflow-paper}\n    controller:"))
    assert Skin(layout).guard.untimed["arm"].tolist() == [True]
