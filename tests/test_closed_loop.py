"""The batched stepper ``ClosedLoop`` that ``simulate()`` drives and the environment steps.

Oracles: ``tests/data/closed_loop_reference.npz``, the output of ``simulate()`` written by the
code before the loop became a stepper (LSLA l=2 m=3, the first bearing, a beacon loss, the
particle filter), which must not move by a bit (LSLA with ``exact=True``, the look-ahead
arithmetic the reference was written with; with its default polynomial atan2 only the logged
planner cost moves, within 1e-11); and ``simulate()`` itself for slots that are stepped and
restarted at different steps.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aoa_ipp.registry import estimators, planners
from aoa_ipp.simulate import ClosedLoop, ScenarioParams, simulate

REFERENCE = Path(__file__).parent / "data" / "closed_loop_reference.npz"
CASES = {
    "s1_lsla": (dict(duration=40.0), "lsla", dict(l=2, m=3, exact=True), "ukf", 3, range(6)),
    "s1_fb_lsla": (dict(duration=30.0, first_bearing=True), "lsla", dict(l=2, m=3, exact=True),
                   "ukf", 5, [0, 4, 9]),
    "s1_loss_straight": (dict(duration=30.0, loss=({"beacon": 1, "time": 10.0},)), "straight",
                         {}, "ukf", 1, range(3)),
    "s1_pf_loiter": (dict(duration=20.0), "loiter", {}, "pf", 2, range(3)),
}


#: planners whose reported cost is ``np.linalg.det`` of the filter's covariance (LU by the
#: BLAS's LAPACK, whose last bits depend on the kernel it picks for the CPU: 3 of the 93
#: logged costs of s1_loss_straight differ by up to 3.6e-15 relative on an AVX-512 ICL
#: machine from the one the reference was written on); every state is held bit for bit
LAPACK_COST = ("straight", "loiter")


@pytest.mark.parametrize("case", sorted(CASES))
def test_simulate_is_bit_identical_to_the_stored_reference(case):
    scenario_kw, planner, planner_kw, estimator, seed, runs = CASES[case]
    sc = ScenarioParams(window_s=10.0, **scenario_kw).build()
    spec, espec = planners.get(planner), estimators.get(estimator)
    out = simulate(sc, spec.build(spec.params(**planner_kw), sc), espec.build(espec.params()),
                   seed, runs)
    with np.load(REFERENCE) as ref:
        for name in ("truth", "estimate", "covariance", "omega", "bearings", "nis", "objective"):
            if name == "objective" and planner in LAPACK_COST:
                # LAPACK's determinant: its last bits are the BLAS's kernel for this CPU's
                np.testing.assert_allclose(out.objective, ref[f"{case}/objective"], rtol=1e-13)
                continue
            assert np.array_equal(getattr(out, name), ref[f"{case}/{name}"], equal_nan=True), name
        if planner_kw.get("exact"):
            fast_kw = {**planner_kw, "exact": False}
            fast = simulate(sc, spec.build(spec.params(**fast_kw), sc), espec.build(espec.params()),
                            seed, runs)
            for name in ("truth", "estimate", "covariance", "omega", "bearings", "nis"):
                assert np.array_equal(getattr(fast, name), ref[f"{case}/{name}"], equal_nan=True), name
            np.testing.assert_allclose(fast.objective, ref[f"{case}/objective"], rtol=1e-11)


@pytest.mark.parametrize("estimator, params", [("ukf", {}), ("pf", {"particles": 300})])
def test_slots_stepped_and_restarted_apart_follow_their_own_runs(estimator, params):
    sc = ScenarioParams(duration=12.0, window_s=5.0).build()
    spec, espec = planners.get("loiter"), estimators.get(estimator)
    whole = simulate(sc, spec.build(spec.params(), sc), espec.build(espec.params(**params)), 4,
                     range(6))
    loop = ClosedLoop(sc, espec.build(espec.params(**params)), 4, [0, 1, 2])
    w = sc.model.omega_max
    for _ in range(5):                       # slot 0 runs ahead
        loop.step([w], slots=[0])
    for _ in range(3):                       # slots 1 and 2 follow
        loop.step([w, w], slots=[1, 2])
    loop.start([1], [5])                     # slot 1 starts run 5 over
    loop.step([w, w, w])
    assert list(loop.k) == [6, 1, 4] and list(loop.runs) == [0, 5, 2]
    for slot, run in enumerate(loop.runs):
        k = loop.k[slot]
        assert np.array_equal(loop.mean[slot], whole.estimate[run, k])
        assert np.array_equal(loop.cov[slot], whole.covariance[run, k])
        assert np.array_equal(loop.truth[slot], whole.truth[run, k])
        assert np.array_equal(loop.bearings[slot], whole.bearings[run, k], equal_nan=True)
