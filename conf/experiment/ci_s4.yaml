# @package _global_
# CI baseline, part 2 of 2 (with ci_s1): scenario 4 shortened to 400 s (window 100 s),
# RIG with 9 sampled waypoints, r_near = 10 km, 50 runs (1 cell).
#   aoa-run -m experiment=ci_s4
defaults:
  - override /scenario: s4
  - override /planner: rig

experiment: ci_s4
out: results/${experiment}
runs: 50
scenario:
  duration: 400.0
  window_s: 100.0
planner:
  n_samples: 9
  r_near: 10.0
