"""A CSV log directory dead-reckoned into a CSV trajectory chunk by chunk: its memory does not
grow with the log's length (`benchmarks/soak.py`), and its numbers are `run`'s.

`run_log_dir(path, output)` is the one call; `flowodom run` takes its two halves (`open_log_dir`
while it loads the estimator, `run_opened` after) to show each as a step. The log is read a
chunk ahead in a thread (`io.logdir.read_log_dir_chunks`), merged through the compiled step
(`batch.run_chunks`) and written as it is made (`io.trajfile.csv_writer`, formatting in a
thread). What needs the whole log first (`config.needs_whole_log`) cannot go this way.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import state as S
from .checks import check_best_quality, no_poses
from .config import Config, ConfigLayer, build_config, for_log, needs_whole_log
from .errors import InputError
from .flowlag import HEAD_S as LAG_HEAD_S
from .io.logdir import chunkable, log_dir_meta, read_log_dir_chunks
from .io.trajfile import csv_writer, format_for
from .log import Chunk, Log

if TYPE_CHECKING:
    from .batch import ChunkedRun


@dataclass(frozen=True)
class OpenedLogDir:
    """A log directory opened for a chunked run: its head (the first chunk of each stream, the
    whole reference, meta.toml), each stream's chunks (read as they are taken) and the
    configuration of the run."""

    head: Log
    chunks: list[Iterator[Chunk]]
    config: Config


def _layers(config: ConfigLayer | Sequence[ConfigLayer] | None) -> list[ConfigLayer]:
    if config is None:
        return []
    if isinstance(config, (str, Path, Config)) or not isinstance(config, Sequence):
        return [config]
    return list(config)


def open_log_dir(
    path: str | Path,
    output: str | Path,
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    sets: Iterable[str] = (),
    *,
    fmt: str | None = None,
    flow_kind: str = "",
) -> OpenedLogDir | None:
    """The log directory `path` opened for a chunked run into `output` (`fmt`: the
    trajectory's format, by default its name's), or None when the run cannot go chunk by
    chunk: not a CSV log directory, not a CSV trajectory, or a configuration that needs the
    whole log first (decided from meta.toml and the options before any table is read: what
    needs the whole log is read whole, once)."""
    fmt = fmt or format_for(output)
    if fmt != "csv" or str(output).endswith(".parquet") or not chunkable(path):
        return None
    sets = list(sets)
    meta = log_dir_meta(path)
    layers = _layers(config)
    if needs_whole_log(build_config(meta, layers, sets, meta_source=f"{path}/meta.toml")):
        return None
    # The head holds the seconds a run finds the flow's lag in, as `run` finds it.
    head, chunks = read_log_dir_chunks(path, flow_kind=flow_kind, head_s=LAG_HEAD_S)
    return OpenedLogDir(head, chunks, for_log(head, layers, sets))


def run_opened(opened: OpenedLogDir, output: str | Path) -> ChunkedRun:
    """Dead-reckon an opened log directory into the CSV trajectory `output` (written
    atomically, never on an error); an InputError, and no file, when no flow sample gave a
    pose."""
    # Here: the estimator imports numba, which `flowodom run` loads in a thread while
    # `open_log_dir` reads.
    from .batch import run_chunks
    from .estimator.odometry import rows_to_trajectory

    head, cfg = opened.head, opened.config
    # The flow's samples and best quality (-inf while none is rated), counted as it is read.
    seen = {"samples": 0, "best": -math.inf}

    def flow_chunks(it: Iterator[Chunk]) -> Iterator[Chunk]:
        for chunk in it:
            q = chunk[1][0][:, S.FLOW_QUALITY]
            seen["samples"] += len(q)
            if not np.isnan(q).all():
                seen["best"] = max(seen["best"], float(np.nanmax(q)))
            yield chunk

    chunks = [flow_chunks(c) if k == 1 else c for k, c in enumerate(opened.chunks)]
    with csv_writer(output) as write:
        result = run_chunks(head, chunks, lambda rows: write(rows_to_trajectory(rows)), cfg)
        if not result.rows:
            if math.isfinite(seen["best"]):
                check_best_quality(head.flow.origin, cfg["flow"]["min_quality"], seen["best"])
            raise no_poses(head.flow.origin, int(seen["samples"]))
    return result


def run_log_dir(
    path: str | Path,
    output: str | Path,
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    sets: Iterable[str] = (),
    *,
    flow_kind: str = "",
) -> ChunkedRun:
    """`run` on a CSV log directory of any length into the CSV trajectory `output`, in
    bounded memory: the same poses `run(read_log(path), config, sets)` gives, written as they
    are made. An InputError for an input or output it cannot take chunk by chunk, a
    ConfigError for a configuration that needs the whole log (`config.needs_whole_log`)."""
    if not chunkable(path):
        raise InputError(str(path), "not a CSV log directory (imu.csv, flow.csv, no Parquet)")
    if format_for(output) != "csv" or str(output).endswith(".parquet"):
        raise InputError(str(output), "a chunked run writes a CSV trajectory")
    opened = open_log_dir(path, output, config, sets, flow_kind=flow_kind)
    if opened is None:
        cfg = build_config(
            log_dir_meta(path), _layers(config), list(sets), meta_source=f"{path}/meta.toml"
        )
        whole = str(needs_whole_log(cfg))
        raise cfg.error(whole.partition(" ")[0], f"{whole} needs the whole log: run() it")
    return run_opened(opened, output)
