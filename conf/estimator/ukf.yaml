# Additive-noise UKF, 2n+1 = 7 scaled sigma points (Van der Merwe). The paper does not give
# alpha, beta, kappa; alpha=1, beta=2, kappa=0 keeps the weights non-negative for n = 3.
# redraw: draw fresh sigma points before the update (filterpy 2.x, Stone Soup);
# false = reuse the propagated points (filterpy 1.4.5). The planner uses the same.
alpha: 1.0
beta: 2.0
kappa: 0.0
redraw: true
