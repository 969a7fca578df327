# @package _global_
# CI baseline sweep, part 3: scenario 4 (far stationary beacons) shortened to 400 s, with
# LSLA l=3, m=3; 50 runs. Compared against baselines/ by `make check`.
#   aoa-run -m experiment=ci_s4_lsla
defaults:
  - override /scenario: s4
  - override /planner: lsla

experiment: ci_s4_lsla
out: results/${experiment}
runs: 50
scenario:
  duration: 400.0
  window_s: 100.0
planner:
  l: 3
  m: 3
