# Scenario 4 (paper Fig. 6): three stationary beacons, the vehicle starts 30 km south of them;
# lower noise than scenario 1; 2000 s, final window 500 s.
defaults:
  - s1
  - _self_

name: s4
duration: 2000.0
q: [1.0e-5, 1.0e-5, 1.0e-5]
sigma2: 6.8e-7
sigma2_min: 7.615e-5
x0: [0.0, -30.0, 3.141592653589793]
beacons:
  kind: stationary
  positions:
    - [2.200, -3.084]
    - [1.374, 3.006]
    - [-4.750, 4.552]
window_s: 500.0
