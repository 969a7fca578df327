# Scenario 5 (paper Fig. 7): scenario 4 with the beacons in a tight cluster near the origin.
defaults:
  - s4
  - _self_

name: s5
beacons:
  positions:
    - [0.220, -0.308]
    - [0.137, 0.301]
    - [-0.475, 0.455]
