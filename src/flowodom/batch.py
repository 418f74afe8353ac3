"""Batch dead reckoning over a whole log (`run`): the API most callers use.

`run(log, config, sets=...)` builds the log's configuration exactly as the command line does
(defaults < the log's meta < `config` < `sets`), validates the log, merges its streams in time
order inside compiled code (`odometry.run_streams`) and returns a `RunResult`: the trajectory,
every online calibration window's verdict, the warnings (also issued through Python's
`warnings` as `FlowodomWarning`), and the batch fit with `[speed] scale = "batch"` (the log then
runs twice: online to collect the windows, then with the scale fitted from all of them).
"""

from __future__ import annotations

import math
import sys
import warnings as _warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from . import state as S
from .calibration import batch_scales, fit_batch, online, scale
from .calibration.batch import nothing_accepted, with_slip_uncertainty
from .calibration.curves import Calibration, load_calibration
from .config import Config, ConfigLayer, for_log
from .errors import ConfigError, FlowodomWarning, InputError
from .log import Log
from .odometry import Payloads, Streams, payload_rows, rows_to_trajectory, run_streams
from .quat import slerp_at
from .start import (
    initial_pose,
    initial_state,
    make_params,
    nominal_imu_rate,
    start_inputs,
    start_warnings,
    start_window,
)
from .trajectory import Trajectory

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RunResult:
    """A batch run: the trajectory, every calibration window's verdict, warnings to show the
    user once (calibration fallbacks), the configuration used, and the batch calibration when
    `scale = "batch"`."""

    trajectory: Trajectory
    windows: online.Windows
    warnings: tuple[str, ...]
    config: Config
    calibration: Calibration | None = None


def run(
    log: Log,
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    *,
    sets: Iterable[str] = (),
    calibration: Calibration | None = None,
    progress: bool | None = None,
) -> RunResult:
    """Dead-reckon a log: defaults < `log.meta` < `config` (a `Config`, a fragment, a TOML
    path, or a sequence of them) < `sets`, exactly as `flowodom run LOG --config ... --set
    ...`; the same numbers as feeding `Odometer.for_log(log, config, sets)`. `calibration`
    overrides the file named by `[speed] calibration`; `progress` shows a bar (default: when
    stderr and stdout are terminals)."""
    log.validate()
    cfg = for_log(log, config, sets)
    result = _run(log, cfg, calibration, progress)
    for message in result.warnings:
        _warnings.warn(message, FlowodomWarning, stacklevel=2)
    return result


def fit_scale(
    log: Log,
    config: ConfigLayer | Sequence[ConfigLayer] | None = None,
    *,
    sets: Iterable[str] = (),
    calibration: Calibration | None = None,
    progress: bool | None = None,
) -> tuple[Calibration, RunResult]:
    """The batch scale fit of a log (paper Fig. 12, `flowodom calibrate batch`): the log run
    with the online calibration's trust heuristics to judge every window, then all accepted
    windows fitted at once. Returns the fit and that online run; InputError when no window
    was accepted. Configuration as for `run`."""
    log.validate()
    cfg = for_log(log, config, sets)
    fit, first = _fit(log, cfg, _calibration(log, cfg, calibration), progress)
    if fit is None:
        raise nothing_accepted(first.windows)
    return fit, first


def _calibration(log: Log, cfg: Config, calibration: Calibration | None) -> Calibration | None:
    if cfg["speed"]["source"] == "wheels" and log.wheels is None:
        raise InputError(log.source, "[speed] source = 'wheels' needs a wheels stream")
    return calibration if calibration is not None else load_calibration(cfg)


def _fit(
    log: Log, cfg: Config, calibration: Calibration | None, progress: bool | None
) -> tuple[Calibration | None, RunResult]:
    first = _replay(log, cfg.replace({"speed": {"scale": "online"}}), calibration, progress)
    first = replace(first, config=cfg)
    if not first.windows.accepted.any():
        return None, first
    fit = fit_batch(
        first.windows,
        cfg["speed"]["condition"],
        cfg["online"]["bandwidth_m"],
        cfg["batch"]["min_windows"],
    )
    wheels = calibration.wheels if calibration else None
    if wheels is not None and math.isnan(cfg["wheels"]["slip"]) and math.isfinite(wheels.std):
        # The windows were judged against the wheels corrected by the file's slip: its
        # standard error is every piece's too (left out, the slip's error on sand was about
        # the texture's and the demo's fit sat 2.9 sigma off, 2.1 with it).
        fit = with_slip_uncertainty(fit, wheels.std)
    return replace(fit, wheels=wheels), first


def _run(
    log: Log, cfg: Config, calibration: Calibration | None, progress: bool | None
) -> RunResult:
    log = log.after(cfg["initial"]["time_s"])
    calibration = _calibration(log, cfg, calibration)
    if cfg["speed"]["scale"] != "batch":
        return _replay(log, cfg, calibration, progress)
    fit, first = _fit(log, cfg, calibration, progress)
    if fit is None:
        # Nothing to fit: the online run already used the fallback everywhere.
        note = "speed scale: no calibration window accepted, so no batch fit"
        return replace(first, warnings=(note, *first.warnings))
    # The heights the estimator used (an angular sensor's may differ from the log's column),
    # and the image rates a manual curve over rate falls back at.
    seen = first.trajectory
    heights = np.interp(log.flow.t, seen.t, seen.extra["height"])
    rates = np.interp(log.flow.t, seen.t, seen.extra["flow_rate"])
    result = _replay(log, cfg, calibration, progress, batch=(fit, heights, rates))
    return replace(result, calibration=fit)


def log_streams(log: Log) -> tuple[Streams, Payloads]:
    """A Log's streams as the (times, payloads) tuples `run_streams` merges (kind order)."""
    f = log.flow
    empty_t, empty_d = np.empty(0), np.empty((0, 1))
    w_t, w_d = (log.wheels.t, log.wheels.speed) if log.wheels is not None else (empty_t, empty_d)
    s = log.stationary
    s_t, s_d = (
        (s.t, s.stationary.astype(np.float64)[:, None]) if s is not None else (empty_t, empty_d)
    )

    # One array type for all (numba compiles a homogeneous tuple): contiguous, writeable;
    # no copy of a table that already is.
    def c(x: Array) -> Array:
        return np.require(x, dtype=np.float64, requirements=["C", "W"])

    flow = np.column_stack([f.v, f.height, f.quality])
    times = (c(log.imu.t), c(f.t), c(w_t), c(s_t))
    return times, (c(log.imu.gyro), c(log.imu.accel), c(flow), c(w_d), c(s_d))


def _with_reference_attitude(log: Log, flow: Array) -> Array:
    """The flow payload with the reference attitude slerped to each flow time in columns
    FLOW_REF_Q.. (`[reference] use_attitude`: the paper's INS-attitude runs)."""
    ref = log.reference
    if ref is None or ref.quat is None:
        raise InputError(log.source, "[reference] use_attitude needs a reference with qw..qz")
    q = slerp_at(ref.t, ref.quat, log.flow.t)
    pad = np.full((len(flow), S.FLOW_REF_Q - flow.shape[1]), np.nan)
    return np.ascontiguousarray(np.column_stack([flow, pad, q]))


def _replay(
    log: Log,
    cfg: Config,
    calibration: Calibration | None,
    progress: bool | None,
    batch: tuple[Calibration, Array, Array] | None = None,
) -> RunResult:
    if cfg["flow"]["kind"] != log.flow.kind:
        raise ConfigError(
            f"{log.source}: the log's flow is {log.flow.kind} but flow.kind = "
            f"{cfg['flow']['kind']!r} (set it to {log.flow.kind!r})"
        )
    times, data = log_streams(log)
    in_window = start_window(cfg, log.imu.t)
    start = start_inputs(cfg, log)
    pose = initial_pose(cfg, start)
    st = initial_state(pose)
    prm = make_params(cfg, calibration, nominal_imu_rate(cfg, log.imu.t[in_window]))
    if batch is not None:
        fit, heights, rates = batch
        scales = batch_scales(fit, log.flow.t, heights, prm, cfg["speed"]["condition"], rates)
        flow = np.ascontiguousarray(np.column_stack([data[2][:, : S.FLOW_SCALE], *scales]))
        data = (data[0], data[1], flow, data[3], data[4])
    if cfg["reference"]["use_attitude"]:
        data = (data[0], data[1], _with_reference_attitude(log, data[2]), data[3], data[4])
    out = np.empty((len(log.flow.t), S.OUT_WIDTH))
    win = np.empty((int((log.t_end - log.t_start) / cfg["online"]["window_s"]) + 2, S.REC_SIZE))
    cursor = np.zeros(4, dtype=np.int64)
    rows = payload_rows()
    total = sum(len(t) for t in times)
    show = sys.stderr.isatty() and sys.stdout.isatty() if progress is None else progress
    chunk = 1 << 18
    if show and total > 4 * chunk:
        from tqdm import tqdm

        with tqdm(total=total, unit="sample", unit_scale=True, leave=False) as bar:
            while n := run_streams(times, data, cursor, chunk, st, prm, out, win, rows):
                bar.update(n)
    else:
        run_streams(times, data, cursor, total, st, prm, out, win, rows)
    n = int(st[S.NOUT])
    windows = online.Windows(win[: min(int(st[S.ONLINE_NWIN]), len(win))])
    warned = start_warnings(cfg, start) + scale.warnings(st, n)
    return RunResult(rows_to_trajectory(out[:n]), windows, warned, cfg)
