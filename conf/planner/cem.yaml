# Receding-horizon cross-entropy optimisation of turn-rate sequences
# (docs/MODEL.md §Planners / Cross-entropy method).
# horizon: turn rates per plan, each held `hold` filter steps; samples per round, elites
# refit per round, iterations (rounds) per decision; init_std / min_std: first and minimum
# standard deviation, in units of omega_max; objective / branch / discount /
# terminal_weight / predict_beacons as planner=tree.
defaults:
  - /schema/planner/cem@_here_
  - _self_

name: cem
horizon: 8
hold: 2
samples: 24
elites: 4
iterations: 3
init_std: 0.5
min_std: 0.05
objective: posterior
branch: all
discount: 1.0
terminal_weight: 0.0
predict_beacons: false
