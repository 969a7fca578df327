"""Oracle tests for aoa_ipp.angles: wrap and circular_mean.

Oracles: ``math.remainder`` (the exact IEEE remainder modulo the float 2pi) for wrap, and
the atan2-of-weighted-sums circular mean for small spreads.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aoa_ipp.angles import TWO_PI, circular_mean, wrap

PI = np.pi


def remainder_oracle(a):
    """Exact remainder of a modulo the float 2pi, mapped to [-pi, pi)."""
    r = math.remainder(float(a), TWO_PI)
    return -PI if r >= PI else r


def same_angle(a, b, tol):
    return abs(math.remainder(float(a) - float(b), TWO_PI)) <= tol


# ---------------------------------------------------------------- wrap
@pytest.mark.parametrize(
    "a, expected",
    [
        (0.0, 0.0),
        (PI, -PI),  # the interval is half-open
        (-PI, -PI),
        (-PI - 1e-17, -PI),  # -pi - 1e-17 is the float -pi
        (3 * PI, -PI),
        (-3 * PI, -PI),
        (TWO_PI, 0.0),
        (-TWO_PI, 0.0),
        (5.0, 5.0 - TWO_PI),
        (-5.0, -5.0 + TWO_PI),
        (np.nextafter(PI, 0.0), np.nextafter(PI, 0.0)),  # largest float < pi is kept
        (np.nextafter(-PI, -np.inf), np.nextafter(PI, 0.0)),  # a hair below -pi
    ],
)
def test_wrap_fixed_values(a, expected):
    assert float(wrap(a)) == expected


@pytest.mark.parametrize("a", [1e3, -1e3, 1e10, -1e10, 1e300, -1e300, 12345.678])
def test_wrap_large_values_exact_remainder(a):
    w = float(wrap(a))
    assert -PI <= w < PI
    assert w == remainder_oracle(a)


def test_wrap_range_and_exactness_dense():
    rng = np.random.default_rng(1)
    a = np.concatenate([
        rng.uniform(-1e4, 1e4, 20000),
        rng.uniform(-10, 10, 20000),
        # neighbourhoods of odd multiples of pi, ulp by ulp
        *[np.array([np.nextafter(c, np.inf if s > 0 else -np.inf) for s in (1, -1)] + [c])
          for c in (PI, -PI, 3 * PI, -3 * PI, 7 * PI)],
    ])
    w = wrap(a)
    assert np.all(w >= -PI) and np.all(w < PI)
    assert np.array_equal(w, np.array([remainder_oracle(v) for v in a]))


def test_wrap_identity_on_range_and_shapes():
    rng = np.random.default_rng(2)
    a = rng.uniform(-PI, PI, (4, 5, 6))
    a[0, 0, 0] = -PI
    a[0, 0, 1] = 1e-300
    a[0, 0, 2] = -1e-12
    w = wrap(a)
    assert w.shape == a.shape
    assert np.array_equal(w, a)  # bit for bit: small residuals keep their precision
    assert np.array_equal(wrap(w), w)  # idempotent
    assert wrap(3).dtype == float and float(wrap(3)) == 3.0  # int input
    assert np.isnan(wrap(np.nan))


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_property(a):
    w = float(wrap(a))
    assert -PI <= w < PI
    assert w == remainder_oracle(a)
    assert float(wrap(w)) == w


# ---------------------------------------------------------------- circular_mean
def atan2_mean(angles, weights):
    s = sum(w * math.sin(a) for a, w in zip(angles, weights))
    c = sum(w * math.cos(a) for a, w in zip(angles, weights))
    return math.atan2(s, c)


@settings(max_examples=300, deadline=None)
@given(
    center=st.one_of(
        st.floats(-PI, PI),
        st.floats(PI - 1e-3, PI),  # at the seam
        st.floats(-PI, -PI + 1e-3),
    ),
    spread=st.floats(1e-9, 0.2),
    data=st.data(),
)
def test_circular_mean_vs_atan2_small_spread(center, spread, data):
    n = data.draw(st.integers(1, 7))
    offsets = data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n))
    raw_w = data.draw(st.lists(st.floats(0.01, 1.0), min_size=n, max_size=n))
    weights = np.array(raw_w) / sum(raw_w)
    angles = wrap(center + spread * np.array(offsets))
    got = float(circular_mean(angles, weights))
    assert -PI <= got < PI
    # For |a_i - r| <= 2 s the two definitions differ by O(s^3): with m = sum w d_i,
    # atan2 = m + m E[d^2] / 2 - E[d^3] / 6 + O(s^5), bounded by (8/2 + 8/6) s^3 < 6 s^3.
    assert same_angle(got, atan2_mean(angles, weights), 6 * spread**3 + 1e-15)


def test_circular_mean_at_seam_fixed():
    a = np.array([PI - 1e-3, -PI + 1e-3])
    w = np.array([0.5, 0.5])
    assert same_angle(circular_mean(a, w), PI, 1e-15)
    assert float(circular_mean(a, w)) < PI
    a = np.array([PI - 1e-3, -PI + 3e-3])  # mean 1e-3 past the seam
    assert same_angle(circular_mean(a, w), -PI + 1e-3, 1e-15)
    # The naive arithmetic mean would be ~0, the opposite direction.
    assert abs(float(np.mean(a))) < 1e-2


def test_circular_mean_definition_axis_reference():
    rng = np.random.default_rng(3)
    a = wrap(rng.normal(0, 0.3, (4, 7, 5)) + rng.uniform(-PI, PI, (4, 1, 5)))
    w = rng.uniform(0, 1, 7)
    w /= w.sum()
    got = circular_mean(a, w, axis=1)
    assert got.shape == (4, 5)
    for i in range(4):
        for j in range(5):
            r = a[i, 0, j]
            want = remainder_oracle(r + sum(w[k] * remainder_oracle(a[i, k, j] - r) for k in range(7)))
            assert same_angle(got[i, j], want, 1e-15)
    # An explicit reference: same value when the spread is < pi around it.
    ref = a[:, 3, :]
    assert np.allclose(wrap(circular_mean(a, w, axis=1, reference=ref) - got), 0, atol=1e-15)


def test_circular_mean_plain_mean_and_rotation():
    rng = np.random.default_rng(4)
    a = rng.uniform(-1, 1, 6)
    w = np.full(6, 1 / 6)
    assert math.isclose(float(circular_mean(a, w)), float(np.mean(a)), abs_tol=1e-15)
    for c in (PI / 2, PI - 0.5, -PI + 0.2, 2.9):
        assert same_angle(circular_mean(wrap(a + c), w), np.mean(a) + c, 1e-14)
    # identical angles give that angle back exactly
    assert float(circular_mean(np.full(7, -PI), np.full(7, 1 / 7))) == -PI
