"""Accuracy of the estimators: the paper's metrics (:mod:`.metrics`), the tables, CSV and
example plots of ``fbg evaluate-estimators`` (:mod:`.report`), and what any estimator could
reach: the Cramér-Rao bound of a probe contact's location (:mod:`.location_bound`)."""

from estimators.evaluation.metrics import METRICS, evaluate, format_table, sample_errors

__all__ = ["METRICS", "evaluate", "format_table", "sample_errors"]
