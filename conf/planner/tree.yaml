# Deep look-ahead by pruned tree search over beliefs (docs/MODEL.md §Planners / Tree search).
# depth: levels; hold: filter steps per level (turn rate held); m: turn rates per node
# (evenly spaced over [-omega_max, omega_max], as LSLA); beam: partial branches kept per
# depth (0 = all); dominance: drop nodes dominated by a nearby kept node (within
# prune_radius km, prune_heading rad, covariance below (1 + prune_tol) times);
# objective / branch / predict_beacons as LSLA; discount: weight discount^(s-1) of the node
# at filter step s; terminal_weight: weight of log det P of the branch's last node.
defaults:
  - /schema/planner/tree@_here_
  - _self_

name: tree
depth: 10
hold: 2
m: 3
beam: 27
dominance: false
prune_radius: 0.03
prune_heading: 0.05
prune_tol: 0.05
objective: posterior
branch: all
discount: 1.0
terminal_weight: 0.0
predict_beacons: false
