# @package _global_
# Paper Fig. 4, RIG half: scenario 2 (10 km square), r_near = 4 and 10 km over the number of
# sampled waypoints n_samples. The LSLA half is fig4_lsla.
#   aoa-run -m experiment=fig4_rig
defaults:
  - override /scenario: s2
  - override /planner: rig

experiment: fig4_rig
out: results/${experiment}
# Longer edges than the planner's defaults (1 km / 3 km): with them the tree spans at most
# 4 km and r_near = 4 and 10 would build nearly the same trees (docs/RESULTS.md, "RIG-tree defaults").
planner:
  step: 2.0
  budget: 4.0

hydra:
  sweeper:
    params:
      planner.r_near: 4.0,10.0
      planner.n_samples: 9,27,45,81
