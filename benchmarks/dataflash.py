"""DataFlash (.bin) read speed: flowodom's reader (each message type's records as one
structured array) against pymavlink's DFReader decoding one message at a time (the reader's
way before), on the same file, as a table with the ratio.

    .venv/bin/python benchmarks/dataflash.py [--minutes 10] [--bin FILE]

Without --bin: the DataFlash copy of px4flow-quad/quad122a (tests/dataflash_writer.copter_bin)
when FLOWODOM_REAL_DATA is set, and a synthetic ArduCopter log of --minutes (two 400 Hz IMUs,
50 Hz flow, barometer and attitude, 10 Hz GPS and magnetometer) always. The pymavlink column
reads every message and takes the fields of the ones a stream uses, as the old reader did;
flowodom's includes everything `read_recording` does (streams in FLU / ENU, the checks).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import tempfile
import time
from pathlib import Path

from pymavlink import DFReader

from flowodom.io import read_recording

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from dataflash_writer import COPTER_FORMATS, DataFlashWriter, copter_bin  # noqa: E402

FIELDS = {
    "IMU": ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"),
    "OF": ("flowX", "flowY", "Qual"),
    "BARO": ("Alt",),
    "GPS": ("Status", "Lat", "Lng", "Alt"),
    "ATT": ("Roll", "Pitch", "Yaw"),
}


def synthetic(minutes: float) -> bytes:
    w = DataFlashWriter()
    for type_id, name, fmt, columns in COPTER_FORMATS:
        w.fmt(type_id, name, fmt, columns)
    w.msg("MSG", 0, b"ArduCopter V4.0.7 (0bb18a15)")
    for k in range(int(minutes * 60 * 400)):
        us = 1_000_000 + 2500 * k
        for i in (0, 1):
            w.msg("IMU", us + i, i, 0.01, -0.02, 0.03, 0.1, 0.2, -9.8, 0, 0, 25.0, 1, 1, 400, 400)
        if k % 8 == 0:
            w.msg("OF", us + 2, 200, 0.1, -0.1, 0.01, 0.02, 0)
            w.msg("BARO", us + 3, 0, 5.0, 101325.0, 2000, 0.0, 0, 0.0, 25.0, 1, 101325.0)
            w.msg("ATT", us + 4, 0, 100, 0, -200, 0, 9000, 0, 0, 3)
        if k % 40 == 0:
            w.msg("GPS", us + 5, 0, 3, 0, 0, 10, 90, -378703310, 1446761600, 6800,
                  1.0, 10.0, 0.0, 0.0, 0)  # fmt: skip
            w.msg("MAG", us + 6, 0, 268, -9, -552, 0, 0, 0, 0, 0, 0, 1, 0)
    return w.bytes()


def pymavlink_read(path: Path) -> int:
    n = 0
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        r = DFReader.DFReader_binary(str(path), zero_time_base=False)
        while (m := r.recv_msg()) is not None:
            n += 1
            fields = FIELDS.get(m.get_type())
            if fields is not None:
                _ = (m.TimeUS, getattr(m, "I", 0), *(getattr(m, f) for f in fields))
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--bin", type=Path, help="time this DataFlash log instead")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        files: list[tuple[str, Path]] = []
        if args.bin is not None:
            files.append((args.bin.name, args.bin))
        else:
            real = os.environ.get("FLOWODOM_REAL_DATA")
            quad = Path(real or "-") / "px4flow-quad" / "quad122a"
            if real and quad.is_dir():
                files.append(("quad122a copy", Path(d) / "q.bin"))
                files[-1][1].write_bytes(copter_bin(quad))
            files.append((f"synthetic {args.minutes:g} min", Path(d) / "s.bin"))
            files[-1][1].write_bytes(synthetic(args.minutes))
        read_recording(files[-1][1])  # the walk's compiled code loaded once, as in a run
        print(f"{'log':<20} {'MB':>7} {'messages':>9} {'pymavlink s':>12} {'flowodom s':>11} "
              f"{'ratio':>6}")  # fmt: skip
        for name, path in files:
            t = time.perf_counter()
            n = pymavlink_read(path)
            slow = time.perf_counter() - t
            t = time.perf_counter()
            read_recording(path)
            fast = time.perf_counter() - t
            mb = path.stat().st_size / 1e6
            print(f"{name:<20} {mb:>7.1f} {n:>9d} {slow:>12.2f} {fast:>11.3f} {slow / fast:>6.0f}")


if __name__ == "__main__":
    main()
