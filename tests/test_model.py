"""Oracle tests for aoa_ipp.model (Eq. 1, Eq. 4-7) and its Jacobians.

Oracles: invariants of Eq. 1 (every step is a chord of length exactly V T, heading change
exactly T omega), central finite differences for the Jacobians (angle rows differenced
through wrap so the seam is handled), complex-number bearings, closed-form variances.
"""
import math

import numpy as np
import pytest

from aoa_ipp.angles import TWO_PI, wrap
from aoa_ipp.model import (
    ModelParams,
    bearings,
    bearings_jacobian,
    distances,
    kinematics,
    kinematics_jacobian,
    measurement_variance,
)

PI = np.pi
MODELS = [ModelParams(), ModelParams(V=0.2, T=2.5, omega_max=0.7)]


def seam_states(rng, n):
    """Random states, a third of them with headings within 1e-3 of +-pi."""
    s = np.column_stack([rng.uniform(-20, 20, n), rng.uniform(-20, 20, n), rng.uniform(-PI, PI, n)])
    k = n // 3
    s[:k, 2] = PI - rng.uniform(0, 1e-3, k)
    s[k : 2 * k, 2] = -PI + rng.uniform(0, 1e-3, k)
    return s


@pytest.mark.parametrize("p", MODELS)
def test_kinematics_chord_and_heading(p):
    rng = np.random.default_rng(10)
    n = 5000
    s = seam_states(rng, n)
    omega = rng.uniform(-p.omega_max, p.omega_max, n)
    omega[:4] = [p.omega_max, -p.omega_max, 0.0, p.omega_max]
    out = kinematics(s, omega, p)
    assert out.shape == (n, 3)
    step = np.hypot(out[:, 0] - s[:, 0], out[:, 1] - s[:, 1])
    np.testing.assert_allclose(step, p.V * p.T, rtol=1e-10, atol=0)
    # chord direction is the mid-arc heading phi + T omega / 2 (Eq. 1)
    direction = np.arctan2(out[:, 1] - s[:, 1], out[:, 0] - s[:, 0])
    assert np.max(np.abs(wrap(direction - s[:, 2] - 0.5 * p.T * omega))) < 1e-9
    dphi = wrap(out[:, 2] - s[:, 2])
    assert np.all(np.abs(dphi) <= p.T * p.omega_max * (1 + 1e-12))
    np.testing.assert_allclose(dphi, p.T * omega, rtol=0, atol=1e-14)
    assert np.all(out[:, 2] >= -PI) and np.all(out[:, 2] < PI)


def test_kinematics_broadcasts_and_closed_form():
    p = ModelParams()
    s = np.array([1.0, 2.0, PI - 0.01])
    out = kinematics(s, 0.1, p)
    arc = PI - 0.01 + 0.05
    want = [1 + 0.03 * math.cos(arc), 2 + 0.03 * math.sin(arc), PI - 0.01 + 0.1 - TWO_PI]
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-15)
    states = np.broadcast_to(s, (4, 5, 3))
    omegas = np.linspace(-0.1, 0.1, 5)
    out = kinematics(states, omegas, p)
    assert out.shape == (4, 5, 3)
    for j in range(5):
        assert np.array_equal(out[2, j], kinematics(s, omegas[j], p))


def fd_jacobian(f, x, h, angle_rows):
    """Central differences; rows in ``angle_rows`` are differenced through wrap."""
    cols = []
    for j in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[j] = h
        d = f(x + e) - f(x - e)
        d[..., angle_rows] = wrap(d[..., angle_rows])
        cols.append(d / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("p", MODELS)
def test_kinematics_jacobian_vs_finite_differences(p):
    rng = np.random.default_rng(11)
    s = seam_states(rng, 300)
    omega = rng.uniform(-p.omega_max, p.omega_max, 300)
    F = kinematics_jacobian(s, omega, p)
    assert F.shape == (300, 3, 3)
    for i in range(300):
        fd = fd_jacobian(lambda x: kinematics(x, omega[i], p), s[i], 1e-6, [2])
        # central differences: error ~ h^2 T V / 6 plus rounding ~ eps |x| / h
        np.testing.assert_allclose(F[i], fd, rtol=0, atol=1e-8)


def test_bearings_jacobian_vs_finite_differences():
    rng = np.random.default_rng(12)
    n, B = 300, 4
    s = seam_states(rng, n)
    rad = rng.uniform(0.3, 15, (n, B))
    ang = rng.uniform(-PI, PI, (n, B))
    ang[:, 0] = s[:, 2] + PI + rng.uniform(-1e-3, 1e-3, n)  # bearing at the seam
    beacons = s[:, None, :2] + rad[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    H = bearings_jacobian(s, beacons)
    assert H.shape == (n, B, 3)
    for i in range(n):
        fd = fd_jacobian(lambda x: bearings(x, beacons[i]), s[i], 1e-7, slice(None))
        # curvature of h is ~1/d^2 <= 11 km^-2: FD error ~ h^2/d^3 + eps/h ~ 1e-8
        np.testing.assert_allclose(H[i], fd, rtol=0, atol=1e-7)


def test_bearings_at_the_seam_and_vs_complex_oracle():
    # beacon straight behind: atan2(+0, -1) - 0 = pi, wrapped to -pi
    assert float(bearings(np.array([0.0, 0.0, 0.0]), np.array([[-1.0, 0.0]]))[0]) == -PI
    # beacon straight ahead of a vehicle heading pi
    assert float(bearings(np.array([0.0, 0.0, PI]), np.array([[-1.0, 0.0]]))[0]) == 0.0
    # just either side of the seam
    eps = 1e-4
    z = bearings(np.array([0.0, 0.0, 0.0]), np.array([[-1.0, eps], [-1.0, -eps]]))
    assert math.isclose(z[0], PI - math.atan(eps), abs_tol=1e-15)
    assert math.isclose(z[1], -PI + math.atan(eps), abs_tol=1e-15)
    rng = np.random.default_rng(13)
    s = seam_states(rng, 3000)
    b = rng.uniform(-20, 20, (3000, 3, 2))
    z = bearings(s, b)
    assert np.all(z >= -PI) and np.all(z < PI)
    rel = (b[..., 0] - s[:, None, 0]) + 1j * (b[..., 1] - s[:, None, 1])
    oracle = np.angle(rel * np.exp(-1j * s[:, None, 2]))
    assert np.max(np.abs(wrap(z - oracle))) < 1e-12


def test_measurement_variance_and_distances_closed_form():
    p = ModelParams(sigma2=6.8e-6, sigma2_min=3.04e-4)
    s = np.array([1.0, -2.0, 0.3])
    b = np.array([[4.0, 2.0], [1.0, -2.0], [-5.0, 6.0]])  # distances 5, 0, 10
    np.testing.assert_allclose(distances(s, b), [5.0, 0.0, 10.0], rtol=1e-15)
    np.testing.assert_allclose(
        measurement_variance(s, b, p), [25 * 6.8e-6 + 3.04e-4, 3.04e-4, 100 * 6.8e-6 + 3.04e-4], rtol=1e-14
    )
    # broadcasting over leading dims
    S = np.broadcast_to(s, (2, 3, 3))
    assert measurement_variance(S, b, p).shape == (2, 3, 3)


def test_params_Q_and_validation():
    p = ModelParams(T=2.0, q=(1e-4, 2e-4, 3e-4))
    np.testing.assert_array_equal(p.Q, np.diag([2e-4, 4e-4, 6e-4]))
    with pytest.raises(ValueError):
        ModelParams(V=0.0)
    with pytest.raises(ValueError):
        ModelParams(q=(1e-4, -1.0, 0.0))
    with pytest.raises(ValueError):
        ModelParams(sigma2=float("nan"))
