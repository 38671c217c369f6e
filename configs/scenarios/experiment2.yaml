# The prototype's Experiment 2 for configs/paper-pipe.yaml: the pipe temperature is
# controlled through steps of 23, 24 and 25 degC of 90 s each, and the patch is grasped
# for 5 s (firm, warm hand) and touched softly for 5 s while it is.
targets:
  - {at_s: 0, patch: "*", target_c: 23}
  - {at_s: 90, patch: "*", target_c: 24}
  - {at_s: 180, patch: "*", target_c: 25}
touches:
  - {patch: cover, onset_s: 60, duration_s: 5, kind: grasp, skin_c: 34.0}
  - {patch: cover, onset_s: 200, duration_s: 5, kind: touch, skin_c: 34.0}
