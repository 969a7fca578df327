# @package _global_
# Leaderboard (docs/LEADERBOARD.md), part 1 of 3: straight, loiter, LSLA l=3 m=3 (its defaults), the deep
# tree search and the cross-entropy planner (their defaults) on every scenario, 100 runs each
# (30 cells). With leaderboard_lsla1 and leaderboard_rig into the same root:
#   make leaderboard            (runs the three, then writes docs/LEADERBOARD.md)
#   aoa-run -m experiment=leaderboard
defaults:
  - override /scenario: s1
  - override /planner: lsla

experiment: leaderboard
out: results/leaderboard

hydra:
  sweeper:
    params:
      scenario: s1,s2,s3a,s3b,s4,s5
      planner: straight,loiter,lsla,tree,cem
