# Planner 2: RIG-tree baseline (Hollinger & Sukhatme 2014), receding horizon (docs/MODEL.md §Planners / RIG-tree).
# step, budget, prune_radius, replan_every are not given by the paper; the defaults and their
# reasons are in aoa_ipp/planners/rig.py (RIGTree's docstring). Units km.
# bounds: [xmin, xmax, ymin, ymax] sampling box; null = the scenario's box (Scenario.box).
defaults:
  - /schema/planner/rig@_here_
  - _self_

name: rig
n_samples: 81
r_near: 10.0
step: 1.0
budget: 3.0
prune_radius: 1.0
replan_every: 30
objective: posterior
bounds: null
