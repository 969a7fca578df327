# @package _global_
# RIG study, claim 9 (docs/REPRODUCTION.md "RIG study"): the paper's Fig. 7 says that in the
# tight-cluster scenario 5 LSLA ends several orders of magnitude below RIG. Full length
# (2000 s: the gap can only form after the vehicle reaches the cluster at ~1000 s), 6 runs of
# seed 0 per cell (common random numbers with the LSLA cell), RIG with 27 samples, over the
# sampling box (the scenario's 7 x 37 km box, or the paper's 20 km environment square of
# scenario 1, which the vehicle starts outside of) and replanning every 30 or 300 decisions.
# The square around the vehicle and the references are separate commands (docs/REPRODUCTION.md):
#   aoa-run -m experiment=rig_claim9
#   aoa-run -m experiment=rig_claim9 planner.bounds=null planner.around_vehicle=3.0
defaults:
  - override /scenario: s5
  - override /planner: rig

experiment: rig_claim9
out: results/${experiment}
runs: 6

hydra:
  sweeper:
    params:
      planner.n_samples: 27
      planner.bounds: null,[-10.0,10.0,-10.0,10.0]
      planner.replan_every: 30,300
