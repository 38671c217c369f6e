# The forearm cover of forearm.yaml on the reference board behind an SLCAN adapter (the
# Lawicel ASCII protocol of most cheap USB-CAN adapters: CANable, USBtin, Arduino-based ones;
# 500 kbit/s, node 1; docs/protocol.md). skinframe reads it with its own SLCAN reader (in
# blocks; line noise is counted and dropped; a pulled-out adapter is reopened when it comes
# back). An adapter that resets when its port opens needs bus_options: {sleep_after_open: 2}.
# Without hardware, an emulated board behind an emulated adapter (a pseudo-terminal):
#   skinframe emulate configs/forearm-slcan.yaml --slcan /tmp/slcan &
# and set channel: /tmp/slcan below. Everything but the device is the same layout.
skin: forearm
tick_s: 0.1
devices:
  board1: {kind: can, interface: slcan, channel: /dev/ttyACM0, node: 1}
loops:
  arm:
    actuator: board1
    peltier: {min_c: 10, max_c: 40, rate_c_s: 0.5}
    pump: {flow_ml_min: 900}     # 110 mL/min per patch: water cools less along a branch of three (at 600 the first patch sat 0.4 degC above the last)
    controller: {kind: bangbang, period_s: 1.0}
    sensors: {tank: board1/ch0}
    branches:
      - name: upper
        valve: 0
        patches:
          - {name: arm.upper.front, sensors: {pipe: board1/ch1, surface: board1/ch11}, target_c: 31}
          - {name: arm.upper.side, sensors: {pipe: board1/ch2, surface: board1/ch12}, target_c: 31}
          - {name: arm.upper.back, sensors: {pipe: board1/ch3, surface: board1/ch13}, target_c: 31}
      - name: lower
        valve: 1
        patches:
          - {name: arm.lower.front, sensors: {pipe: board1/ch4, surface: board1/ch14}, target_c: 30}
          - {name: arm.lower.side, sensors: {pipe: board1/ch5, surface: board1/ch15}, target_c: 30}
          - {name: arm.lower.back, sensors: {pipe: board1/ch6, surface: board1/ch16}, target_c: 30}
      - name: wrist
        valve: 2
        patches:
          - {name: arm.wrist.top, sensors: {pipe: board1/ch7, surface: board1/ch17}, target_c: 27}
      - name: wrist-under
        valve: 3
        patches:
          - {name: arm.wrist.under, sensors: {pipe: board1/ch8, surface: board1/ch18, inlet: board1/ch20}, target_c: 28}
safety: {cover_max_c: 41, trip_max_c: 43, cover_min_c: 15}
scenario:
  touches:
    - {patch: arm.upper.front, onset_s: 420, duration_s: 5, kind: grasp}
    - {patch: arm.lower.side, onset_s: 600, duration_s: 8, kind: touch}
    - {patch: arm.wrist.top, onset_s: 840, duration_s: 20, kind: grasp, skin_c: 34.5}
  targets:
    - {at_s: 900, patch: "arm.wrist.top", target_c: 28}
