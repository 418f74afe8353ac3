"""`flowodom convert FILE -o LOGDIR`: a recording into the log directory format."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..io import READS, read_recording, write_log_dir
from ..io.logdir import log_dir_files
from .common import (
    add_config_options,
    add_input_options,
    check_outputs,
    inputs,
    note,
    reader_options,
)
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        "Read a recording and write it in the log directory format "
        "(docs/log-format.md) so it can be looked at and edited; the sensor model and mounting "
        "the reader knows (PX4 flow sensors, /tf_static) go into meta.toml, so `flowodom run` "
        "works on the result with no further settings."
    )
    p.add_argument("file", help=f"the recording: {READS} (docs/readers.md)")
    p.add_argument("-o", "--output", required=True, metavar="LOGDIR", help="log directory")
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    # Every file a reader takes from LOGDIR is replaced or removed (write_log_dir).
    outs = log_dir_files(Path(args.output))
    check_outputs(inputs(args, args.file), [("-o", p) for p in outs])
    with Steps() as steps:
        steps.begin(f"reading {args.file}")
        rec = read_recording(args.file, reader_options(args))
        steps.end()
        for n in rec.notes:
            note(n)
        if rec.flow is None:
            # Still worth a directory: a reference to evaluate against, an IMU to look at.
            note("no flow stream: no flow.csv written (the directory cannot be run, only read)")
            rec.validate()
        else:
            rec.to_log()
        steps.begin(f"writing {args.output}")
        write_log_dir(rec, args.output)
    parts = []
    for name, s in (
        ("imu", rec.imu),
        ("flow", rec.flow),
        ("wheels", rec.wheels),
        ("reference", rec.reference),
        ("orientation", rec.orientation),
        ("mag", rec.mag),
    ):
        if s is not None:
            parts.append(f"{name} {len(s.t)}")
    print(f"{rec.format} -> {args.output}: {', '.join(parts)} samples")
    return 0
