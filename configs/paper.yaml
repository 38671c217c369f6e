# The published prototype: one 3 x 6 cm gel-on-foam patch with a water pipe inside, fed
# from a Peltier-controlled copper tank. The simulator's `paper` preset uses the
# prototype's identified network (Table 1 of the paper, docs/explanation/control.md) directly, and the patch's model
# is the same parameter set.
skin: paper
tick_s: 0.1
devices:
  proto: {kind: sim, preset: paper, seed: 1, noise_c: 0.01}
loops:
  main:
    actuator: proto
    # The paper network passes about a quarter of the tank's rise to the pipe (R_aw is
    # small next to R_w), so the Peltier needs a wide range to reach 27 degC.
    peltier: {min_c: 0, max_c: 55}
    pump: {flow_ml_min: 300}
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: proto/ch0}
    model: sim-paper      # the FOPDT a step test identifies on the `paper` preset (Table 1 network)
    observer: {kind: heatflow, params: paper}   # contact detection on the same network
    patches:
      - name: cover
        valve: 0
        sensors: {pipe: proto/ch1, surface: proto/ch2}
        target_c: 25
