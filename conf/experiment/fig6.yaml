# @package _global_
# Paper Fig. 6: far stationary beacons (s4, 2000 s, start 30 km south); LSLA l=3, m=3 and
# RIG r_near=10 km, 81 waypoints (the planner files' defaults; 2 cells).
#   aoa-run -m experiment=fig6
defaults:
  - override /scenario: s4
  - override /planner: lsla

experiment: fig6
out: results/${experiment}

hydra:
  sweeper:
    params:
      planner: lsla,rig
