"""What a user would write without this project: LSLA node by node with filterpy 2.0.0.

Used only by the benchmark (and as a cross-check): a plain recursion over the look-ahead
tree, one filterpy ``UnscentedKalmanFilter`` predict + update per node, the update fed the
predicted measurement so that only the covariance changes (docs/MODEL.md §Objective).
"""
from __future__ import annotations

import copy

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from aoa_ipp.angles import circular_mean, wrap
from aoa_ipp.model import bearings, kinematics, measurement_variance


def _state_mean(sigmas, wm):
    x = np.empty(3)
    x[0] = np.dot(wm, sigmas[:, 0])
    x[1] = np.dot(wm, sigmas[:, 1])
    x[2] = circular_mean(sigmas[:, 2], wm)
    return x


def _state_residual(a, b):
    d = np.asarray(a, float) - b
    d[2] = wrap(d[2])
    return d


def _z_mean(sigmas, wm):
    return circular_mean(sigmas, wm, axis=0)


def _z_residual(a, b):
    return wrap(np.asarray(a, float) - b)


def make_filter(model, alpha=1.0, beta=2.0, kappa=0.0):
    points = MerweScaledSigmaPoints(3, alpha=alpha, beta=beta, kappa=kappa)
    ukf = UnscentedKalmanFilter(
        dim_x=3, dim_z=1, dt=model.T, points=points,
        fx=lambda x, dt, omega: kinematics(x, omega, model),
        hx=lambda x, beacons: bearings(x, beacons),
        x_mean_fn=_state_mean, z_mean_fn=_z_mean,
        residual_x=_state_residual, residual_z=_z_residual)
    ukf.Q = model.Q
    return ukf


def lsla_decide(mean, cov, beacons, model, l, m, ukf_template=None):
    """Node-by-node LSLA (posterior det objective, branch=all); returns (omega, cost)."""
    ukf = ukf_template or make_filter(model)
    omegas = np.linspace(-model.omega_max, model.omega_max, m)

    def expand(x, P, depth):
        best, best_w = np.inf, np.nan
        for w in omegas:
            f = copy.copy(ukf)
            f.x, f.P = x.copy(), P.copy()
            f.predict(omega=w)
            x_pred = f.x.copy()
            pos = x_pred[:2]
            if np.min(np.hypot(*(beacons - pos).T)) < model.d_min:
                continue
            R = np.diag(measurement_variance(f.x, beacons, model))
            f._dim_z = len(beacons)
            zp = bearings(f.x, beacons)
            f.update(zp, R=R, beacons=beacons)
            cost = np.linalg.det(f.P)
            if depth > 1:
                cost += expand(x_pred, f.P, depth - 1)[1]
            if cost < best:
                best, best_w = cost, w
        return best_w, best

    return expand(np.asarray(mean, float), np.asarray(cov, float), l)
