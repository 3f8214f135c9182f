"""Live tip estimation without ROS: input mapping and validation, fast inference, accuracy monitor."""

from __future__ import annotations

from tdcr.estimation.accuracy import AccuracyMonitor, AccuracySummary, SegmentError, error_fields, parse_error_fields
from tdcr.estimation.estimator import Estimate, Estimator, accuracy_health
from tdcr.estimation.inputs import Rejection, TensionInput

__all__ = ["AccuracyMonitor", "AccuracySummary", "Estimate", "Estimator", "Rejection", "SegmentError",
           "TensionInput", "accuracy_health", "error_fields", "parse_error_fields"]
