"""`flowodom live`: odometry on the robot from a MAVLink link, or any log replayed through
the same path (docs/live.md)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from .common import (
    add_config_options,
    add_input_options,
    check_outputs,
    estimator_step,
    inputs,
    load,
    note,
    warn,
)
from .progress import Steps

RATES = {"max": math.inf}
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Dead-reckon samples as they arrive (MAVLink) or replay a log through the "
        "same path; write the trajectory as it goes, send MAVLink ODOMETRY, show a Foxglove "
        "view. Ctrl-C stops cleanly."
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--mavlink",
        metavar="URL",
        help="pymavlink connection: udpin:0.0.0.0:14550, udpout:HOST:PORT, tcp:HOST:PORT, "
        "/dev/ttyACM0,115200",
    )
    src.add_argument("--replay", metavar="LOG", help="any log or recording flowodom reads")
    p.add_argument(
        "--rate",
        default="1",
        help="replay speed: a multiple of real time (1, 10, ...) or max (as fast as possible; "
        "the output then equals `flowodom run LOG`); default 1",
    )
    p.add_argument("-o", "--output", help="trajectory file as it grows: .csv, TUM, or .mcap")
    p.add_argument(
        "--format", choices=("csv", "tum"), default=None, help="trajectory file format (csv)"
    )
    p.add_argument(
        "--send-odometry",
        nargs="?",
        const="",
        default=None,
        metavar="URL",
        help="send MAVLink ODOMETRY (pose, twist, covariance) at live.odometry_rate_hz: over "
        "the --mavlink link, or to URL (needed with --replay)",
    )
    p.add_argument("--view", action="store_true", help="serve a live Foxglove view")
    p.add_argument(
        "--view-host",
        default="127.0.0.1",
        help="address the Foxglove server binds (default 127.0.0.1; 0.0.0.0 opens it)",
    )
    p.add_argument("--view-port", type=_port, default=8765, help="Foxglove server port (8765)")
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def _port(text: str) -> int:
    """A TCP port (argparse names the option in its one line)."""
    if not (text.isdigit() and 0 <= int(text) <= 65535):
        raise argparse.ArgumentTypeError(f"{text!r} is not a port (0..65535)")
    return int(text)


def _rate(text: str) -> float:
    from ..errors import ConfigError

    try:
        rate = RATES.get(text) or float(text)
    except ValueError:
        rate = math.nan
    if not rate > 0.0:
        raise ConfigError(f"--rate {text!r}", "expected a positive number or max")
    return rate


def main(args: argparse.Namespace) -> int:
    from ..config import build_config
    from ..errors import InputError
    from ..live import OdometrySender, Pipeline, ReplaySource, TrajectoryFile
    from ..live.reorder import FLOW
    from ..live.sink import file_format
    from ..live.source import check_replay
    from ..live.status import terminal

    rate = _rate(args.rate)
    if args.output:  # written as it grows: never onto what is read
        check_outputs(inputs(args, *([args.replay] if args.replay else [])), [("-o", args.output)])
    from ..live.pipeline import warm_up

    record = args.output if args.output and Path(args.output).suffix == ".mcap" else None
    fmt = file_format(args.output, args.format) if args.output and record is None else None
    if args.replay:
        # A replay's set-up says what it does (a pipe is not silent while the log is read and
        # the estimator loads); a link's first line is that it listens.
        with Steps() as steps:
            steps.begin(f"reading {args.replay}")
            log, cfg = load(args, args.replay)
            check_replay(cfg)  # before the estimator loads
            estimator_step(steps, "loading the estimator")
            warm_up()
        source: Any = ReplaySource(log, cfg, rate)
    else:
        from ..live.mavlink import MavlinkSource

        cfg = build_config(None, args.config, args.set)
        warm_up()
        source = MavlinkSource(args.mavlink, cfg)
        note(f"listening on {args.mavlink}")
    live = cfg["live"]
    status = terminal(live["stale_s"])
    if hasattr(source, "status"):
        source.status = status
    sinks: list[Any] = []
    try:
        if fmt is not None:
            sinks.append(TrajectoryFile(args.output, fmt, live["flush_s"]))
        if args.view or record:
            from ..live.view import FoxgloveView

            host = args.view_host if args.view else None
            view = FoxgloveView(
                live["view_rate_hz"],
                host=host,
                port=args.view_port,
                record=record,
                flush_s=live["flush_s"],
            )
            sinks.append(view)
            if host is not None:
                note(f"Foxglove view on ws://{host}:{view.port} (layout: docs/live-layout.json)")
        if args.send_odometry is not None:
            if args.send_odometry:
                from ..live.mavlink import connect

                ids = live["system_id"], live["component_id"]
                link = connect(args.send_odometry, *ids, option="--send-odometry")
            elif args.mavlink:
                link = source.connection
            else:
                raise InputError("--send-odometry", "with --replay, give the URL to send to")
            name = f"--send-odometry {args.send_odometry or args.mavlink}"
            rate_hz = live["odometry_rate_hz"]
            sinks.append(OdometrySender(link, rate_hz, status.odometry_latency, name))
    except BaseException:
        for sink in sinks:
            sink.close()
        source.close()
        raise
    # Ctrl-C (and SIGTERM) end the run between samples, so every file is closed whole.
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in STOP_SIGNALS}
    try:
        summary = Pipeline(source, sinks, cfg, status).run(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for message in summary.warnings:
        warn(message)
    for message in summary.notes:
        note(message)
    if summary.poses == 0:
        # As `flowodom run`: a run without a pose is an error, and its file was never opened.
        flow = summary.arrived[FLOW]
        raise InputError(
            source.name,
            f"no pose ({summary.ended}): {flow} flow sample(s) arrived"
            + (", none usable" if flow else "; is the flow sensor streaming?"),
        )
    dropped = sum(summary.dropped_late) + sum(summary.dropped_duplicate) + sum(summary.invalid)
    where = f" -> {args.output}" if args.output else ""
    print(f"{summary.poses} poses ({summary.ended}){where}")
    p50, p99 = summary.pose_p50 * 1e3, summary.pose_p99 * 1e3
    print(
        f"{dropped} samples dropped (late {sum(summary.dropped_late)}, duplicated "
        f"{sum(summary.dropped_duplicate)}, unusable {sum(summary.invalid)}); "
        f"latency to pose p50 {p50:.3f} ms, p99 {p99:.3f} ms",
        file=sys.stderr,
    )
    return 0
