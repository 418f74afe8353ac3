"""The `flowodom` command: subcommands only (parse, call the library, print).

Each subcommand lives in its own module with `register(subparsers)`; add new ones to COMMANDS.
Errors in the user's input exit with status 2 and one line, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ..errors import FlowodomError

COMMANDS = (
    "run",
    "config_cmd",
    "inspect",
    "convert",
    "evaluate",
    "compare",
    "report",
    "calibrate",
    "check_axes",
    "simulate",
    "demo",
)


def build_parser(modules: Sequence[str] = COMMANDS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flowodom",
        description="Optical-flow + IMU dead reckoning with covariance (Dille et al. 2009).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in modules:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def _module_of(argv: Sequence[str]) -> str | None:
    """The module of the command being run (`check-axes` -> check_axes, `config` ->
    config_cmd), so only it is imported: start-up stays fast for every command."""
    if not argv or argv[0].startswith("-"):
        return None
    base = argv[0].replace("-", "_")
    return next((m for m in (base, f"{base}_cmd") if m in COMMANDS), None)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    only = _module_of(argv)
    parser = build_parser((only,) if only else COMMANDS)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except FlowodomError as e:
        print(f"flowodom: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flowodom: interrupted", file=sys.stderr)
        return 130
