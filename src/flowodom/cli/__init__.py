"""The `flowodom` command: subcommands only (parse, call the library, print).

Each subcommand lives in its own module with `configure(parser)`, which adds its description,
arguments and `func`; add new ones to COMMANDS with their one-line help. Only the module of the
command being run is imported (the top-level help and a mistyped command import none), so
start-up stays fast. Errors in the user's input exit with status 2 and one line, never a
traceback.
"""

from __future__ import annotations

import argparse
import difflib
import gc
import importlib
import os
import signal
import sys
import threading
import warnings
from collections.abc import Sequence
from typing import Any, NoReturn

from .. import __version__
from ..errors import FlowodomError, FlowodomWarning, one_line

# command -> (module, one-line help). The order is the help's order.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("run", "dead-reckon a log into a trajectory"),
    "config": ("config_cmd", "print the full configuration with a comment per key"),
    "inspect": ("inspect", "list the streams/topics of a recording and how each would map"),
    "convert": ("convert", "convert a recording (ROS, MCAP, PX4, MAVLink, Crazyflie) into a log"),
    "evaluate": (
        "evaluate",
        "compare a trajectory with a reference; print a table, write metrics.json",
    ),
    "compare": (
        "compare",
        "run the paper's variants on a log; print one table, write one overlay figure",
    ),
    "report": ("report", "run the odometry on a log and write a self-contained HTML report"),
    "calibrate": ("calibrate", "fit the flow sensor's velocity scale s(h) into a calibration file"),
    "check-axes": (
        "check_axes",
        "find the flow sensor's axis swap and signs from the gyro (and reference)",
    ),
    "simulate": (
        "simulate",
        "simulate a Scarab-like rover and write its log directory with truth.csv",
    ),
    "demo": (
        "demo",
        "simulate moses-lake-night, run the odometry, print its error against the truth",
    ),
    "batch": (
        "batch",
        "run many logs and variants on Dask; write metrics.parquet and summary.html",
    ),
    "study": (
        "study",
        "Monte Carlo of the simulator on Dask: NEES consistency test, drift with intervals",
    ),
    "tune": (
        "tune",
        "fit the noise densities that make the covariance honest on logs with a reference",
    ),
    "live": ("live", "live odometry from MAVLink, or a log replayed through the live path"),
}


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors that point at the command's --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(commands: Sequence[str] = tuple(COMMANDS)) -> Parser:
    """The parser; the commands in `commands` get their full arguments, the others only their
    name and help (enough for the top-level help and for rejecting a mistyped command)."""
    parser = Parser(
        prog="flowodom",
        description="Optical-flow + IMU dead reckoning with covariance (Dille et al. 2009).",
    )
    parser.add_argument("--version", action="version", version=f"flowodom {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_)
        if name in commands:
            importlib.import_module(f"{__name__}.{module}").configure(p)
    return parser


def _unknown_command(word: str) -> str:
    close = difflib.get_close_matches(word, COMMANDS, n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return f"flowodom: error: unknown command '{word}': {hint}commands: {', '.join(COMMANDS)}\n"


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
    # No shell passes a NUL byte, but main(argv) from Python can; no path may hold one.
    nul = next((a for a in argv if "\0" in a), None)
    if nul is not None:
        print(f"flowodom: error: {nul!r}: an argument holds a NUL byte", file=sys.stderr)
        return 2
    command = argv[0] if argv and not argv[0].startswith("-") else None
    if command is not None and command not in COMMANDS:
        sys.stderr.write(_unknown_command(command))
        return 2
    previous = None
    try:
        # Inside the try: building the parser imports the command's modules (numpy, scipy:
        # a second), and a Ctrl-C there was a KeyboardInterrupt traceback.
        args = build_parser((command,) if command else ()).parse_args(argv)
        args.argv = argv  # for the provenance of what a command writes
        _prefer_small_pages()
        previous = _terminate_as_interrupt()
        with warnings.catch_warnings():
            # Each command prints the library's warnings itself, once, in its own words.
            warnings.simplefilter("ignore", FlowodomWarning)
            return int(args.func(args) or 0)
    except FlowodomError as e:
        print(f"flowodom: error: {one_line(str(e))}", file=sys.stderr)
        return 2
    except Terminated as e:
        _drop_quietly(e)
        print("flowodom: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt as e:
        _drop_quietly(e)
        print("flowodom: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _drop_quietly(e: BaseException) -> None:
    """Free the frames an interrupt unwound, with errors in finalizers silenced: an interrupt
    can land inside a C binding's constructor (numba compiling the estimator: llvmlite), whose
    half-made object then fails in `__del__` ("'OutputString' object has no attribute
    '_ptr'") after the line that says what happened."""
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _: None
    try:
        e.__traceback__ = None
        gc.collect()
    finally:
        sys.unraisablehook = hook


class Terminated(KeyboardInterrupt):
    """SIGTERM (what `timeout`, systemd and batch schedulers send) as Ctrl-C is: raised in the
    main thread, so every `finally` runs and no temporary file is left behind."""


# A signal that lands inside a finalizer is delivered again this much later (s).
REDELIVER_S = 0.05


def _raise_terminated(signum: int, frame: Any) -> None:
    # Python ignores an exception raised inside `__del__` (llvmlite's objects are freed while
    # the estimator loads): raised there, the run would go on to its end. Deliver it again
    # once the finalizer has returned.
    while frame is not None:
        if frame.f_code.co_name == "__del__":
            timer = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum))
            timer.daemon = True
            timer.start()
            return
        frame = frame.f_back
    raise Terminated


def _terminate_as_interrupt() -> Any:
    """Handle SIGTERM as `Terminated` while a command runs (only from the main thread, which
    alone may set handlers, and not over a handler the caller set); the previous handler."""
    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


def entry() -> None:
    """The `flowodom` console command: `main`, then exit without tearing the interpreter
    down. Freeing scipy's, numba's and LLVM's objects one by one takes 0.3 s after a large
    run; every file is closed and renamed into place before main returns, so nothing is
    lost by skipping it."""
    rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
