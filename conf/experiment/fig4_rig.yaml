# @package _global_
# Paper Fig. 4, RIG half: scenario 2 (10 km square), r_near = 4 and 10 km over the number of
# sampled waypoints n_samples. The LSLA half is fig4_lsla.
#   aoa-run -m experiment=fig4_rig
defaults:
  - override /scenario: s2
  - override /planner: rig

experiment: fig4_rig
out: results/${experiment}

hydra:
  sweeper:
    params:
      planner.r_near: 4.0,10.0
      planner.n_samples: 9,27,45,81
