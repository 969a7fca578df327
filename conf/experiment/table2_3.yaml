# @package _global_
# Paper Tables 2-3: scenario 1 (mobile beacons, 20 km square), LSLA over l x m (20 cells).
#   aoa-run -m experiment=table2_3
# (100 runs per cell; cells in results/table2_3/planner.l=<l>,planner.m=<m>)
defaults:
  - override /scenario: s1
  - override /planner: lsla

experiment: table2_3
out: results/${experiment}

hydra:
  sweeper:
    params:
      planner.l: 1,2,3,4
      planner.m: 3,4,5,6,7
