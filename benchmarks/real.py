"""The real-data benchmark (issue 13): every real log in $FLOWODOM_REAL_DATA that can be
dead-reckoned and scored, flowodom beside a naive integration written here.

    FLOWODOM_REAL_DATA=../shared/data .venv/bin/python benchmarks/real.py [--workers 2]

Crazyflie flights (crazyflie-flowdeck/*): the reader's platform settings (holonomic, altitude
from the range, measured noise), the angular scale calibrated leave-one-out: `calibrate
reference` on every other flight, this one run with that curve (the figure the reader's
built-in calibration, fitted on all 14, stands for on a new flight); "uncalibrated" is run
without any calibration. The naive integration: flow
(rad/s) minus the gyro's rate over each flow interval, about the sensor's axes, times the
range; rotated into the world by an attitude integrated from the gyro alone from the
reference's first attitude; trapezoid; the altitude from the range times the tilt's cosine.
Both start on the reference's first pose and are scored by `flowodom.evaluate` alike.

Then the DataFlash copy of each px4flow-quad flight (`dataflash_copy_rows`), run with the
defaults as `flowodom run FLIGHT.bin` runs it, beside the log directory run alike (`--only quads`
prints it too).

PX4Flow quadrotor flights (px4flow-quad/*, issue 30): flowodom as shipped and with each heading
source, beside the naive integration with the gyro's attitude and with the autopilot's
(`orientation.csv`): final horizontal error (m), ATE (m), heading error against the GPS-INS
reference's attitude (rms and final, deg), heading inside its 3 sigma (%), mean NEES (east,
north, heading) with its bounds; then the rms of the course against the GPS's own (Doppler)
course where it moves at 2 m/s or more (deg), and the mean NEES of the position alone (east,
north) with its bounds. The reference's attitude is the autopilot's estimate, whose heading is
its compass's: the course is a judge of the heading that does not take it as the truth.
`--only quads` runs these alone.

Columns: distance error (%), final error (% of the path), ATE (translation rmse, m), RPE per
10 m (rmse, % of 10 m), the smallest of east/north/up inside 3 sigma, mean and median NEES
(dof 3; the naive integration has no covariance). Targets: median |distance error| < 2 %,
flowodom's ATE below the naive one's on at least 80 % of the flights.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from flowodom import run
from flowodom.calibrate.reference import RefWindows, fit_windows, reference_windows
from flowodom.calibration import Calibration
from flowodom.config import Config, for_log
from flowodom.evaluate import evaluate
from flowodom.evaluate.result import Stats
from flowodom.fleet.cluster import connect, execute
from flowodom.io import read_log
from flowodom.log import Log
from flowodom.quat import mul, rpy_from_quat, slerp_at
from flowodom.rotations import matrix_from_quat, quat_from_rpy
from flowodom.trajectory import Trajectory

CRAZYFLIE = "crazyflie-flowdeck"
QUADS = "px4flow-quad"
# The flights' date (InertialNav's logs of August 2014): the magnetic field's model takes the
# site from the GPS reference's first fix.
QUAD_SITE = ["site.date=2014-08-15"]
FLIGHTS_UNIX_S = 1_408_104_000.0  # 2014-08-15 12:00 UTC
# The quadrotor runs: flowodom with the defaults (`auto`: the magnetometer's heading, the
# autopilot's roll and pitch), the gyro alone, the magnetometer with roll and pitch from
# gravity (no autopilot attitude at all), and the autopilot's orientation (`--set`s beside the
# log's meta.toml; the GPS reference serves only the start and the scores).
QUAD_VARIANTS: dict[str, list[str]] = {
    "flowodom": [],
    "gyro": ["attitude.heading_source=gyro", "attitude.roll_pitch_source=gyro"],
    "mag": ["attitude.heading_source=mag", "attitude.roll_pitch_source=gravity"],
    "orientation": [
        "attitude.heading_source=orientation",
        "attitude.roll_pitch_source=orientation",
    ],
}


def _quat_from_rotvec(r: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(r, axis=1, keepdims=True)
    half = 0.5 * angle
    k = np.where(angle > 1e-15, np.sin(half) / np.maximum(angle, 1e-300), 0.5)
    return np.column_stack([np.cos(half[:, 0]), k * r])


def naive(log: Log, cfg: Config, autopilot: bool = False) -> Trajectory:
    """The thirty-line integration of the module doc (angular flow sensors); `autopilot`: with
    the log's own orientation stream (the autopilot's attitude) for the gyro's."""
    imu, f, ref = log.imu, log.flow, log.reference
    assert ref is not None and ref.quat is not None
    if autopilot:
        assert log.orientation is not None
        quat = slerp_at(log.orientation.t, log.orientation.quat, f.t)
    else:
        # Gyro attitude, body to world, from the reference's first attitude (midpoint rates).
        q = np.empty((len(imu.t), 4))
        q[0] = ref.quat[0] / np.linalg.norm(ref.quat[0])
        steps = _quat_from_rotvec(0.5 * (imu.gyro[1:] + imu.gyro[:-1]) * np.diff(imu.t)[:, None])
        for k in range(len(steps)):
            q[k + 1] = mul(q[k], steps[k])[0]
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        quat = q[np.clip(np.searchsorted(imu.t, f.t), 0, len(imu.t) - 1)]
    rot = np.stack([matrix_from_quat(x) for x in quat])
    # The gyro's mean rate over each flow interval, in the sensor's axes.
    angle = np.vstack(
        [
            np.zeros(3),
            np.cumsum(0.5 * (imu.gyro[1:] + imu.gyro[:-1]) * np.diff(imu.t)[:, None], axis=0),
        ]
    )
    at = np.column_stack([np.interp(f.t, imu.t, angle[:, i]) for i in range(3)])
    dt = np.diff(f.t, prepend=f.t[0] - np.median(np.diff(f.t)))
    rate = np.diff(np.vstack([at[:1] - imu.gyro[0] * dt[0], at]), axis=0) / dt[:, None]
    roll, pitch, yaw = np.radians(cfg["flow"]["mount_rpy_deg"])
    r_bs = matrix_from_quat(quat_from_rpy(roll, pitch, yaw))
    w_s = rate @ r_bs  # body rate in sensor axes: R_bs^T w
    s = 1.0 if r_bs[2, 2] < 0 else -1.0  # +1 when the sensor's z points at the ground
    fx, fy = f.v[:, 0] - w_s[:, 0], f.v[:, 1] - w_s[:, 1]
    v_s = np.column_stack([s * f.height * fy, -s * f.height * fx, np.zeros(len(f.t))])
    v_w = np.einsum("nij,nj->ni", rot, v_s @ r_bs.T)
    pos = np.empty((len(f.t), 3))
    p0 = np.array([np.interp(f.t[0], ref.t, ref.position[:, i]) for i in range(3)])
    pos[0] = p0
    pos[1:] = p0 + np.cumsum(0.5 * (v_w[1:] + v_w[:-1]) * np.diff(f.t)[:, None], axis=0)
    h = f.height * rot[:, 2, 2]
    pos[:, 2] = p0[2] + h - h[0]
    n = len(f.t)
    return Trajectory(
        f.t, pos, quat, rpy_from_quat(quat), np.linalg.norm(v_w, axis=1), np.zeros((n, 21))
    )


def _scores(traj: Trajectory, log: Log, cfg: Config, covariance: bool) -> dict[str, Any]:
    assert log.reference is not None
    with np.errstate(divide="ignore", invalid="ignore"):
        m = evaluate(traj, log.reference, cfg).result
    e = m.errors.axes
    rpe = m.rpe.distance
    row = {
        "distance_pct": m.distance_error_percent,
        "final_pct": m.final_error_percent_of_distance,
        "ate_m": _rmse(m.ate.translation),
        "rpe10_pct": math.nan if rpe is None else rpe.rmse_percent,
        "path_m": m.path_length_m,
    }
    if covariance:
        axes = ("east", "north", "up")
        for a in axes:
            row[f"inside3_{a}"] = e[a].fraction_inside_3sigma
            row[f"ratio3_{a}"] = e[a].median_3sigma / max(e[a].median_abs, 1e-12)
        row["inside3_min"] = min(row[f"inside3_{a}"] for a in axes)
        row["ratio3_max"] = max(row[f"ratio3_{a}"] for a in axes)
        row["nees_mean"] = _or_nan(m.errors.nees.mean)
        row["nees_median"] = _or_nan(m.errors.nees.median)
    return row


def _rmse(stats: Stats | None) -> float:
    assert stats is not None
    return stats.rmse


def _or_nan(x: float | None) -> float:
    return math.nan if x is None else x


# The GPS's own course (`gps_course_deg`, from its Doppler velocity) is scored where the GPS
# moves at least this fast (m/s): a course error is then a heading error that does not take
# the autopilot's attitude (the reference's) as the truth.
COURSE_MIN_SPEED = 2.0


def gps_course(path: str) -> tuple[np.ndarray, np.ndarray]:
    """The reference's times (s) and GPS course (rad, ENU: from east, counter-clockwise) where
    the GPS's speed is at least COURSE_MIN_SPEED."""
    ref = np.genfromtxt(Path(path) / "reference.csv", delimiter=",", names=True)
    fast = ref["gps_speed"] >= COURSE_MIN_SPEED
    return ref["t"][fast], np.radians(90.0 - ref["gps_course_deg"][fast])


def course_rms_deg(traj: Trajectory, t: np.ndarray, course: np.ndarray) -> float:
    """The rms (deg) of the trajectory's course (its positions' 1 s central difference) against
    the GPS's at times t."""
    inside = (t - 0.5 >= traj.t[0]) & (t + 0.5 <= traj.t[-1])
    t, course = t[inside], course[inside]
    if len(t) == 0:
        return math.nan
    d = [np.interp(t + 0.5, traj.t, p) - np.interp(t - 0.5, traj.t, p) for p in traj.position.T]
    err = np.angle(np.exp(1j * (np.arctan2(d[1], d[0]) - course)))
    return math.degrees(math.sqrt(float(np.mean(err**2))))


def _quad_scores(
    traj: Trajectory, log: Log, cfg: Config, course: tuple[np.ndarray, np.ndarray]
) -> dict[str, Any]:
    """Final error (m), ATE (m), heading error (rms and final, deg), the course's rms (deg)
    and, with a covariance, heading inside 3 sigma and the mean NEES with its bounds, over
    (east, north, heading) and over the position alone (the reference's heading is the
    autopilot's estimate)."""
    assert log.reference is not None
    with np.errstate(divide="ignore", invalid="ignore"):
        m = evaluate(traj, log.reference, cfg).result
        position = dataclasses.replace(log.reference, quat=None)
        pos_nees = evaluate(traj, position, cfg).result.errors.nees
    e = m.errors.axes
    nees = m.errors.nees
    return {
        "course_rms_deg": course_rms_deg(traj, *course),
        "pos_nees_mean": _or_nan(pos_nees.mean),
        "pos_nees_bounds": (
            [math.nan, math.nan] if pos_nees.mean_bounds is None else pos_nees.mean_bounds
        ),
        "final_m": math.hypot(e["east"].final, e["north"].final),
        "ate_m": _rmse(m.ate.translation),
        "heading_rms_deg": e["heading"].rms,
        "heading_final_deg": e["heading"].final,
        "heading_inside3": e["heading"].fraction_inside_3sigma,
        "nees_mean": _or_nan(nees.mean),
        "nees_bounds": [math.nan, math.nan] if nees.mean_bounds is None else nees.mean_bounds,
    }


def _quad(task: tuple[str, list[str]]) -> dict[str, Any]:
    path, sets = task
    log = read_log(path)
    course = gps_course(path)
    out: dict[str, Any] = {}
    cfg = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, extra in QUAD_VARIANTS.items():
            try:
                res = run(log, sets=[*QUAD_SITE, *sets, *extra])
            except Exception as e:  # a variant this version does not offer: shown as such
                print(f"{Path(path).name} {name}: {e}", file=sys.stderr)
                continue
            cfg = res.config
            out[name] = _quad_scores(res.trajectory, log, cfg, course)
    cfg = cfg or for_log(log)
    out["naive gyro"] = _quad_scores(naive(log, cfg), log, cfg, course)
    out["naive autopilot"] = _quad_scores(naive(log, cfg, autopilot=True), log, cfg, course)
    return out


def _print_quads(rows: dict[str, Any], flights: list[str]) -> None:
    print(
        f"\n{'flight':10s} {'':16s} {'final m':>7s} {'ATE m':>6s} {'hdg rms':>7s} "
        f"{'hdg end':>7s} {'in 3s %':>7s} {'NEES':>7s} {'bounds':>12s} {'crs rms':>7s} "
        f"{'pos NEES':>8s} {'bounds':>12s}"
    )
    for path in flights:
        if path not in rows:
            continue
        for i, (kind, r) in enumerate(rows[path].items()):
            inside = r["heading_inside3"]
            bounds, pos_bounds = (
                f"{lo:.2f}-{hi:.2f}" if math.isfinite(lo) else "-"
                for lo, hi in (r["nees_bounds"], r["pos_nees_bounds"])
            )
            print(
                f"{Path(path).name if i == 0 else '':10s} {kind:16s} {r['final_m']:7.1f} "
                f"{r['ate_m']:6.1f} {r['heading_rms_deg']:7.1f} {r['heading_final_deg']:+7.1f} "
                f"{_fmt(100 * inside if inside is not None else math.nan, '7.0f'):>7s} "
                f"{_fmt(r['nees_mean'], '7.2f'):>7s} {bounds:>12s} "
                f"{r['course_rms_deg']:7.1f} {_fmt(r['pos_nees_mean'], '8.2f'):>8s} "
                f"{pos_bounds:>12s}"
            )


def _windows(path: str) -> RefWindows:
    log = read_log(path)
    return reference_windows(log, for_log(log))


def _flight(task: tuple[str, Calibration, list[str]]) -> dict[str, Any]:
    path, calibration, sets = task
    log = read_log(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run(log, sets=[*sets, "speed.scale=manual"], calibration=calibration)
        # Without the reader's built-in Flow deck calibration (fitted on these flights).
        plain = run(log, sets=[*sets, "speed.scale=online", "speed.calibration=''"])
    cfg = res.config
    return {
        "flowodom": _scores(res.trajectory, log, cfg, True),
        "uncalibrated": _scores(plain.trajectory, log, cfg, True),
        "naive": _scores(naive(log, cfg), log, cfg, False),
    }


def _collect(client: Any, tasks: list[Any], fn: Any, desc: str) -> dict[Any, Any]:
    out: dict[Any, Any] = {}

    def done(task: Any, result: Any) -> bool:
        if isinstance(result, BaseException):
            print(f"{task}: {result}", file=sys.stderr)
            return True
        out[task if isinstance(task, str) else task[0]] = result
        return False

    execute(client, tasks, fn, done, len(tasks), desc=desc)
    return out


def _fmt(x: float, spec: str) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=None, help="local Dask workers (one per core)")
    ap.add_argument(
        "--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="for every run"
    )
    ap.add_argument(
        "--only", choices=("crazyflie", "quads"), default=None, help="one set of flights"
    )
    args = ap.parse_args()
    root = os.environ.get("FLOWODOM_REAL_DATA")
    if not root or not (Path(root) / CRAZYFLIE).is_dir():
        print(
            "benchmarks/real.py: set FLOWODOM_REAL_DATA to the shared data folder", file=sys.stderr
        )
        return 2
    flights = sorted(
        str(p) for p in (Path(root) / CRAZYFLIE).iterdir() if not p.name.startswith(".")
    )
    quad_dir = Path(root) / QUADS
    quads = sorted(str(p) for p in quad_dir.glob("quad*")) if quad_dir.is_dir() else []
    if args.only == "quads":
        flights = []
    if args.only == "crazyflie":
        quads = []
    with connect(workers=args.workers) as client:
        quad_rows = _collect(client, [(q, args.set) for q in quads], _quad, "quadrotor flights")
        if not flights:
            _print_quads(quad_rows, quads)
            dataflash_copy_rows(Path(root))
            return 0
        windows = _collect(client, flights, _windows, "reference windows")
        bandwidth = for_log(read_log(flights[0]))["online"]["bandwidth_m"]
        tasks = []
        for path in flights:
            others = [windows[p] for p in flights if p != path and p in windows]
            curve = fit_windows(others, bandwidth)
            tasks.append((path, Calibration({"day": curve}), args.set))
        rows = _collect(client, tasks, _flight, "flights")
    head = (
        f"{'flight':14s} {'':12s} {'dist %':>7s} {'final %':>7s} {'ATE m':>6s} {'RPE10 %':>7s} "
        f"{'in 3s':>6s} {'3s/med':>6s} {'NEES':>7s} {'median':>6s}"
    )
    print(head)
    for path in flights:
        if path not in rows:
            continue
        name = Path(path).name
        for kind in ("flowodom", "uncalibrated", "naive"):
            r = rows[path][kind]
            print(
                f"{name if kind == 'flowodom' else '':14s} {kind:12s} {r['distance_pct']:+7.2f} "
                f"{r['final_pct']:7.2f} {r['ate_m']:6.3f} {_fmt(r['rpe10_pct'], '7.2f'):>7s} "
                f"{_fmt(r.get('inside3_min', math.nan), '6.2f'):>6s} "
                f"{_fmt(r.get('ratio3_max', math.nan), '6.1f'):>6s} "
                f"{_fmt(r.get('nees_mean', math.nan), '7.1f'):>7s} "
                f"{_fmt(r.get('nees_median', math.nan), '6.2f'):>6s}"
            )
    done = [rows[p] for p in flights if p in rows]
    print()
    for kind in ("flowodom", "uncalibrated", "naive"):
        d = np.median([abs(r[kind]["distance_pct"]) for r in done])
        f = np.median([r[kind]["final_pct"] for r in done])
        a = np.median([r[kind]["ate_m"] for r in done])
        nees = np.median([r[kind].get("nees_mean", math.nan) for r in done])
        inside = np.median([r[kind].get("inside3_min", math.nan) for r in done])
        print(
            f"median {kind:12s} |distance| {d:5.2f} %  final {f:5.2f} %  ATE {a:.3f} m  "
            f"mean NEES {_fmt(nees, '.2f')} (3 expected)  worst axis inside 3 sigma "
            f"{_fmt(100 * inside, '.0f')} %"
        )
    for a in ("east", "north", "up"):
        inside = np.median([r["flowodom"][f"inside3_{a}"] for r in done])
        ratio = np.median([r["flowodom"][f"ratio3_{a}"] for r in done])
        print(
            f"flowodom {a:5s}: inside 3 sigma {100 * inside:.0f} % (target 95 %), 3 sigma / "
            f"|error| {ratio:.1f} (target <= 6; 4.4 for a Gaussian error), medians"
        )
    better = sum(r["flowodom"]["ate_m"] < r["naive"]["ate_m"] for r in done)
    print(
        f"flowodom ATE below the naive integration's on {better} of {len(done)} flights "
        f"({100 * better / max(len(done), 1):.0f} %; target 80 %)"
    )
    _print_quads(quad_rows, quads)
    dataflash_copy_rows(Path(root))
    return 0


def dataflash_copy_rows(root: Path) -> None:
    """The DataFlash copy of each px4flow-quad flight (tests/dataflash_writer.copter_bin: the
    ArduCopter log the flight would have been), run with the defaults as `flowodom run
    FLIGHT.bin` runs it, then the log directory run alike, both scored against the log
    directory's reference (GPS with the autopilot's attitude, its noise as the directory
    states it)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import tempfile

    from dataflash_writer import copter_bin

    quads = sorted(p for p in (root / "px4flow-quad").glob("quad*") if p.is_dir())
    if not quads:
        return
    print()
    print(f"{'DataFlash copy':14s} {'defaults':12s} {'dist %':>7s} {'final %':>7s} {'ATE m':>6s} "
          f"{'RPE10 %':>7s} {'in 3s':>6s} {'NEES':>7s}")  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        for quad in quads:
            path = Path(d) / f"{quad.name}.bin"
            # A receiver's fix carries the GPS time: the log's date (the flights' August 2014).
            path.write_bytes(copter_bin(quad, start_unix_s=FLIGHTS_UNIX_S))
            ref = read_log(quad)
            # The log directory itself beside its copy, both with their defaults: what the
            # copy's numbers are to be compared with (the same flight, the same scores).
            for label, log in ((quad.name + ".bin", read_log(path)), ("  its log dir", ref)):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = run(log)
                # The reference is the log directory's GPS: its noise ([reference] sigmas) is
                # the directory's too (a .bin states none; a 0 m reference inflates the NEES).
                r = _scores(res.trajectory, ref, for_log(ref), True)
                print(
                    f"{label:14s} {'':12s} {r['distance_pct']:+7.2f} {r['final_pct']:7.2f} "
                    f"{r['ate_m']:6.2f} {_fmt(r['rpe10_pct'], '7.2f'):>7s} "
                    f"{_fmt(r['inside3_min'], '6.2f'):>6s} {_fmt(r['nees_mean'], '7.1f'):>7s}"
                )


if __name__ == "__main__":
    sys.exit(main())
