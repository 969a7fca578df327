"""The look-ahead's polynomial atan2 (aoa_ipp.kernels.atan2_poly) and what it may change
(docs/MODEL.md §Look-ahead arithmetic):

- the function itself against atan2 in extended precision and libm's special cases;
- the engine's fast path against its exact path (``exact=True``, libm's atan2), node by node;
- on realistic beliefs of all six scenarios (tests/realistic_beliefs.py): every node's
  objective within 1e-11 relative for every objective and branch mode, with and without
  beacon prediction, and no decision changed except near-ties (relative gap below 1e-10),
  which are named.
"""
import math

import numpy as np
import pytest

from aoa_ipp import kernels
from aoa_ipp import ukf as U
from aoa_ipp.model import ModelParams
from aoa_ipp.objectives import OBJECTIVES
from aoa_ipp.planners import lsla_kernel as K
from aoa_ipp.planners import make_planner
from aoa_ipp.planners.base import Belief
from aoa_ipp.planners.lsla import BRANCH_MODES

from .realistic_beliefs import SCENARIOS, scenario_beliefs
from .test_lsla_kernel import random_case

pytestmark = pytest.mark.skipif(not K.HAVE_NUMBA, reason="numba not installed")

#: the bound of rule (a): every node's objective within this relative distance of the exact path
NODE_RTOL = 1e-11
#: decisions may differ only where the exact path's relative gap is below this (rule (b))
TIE_GAP = 1e-10

if K.HAVE_NUMBA:
    import numba

    @numba.njit(cache=False, error_model="numpy")  # as the engine: 0 / 0 is NaN, not an error
    def _poly_block(y, x):
        out = np.empty(y.shape[0])
        ok = np.empty(y.shape[0], dtype=np.bool_)
        for i in range(y.shape[0]):
            out[i] = kernels.atan2_poly(y[i], x[i])
            ok[i] = kernels.atan2_poly_ok(y[i], x[i])
        return out, ok


def test_coefficients_are_rederived():
    """The constants in aoa_ipp.kernels are what their derivation gives, digit for digit."""
    coefficients, hi, lo, tan8 = kernels.atan_coefficients()
    assert coefficients == kernels.ATAN_COEFFICIENTS
    assert hi == kernels.QUARTER_PI_HI and lo == kernels.QUARTER_PI_LO
    assert tan8 == kernels.TAN_PI_8
    assert kernels.QUARTER_PI_HI[4] == math.pi and kernels.QUARTER_PI_HI[2] == math.pi / 2
    # atan2_poly forms the octant's offset k pi/4 as k times the first (exact: these hold)
    for k in range(5):
        assert k * kernels.QUARTER_PI_HI[1] == kernels.QUARTER_PI_HI[k]
        assert k * kernels.QUARTER_PI_LO[1] == kernels.QUARTER_PI_LO[k]


@pytest.mark.skipif(np.finfo(np.longdouble).nmant < 63, reason="needs extended-precision longdouble")
def test_within_two_ulp_of_atan2():
    """Random arguments over twelve decades, every octant, near the diagonals, the axes and
    the +-pi seam (y -> +-0 with x < 0): within 2 ulp of atan2 in extended precision, and
    never further from it than 2 ulp more than libm's own."""
    rng = np.random.default_rng(2022)
    n = 400_000
    y = rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 6, n)
    x = rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 6, n)
    q = n // 8
    y[:q] = x[:q] * (1 + 1e-3 * rng.standard_normal(q))           # near the diagonals
    y[q:2 * q] = x[q:2 * q] * np.tan(np.pi / 8) * (1 + 1e-9 * rng.standard_normal(q))  # the switch
    y[2 * q:3 * q] = 1e-12 * rng.standard_normal(q)                # near the x axis
    x[2 * q:3 * q] = -np.abs(x[2 * q:3 * q])                       # ... at the seam
    x[3 * q:4 * q] = 1e-12 * rng.standard_normal(q)                # near the y axis
    got, ok = _poly_block(y, x)
    assert ok.all()
    exact = np.arctan2(y.astype(np.longdouble), x.astype(np.longdouble))
    ulp = np.spacing(np.abs(np.arctan2(y, x)))
    err = np.abs(got.astype(np.longdouble) - exact) / ulp
    assert float(err.max()) <= 2.0
    assert np.all(np.abs(got) <= np.pi)
    assert np.array_equal(np.signbit(got), np.signbit(y))  # atan2's sign is y's


def test_special_cases_are_left_to_libm():
    """Zeros, infinities and NaN are not the polynomial's: atan2_poly_ok is false exactly
    there, and the engine uses math.atan2 for them."""
    z, inf, nan = 0.0, math.inf, math.nan
    special = [(z, z), (-z, z), (z, -z), (-z, -z), (inf, 1.0), (1.0, inf), (-inf, -inf),
               (nan, 1.0), (1.0, nan), (inf, nan)]
    y, x = np.array(special).T
    _, ok = _poly_block(y, x)
    assert not ok.any()
    regular = [(z, -1.0), (-z, -1.0), (z, 1.0), (-z, 1.0), (1.0, z), (1.0, -z), (-1.0, -z),
               (5e-324, -1.0), (-5e-324, -1.0), (1e300, 1e-300), (1e-300, -1e300)]
    y, x = np.array(regular).T
    got, ok = _poly_block(y, x)
    assert ok.all()
    want = np.array([math.atan2(a, b) for a, b in regular])
    assert got.tobytes() == want.tobytes()  # the seam: +-pi with y's sign, +-0, +-pi/2


def _engine(mean, cov, omegas, beacons, heard, per_run, model, ukf, exact, need_update=True,
            store_cov=True):
    return K.expand_nodes(mean, cov, np.atleast_2d(omegas), beacons, heard, per_run,
                          *K.kernel_constants(model, ukf, exact), need_update, store_cov)


def assert_close_to_exact(fast, exact):
    """What the atan2 cannot touch is bit for bit (predicted means, predicted covariances,
    clearance, det of the prediction, its PD flag); the update within NODE_RTOL."""
    names = ("mean", "p_pred", "p_upd", "clearance", "det_pred", "det_upd", "tr_upd", "pd_pred", "pd_upd")
    got, want = dict(zip(names, fast)), dict(zip(names, exact))
    for k in ("mean", "p_pred", "clearance", "det_pred", "pd_pred"):
        assert got[k].tobytes() == want[k].tobytes(), k
    assert np.array_equal(got["pd_upd"], want["pd_upd"])
    for k in ("p_upd", "det_upd", "tr_upd"):
        a, b = got[k], want[k]
        assert np.array_equal(np.isnan(a), np.isnan(b)), k
        # a covariance entry relative to its matrix's largest entry (an off-diagonal entry
        # can be near zero), a det or trace relative to itself
        scale = np.abs(b) if k != "p_upd" else np.broadcast_to(
            np.abs(b).max(axis=(-1, -2), keepdims=True), b.shape)
        fin = np.isfinite(b)
        assert np.all(np.abs(a[fin] - b[fin]) <= NODE_RTOL * scale[fin]), k


@pytest.mark.parametrize("redraw", [True, False])
@pytest.mark.parametrize("n_beacons", [1, 3, 5])
def test_engine_fast_path_near_exact_path(redraw, n_beacons):
    """Random beliefs at the seam, random heard masks, partial blocks: the fast path is the
    exact path within 1e-11 where the atan2 enters, and the same bits elsewhere."""
    model, ukf = ModelParams(), U.UKFParams(redraw=redraw)
    rng = np.random.default_rng(40 + 10 * n_beacons + redraw)
    mean, cov, beacons, heard = random_case(rng, 5, 60, n_beacons)
    omegas = np.linspace(-model.omega_max, model.omega_max, 7)
    for need_update, store_cov in ((True, True), (True, False), (False, True)):
        args = (mean, cov, omegas, beacons, heard, 60, model, ukf)
        assert_close_to_exact(_engine(*args, False, need_update, store_cov),
                              _engine(*args, True, need_update, store_cov))


@pytest.mark.parametrize("exact", [False, True])
@pytest.mark.parametrize("redraw", [True, False])
def test_bearings_block_is_elementwise(redraw, exact):
    """The engine's bearings of a block (lsla_kernel._bearings_block), computed once for the
    redrawn points 3 and 6 that share point 0's position, are bit for bit the elementwise
    definition: libm's atan2 (exact), else atan2_poly where atan2_poly_ok and libm's
    elsewhere. Positions of the redraw layout, of zeros of both signs (where points 3 and 6
    differ from point 0 after all), on the beacon, non-finite; a partial block."""
    rng = np.random.default_rng(7 + 2 * redraw + exact)
    n, pad = 300, 20
    X = rng.normal(0.0, 3.0, (7, 3, n + pad))
    bx, by = rng.normal(0.0, 3.0, n + pad), rng.normal(0.0, 3.0, n + pad)
    for s in (3, 6):
        X[s, :2] = X[0, :2] + 0.0 if s == 3 else X[0, :2] - 0.0
    zero = rng.random(n + pad) < 0.3          # the mean at +-0, the beacon at +-0 or on it
    X[0, 0, zero] = rng.choice([0.0, -0.0], zero.sum())
    X[0, 1, zero] = rng.choice([0.0, -0.0, 1.5], zero.sum())
    X[3, :2, zero] = X[0, :2, zero] + 0.0
    X[6, :2, zero] = X[0, :2, zero] - 0.0
    bx[zero] = rng.choice([0.0, -0.0], zero.sum())
    by[zero] = np.where(rng.random(zero.sum()) < 0.5, X[0, 1, zero], -0.0)
    X[rng.integers(0, 7, 5), rng.integers(0, 2, 5), rng.integers(0, n, 5)] = [np.nan, np.inf, -np.inf, 1e308, -1e-310]
    H = np.full((7, n + pad), 99.0)
    K._bearings_block(bx, by, X, H, redraw, exact, n)
    dy, dx = by[:n] - X[:, 1, :n], bx[:n] - X[:, 0, :n]
    assert any(np.signbit(dx[3][i]) != np.signbit(dx[0][i]) and dx[0][i] == 0.0 == dy[0][i]
               for i in range(n))  # the case where point 3's input is not point 0's
    want = np.array([[math.atan2(a, b) for a, b in zip(ra, rb)] for ra, rb in zip(dy, dx)])
    if not exact:
        poly, ok = _poly_block(dy.ravel(), dx.ravel())
        want = np.where(ok.reshape(dy.shape), poly.reshape(dy.shape), want)
    assert H[:, :n].tobytes() == want.tobytes()
    assert (H[:, n:] == 99.0).all()


def test_engine_fast_path_beacon_on_a_sigma_point():
    """A beacon exactly on a child's predicted mean (atan2(0, 0) for its central sigma
    point): libm's value is used there, so the result is the exact path's."""
    model, ukf = ModelParams(), U.UKFParams(redraw=True)
    rng = np.random.default_rng(5)
    mean, cov, beacons, heard = random_case(rng, 2, 3, 2)
    omegas = np.linspace(-model.omega_max, model.omega_max, 3)
    predicted = _engine(mean, cov, omegas, beacons, heard, 3, model, ukf, True)[0]
    beacons[0, 0] = predicted[1, 2, :2]
    heard[:] = True
    assert_close_to_exact(_engine(mean, cov, omegas, beacons, heard, 3, model, ukf, False),
                          _engine(mean, cov, omegas, beacons, heard, 3, model, ukf, True))


@pytest.fixture(scope="module")
def beliefs():
    return scenario_beliefs()


def _subset(belief: Belief, count: int) -> Belief:
    pick = np.linspace(0, belief.mean.shape[0] - 1, count).round().astype(int)
    return Belief(*(np.asarray(getattr(belief, f))[pick]
                    for f in ("mean", "cov", "beacons", "beacon_velocity", "heard")))


def test_fixture_covers_six_scenarios(beliefs):
    assert tuple(beliefs) == SCENARIOS
    assert sum(b.mean.shape[0] for b, _, _ in beliefs.values()) >= 20_000
    for name, (b, model, _) in beliefs.items():
        assert np.all(np.isfinite(b.mean)) and np.all(np.isfinite(b.cov))
        det = np.linalg.det(b.cov)
        assert det.max() / det.min() > 1e6, name  # from the prior down to a converged filter
    assert not beliefs["s3b"][0].heard.all()  # the beacon losses are in


@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("branch", BRANCH_MODES)
@pytest.mark.parametrize("predict_beacons", [False, True])
def test_every_node_objective_within_1e_11(beliefs, objective, branch, predict_beacons):
    """LSLA (3, 3)'s whole tree on 600 beliefs per scenario: every node objective and every
    branch cost of the fast path within 1e-11 relative of the exact path's, and infeasible
    (inf) exactly where the exact path's is."""
    for name, (belief, model, ukf) in beliefs.items():
        b = _subset(belief, 600)
        trees = [make_planner("lsla", objective=objective, branch=branch,
                              predict_beacons=predict_beacons, exact=exact).evaluate(b, model, ukf)
                 for exact in (False, True)]
        fast, exact = trees
        for a, e in zip(fast["node_objective"] + [fast["total"]], exact["node_objective"] + [exact["total"]]):
            assert np.array_equal(np.isinf(a), np.isinf(e)), name
            fin = np.isfinite(e)
            assert np.all(np.abs(a[fin] - e[fin]) <= NODE_RTOL * np.abs(e[fin])), name


def near_ties(fast_tree: dict, exact_tree: dict, m: int, l: int):
    """Beliefs whose decision (first turn rate) differs between the two trees, as
    ``(index, relative gap)``: the gap is the exact path's, between its best branch and the
    best branch of another first turn rate."""
    fast, exact = fast_tree["total"], exact_tree["total"]
    first_fast = np.argmin(fast, axis=1) // m ** (l - 1)
    first_exact = np.argmin(exact, axis=1) // m ** (l - 1)
    out = []
    for i in np.flatnonzero(first_fast != first_exact):
        per_first = exact[i].reshape(m, -1).min(axis=1)
        best = per_first[first_exact[i]]
        other = np.delete(per_first, first_exact[i]).min()
        out.append((int(i), float((other - best) / abs(best))))
    return out


LSLA_CASES = [dict(l=3, m=3), dict(l=1, m=3), dict(l=2, m=3), dict(l=3, m=3, objective="predicted"),
              dict(l=3, m=3, branch="leaf"), dict(l=2, m=5)]


@pytest.mark.parametrize("case", LSLA_CASES, ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()))
def test_no_decision_changes_on_20k_beliefs(beliefs, case):
    """LSLA's decision on all 20,400 beliefs, fast against exact path: the same first turn
    rate everywhere but at near-ties (relative gap below 1e-10), which are named."""
    named = []
    for name, (belief, model, ukf) in beliefs.items():
        trees = [make_planner("lsla", **case, exact=exact).evaluate(belief, model, ukf)
                 for exact in (False, True)]
        for i, gap in near_ties(*trees, m=case["m"], l=case["l"]):
            named.append((name, i, gap))
    if named:
        print("near-ties where the decision changed:", named)
    assert all(gap < TIE_GAP for _, _, gap in named), named


@pytest.mark.slow
@pytest.mark.parametrize("l", [1, 2, 3, 4])
@pytest.mark.parametrize("m", [3, 4, 5, 6, 7])
def test_no_decision_changes_on_the_sweep_grid(beliefs, l, m):
    """Every cell of Tables 2-3's grid, on all 20,400 beliefs (slow: about 2.5e8 nodes)."""
    test_no_decision_changes_on_20k_beliefs(beliefs, dict(l=l, m=m))


@pytest.mark.slow
@pytest.mark.parametrize("name,count", [("tree", 3400), ("cem", 3400), ("rig", 200)])
def test_deep_planners_decide_the_same(beliefs, name, count):
    """tree, cem and RIG at their defaults (the configs aoa-run composes), ``count`` beliefs
    per scenario (all 20,400 for tree and cem): the same decisions, fast path against exact
    (no near-tie was found for them; a change here fails and must be looked at)."""
    from aoa_ipp.simulate import run_streams
    from pipeline.build import build_planner, build_scenario
    from pipeline.precheck import precheck

    for scenario, (belief, model, ukf) in beliefs.items():
        b = _subset(belief, count)
        omegas = []
        for exact in ("false", "true"):
            config = precheck([f"scenario={scenario}", f"planner={name}", f"planner.exact={exact}"])[0]
            planner = build_planner(config, build_scenario(config))
            state = planner.init_state([run_streams(0, i)["planner"] for i in range(count)], model)
            omegas.append(planner.decide(state, b, model, ukf)[0].omega)
        assert omegas[0].tobytes() == omegas[1].tobytes(), scenario
