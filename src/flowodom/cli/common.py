"""Options and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
from typing import Any

from ..config import build_config
from ..io import read_log
from ..log import Log


def add_config_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", action="append", default=[], metavar="FILE", help="TOML config (repeatable)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config key (repeatable), e.g. --set motion.model=holonomic",
    )


def load(args: argparse.Namespace, path: str) -> tuple[Log, dict[str, dict[str, Any]]]:
    """Read the input and build its configuration (defaults < meta.toml < --config < --set)."""
    log = read_log(path)
    cfg = build_config(log.meta, args.config, args.set, meta_source=f"{log.source}/meta.toml")
    return log, cfg
