"""Evaluation against a reference (paper section 3): association, alignment, errors with
predicted bounds, drift rates (Fig. 3) and accuracy metrics (docs/metrics.md)."""

from .associate import (
    Associated,
    associate,
    exact_reference,
    read_reference,
    reference_config,
)
from .metrics import Evaluation, evaluate, format_table, summary_rows, write_metrics

__all__ = [
    "Associated",
    "Evaluation",
    "associate",
    "evaluate",
    "exact_reference",
    "format_table",
    "read_reference",
    "reference_config",
    "summary_rows",
    "write_metrics",
]
