# Scenario 2 (paper Fig. 4, LSLA vs RIG): as s1 but a 10 x 10 km square.
name: s2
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
loss: []
# final window of the average objective / settling time: the last 200 s
window_s: 200.0
