"""Oracle tests for aoa_ipp.ukf.

Oracles:
- filterpy 2.0.0 ``UnscentedKalmanFilter`` (scalar loops, its own sigma points via
  scipy's Cholesky), with angle hooks written here from scratch on ``math.remainder``;
  for ``redraw=False`` a subclass whose ``predict`` is filterpy 2.0.0's minus the redraw
  (exactly filterpy 1.4.5's predict), so ``update`` sees the propagated points;
- the closed-form Kalman filter on models where the unscented transform is exact;
- element-by-element calls (batching), removal of a beacon (heard masks).
"""
import math

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform

from aoa_ipp.angles import wrap
from aoa_ipp.model import ModelParams, bearings, bearings_jacobian, kinematics, kinematics_jacobian, measurement_variance
from aoa_ipp.ukf import (
    CovarianceNotPositiveDefinite,
    UKFParams,
    covariance_update,
    predict,
    sigma_points,
    state_mean,
    state_residuals,
    update,
    weighted_outer,
)

PI = math.pi
TAU = 2 * math.pi
MODEL = ModelParams()
N_CASES = 240
_MAX_ERR = {}  # largest relative error seen vs filterpy, per quantity (printed with -s)


# ------------------------------------------------------------------ filterpy oracle
def rem(a):
    return math.remainder(a, TAU)


def circ_mean_1d(values, Wm):
    """Our circular_mean definition, as a scalar loop: r + sum w wrap(a - r), r = central."""
    r = values[0]
    return rem(r + sum(w * rem(v - r) for v, w in zip(values, Wm)))


def x_mean_fn(sigmas, Wm):
    x = np.zeros(3)
    x[0] = sum(w * s[0] for s, w in zip(sigmas, Wm))
    x[1] = sum(w * s[1] for s, w in zip(sigmas, Wm))
    x[2] = circ_mean_1d(sigmas[:, 2], Wm)
    return x


def z_mean_fn(sigmas, Wm):
    return np.array([circ_mean_1d(sigmas[:, j], Wm) for j in range(sigmas.shape[1])])


def residual_x(a, b):
    d = np.array(a, dtype=float) - b
    d[2] = rem(d[2])
    return d


def residual_z(a, b):
    return np.array([rem(u - v) for u, v in zip(a, b)])


def state_add(x, dx):
    y = np.array(x, dtype=float) + dx
    y[2] = rem(y[2])
    return y


def fx(x, dt, omega):
    return kinematics(x, omega, MODEL)


def hx(x, beacons):
    return bearings(x, beacons)


class ReuseSigmasUKF(UnscentedKalmanFilter):
    """filterpy 2.0.0 with the redraw removed from ``predict`` (= filterpy 1.4.5's predict)."""

    def predict(self, dt=None, UT=None, fx=None, **fx_args):
        dt = self._dt if dt is None else dt
        UT = unscented_transform if UT is None else UT
        self.compute_process_sigmas(dt, fx, **fx_args)
        self.x, self.P = UT(self.sigmas_f, self.Wm, self.Wc, self.Q, self.x_mean, self.residual_x)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()


def filterpy_step(m, P, omega, z, heard, beacons, redraw=True):
    """One predict + update with filterpy. Returns (x_prior, P_prior, x_post, P_post)."""
    cls = UnscentedKalmanFilter if redraw else ReuseSigmasUKF
    nh = int(np.sum(heard))
    kf = cls(dim_x=3, dim_z=max(nh, 1), dt=MODEL.T, hx=hx, fx=fx,
             points=MerweScaledSigmaPoints(3, alpha=1.0, beta=2.0, kappa=0.0),
             x_mean_fn=x_mean_fn, z_mean_fn=z_mean_fn, residual_x=residual_x,
             residual_z=residual_z, state_add=state_add)
    kf.x, kf.P, kf.Q = np.array(m, dtype=float), np.array(P, dtype=float), MODEL.Q
    kf.predict(omega=omega)
    x_prior, P_prior = kf.x.copy(), kf.P.copy()
    if nh == 0:
        kf.update(None)
    else:
        bh = beacons[heard]
        R = np.diag(measurement_variance(kf.x, bh, MODEL))
        kf.update(z[heard], R=R, beacons=bh)
    return x_prior, P_prior, kf.x.copy(), kf.P.copy()


# ------------------------------------------------------------------ random cases
def random_cov(rng, pos_std, phi_std):
    A = rng.normal(size=(3, 3))
    C = A @ A.T + 0.3 * np.eye(3)
    d = 1 / np.sqrt(np.diag(C))
    C = C * d[:, None] * d[None, :]  # random correlation matrix
    s = np.array([pos_std * math.exp(rng.normal(0, 0.3)), pos_std, phi_std])
    return C * s[:, None] * s[None, :]


def random_case(rng, i):
    """A random filter step; cases cycle through headings and bearings at the +-pi seam."""
    kind = i % 4
    omega = rng.uniform(-MODEL.omega_max, MODEL.omega_max)
    m = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-PI, PI)])
    if kind == 1:  # heading at the seam before the prediction (predict's sigma points)
        m[2] = PI - rng.uniform(0, 1e-3) if rng.random() < 0.5 else -PI + rng.uniform(0, 1e-3)
    elif kind == 2:  # ... and after it (the update's sigma points)
        m[2] = wrap(PI + rng.uniform(-1e-3, 1e-3) - MODEL.T * omega)
    pos_std = math.exp(rng.uniform(math.log(0.005), math.log(1.5)))
    phi_std = math.exp(rng.uniform(math.log(1e-3), math.log(0.1)))
    P = random_cov(rng, pos_std, phi_std)
    B = int(rng.integers(1, 5))
    m_pred = kinematics(m, omega, MODEL)
    rad = rng.uniform(max(1.0, 6 * pos_std), 15.0, B)
    ang = rng.uniform(-PI, PI, B)
    if kind in (1, 3):  # a beacon right behind: predicted bearing within 1e-3 of +-pi
        ang[0] = m_pred[2] + PI + rng.uniform(-1e-3, 1e-3)
    beacons = m_pred[:2] + rad[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    heard = rng.random(B) < 0.75
    if i % 10 == 0:
        heard[:] = False
    elif i % 10 == 1:
        heard[:] = True
    truth = m_pred + rng.multivariate_normal(np.zeros(3), P)
    R = measurement_variance(truth, beacons, MODEL)
    z = wrap(bearings(truth, beacons) + rng.normal(size=B) * np.sqrt(R))
    z = np.where(heard, z, np.nan)
    return m, P, omega, z, heard, beacons


def mean_err(ours, ref):
    d = np.asarray(ours, dtype=float) - ref
    d[..., 2] = wrap(d[..., 2])
    return float(np.linalg.norm(d) / np.linalg.norm(ref))


def cov_err(ours, ref):
    return float(np.linalg.norm(ours - ref) / np.linalg.norm(ref))


def record(key, value):
    _MAX_ERR[key] = max(_MAX_ERR.get(key, 0.0), value)


@pytest.mark.parametrize("redraw", [True, False])
def test_predict_update_match_filterpy(redraw):
    rng = np.random.default_rng(20 + redraw)
    ukf = UKFParams(redraw=redraw)
    n_seam_heading = n_seam_bearing = 0
    for i in range(N_CASES):
        m, P, omega, z, heard, beacons = random_case(rng, i)
        xp_ref, Pp_ref, xu_ref, Pu_ref = filterpy_step(m, P, omega, z, heard, beacons, redraw)
        mp, Pp, prop = predict(m, P, omega, MODEL, ukf)
        mu, Pu = update(mp, Pp, z, heard, beacons, MODEL, ukf, points=prop)
        Pc = covariance_update(mp, Pp, heard, beacons, MODEL, ukf, points=prop)
        errs = {"predict mean": mean_err(mp, xp_ref), "predict cov": cov_err(Pp, Pp_ref),
                "update mean": mean_err(mu, xu_ref), "update cov": cov_err(Pu, Pu_ref),
                "covariance_update": cov_err(Pc, Pu_ref)}
        for k, v in errs.items():
            record((redraw, k), v)
            assert v < 1e-10, (i, k, v)
        assert -PI <= mu[2] < PI
        n_seam_heading += (abs(abs(mp[2]) - PI) < 1e-3) or (abs(abs(m[2]) - PI) < 1e-3)
        zb = bearings(mp, beacons)
        n_seam_bearing += bool(np.any(heard & (np.abs(np.abs(zb) - PI) < 2e-3)))
    # the case mix really visits the seam
    assert n_seam_heading >= N_CASES // 4 and n_seam_bearing >= N_CASES // 8


def test_report_max_error_vs_filterpy():
    """Prints the largest relative errors of the two filterpy tests (visible with -s)."""
    if not _MAX_ERR:
        pytest.skip("run together with test_predict_update_match_filterpy")
    for (redraw, k), v in sorted(_MAX_ERR.items()):
        print(f"max rel err vs filterpy (redraw={redraw}) {k}: {v:.2e}")
    assert max(_MAX_ERR.values()) < 1e-10


def test_redraw_option_changes_update():
    """The two conventions differ (else the redraw=False test above would be vacuous)."""
    rng = np.random.default_rng(5)
    m, P, omega, z, heard, beacons = random_case(rng, 1)
    mp, Pp, prop = predict(m, P, omega, MODEL, UKFParams())
    P1 = covariance_update(mp, Pp, heard, beacons, MODEL, UKFParams(redraw=True), points=prop)
    P2 = covariance_update(mp, Pp, heard, beacons, MODEL, UKFParams(redraw=False), points=prop)
    assert cov_err(P1, P2) > 1e-6


def test_weights():
    wm, wc = UKFParams().weights
    np.testing.assert_array_equal(wm, [0] + [1 / 6] * 6)
    np.testing.assert_array_equal(wc, [2] + [1 / 6] * 6)
    pts = MerweScaledSigmaPoints(3, alpha=0.5, beta=2.0, kappa=1.0)
    ours = UKFParams(alpha=0.5, beta=2.0, kappa=1.0).weights
    np.testing.assert_allclose(ours[0], pts.Wm, rtol=1e-14)
    np.testing.assert_allclose(ours[1], pts.Wc, rtol=1e-14)


# ------------------------------------------------------------------ linear-Gaussian = KF
def test_unscented_transform_exact_on_linear_map():
    """sigma_points / state_mean / state_residuals / weighted_outer on x -> A x + c.

    The UT is exact for linear maps: mean A m + c, covariance A P A^T. The heading row of A
    is [0, 0, 1] (a rotation by c_phi), so the heading mean crosses the seam.
    """
    rng = np.random.default_rng(30)
    for ukf in (UKFParams(), UKFParams(alpha=0.7, beta=2.0, kappa=1.0)):
        for i in range(50):
            m = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), PI - rng.uniform(0, 1e-3)])
            P = random_cov(rng, 0.5, 0.05)
            A = np.eye(3)
            A[:2, :] += rng.normal(0, 0.5, (2, 3))
            c = np.array([rng.normal(), rng.normal(), rng.uniform(0, 2e-3)])
            pts = sigma_points(m, P, ukf)
            # the map acts on the heading unwrapped around m (sigma points store it wrapped)
            lin = pts.copy()
            lin[:, 2] = m[2] + wrap(pts[:, 2] - m[2])
            Y = lin @ A.T + c
            Y[:, 2] = wrap(Y[:, 2])
            mean = state_mean(Y, ukf)
            cov = weighted_outer(state_residuals(Y, mean), state_residuals(Y, mean), ukf.weights[1])
            want = A @ m + c
            assert mean_err(mean, wrap_heading(want)) < 1e-12
            assert cov_err(cov, A @ P @ A.T) < 1e-12
            # the sigma points themselves reproduce m and P
            assert mean_err(state_mean(pts, ukf), m) < 1e-13
            d = state_residuals(pts, m)
            assert cov_err(weighted_outer(d, d, ukf.weights[1]), P) < 1e-13


def wrap_heading(x):
    x = np.array(x, dtype=float)
    x[..., 2] = wrap(x[..., 2])
    return x


def test_predict_equals_kalman_in_linear_regime():
    """predict() against the KF prediction F P F^T + Q, m' = f(m).

    Eq. 1 is linear in (x, y) and nonlinear only through the heading. With heading std
    s = 1e-4 and position std 3e-4 km the heading-to-position coupling of F is ~1e-2 of
    the covariance (so it is really checked), while the nonlinearity enters the covariance
    at ~T V sqrt(Pxx) s^3 relative to |P|, ~1e-11, and the mean as the second-order
    bias T V s^2 / 2 (so the mean is compared to within T V s^2). Float spacing of the
    positions (|x| <= 10 km) limits residuals to ~1e-12 relative.
    """
    rng = np.random.default_rng(31)
    sp = 1e-4
    model = ModelParams(q=(2e-7, 1e-7, 2e-8))  # Q comparable to P, so Q is checked too
    ukf = UKFParams()
    for i in range(100):
        m = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-PI, PI)])
        if i % 2:
            m[2] = PI - rng.uniform(0, 1e-3) if i % 4 == 1 else -PI + rng.uniform(0, 1e-3)
        P = random_cov(rng, 3e-4, sp)
        omega = rng.uniform(-model.omega_max, model.omega_max)
        F = kinematics_jacobian(m, omega, model)
        P_kf = F @ P @ F.T + model.Q
        m_kf = kinematics(m, omega, model)
        mp, Pp, _ = predict(m, P, omega, model, ukf)
        assert cov_err(Pp, P_kf) < 1e-10, i
        assert np.max(np.abs(wrap_heading(mp - m_kf))) < model.T * model.V * sp**2
        # the coupling terms are not negligible: F P F^T differs from P + Q
        assert cov_err(P + model.Q, P_kf) > 1e-3


def test_update_equals_kalman_in_linear_regime():
    """update()/covariance_update() against the KF update with H = dh/dx, R at the mean.

    Bearings are exactly linear in the heading; with position std 1e-6 km at beacon
    ranges >= 1 km the curvature of h in (x, y) enters at ~1e-14 absolute. Heading std
    0.05 makes the heading the dominant, exactly linear, part of S and the gain; positions
    within 1 km of the origin keep float spacing far below the position spread.
    """
    rng = np.random.default_rng(32)
    ukf = UKFParams()
    for i in range(100):
        m = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-PI, PI)])
        P = random_cov(rng, 1e-7, 0.05)
        B = int(rng.integers(1, 5))
        ang = rng.uniform(-PI, PI, B)
        if i % 2:
            ang[0] = m[2] + PI + rng.uniform(-1e-3, 1e-3)  # bearing at the seam
        beacons = m[:2] + rng.uniform(1, 15, B)[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        heard = rng.random(B) < 0.8
        heard[0] = True
        model = MODEL
        R = measurement_variance(m, beacons, model)
        z = wrap(bearings(m, beacons) + rng.normal(size=B) * 3 * np.sqrt(R))
        z[~heard] = np.nan
        H = bearings_jacobian(m, beacons)[heard]
        S = H @ P @ H.T + np.diag(R[heard])
        K = P @ H.T @ np.linalg.inv(S)
        innov = wrap(z[heard] - bearings(m, beacons)[heard])
        m_kf = wrap_heading(m + K @ innov)
        P_kf = P - K @ S @ K.T
        mu, Pu = update(m, P, z, heard, beacons, model, ukf)
        Pc = covariance_update(m, P, heard, beacons, model, ukf)
        assert np.max(np.abs(wrap_heading(mu - m_kf))) < 1e-10 * np.sqrt(P[2, 2])
        assert cov_err(Pu, P_kf) < 1e-10, i
        assert np.array_equal(Pu, Pc)
        assert np.linalg.det(P_kf) < 0.5 * np.linalg.det(P)  # the update really informs


# ------------------------------------------------------------------ batching, masks, faults
def batch_cases(rng, shape=(4, 5), B=3):
    n = int(np.prod(shape))
    cases = [random_case(rng, i) for i in range(4 * n)]
    cases = [c for c in cases if len(c[3]) >= B][:n]
    assert len(cases) == n
    m = np.array([c[0] for c in cases]).reshape(shape + (3,))
    P = np.array([c[1] for c in cases]).reshape(shape + (3, 3))
    omega = np.array([c[2] for c in cases]).reshape(shape)
    z = np.array([c[3][:B] for c in cases]).reshape(shape + (B,))
    heard = np.array([c[4][:B] for c in cases]).reshape(shape + (B,))
    beacons = np.array([c[5][:B] for c in cases]).reshape(shape + (B, 2))
    return m, P, omega, z, heard, beacons


@pytest.mark.parametrize("redraw", [True, False])
def test_batched_equals_elementwise_bit_for_bit(redraw):
    rng = np.random.default_rng(40)
    ukf = UKFParams(redraw=redraw)
    m, P, omega, z, heard, beacons = batch_cases(rng)
    mp, Pp, prop = predict(m, P, omega, MODEL, ukf)
    mu, Pu = update(mp, Pp, z, heard, beacons, MODEL, ukf, points=prop)
    Pc = covariance_update(mp, Pp, heard, beacons, MODEL, ukf, points=prop)
    assert mp.shape == (4, 5, 3) and Pp.shape == (4, 5, 3, 3) and prop.shape == (4, 5, 7, 3)
    # shared beacons (B, 2) broadcast against the batch
    Pshared = covariance_update(mp, Pp, heard, beacons[0, 0], MODEL, ukf, points=prop)
    for i in range(4):
        for j in range(5):
            mp1, Pp1, prop1 = predict(m[i, j], P[i, j], omega[i, j], MODEL, ukf)
            assert np.array_equal(mp1, mp[i, j]) and np.array_equal(Pp1, Pp[i, j])
            assert np.array_equal(prop1, prop[i, j])
            mu1, Pu1 = update(mp1, Pp1, z[i, j], heard[i, j], beacons[i, j], MODEL, ukf, points=prop1)
            assert np.array_equal(mu1, mu[i, j]) and np.array_equal(Pu1, Pu[i, j])
            Pc1 = covariance_update(mp1, Pp1, heard[i, j], beacons[i, j], MODEL, ukf, points=prop1)
            assert np.array_equal(Pc1, Pc[i, j])
            Ps1 = covariance_update(mp1, Pp1, heard[i, j], beacons[0, 0], MODEL, ukf, points=prop1)
            assert np.array_equal(Ps1, Pshared[i, j])


@pytest.mark.parametrize("redraw", [True, False])
def test_unheard_beacon_equals_beacon_removed(redraw):
    rng = np.random.default_rng(41)
    ukf = UKFParams(redraw=redraw)
    n_checked = 0
    for i in range(60):
        m, P, omega, z, heard, beacons = random_case(rng, i)
        B = len(z)
        if B < 2:
            continue
        heard = np.ones(B, dtype=bool)
        heard[rng.integers(B)] = False
        z = z.copy()
        z[~heard] = np.nan
        if not np.all(np.isfinite(z[heard])):
            z[heard] = wrap(bearings(m, beacons[heard]) + 0.01)
        mp, Pp, prop = predict(m, P, omega, MODEL, ukf)
        mu, Pu = update(mp, Pp, z, heard, beacons, MODEL, ukf, points=prop)
        Pc = covariance_update(mp, Pp, heard, beacons, MODEL, ukf, points=prop)
        mr, Pr = update(mp, Pp, z[heard], np.ones(B - 1, bool), beacons[heard], MODEL, ukf, points=prop)
        Pcr = covariance_update(mp, Pp, np.ones(B - 1, bool), beacons[heard], MODEL, ukf, points=prop)
        assert np.all(np.isfinite(mu)) and np.all(np.isfinite(Pu))
        # Bit for bit: the masked S is block diagonal with a unit entry, so the solve and
        # the products only add exact zeros (a BLAS that regrouped the sums of the larger
        # system could break this at the 1e-16 level; none here does).
        assert np.array_equal(mu, mr) and np.array_equal(Pu, Pr) and np.array_equal(Pc, Pcr)
        n_checked += 1
    assert n_checked >= 20


def test_nothing_heard_leaves_prediction():
    rng = np.random.default_rng(42)
    m, P, omega, z, heard, beacons = random_case(rng, 3)
    mp, Pp, prop = predict(m, P, omega, MODEL, UKFParams())
    mu, Pu = update(mp, Pp, np.full(len(z), np.nan), np.zeros(len(z), bool), beacons, MODEL, UKFParams())
    np.testing.assert_array_equal(mu, mp)
    np.testing.assert_allclose(Pu, Pp, rtol=0, atol=1e-17 * np.abs(Pp).max())


def test_non_pd_covariance_raises_with_batch_index():
    rng = np.random.default_rng(43)
    m, P, omega, z, heard, beacons = batch_cases(rng)
    bad = P.copy()
    bad[2, 3] = np.diag([1.0, -1e-3, 0.01])  # indefinite
    bad[0, 1, 2, 2] = np.nan  # NaN
    for fn in (lambda C: predict(m, C, omega, MODEL, UKFParams()),
               lambda C: update(m, C, z, heard, beacons, MODEL, UKFParams()),
               lambda C: covariance_update(m, C, heard, beacons, MODEL, UKFParams())):
        with pytest.raises(CovarianceNotPositiveDefinite) as info:
            fn(bad)
        rows, cols = info.value.batch_index
        assert sorted(zip(rows.tolist(), cols.tolist())) == [(0, 1), (2, 3)]
        assert info.value.stage == "sigma-point"
    # a singular (PSD, not PD) covariance is refused too
    sing = P.copy()
    sing[1, 1] = np.outer([1.0, 2.0, 0.1], [1.0, 2.0, 0.1])
    with pytest.raises(CovarianceNotPositiveDefinite) as info:
        predict(m, sing, omega, MODEL, UKFParams())
    assert [a.tolist() for a in info.value.batch_index] == [[1], [1]]
    # check=False: no exception, the failed element is NaN and the others are untouched
    mp, Pp, _ = predict(m, bad, omega, MODEL, UKFParams(), check=False)
    assert np.all(np.isnan(Pp[2, 3])) and np.all(np.isnan(Pp[0, 1]))
    ok = np.ones((4, 5), bool)
    ok[2, 3] = ok[0, 1] = False
    mp_ref, Pp_ref, _ = predict(m[ok], P[ok], omega[ok], MODEL, UKFParams())
    assert np.array_equal(Pp[ok], Pp_ref)


def test_update_stage_fault_is_reported():
    """An update that destroys positive definiteness raises at the 'update' stage.

    Noise-free bearings from three beacons determine the whole state, so P - K S K^T is
    zero up to rounding and is not numerically positive definite.
    """
    model = ModelParams(sigma2=0.0, sigma2_min=1e-300)
    m = np.array([[0.0, 0.0, 0.3], [1.0, 1.0, 0.0]])
    P = np.stack([np.diag([1.0, 1.0, 0.1])] * 2)
    beacons = np.array([[5.0, 0.0], [0.0, 5.0], [-5.0, -3.0]])
    heard = np.array([[True, True, True], [True, False, False]])
    with pytest.raises(CovarianceNotPositiveDefinite) as info:
        covariance_update(m, P, heard, beacons, model, UKFParams())
    assert info.value.stage == "update"
    assert [a.tolist() for a in info.value.batch_index] == [[0]]
