# @package _global_
# Paper Fig. 5: beacon loss at 200 s, one beacon (s3a) or two (s3b); LSLA l=3, m=3,
# branch=all and RIG r_near=10 km with 81 waypoints (4 cells). These are the planners' own
# defaults (LSLAParams, RIGParams): the sweep swaps the planner group, so group-specific
# values cannot be set here.
#   aoa-run -m experiment=fig5
defaults:
  - override /scenario: s3a
  - override /planner: lsla

experiment: fig5
out: results/${experiment}

hydra:
  sweeper:
    params:
      scenario: s3a,s3b
      planner: lsla,rig
