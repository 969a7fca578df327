# Baseline: fly straight (omega = 0).
defaults:
  - /schema/planner/straight@_here_
  - _self_

name: straight
