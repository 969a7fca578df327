# Scenario 2 (paper Fig. 4, LSLA vs RIG): scenario 1 in a 10 x 10 km square.
defaults:
  - s1
  - _self_

name: s2
beacons:
  area: 10.0
