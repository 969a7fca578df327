"""aoa-ipp: informative path planning for angle-of-arrival self-localization.

Reference implementation of McGuire et al., "Optimal Maneuvering for Autonomous Vehicle
Self-Localization", Entropy 24(8):1169, 2022. The package is pure and batch-first: numpy
functions over ``(..., 3)`` states and ``(..., 3, 3)`` covariances, no files, no global
state. Read it top-down: :mod:`angles`, :mod:`model`, :mod:`ukf`, :mod:`objectives`,
:mod:`beacons`, :mod:`planners`, :mod:`bounds`, :mod:`simulate`.
"""
from .angles import circular_mean, wrap
from .model import ModelParams
from .ukf import CovarianceNotPositiveDefinite, UKFParams

__all__ = ["wrap", "circular_mean", "ModelParams", "UKFParams", "CovarianceNotPositiveDefinite"]
__version__ = "0.1.0"
