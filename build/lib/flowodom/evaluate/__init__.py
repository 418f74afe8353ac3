"""Evaluation against a reference (paper section 3): association, alignment, errors with
predicted bounds, drift rates (Fig. 3) and accuracy metrics (docs/metrics.md)."""

from .associate import Associated, associate
from .metrics import Evaluation, evaluate, write_metrics
from .reference import exact_reference, load_reference, read_reference, reference_config
from .summary import format_table, nees_text, sig, summary_rows, verdict

__all__ = [
    "Associated",
    "Evaluation",
    "associate",
    "evaluate",
    "exact_reference",
    "format_table",
    "load_reference",
    "nees_text",
    "read_reference",
    "sig",
    "reference_config",
    "summary_rows",
    "verdict",
    "write_metrics",
]
