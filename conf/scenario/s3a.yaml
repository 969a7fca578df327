# Scenario 3a (paper Fig. 5): scenario 2, and beacon 0 is not heard from 200 s on.
defaults:
  - s2
  - _self_

name: s3a
loss:
  - {beacon: 0, time: 200.0}
