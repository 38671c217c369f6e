# The right forearm of a two-arm robot, one of configs/body/'s two layouts: run each as
# its own daemon, and watch both arms' contacts, with where they are, from one subscriber
# (docs/guide/across-hosts.md):
#   skinframe run configs/body/left-forearm.yaml --speed 10 &
#   skinframe run configs/body/right-forearm.yaml --speed 10 &
#   skinframe events --zenoh --zenoh-connect tcp/127.0.0.1:7451 --zenoh-connect tcp/127.0.0.1:7452 --follow --text
# Positions are in the r_forearm frame (x along the forearm from the elbow, z up), in metres.
skin: right-forearm
tick_s: 0.1
devices:
  board1: {kind: sim, seed: 12}
loops:
  arm:
    actuator: board1
    peltier: {min_c: 10, max_c: 40, rate_c_s: 0.5}
    pump: {flow_ml_min: 600}
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: board1/ch0}
    geometry: {link: r_forearm, body_part: right_arm, area_m2: 0.0025}
    branches:
      - name: upper
        valve: 0
        patches:
          - {name: right.upper.top, sensors: {pipe: board1/ch1, surface: board1/ch11}, target_c: 31,
             geometry: {position_m: [0.06, 0, 0.035], normal: [0, 0, 1]}}
          - {name: right.upper.side, sensors: {pipe: board1/ch2, surface: board1/ch12}, target_c: 31,
             geometry: {position_m: [0.06, -0.035, 0], normal: [0, -1, 0]}}
      - name: lower
        valve: 1
        patches:
          - {name: right.lower.top, sensors: {pipe: board1/ch3, surface: board1/ch13}, target_c: 30,
             geometry: {position_m: [0.16, 0, 0.03], normal: [0, 0, 1]}}
          - {name: right.lower.under, sensors: {pipe: board1/ch4, surface: board1/ch14}, target_c: 30,
             geometry: {position_m: [0.16, 0, -0.03], normal: [0, 0, -1]}}
safety: {cover_max_c: 41, trip_max_c: 43, cover_min_c: 15}
transports:
  zenoh: {kind: zenoh, listen: [tcp/127.0.0.1:7452], telemetry_hz: 1}
scenario:
  touches:
    - {patch: right.upper.top, onset_s: 330, duration_s: 8, kind: grasp}
    - {patch: right.lower.under, onset_s: 390, duration_s: 20, kind: grasp, skin_c: 34}
