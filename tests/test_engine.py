"""The vectorized look-ahead engine equals its exact slow path, the node-by-node kernel, bit
for bit (aoa_ipp.planners.lsla_kernel: expand_nodes / expand_level against expand_scalar)."""
import numpy as np
import pytest

from aoa_ipp import ukf as U
from aoa_ipp.kernels import TWO_PI, wrap, wrap_near, wrap_near_ok
from aoa_ipp.model import ModelParams
from aoa_ipp.planners import lsla_kernel as K

from .test_lsla_kernel import random_case

pytestmark = pytest.mark.skipif(not K.HAVE_NUMBA, reason="numba not installed")


def both(mean, cov, omegas, beacons, heard, per_run, model, ukf, need_update=True, store_cov=True,
         exact=True):
    """(engine, slow path) results for the same arguments (the engine's ``exact`` as given)."""
    omegas = np.atleast_2d(omegas)
    head = (np.ascontiguousarray(mean), np.ascontiguousarray(cov), np.ascontiguousarray(omegas),
            np.ascontiguousarray(beacons), np.ascontiguousarray(heard), per_run)
    consts = K.kernel_constants(model, ukf, exact)
    return (K.expand_nodes(*head, *consts, need_update, store_cov),
            K.expand_scalar(*head, *consts[:-1], need_update, store_cov))


def assert_same_bits(got, want):
    assert len(got) == len(want)
    for a, b in zip(got, want):
        assert a.shape == b.shape and a.dtype == b.dtype
        assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize("redraw", [True, False])
@pytest.mark.parametrize("n_beacons", [0, 1, 3, 5])
@pytest.mark.parametrize("m", [1, 3, 7, 40])
def test_engine_equals_slow_path(redraw, n_beacons, m):
    """Random beliefs (a third of the headings just below pi, a third just above -pi), random
    heard masks, parent counts that do not fill the last block, every output flag."""
    model, ukf = ModelParams(), U.UKFParams(redraw=redraw)
    rng = np.random.default_rng(100 * m + 10 * n_beacons + redraw)
    for runs, per_run in ((1, 3), (3, 7), (5, 60)):
        mean, cov, beacons, heard = random_case(rng, runs, per_run, n_beacons)
        omegas = np.linspace(-model.omega_max, model.omega_max, m)
        for need_update in (True, False):
            for store_cov in (True, False):
                assert_same_bits(*both(mean, cov, omegas, beacons, heard, per_run, model, ukf,
                                       need_update, store_cov))


def test_engine_per_parent_turn_rates():
    model, ukf = ModelParams(), U.UKFParams()
    rng = np.random.default_rng(3)
    mean, cov, beacons, heard = random_case(rng, 4, 51, 3)
    own = rng.uniform(-model.omega_max, model.omega_max, (204, 3))
    assert_same_bits(*both(mean, cov, own, beacons, heard, 51, model, ukf))
    assert_same_bits(*both(mean, cov, own[:, :1], beacons, heard, 51, model, ukf))


def test_engine_repeated_turn_rates():
    """Per-parent turn rates that repeat (as a deep search's held levels), among more
    distinct values than the engine keeps the cos and sin of, signed zeros and NaN."""
    model, ukf = ModelParams(), U.UKFParams()
    rng = np.random.default_rng(8)
    mean, cov, beacons, heard = random_case(rng, 3, 70, 3)
    values = np.array([0.0, -0.0, np.nan, *np.linspace(-model.omega_max, model.omega_max, 9)])
    for picks in (rng.integers(0, 3, (210, 1)), rng.integers(0, values.size, (210, 2)),
                  np.arange(420).reshape(210, 2) % values.size):
        assert_same_bits(*both(mean, cov, values[picks], beacons, heard, 70, model, ukf))


def test_engine_broken_and_extreme_beliefs():
    """Parents that are not positive definite (negative, zero, NaN, inf variances), zero
    variance in one coordinate (a division by zero in the closed-form Cholesky factor),
    headings far outside [-pi, pi) (the wrap's fmod path), huge covariances whose sigma
    points leave (-2 pi, 2 pi) in heading, beacons at the predicted position, signed zeros."""
    model = ModelParams()
    rng = np.random.default_rng(11)
    mean, cov, beacons, heard = random_case(rng, 2, 42, 3)
    cov[0] = -np.eye(3)
    cov[1] = 0.0
    cov[2, 0, 0] = 0.0
    cov[3, 2, 2] = np.nan
    cov[4, 1, 1] = np.inf
    cov[5] = np.diag([1e-3, 1e-3, 400.0])      # heading spread of many turns
    cov[6] = np.diag([1e300, 1e300, 1e-3])     # overflow in the covariance sums
    mean[7, 2] = 25.0                          # an unwrapped heading
    mean[8, 2] = -1e6
    mean[9, :2] = -0.0
    beacons[0, 0] = -0.0
    mean[10] = [beacons[0, 1, 0], beacons[0, 1, 1], 0.3]   # on a beacon
    cov[11] = 1e-300 * np.eye(3)               # underflow
    for redraw in (True, False):
        ukf = U.UKFParams(redraw=redraw)
        omegas = np.linspace(-model.omega_max, model.omega_max, 5)
        for need_update in (True, False):
            for store_cov in (True, False):
                got, want = both(mean, cov, omegas, beacons, heard, 42, model, ukf,
                                 need_update, store_cov)
                assert_same_bits(got, want)
    assert np.isnan(got[0][0]).all() and np.isfinite(got[0][12]).all()


def test_engine_on_realistic_leaf_level():
    """A 2401-node leaf level (l = 4, m = 7) of mid-run scenario-1 beliefs."""
    from aoa_ipp.beacons import RandomWaypointBeacons
    from aoa_ipp.planners import make_planner
    from aoa_ipp.simulate import Scenario, simulate

    model, ukf = ModelParams(), U.UKFParams()
    sc = Scenario(model, 60.0, [0.0, 0.0, np.pi], np.diag([2.25, 2.25, 0.0076]),
                  RandomWaypointBeacons(3, 20.0, 0.050), name="s1")
    tr = simulate(sc, make_planner("lsla", l=2, m=3), ukf, seed=5, runs=range(3))
    mean = np.repeat(tr.estimate[:, -1], 343, axis=0)
    cov = np.repeat(tr.covariance[:, -1], 343, axis=0)
    beacons = tr.beacons[:, -1].copy()
    heard = np.ones(beacons.shape[:2], bool)
    omegas = np.linspace(-model.omega_max, model.omega_max, 7)
    assert_same_bits(*both(mean, cov, omegas, beacons, heard, 343, model, ukf, True, False))


def test_wrap_near_is_wrap_where_it_claims():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.uniform(-TWO_PI, TWO_PI, 20000), [np.pi, -np.pi, 0.0, -0.0,
                        np.nextafter(TWO_PI, 0), -np.nextafter(TWO_PI, 0), np.pi - 1e-16,
                        np.nextafter(-np.pi, 0), np.nextafter(-np.pi, -4)]])
    for x in a:
        assert wrap_near_ok(x)
        assert np.float64(wrap_near(x)).tobytes() == np.float64(wrap(x)).tobytes()
    for x in (TWO_PI, -TWO_PI, 7.0, -1e9, np.inf, -np.inf, np.nan):
        assert not wrap_near_ok(x)
