"""The estimator seam the environment owns: the :class:`Estimate` record, the :class:`Estimator`
base class and the name registry that resolves ``estimator="..."`` through entry points."""

from fbg_env.estimation.interface import (
    ACTUATOR_ROW_COLUMNS,
    CONTACT_THRESHOLD_N,
    Estimate,
    Estimator,
)
from fbg_env.estimation.registry import RAW

__all__ = ["ACTUATOR_ROW_COLUMNS", "CONTACT_THRESHOLD_N", "RAW", "Estimate", "Estimator"]
