# @package _global_
# Ablation (beyond the paper): the LSLA node objective on scenario 1 — posterior (default),
# predicted (Eq. 11 read literally: with l = 1 it carries no information about the beacons)
# and trace (A-optimality) — at depth l = 1 and l = 3, m = 3 (6 cells).
# The planner baselines are ablation_baselines.
#   aoa-run -m experiment=ablation_objective
defaults:
  - override /scenario: s1
  - override /planner: lsla

experiment: ablation_objective
out: results/${experiment}
planner:
  m: 3

hydra:
  sweeper:
    params:
      planner.objective: posterior,predicted,trace
      planner.l: 1,3
