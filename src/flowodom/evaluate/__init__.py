"""Evaluation against a reference (paper section 3): association, alignment, errors with
predicted bounds, drift rates (Fig. 3) and accuracy metrics (docs/metrics.md)."""

from .associate import Associated, associate
from .metrics import Evaluation, evaluate, format_table, summary_rows, write_metrics
from .reference import exact_reference, load_reference, read_reference, reference_config

__all__ = [
    "Associated",
    "Evaluation",
    "associate",
    "evaluate",
    "exact_reference",
    "format_table",
    "load_reference",
    "read_reference",
    "reference_config",
    "summary_rows",
    "write_metrics",
]
