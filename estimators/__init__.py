"""Shape and contact-force estimators for the helical FBG sensor (see estimators.interface)."""

from estimators.interface import Estimate, Estimator
from estimators.registry import available_estimators, make_estimator, register_estimator

__all__ = [
    "Estimate",
    "Estimator",
    "available_estimators",
    "make_estimator",
    "register_estimator",
]
