"""Options and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
import sys

from ..config import Config, build_config, for_log
from ..io import ReadOptions, read_log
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


def add_input_options(p: argparse.ArgumentParser) -> None:
    """Options for reading container files (ROS bags, MCAP, ULog, tlog, DataFlash)."""
    p.add_argument(
        "--allow-truncated",
        action="store_true",
        help="read a file cut off mid-record (power loss) up to the damage and report what "
        "was dropped, instead of refusing it",
    )


def reader_options(args: argparse.Namespace) -> ReadOptions:
    """Topic choice ([topics] from --config/--set) and truncation policy for the readers."""
    cfg = build_config(None, args.config, args.set)
    return ReadOptions.from_config(cfg, getattr(args, "allow_truncated", False))


def note(message: str) -> None:
    print(f"flowodom: note: {message}", file=sys.stderr)


def warn(message: str) -> None:
    print(f"flowodom: warning: {message}", file=sys.stderr)


def load(args: argparse.Namespace, path: str) -> tuple[Log, Config]:
    """Read the input and build its configuration (defaults < meta.toml < --config < --set)."""
    log = read_log(path, reader_options(args), on_note=note)
    return log, for_log(log, args.config, args.set)
