"""Estimators behind the registry (:mod:`aoa_ipp.registry`); each module registers its own."""
