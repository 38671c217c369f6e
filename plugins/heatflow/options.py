"""The options of the ``heatflow`` and ``heatflow-paper`` observers (light: imported to
validate a layout, without the filters and detectors)."""

from __future__ import annotations

from skinframe.plugin.schema import Field
from skinframe_plugins.sim.presets import OVERRIDABLE, PRESETS

NOT_OBSERVED = ("peltier_tau_s", "peltier_rate_c_s", "c_tank_j_k", "r_plate_tank_k_w", "r_tank_amb_k_w")
"""Preset parameters of the plate and the tank: the observers read the tank, they do not model it."""

NETWORK_OPTIONS = {
    "params": Field(str, "default", choices=tuple(PRESETS),
                    doc="the patch network assumed (a simulator preset), before the overrides below"),
    **{name: Field(int if name == "tube_segments" else float, None, min=0, min_exclusive=name.startswith(("c_", "r_")),
                   nullable=True, doc="override of the network parameter")
       for name in OVERRIDABLE if name not in NOT_OBSERVED},
}

SENSOR_OPTIONS = {
    "noise_c": Field(float, 0.01, min=1e-5, max=5, doc="std of a reading's noise (measure it at rest)"),
    "quantum_c": Field(float, 0.01, min=0, max=1, doc="resolution of a reading"),
}

SCHEMA = {
    **NETWORK_OPTIONS,
    **SENSOR_OPTIONS,
    "bandwidth_hz": Field(float, 0.25, min=0.001, max=5, doc="bandwidth of the reported heat-flow estimate"),
    "pipe_bandwidth_hz": Field(float, 0.02, min=0.0001, max=5,
                               doc="the same for pipe-only patches (the heat they see is slow, the noise not)"),
    "false_alarms_per_h": Field(float, 1.0, min=1e-4, max=3600, doc="false contacts per patch per hour, at rest"),
    "window_s": Field(float, 15.0, min=0.5, max=120, doc="longest onset the test looks back for (light touches)"),
    "pipe_window_s": Field(float, 45.0, min=0.5, max=300,
                           doc="the same for pipe-only patches (heat reaches the pipe through the cover, slowly)"),
    "min_on_s": Field(float, 0.1, min=0, max=10, doc="the test must hold this long before a contact starts"),
    "end_sigma": Field(float, 2.0, min=0, max=10,
                       doc="a contact also ends once its level is within this many std of zero"),
    "baseline_tau_s": Field(float, 120.0, min=1, max=86400, doc="time scale of the no-contact baseline's drift"),
    "pipe_baseline_tau_s": Field(float, 600.0, min=1, max=86400,
                                 doc="the same for pipe-only patches (a contact takes tens of seconds to show "
                                     "in the pipe: a faster baseline would take up part of it first)"),
    "hold_s": Field(float, 20.0, min=0, max=3600,
                    doc="after a contact (or half its length if longer): baseline frozen, onsets need "
                        "twice the threshold"),
    "warmup_s": Field(float, 30.0, min=0, max=3600, doc="no detection while the filters settle at start"),
    "pipe_warmup_s": Field(float, 30.0, min=0, max=3600,
                           doc="the same for pipe-only patches (longer where the water warms far from "
                               "ambient at start: their model follows that transient slowly)"),
    "switch_settle_s": Field(float, 2.0, min=0, max=60,
                             doc="pipe-only patches: readings ignored this long after a pump or valve switch"),
    "confirm_s": Field(float, 1.5, min=0, max=60,
                       doc="an end must hold this long, and is told this long after, unless the contact resumes "
                           "(then it was none)"),
    "min_contact_w": Field(float, 0.05, min=0, max=100,
                           doc="the least heat flow (W) that counts as contact (a light touch gives about 0.2)"),
    "max_contact_w": Field(float, 20.0, min=0.1, max=10000,
                           doc="the most heat flow (W) a contact gives (a firm grasp of 45 degC skin on a 15 degC "
                               "cover of the prototype's size: 20); a step beyond is the model losing the plant"),
    "skin_c": Field(float, 34.0, min=20, max=45, doc="skin temperature assumed for the label and the sign check"),
    "skin_spread_c": Field(float, 1.0, min=0, max=10,
                           doc="how far (one std) a skin's temperature may be from skin_c: a label's confidence "
                               "allows for it"),
    "poor_delay_s": Field(float, 5.0, min=0, max=3600,
                          doc="warn at start-up about each patch on which a firm grasp at its target is expected to "
                              "take longer than this to be found"),
    "grasp_w_k": Field(float, 0.25, min=1e-4, max=100,
                       doc="contact conductance (W/K) from which a contact is a grasp, not a touch"),
}


TABLE1 = {  # heat, cool
    "c_w_j_k": (197.41, 182.79),
    "c_c_j_k": (0.40, 0.10),
    "r_w_k_w": (6.00, 5.56),
    "r_c_k_w": (120.12, 30.03),
}

PAPER_SCHEMA = {
    **{name: Field(float, heat, min=0, min_exclusive=True, doc="Table 1, heating")
       for name, (heat, _) in TABLE1.items()},
    **{name.replace("_j_k", "_cool_j_k").replace("_k_w", "_cool_k_w"): Field(float, cool, min=0, min_exclusive=True,
                                                                             doc="Table 1, cooling")
       for name, (_, cool) in TABLE1.items()},
    "r_aw_k_w": Field(float, 2.1, min=0, min_exclusive=True, doc="Table 1: pipe to ambient"),
    "ambient_c": Field(float, 22.0, min=0, max=45, doc="ambient temperature used for q_aw"),
    "threshold_w": Field(float, 2e-4, min=0, min_exclusive=True,
                         doc="|q_i| above which there is contact (set it from a no-contact run)"),
    "skin_c": Field(float, 34.0, min=20, max=45, doc="skin temperature assumed for the label"),
    "grasp_w_k": Field(float, 0.25, min=1e-4, max=100, doc="contact conductance from which a contact is a grasp"),
}
