"""Estimators the closed loop runs (docs/MODEL.md §Estimator) behind the registry
(:mod:`aoa_ipp.registry`); each module registers its own. One interface
(:class:`~aoa_ipp.estimators.base.Estimator`): the UKF, a particle filter and a
Gaussian-sum UKF."""
from .base import Estimator, StepOutput, keep_where
from .ukf import UKFEstimator, as_estimator

__all__ = ["Estimator", "StepOutput", "keep_where", "UKFEstimator", "as_estimator"]
