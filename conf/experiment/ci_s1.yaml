# @package _global_
# CI baseline, part 1 of 2 (with ci_s4): scenario 1, LSLA m = 3 at l = 1, 2, 3, 20 runs each
# (3 cells).
#   aoa-run -m experiment=ci_s1
defaults:
  - override /scenario: s1
  - override /planner: lsla

experiment: ci_s1
out: results/${experiment}
runs: 20
planner:
  m: 3

hydra:
  sweeper:
    params:
      planner.l: 1,2,3
