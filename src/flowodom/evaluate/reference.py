"""References from files: whatever holds one, with the noise it declares (evaluation's file
interface, as evo's `file_interface`).

A log directory (its reference.csv and meta.toml), a reference table (ENU `t, x, y, z` or
`t, lat, lon, alt`, optional `qw..qz`), a TUM or KITTI pose file, or any recording flowodom
reads (a bag's ground truth or GPS, a ULog's position, a Crazyflie's motion capture), whether
or not it also holds the streams a run needs. The noise a reader found in the messages (a
NavSatFix's position covariance) comes back as a `[reference]` configuration fragment, under
the user's own settings.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import Config, ConfigLayer, build_config, read_toml
from ..errors import InputError
from ..io import ReadOptions, read_recording, sniff_format
from ..io.logdir import read_reference_table
from ..io.trajfile import read_poses
from ..log import ReferenceStream


def load_reference(
    path: str | Path, options: ReadOptions | None = None
) -> tuple[ReferenceStream, dict[str, Any]]:
    """The validated reference at `path` and the configuration fragment it comes with (a log
    directory's meta.toml, or what a recording's reader declares)."""
    p = Path(path)
    if not p.exists():
        raise InputError(str(p), "file not found")
    fmt = sniff_format(p)
    meta: dict[str, Any] = {}
    if fmt not in (None, "logdir"):
        rec = read_recording(p, options)
        if rec.reference is None:
            raise InputError(str(p), "the recording holds no reference (ground truth, GPS)")
        ref, meta = rec.reference, rec.meta
    elif p.is_dir():
        found = [f for f in (p / "reference.csv", p / "reference.parquet") if f.exists()]
        if not found:
            raise InputError(str(p), "log directory has no reference.csv")
        ref = read_reference_table(found[0])
        if (p / "meta.toml").is_file():
            meta = read_toml(p / "meta.toml")
    elif p.suffix in (".csv", ".parquet"):
        ref = read_reference_table(p)
        # A log directory's reference.csv given by itself keeps the noise its meta.toml declares.
        if p.stem == "reference" and (p.parent / "meta.toml").is_file():
            meta = read_toml(p.parent / "meta.toml")
    else:
        t, pos, quat, origin = read_poses(p)
        ref = ReferenceStream(t, pos, quat, None, origin)
    ref.validate()
    return ref, meta


TRUTH_FILE = "truth.csv"  # the simulator's exact truth, beside its log


def truth_beside(log: str | Path) -> ReferenceStream | None:
    """The exact truth in a log directory (the simulator's truth.csv), else None."""
    p = Path(log) / TRUTH_FILE
    return read_reference(p) if p.parent.is_dir() and p.is_file() else None


@dataclass(frozen=True)
class Judge:
    """What a run is scored against, by the one rule every command follows: a log directory
    with a truth.csv (a simulated log) against that exact truth; otherwise against the
    reference (`name`: 'truth.csv', 'reference.csv' or the file's name, for 'against ...')."""

    stream: ReferenceStream | None
    name: str
    exact: bool

    @property
    def words(self) -> str:
        """'against truth.csv (the simulator's exact truth)' or 'against reference.csv'."""
        if self.stream is None:
            return "against nothing (no reference or truth)"
        return f"against {self.name}" + (" (the simulator's exact truth)" if self.exact else "")

    def config(self, cfg: Config) -> Config:
        """`cfg` for scoring against this: without reference noise against an exact truth."""
        return exact_reference(cfg) if self.exact else cfg


def judge_log(log_dir: str | Path, reference: ReferenceStream | None) -> Judge:
    """The rule for a log (its `reference`, as read): its truth.csv when it has one."""
    truth = truth_beside(log_dir)
    if truth is not None:
        return Judge(truth, TRUTH_FILE, True)
    p = Path(log_dir)
    found = [f.name for f in (p / "reference.csv", p / "reference.parquet") if f.is_file()]
    return Judge(reference, found[0] if found else f"{p.name}'s reference", False)


def load_judge(
    path: str | Path, options: ReadOptions | None = None
) -> tuple[Judge, dict[str, Any]]:
    """`evaluate --reference PATH` by the same rule: a log directory with a truth.csv gives
    that; any other PATH its reference (`load_reference`). With the reference's own
    configuration fragment (noise), which an exact truth then ignores."""
    p = Path(path)
    truth = truth_beside(p) if p.is_dir() else None
    if truth is not None:
        meta = read_toml(p / "meta.toml") if (p / "meta.toml").is_file() else {}
        return Judge(truth, TRUTH_FILE, True), meta
    ref, meta = load_reference(p, options)
    name = judge_log(p, ref).name if p.is_dir() else p.name
    return Judge(ref, name, False), meta


def read_reference(path: str | Path, options: ReadOptions | None = None) -> ReferenceStream:
    """The validated reference at `path` (see `load_reference`)."""
    return load_reference(path, options)[0]


def reference_config(
    meta: Mapping[str, Any] | None = None,
    files: Iterable[ConfigLayer] = (),
    sets: Iterable[str] = (),
    where: str = "reference",
) -> Config:
    """The configuration an evaluation uses: the reference's own fragment (`load_reference`,
    its noise), then `files` and `sets`."""
    return build_config(meta, files, sets, meta_source=where)


def exact_reference(cfg: Config) -> Config:
    """cfg with the reference-noise terms zero: for evaluation against an exact truth."""
    zero = {"sigma_xy_m": 0.0, "sigma_z_m": 0.0, "sigma_yaw_deg": 0.0}
    return cfg.replace({"reference": zero}, where="exact truth")
