"""The unscented Kalman filter of :mod:`aoa_ipp.ukf` as the registered estimator ``ukf``.

The closed loop (:func:`aoa_ipp.simulate.simulate`) runs the UKF from its
:class:`aoa_ipp.ukf.UKFParams` (docs/MODEL.md §Estimator).
"""
from __future__ import annotations

from ..registry import EstimatorSpec, register_estimator
from ..ukf import UKFParams

SPEC = register_estimator(EstimatorSpec(
    name="ukf", params=UKFParams, build=lambda params: params,
    report_keys=("alpha", "kappa", "redraw"),
    doc="additive-noise UKF, 7 scaled sigma points (Van der Merwe)"))
