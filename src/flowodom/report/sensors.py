"""The report's raw-sensor panels (as PX4 Flight Review shows them): what each sensor gave,
so a bad one shows before its effect on the path is puzzled over."""

from __future__ import annotations

import numpy as np

from ..calibration.scale import SOURCES
from ..log import Log
from ..numfmt import sig
from ..plots import sensors
from ..trajectory import Trajectory
from .figures import Against, PlannedFigure, Planner, _peaks, _thin

# The reference's speed is its displacement over bins of this length: finite differences of
# a noisy fix at full rate would be all noise.
SPEED_BIN_S = 1.0


def _reference_speed(ref_t: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal speed (m/s) of a reference from its mean position per SPEED_BIN_S bin."""
    b = ((ref_t - ref_t[0]) / SPEED_BIN_S).astype(np.int64)
    n = np.bincount(b)
    has = n > 0
    mean = [np.bincount(b, pos[:, k])[has] / n[has] for k in range(2)]
    tc = np.bincount(b, ref_t)[has] / n[has]
    if len(tc) < 2:
        return tc[:0], tc[:0]
    v = np.hypot(np.diff(mean[0]), np.diff(mean[1])) / np.diff(tc)
    return 0.5 * (tc[1:] + tc[:-1]), v


def _time_share(t: np.ndarray, on: np.ndarray) -> float:
    """The fraction of the time from t[0] to t[-1] that a held flag is on."""
    if len(t) < 2 or t[-1] <= t[0]:
        return float(np.mean(on)) if len(on) else 0.0
    return float(np.sum(np.diff(t) * (np.asarray(on[:-1]) > 0)) / (t[-1] - t[0]))


def _rpy_deg(quat_wxyz: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    zyx = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)
    return zyx[:, [2, 1]]  # roll, pitch


def log_figures(log: Log) -> list[PlannedFigure]:
    """The panels of the log alone (flow against gyro, range, accelerometer): the report
    draws them while the log is dead-reckoned."""
    out = Planner("sensors")
    add = out.add
    t0 = log.t_start
    f, imu = log.flow, log.imu
    ft, fv, fh = _thin(f.t - t0, f.v, f.height)
    it, gyro, acc = _thin(imu.t - t0, imu.gyro, imu.accel)
    angular = f.kind == "angular"
    add(
        "sensor-flow",
        "Flow sensor output"
        + (
            " (rad/s) with the gyro's body x and y rates: the rotation the sensor sees, which "
            "is removed before the height scales it to a speed."
            if angular
            else " (metric, m/s in the sensor frame)."
        ),
        sensors.flow_and_gyro,
        ft,
        fv,
        f.kind,
        (it, gyro[:, :2]) if angular else None,
    )
    add(
        "sensor-range",
        "Height of the flow sensor above the ground (its range, m).",
        sensors.series,
        {"range": (ft, fh)},
        "height (m)",
        "Flow sensor range",
    )
    add(
        "sensor-accel",
        "Accelerometer (specific force, body frame, m/s^2).",
        sensors.series,
        {f"a{a}": (it, acc[:, i]) for i, a in enumerate("xyz")},
        "m/s^2",
        "Accelerometer",
    )
    return out


def run_figures(log: Log, traj: Trajectory, against: Against | None) -> list[PlannedFigure]:
    """The panels of the run: roll and pitch, speed, scale, the stationary timeline."""
    out = Planner("sensors")
    add = out.add
    t0 = log.t_start
    label = against.label if against is not None else "reference"
    tt, rpy = _thin(traj.t - t0, np.degrees(traj.rpy))
    ref_rp = None
    if against is not None and against.stream.quat is not None:
        rt, rq = _thin(against.stream.t - t0, against.stream.quat)
        ref_rp = (rt, _rpy_deg(rq))
    add(
        "sensor-roll-pitch",
        "Estimated roll and pitch"
        + (f" against the {against.caption}." if against is not None and ref_rp else "."),
        sensors.roll_pitch,
        tt,
        rpy[:, :2],
        ref_rp,
        label,
    )
    ref_speed = None
    if against is not None:
        st, sv = _reference_speed(against.stream.t, against.stream.position)
        rst, rsv = _thin(st - t0, sv)
        ref_speed = (rst, rsv)
    _, speed = _thin(traj.t, np.abs(traj.speed))
    add(
        "sensor-speed",
        "Estimated speed"
        + (
            f" against the {against.caption}'s horizontal speed ({SPEED_BIN_S:g} s means)."
            if against is not None
            else "."
        ),
        sensors.series,
        {"estimate": (tt, speed)},
        "speed (m/s)",
        "Speed",
        ref_speed,
        label,
    )
    x = traj.extra
    if "scale" in x:
        _, sc, sd, src = _thin(traj.t, x["scale"], x["scale_std"], x["scale_source"])
        add(
            "sensor-scale",
            "Velocity scale applied to each flow sample, its 1-sigma band, and its source "
            "(manual curve, online, batch, unit: scale 1 for want of any calibration, wheels).",
            sensors.scale,
            tt,
            sc,
            sd,
            src,
            SOURCES,
        )
    held = {}
    if log.stationary is not None:
        # Each flag holds until the next; the last one to the log's end.
        s = log.stationary
        held["the log's flag"] = (
            np.append(s.t, log.t_end) - t0,
            np.append(s.stationary, s.stationary[-1:]).astype(float),
        )
    if "stationary" in x:
        held["the estimator's verdict"] = (traj.t - t0, x["stationary"])
    if held:
        share = [f"{name} {sig(100.0 * _time_share(t, on))} %" for name, (t, on) in held.items()]
        # Thinned by each block's maximum: a short stop stays visible.
        lines = {name: _peaks(t, on) for name, (t, on) in held.items()}
        add(
            "sensor-stationary",
            "When the vehicle was stationary (the rate and speed clamps act while it is); "
            f"stationary for {', '.join(share)} of the time.",
            sensors.stationary,
            lines,
        )
    return out
