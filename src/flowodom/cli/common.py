"""Options and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import sys
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..atomic import writable_target
from ..checks import check_best_quality, no_poses
from ..config import Config, build_config, for_log
from ..errors import ConfigError, OutputError
from ..io import ReadOptions, read_log
from ..io.logdir import log_dir_files
from ..log import Log
from .progress import Steps

if TYPE_CHECKING:
    from ..trajectory import Trajectory

Named = tuple[str, str | Path]  # (the option that gave a path, the path)


def prefetch(*modules: str) -> None:
    """Import modules in a thread while the command reads its files (pyarrow parses without
    the GIL, so the import takes the other core). The command's own import of a module waits
    for this one and reports any error in it."""

    def load() -> None:
        with contextlib.suppress(Exception):
            for name in modules:
                importlib.import_module(name)

    threading.Thread(target=load, name="flowodom-prefetch", daemon=True).start()


def add_config_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", action="append", default=[], metavar="FILE", help="TOML config (repeatable)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        type=key_value,
        metavar="SECTION.KEY=VALUE",
        help="override one config key (repeatable), e.g. --set motion.model=holonomic",
    )


def key_value(item: str) -> str:
    """An argparse type for `--set`: the form key=value, checked while parsing so that
    `--set motion.model holonomic` says so instead of 'unrecognized arguments'."""
    if "=" not in item:
        raise argparse.ArgumentTypeError(
            f"{item!r} is not KEY=VALUE: write --set {item.strip() or 'section.key'}=VALUE "
            "(with '=' and no spaces around it)"
        )
    return item


def add_scale_option(p: argparse.ArgumentParser) -> None:
    """`--scale F`, the one spelling of the simulated drive's length in demo, simulate and
    study (`--set scale=F` in simulate, `--set sim.scale=F` in study say the same)."""
    p.add_argument(
        "--scale",
        type=_drive_scale,
        default=None,
        metavar="F",
        help="shorten the simulated drive by this factor: its path, duration and calibration "
        "runs (e.g. 0.1 for a quick look; default 1)",
    )


def _drive_scale(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number > 0")
    return value


def with_scale(sets: list[str], scale: float | None, name: str = "scale") -> list[str]:
    """`sets` (simulator `--set` items) with `--scale`'s as `name=F` when it was given;
    ConfigError when `--set` names it too."""
    if scale is None:
        return sets
    if any(item.partition("=")[0].strip() == name for item in sets):
        raise ConfigError("--scale", f"--set {name}= gives the drive's length too: give one")
    return [*sets, f"{name}={scale!r}"]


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
    """Read the input and build its configuration (defaults < meta.toml < --config < --set);
    an InputError when quality drops every flow sample (nothing would be dead-reckoned)."""
    log = read_log(path, reader_options(args), on_note=note)
    cfg = for_log(log, args.config, args.set)
    q = log.flow.quality
    if not np.isnan(q).all():
        check_best_quality(log.flow.origin, cfg["flow"]["min_quality"], float(np.nanmax(q)))
    return log, cfg


def require_poses(traj: Trajectory, log: Log, variant: str = "") -> None:
    """An InputError, before anything is written, when no flow sample gave a pose."""
    if len(traj) == 0:
        raise no_poses(log.flow.origin, len(log.flow.t), variant)


def compile_notice() -> None:
    """One line before the estimator is first compiled, which numba does once after an
    install (it caches the machine code beside the package): without it, the first command
    that runs the estimator is silent for minutes."""
    from .. import _kernel

    if not _kernel.cached():
        note(_kernel.COMPILE_NOTICE)


def estimator_step(steps: Steps, what: str) -> None:
    """Start the step that runs the estimator first, with the compile notice before it."""
    steps.end()
    compile_notice()
    steps.begin(what)


def inputs(args: argparse.Namespace, *paths: str | Path) -> list[str | Path]:
    """What a command reads: `paths`, its --config files and every calibration file a source
    names: --config/--set, each log directory's meta.toml under them, a recording's reader
    (`calibration_inputs`). A meta.toml that cannot be read is left to the reader's error."""
    from ..errors import FlowodomError
    from ..io.logdir import log_dir_meta

    metas: list[dict[str, Any] | None] = [None]
    for p in paths:
        if Path(p).is_dir() and (Path(p) / "meta.toml").is_file():
            try:
                metas.append(log_dir_meta(p))
            except FlowodomError:
                continue
    cfgs = [build_config(m, args.config, args.set) for m in metas]
    return [*paths, *args.config, *calibration_inputs(*cfgs)]


def calibration_inputs(*cfgs: Config) -> list[Path]:
    """The calibration files a run with `cfgs` may read: those each names ([speed]
    calibration, [mag] calibration), and those shipped with flowodom, which a recording's
    reader names."""
    from ..calibration import builtin_calibrations, calibration_file
    from ..calibration.curves import BUILTIN

    named = sorted({str(c[s]["calibration"]) for c in cfgs for s in ("speed", "mag")} - {""})
    shipped = [calibration_file(BUILTIN + n) for n in builtin_calibrations()]
    return [*(calibration_file(n) for n in named), *shipped]


def check_outputs(
    read: Iterable[str | Path], files: Iterable[Named], trees: Iterable[Named] = ()
) -> None:
    """Before any work: refuse an output that cannot be written whole (atomic.writable_target),
    that is one of the files read (symbolic and hard links too), or that two options name.
    `files` are replaced whole; `trees` are directories replaced whole (a rosbag2 bag), which
    must not hold an input."""
    ins = {_real(p): str(p) for given in read for p in _reads(Path(given))}
    outs: dict[Path, str] = {}
    for option, path in files:
        target = writable_target(path)
        clash = ins.get(target) or next(
            (shown for p, shown in ins.items() if _same(p, target)), None
        )
        if clash is not None:
            raise OutputError(str(path), f"{option} would overwrite an input ({clash})")
        if target in outs:
            raise OutputError(str(path), f"named by both {outs[target]} and {option}")
        outs[target] = option
    for option, path in trees:
        d = _real(Path(path))
        if d.exists() and not d.is_dir():
            raise OutputError(str(path), f"{option}: exists and is not a directory")
        writable_target(d / "metadata.yaml")
        inside = next((shown for p, shown in ins.items() if p == d or d in p.parents), None)
        if inside is not None:
            raise OutputError(
                str(path), f"{option} would replace a directory holding an input ({inside})"
            )


def check_results(
    read: Iterable[str | Path], option: str, out: str | Path, files: Iterable[str | Path]
) -> None:
    """`check_outputs` for a results directory `out` and the `files` (paths relative to it)
    a command writes there: it must not be one of the inputs either, nor put a file inside an
    input directory (`batch LOG -o LOG`, `-o LOG/res` or `batch logs/a -o logs` would mix
    results into a log)."""
    read = list(read)
    d = _real(Path(out))
    clash = next((given for given in read if _real(Path(given)) == d), None)
    if clash is not None:
        raise OutputError(
            str(out), f"{option} is an input ({clash}): give results their own directory"
        )
    files = list(files)
    for f in files:
        if d not in _real(d / f).parents:
            raise OutputError(str(out), f"{option} would get {f} outside it: refused")
    check_outputs(read, [(option, Path(out) / f) for f in files])
    dirs = [(given, _real(Path(given))) for given in read if Path(given).is_dir()]
    for f in files:
        target = _real(Path(out) / f)
        inside = next((given for given, r in dirs if r in target.parents), None)
        if inside is not None:
            raise OutputError(
                str(out),
                f"{option} would write {f} inside the input {inside}: give results their own "
                "directory",
            )


def _real(p: Path) -> Path:
    return Path(os.path.realpath(p))


def _same(a: Path, b: Path) -> bool:
    """The same file under two names (a hard link, a bind mount)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _reads(p: Path) -> list[Path]:
    """`p` and what reading it may read: a ROS 2 bag directory's files, a log directory's
    tables, meta.toml and truth.csv (existing or not: an output there would be read next)."""
    if not p.is_dir():
        return [p]
    if (p / "metadata.yaml").exists():
        return [p, *p.iterdir()]
    return [p, *log_dir_files(p)]


def plural(n: int, word: str) -> str:
    """'1 log', '2 logs'."""
    return f"{n} {word}{'' if n == 1 else 's'}"
