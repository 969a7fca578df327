# Scenario 4 (paper Fig. 6): far stationary beacons; the vehicle starts 30 km south.
# Units km, s, rad. P0 is the diagonal of the prior.
name: s4
duration: 2000.0
T: 1.0
V: 0.030
omega_max: 0.1
d_min: 0.1
P0: [2.25, 2.25, 0.0076]
q: [1.0e-5, 1.0e-5, 1.0e-5]
sigma2: 6.8e-7
sigma2_min: 7.615e-5
x0: [0.0, -30.0, 3.141592653589793]
beacons:
  kind: stationary
  count: 3
  area: 20.0  # not used by stationary beacons
  speed: 0.0  # not used by stationary beacons
  positions:
    - [2.200, -3.084]
    - [1.374, 3.006]
    - [-4.750, 4.552]
loss: []
# the last 500 s
window_s: 500.0
