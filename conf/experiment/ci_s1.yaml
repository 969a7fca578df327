# @package _global_
# CI baseline, part 1 of 2 (with ci_s4): scenario 1, LSLA m = 3 at l = 1, 2, 3, 100 runs each (settling times need ~100: with fewer, sampling noise in A_k leaves the 5 % band late in the run)
# (3 cells).
#   aoa-run -m experiment=ci_s1
defaults:
  - override /scenario: s1
  - override /planner: lsla

experiment: ci_s1
out: results/${experiment}
runs: 100
planner:
  m: 3

hydra:
  sweeper:
    params:
      planner.l: 1,2,3
