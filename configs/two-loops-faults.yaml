# Two loops on one skin, with faults to watch the guard at work: the `left` loop's Peltier
# sticks on heating at 10 min, its `back` valve sticks open for a minute at 5 min, and the
# right loop runs on. Try it:
#
#   skinframe run configs/two-loops-faults.yaml --duration 15m --speed max
#
# The run ends with the left loop tripped ("heater watch: ... stuck heating") and its
# covers and pipes cooling in the safe state; the right loop keeps its target.
# `skinframe bench faults` runs every kind of fault on this skin, one at a time.
skin: two-loops
tick_s: 0.1
devices:
  L: {kind: sim, seed: 3, initial_c: 30}
  R: {kind: sim, seed: 4, initial_c: 30}
loops:
  left:
    actuator: L
    peltier: {min_c: 5, max_c: 45, rate_c_s: 0.5, tau_s: 10}
    pump: {flow_ml_min: 600}
    controller: {kind: mpc, period_s: 1.0}
    sensors: {tank: L/ch0}
    branches:
      - name: front
        valve: 0
        patches:
          - {name: left.front, sensors: {pipe: L/ch1, surface: L/ch11}, target_c: 33}
      - name: back
        valve: 1
        patches:
          - {name: left.back, sensors: {pipe: L/ch2, surface: L/ch12}, target_c: 31}
  right:
    actuator: R
    peltier: {min_c: 10, max_c: 40, rate_c_s: 0.5}
    pump: {flow_ml_min: 600}
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: R/ch0}
    patches:
      - {name: right.one, valve: 0, sensors: {pipe: R/ch1, surface: R/ch11}, target_c: 30}
safety:
  cover_max_c: 41
  watch: {fraction: 0.25, runaway_c: 5, stuck_s: 10}   # the defaults, written out
  contact_limits:
    - {after_s: 60, min_c: 15}
    - {after_s: 600, max_c: 41}
scenario:
  touches:
    - {patch: right.one, onset_s: 120, duration_s: 20, kind: grasp}
  targets:
    - {at_s: 240, patch: left.back, target_c: 29}
  faults:
    - {device: L, valve: 1, kind: valve_stuck_open, at_s: 300, duration_s: 60}
    - {device: L, kind: peltier_stuck_heating, at_s: 600}
