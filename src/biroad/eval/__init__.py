"""Evaluation: role-balanced metrics, the results file and its reports."""

from biroad.eval.metrics import METRIC_NAMES, Interval, RoleMetrics, TaskMetrics, role_metrics
from biroad.eval.results import Results

__all__ = ["METRIC_NAMES", "Interval", "Results", "RoleMetrics", "TaskMetrics", "role_metrics"]
