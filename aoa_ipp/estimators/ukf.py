"""The unscented Kalman filter of :mod:`aoa_ipp.ukf` (paper Eq. 8) as an estimator.

State ``{"mean": (N, 3), "cov": (N, 3, 3)}``; each step is :func:`aoa_ipp.ukf.predict`
then :func:`aoa_ipp.ukf.update_with_innovation` — exactly the closed loop's filter before
estimators existed, so its trajectories are unchanged bit for bit. The NIS is that of the
update's innovation (wrapped bearing residuals) against its innovation covariance S
(docs/MODEL.md §Estimator).
"""
from __future__ import annotations

import numpy as np

from ..registry import EstimatorSpec, register_estimator
from ..ukf import UKFParams, innovation_statistics, predict, update_with_innovation
from .base import Estimator, StepOutput, prior_output, summary_ok


class UKFEstimator(Estimator):
    """The additive-noise UKF with parameters :class:`aoa_ipp.ukf.UKFParams`."""

    name = "ukf"

    def __init__(self, params: UKFParams = UKFParams()):
        super().__init__(params)

    @property
    def lookahead_ukf(self) -> UKFParams:
        return self.params

    def init_state(self, mean0, P0, rngs, model):
        mean = mean0.copy()
        cov = np.broadcast_to(P0, mean.shape[:1] + (3, 3)).copy()
        return {"mean": mean, "cov": cov}, prior_output(mean, cov)

    def step(self, state, omega, z, heard, beacons, model):
        ukf = self.params
        m_pred, P_pred, pts = predict(state["mean"], state["cov"], omega, model, ukf, check=False)
        mean, cov, nu, S = update_with_innovation(m_pred, P_pred, z, heard, beacons, model, ukf,
                                                  points=pts, check=False)
        nis, _, dof = innovation_statistics(nu, S, heard)
        return ({"mean": mean, "cov": cov},
                StepOutput(mean=mean, cov=cov, nis=nis, nis_dof=dof, ok=summary_ok(mean, cov)))


def as_estimator(estimator) -> Estimator:
    """An :class:`Estimator` as it is; a :class:`UKFParams` as the UKF with those parameters."""
    if isinstance(estimator, Estimator):
        return estimator
    if isinstance(estimator, UKFParams):
        return UKFEstimator(estimator)
    raise TypeError(f"expected an Estimator or UKFParams, got {estimator!r}")


SPEC = register_estimator(EstimatorSpec(
    name="ukf", params=UKFParams, build=UKFEstimator,
    report_keys=("alpha", "kappa", "redraw"),
    doc="additive-noise UKF, 7 scaled sigma points (Van der Merwe)"))
