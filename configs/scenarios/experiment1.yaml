# The prototype's Experiment 1 as a scenario for configs/paper.yaml: cover steps of
# 23, 25, 27 degC heating; 21.5, 21, 20 degC cooling; then 23 and 24 degC heating after
# cooling to 21.5 degC. Each command is held for 20 minutes.
#   skinframe run configs/paper.yaml --scenario configs/scenarios/experiment1.yaml --duration 3h --speed max
#   skinframe bench mpc --plot experiment1.png     (all three controllers, with the figure)
targets:
  - {at_s: 0, patch: "*", target_c: 23}
  - {at_s: 1200, patch: "*", target_c: 25}
  - {at_s: 2400, patch: "*", target_c: 27}
  - {at_s: 3600, patch: "*", target_c: 21.5}
  - {at_s: 4800, patch: "*", target_c: 21}
  - {at_s: 6000, patch: "*", target_c: 20}
  - {at_s: 7200, patch: "*", target_c: 21.5}
  - {at_s: 8400, patch: "*", target_c: 23}
  - {at_s: 9600, patch: "*", target_c: 24}
