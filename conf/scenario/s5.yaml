# Scenario 5 (paper Fig. 7): as s4 with the beacons in a tight cluster near the origin.
# Units km, s, rad. P0 is the diagonal of the prior.
name: s5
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
    - [0.220, -0.308]
    - [0.137, 0.301]
    - [-0.475, 0.455]
loss: []
# the last 500 s
window_s: 500.0
