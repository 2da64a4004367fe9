"""Accuracy of the estimators: the paper's metrics (:mod:`.metrics`) and the tables, CSV and
example plots of ``fbg evaluate-estimators`` (:mod:`.report`)."""

from estimators.evaluation.metrics import METRICS, evaluate, format_table, sample_errors

__all__ = ["METRICS", "evaluate", "format_table", "sample_errors"]
