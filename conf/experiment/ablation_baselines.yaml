# @package _global_
# Ablation (beyond the paper): how much maneuvering buys on scenario 1 — fly straight, and
# loiter at omega_max (the usual, uninformative behaviour); compare with table2_3 (2 cells).
#   aoa-run -m experiment=ablation_baselines
defaults:
  - override /scenario: s1
  - override /planner: straight

experiment: ablation_baselines
out: results/${experiment}

hydra:
  sweeper:
    params:
      planner: straight,loiter
