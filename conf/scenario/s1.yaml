# Scenario 1 (paper Tables 2-3): three random-waypoint beacons in a 20 x 20 km square centred
# on the origin, 0.050 km/s; 500 s. Units km, s, rad. P0 is the diagonal of the prior.
name: s1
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
  area: 20.0
  speed: 0.050
  positions: null
loss: []
# final window of the average objective / settling time: the last 200 s
window_s: 200.0
