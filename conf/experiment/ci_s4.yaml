# @package _global_
# CI baseline, part 2 of 2 (with ci_s1): scenario 4 shortened to 400 s (window 100 s),
# LSLA l=3, m=3 and RIG with 9 sampled waypoints, r_near = 10 km; 20 runs each (2 cells).
#   aoa-run -m experiment=ci_s4
defaults:
  - override /scenario: s4
  - override /planner: lsla

experiment: ci_s4
out: results/${experiment}
runs: 20
scenario:
  duration: 400.0
  window_s: 100.0

hydra:
  sweeper:
    params:
      planner: lsla,rig
      # swept (one value) rather than set: the key exists only once planner=rig is composed
