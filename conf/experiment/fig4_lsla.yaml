# @package _global_
# Paper Fig. 4, LSLA half: scenario 2 (10 km square), branch=all and branch=leaf over tree
# depth l = 1..4 with m = 3 (m + ... + m^l = 3, 12, 39, 120 node evaluations per decision).
# The RIG half is fig4_rig (Hydra's basic sweeper takes one cartesian product, and the two
# planners have different parameters).
#   aoa-run -m experiment=fig4_lsla
defaults:
  - override /scenario: s2
  - override /planner: lsla

experiment: fig4_lsla
out: results/${experiment}
planner:
  m: 3

hydra:
  sweeper:
    params:
      planner.branch: all,leaf
      planner.l: 1,2,3,4
