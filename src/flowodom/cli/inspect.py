"""`flowodom inspect FILE`: what a recording holds and how each part would be read."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..io import READS, Recording, read_recording
from .common import add_config_options, add_input_options, reader_options
from .progress import Steps


def configure(p: argparse.ArgumentParser) -> None:
    p.description = (
        f"List what a recording ({READS}) holds: topics or message types, counts, mean "
        "rates, time span, and which flowodom stream each would feed ([topics] config chooses)."
    )
    p.add_argument("file", help=f"the recording: {READS} (docs/readers.md)")
    add_config_options(p)
    add_input_options(p)
    p.set_defaults(func=main)


def render(rec: Recording) -> str:
    """The inspect report as text: one line per channel, then meta and notes."""
    chans = rec.channels
    total = sum(c.count for c in chans)
    # Single messages (a mission, a command) often carry a stale or zero stamp: the span is
    # that of the channels with a rate.
    t0 = min((c.t0 for c in chans if c.count > 1), default=0.0)
    t1 = max((c.t1 for c in chans if c.count > 1), default=0.0)
    out = [
        f"{rec.source}: {rec.format}, {len(chans)} channels, {total} messages, "
        f"{t1 - t0:.3f} s ({t0:.6f} .. {t1:.6f} s)",
    ]
    w_name = max([len(c.name) for c in chans] + [7])
    w_type = max([len(c.type) for c in chans] + [4])
    out.append(
        f"{'channel':<{w_name}}  {'type':<{w_type}}  {'count':>8}  {'rate Hz':>9}  "
        f"{'span s':>9}  maps to"
    )
    for c in chans:
        out.append(
            f"{c.name:<{w_name}}  {c.type:<{w_type}}  {c.count:>8d}  {c.rate:>9.3f}  "
            f"{c.t1 - c.t0:>9.3f}  {c.maps_to}"
        )
    for section, body in rec.meta.items():
        for key, value in body.items():
            why = rec.why.get(f"{section}.{key}")
            out.append(f"meta: {section}.{key} = {value!r}" + (f"  ({why})" if why else ""))
    out.extend(f"note: {n}" for n in rec.notes)
    missing = [name for name, s in (("imu", rec.imu), ("flow", rec.flow)) if s is None]
    if missing:
        out.append(f"not runnable as is: no {' and no '.join(missing)} stream")
    return "\n".join(out)


def main(args: argparse.Namespace) -> int:
    p = Path(args.file)
    with Steps() as steps:
        steps.begin(f"reading {args.file}")
        rec = read_recording(p, reader_options(args))
    print(render(rec))
    return 0
