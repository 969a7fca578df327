# @package _global_
# RIG study, claim 6 (docs/REPRODUCTION.md "RIG study"): the paper's Fig. 4a says RIG with
# r_near = 4 km and few samples is ~2 orders of magnitude worse than with r_near = 10 km
# (scenario 2). r_near can only matter when the tree spans more than r_near (RIGParams), so
# the grid crosses r_near with edge lengths (`step` 14 km: Steer goes all the way to the
# sample in the 10 km square), budgets and the sampling box (the scenario's square, or a
# 3 km half-width square around the vehicle), at 9 samples. Runs 0-9 of seed 0 in every
# cell (common random numbers; scenario 2's divergent run 11 is not among them).
#   aoa-run -m experiment=rig_claim6
#   aoa-analyze results/rig_claim6 --no-figures
#   aoa-analyze compare results/rig_claim6/<r_near=4 cell> results/rig_claim6/<r_near=10 cell> --json
defaults:
  - override /scenario: s2
  - override /planner: rig

experiment: rig_claim6
out: results/${experiment}
runs: 10
planner:
  n_samples: 9

hydra:
  sweeper:
    params:
      planner.around_vehicle: null,3.0
      planner.step: 1.0,4.0,14.0
      planner.budget: 4.0,14.0
      planner.r_near: 4.0,10.0
