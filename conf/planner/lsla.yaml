# Planner 1: l-step look-ahead over the turn rate (docs/MODEL.md §Planners / LSLA).
# l: depth, m: children per node (turn rates evenly spaced over [-omega_max, omega_max]).
# objective: posterior (default) | predicted (Eq. 11 literally) | trace | logdet
# branch: all (sum of node objectives along the branch) | leaf (leaf objective only)
# predict_beacons: move mobile beacons forward at their current velocity during the
#   look-ahead (beyond the paper; the paper keeps them still)
defaults:
  - /schema/planner/lsla@_here_
  - _self_

name: lsla
l: 3
m: 3
objective: posterior
branch: all
predict_beacons: false
