# @package _global_
# Leaderboard (docs/LEADERBOARD.md), part 2 of 3: LSLA with a one-step look-ahead (l=1, m=3) on every
# scenario, 100 runs each (6 cells, beside part 1's cells in results/leaderboard).
#   aoa-run -m experiment=leaderboard_lsla1
defaults:
  - override /scenario: s1
  - override /planner: lsla

experiment: leaderboard_lsla1
out: results/leaderboard

hydra:
  sweeper:
    params:
      scenario: s1,s2,s3a,s3b,s4,s5
      planner: lsla
      planner.l: 1
