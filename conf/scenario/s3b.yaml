# Scenario 3b (paper Fig. 5): as s2, and beacons 0 and 1 are not heard from 200 s on.
name: s3b
duration: 500.0
T: 1.0
V: 0.030
omega_max: 0.1
d_min: 0.1
P0: [2.25, 2.25, 0.0076]
q: [1.0e-4, 1.0e-4, 1.0e-4]
sigma2: 6.8e-6
sigma2_min: 3.04e-4
x0: [0.0, 0.0, 3.141592653589793]
beacons:
  kind: random_waypoint
  count: 3
  area: 10.0
  speed: 0.050
  positions: null
loss:
  - {beacon: 0, time: 200.0}
  - {beacon: 1, time: 200.0}
# final window of the average objective / settling time: the last 200 s
window_s: 200.0
