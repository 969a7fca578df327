# @package _global_
# Paper Fig. 7: tight beacon cluster (s5); LSLA l=3, m=3 and RIG r_near=10 km, 81 waypoints
# (the planner files' defaults; 2 cells).
#   aoa-run -m experiment=fig7
defaults:
  - override /scenario: s5
  - override /planner: lsla

experiment: fig7
out: results/${experiment}

hydra:
  sweeper:
    params:
      planner: lsla,rig
