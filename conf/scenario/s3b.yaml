# Scenario 3b (paper Fig. 5): scenario 2, and beacons 0 and 1 are not heard from 200 s on.
defaults:
  - s2
  - _self_

name: s3b
loss:
  - {beacon: 0, time: 200.0}
  - {beacon: 1, time: 200.0}
