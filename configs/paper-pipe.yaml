# The prototype in its Experiment 2 mode: the patch has no surface sensor, so both the
# controller and the contact observer work from the pipe temperature alone (and the
# tank's). Same network as configs/paper.yaml (the simulator's `paper` preset).
#   skinframe run configs/paper-pipe.yaml --scenario configs/scenarios/experiment2.yaml --duration 330s --speed max
#   skinframe bench detect --plot experiment2.png      (both observers, with the figure)
skin: paper-pipe
tick_s: 0.1
devices:
  proto: {kind: sim, preset: paper, seed: 2, noise_c: 0.01, initial_c: 23}
loops:
  main:
    actuator: proto
    peltier: {min_c: 0, max_c: 55}
    pump: {flow_ml_min: 300}
    controller: {kind: paper-mpc, period_s: 1.0}
    sensors: {tank: proto/ch0}
    model: sim-paper      # a patch without a surface sensor uses the pipe variant of the set
    observer: {kind: heatflow, params: paper}
    patches:
      - name: cover
        valve: 0
        sensors: {pipe: proto/ch1}
        target_c: 23
