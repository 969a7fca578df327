# @package _global_
# Leaderboard (docs/LEADERBOARD.md), part 3 of 3: RIG-tree with its defaults on every scenario, 100 runs
# each (6 cells, beside part 1's cells in results/leaderboard). The slowest part: in scenarios
# 4-5 a RIG run costs ~25x an LSLA run.
#   aoa-run -m experiment=leaderboard_rig
defaults:
  - override /scenario: s1
  - override /planner: rig

experiment: leaderboard_rig
out: results/leaderboard

hydra:
  sweeper:
    params:
      scenario: s1,s2,s3a,s3b,s4,s5
      planner: rig
