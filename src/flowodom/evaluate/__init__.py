"""Evaluation against a reference (paper section 3): association, alignment, errors with
predicted bounds, drift rates (Fig. 3) and accuracy metrics (docs/metrics.md)."""

from .associate import Associated, associate, read_reference
from .metrics import Evaluation, evaluate, format_table, summary_rows, write_metrics

__all__ = [
    "Associated",
    "Evaluation",
    "associate",
    "evaluate",
    "format_table",
    "read_reference",
    "summary_rows",
    "write_metrics",
]
