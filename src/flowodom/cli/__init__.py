"""The `flowodom` command: subcommands only (parse, call the library, print).

Each subcommand lives in its own module with `register(subparsers)`; add new ones to COMMANDS.
Errors in the user's input exit with status 2 and one line, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Sequence

from ..errors import FlowodomError, FlowodomWarning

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
    "batch",
    "study",
    "tune",
    "live",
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


def _prefer_small_pages() -> None:
    """A command makes one pass over its arrays. numpy advises transparent huge pages for large
    ones, and the kernel may then compact memory on the first big allocation: 0.28 s for a
    one-hour log's trajectory here, more than huge pages save in one pass. numpy reads
    NUMPY_MADVISE_HUGEPAGE only at import; this is the switch it sets from it (kept when the
    user set the variable)."""
    import numpy as np

    core = getattr(np, "_core", None)
    setter = getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)
    if setter is not None and "NUMPY_MADVISE_HUGEPAGE" not in os.environ:
        setter(False)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    only = _module_of(argv)
    parser = build_parser((only,) if only else COMMANDS)
    args = parser.parse_args(argv)
    _prefer_small_pages()
    try:
        with warnings.catch_warnings():
            # Each command prints the library's warnings itself, once, in its own words.
            warnings.simplefilter("ignore", FlowodomWarning)
            return int(args.func(args) or 0)
    except FlowodomError as e:
        print(f"flowodom: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flowodom: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The `flowodom` console command: `main`, then exit without tearing the interpreter
    down. Freeing scipy's, numba's and LLVM's objects one by one takes 0.3 s after a large
    run; every file is closed and renamed into place before main returns, so nothing is
    lost by skipping it."""
    rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
