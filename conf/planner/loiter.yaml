# Baseline: loiter (constant turn at omega_max), the paper's usual uninformative behaviour.
defaults:
  - /schema/planner/loiter@_here_
  - _self_

name: loiter
