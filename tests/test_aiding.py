"""The attitude aids (issue 30): the magnetometer's heading and the orientation stream as
measurements, against a vehicle whose gyro has a bias no stop can average."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import run
from flowodom.config import build_config
from flowodom.estimator.aiding import sources
from flowodom.log import Log, MagStream, OrientationStream
from flowodom.rotations import quat_from_rpy
from synth import assert_streaming_equals_batch, planar_log

YAW_RATE = 0.05  # rad/s
BIAS = 0.004  # rad/s on the gyro's z: 0.23 deg/s, 14 deg a minute
DECL, INCL, FIELD = 11.5, -66.0, 60.0  # deg, deg (below the horizon), uT
DURATION = 120.0


def _truth(t: np.ndarray, yaw0: float = 0.0) -> Rotation:
    return Rotation.from_euler("z", (yaw0 + YAW_RATE * t)[:, None])


def _field_world(incl_deg: float = INCL) -> np.ndarray:
    """ENU: horizontally toward magnetic north (DECL east of true north), INCL below."""
    az, incl = math.radians(90.0 - DECL), math.radians(incl_deg)
    h = FIELD * math.cos(incl)
    return np.array([h * math.cos(az), h * math.sin(az), FIELD * math.sin(incl)])


def _log(
    mag_noise_ut: float = 0.5,
    disturbed: tuple[float, float] | None = None,
    duration: float = DURATION,
    yaw0: float = 0.0,
    incl_deg: float = INCL,
) -> Log:
    """The planar drive with a biased gyro, a magnetometer and an orientation stream; the
    truth's heading starts at yaw0 (rad), where the configuration's start says 0."""
    rng = np.random.default_rng(7)
    log = planar_log(duration=duration, speed=0.5, yaw_rate=YAW_RATE, gyro_noise=2e-4, rng=rng)
    gyro = log.imu.gyro.copy()
    gyro[:, 2] += BIAS
    tm = np.arange(0.01, duration, 0.05)
    b = _truth(tm, yaw0).inv().apply(_field_world(incl_deg))
    b += rng.normal(0.0, mag_noise_ut, (len(tm), 3))
    if disturbed is not None:
        inside = (tm >= disturbed[0]) & (tm < disturbed[0] + disturbed[1])
        b[inside] *= 1.6  # a motor's field along the Earth's: the magnitude says so
    to = np.arange(0.02, duration, 0.1)
    q = _truth(to, yaw0).as_quat(scalar_first=True)
    # The gyro is biased here: the configuration's offset is the default's, not planar_log's 0.
    meta = {k: v for k, v in log.meta.items() if k != "noise"}
    return dataclasses.replace(
        log,
        meta=meta,
        imu=dataclasses.replace(log.imu, gyro=gyro),
        mag=MagStream(tm, b),
        orientation=OrientationStream(to, q, np.full((len(to), 3), np.nan)),
    ).validate()


# The synthetic magnetometer's errors are white (no iron, no motors): no floor under its
# heading's variance (attitude.mag_floor_deg, whose default a real vehicle's needs).
SETS = [
    "site.declination_deg=11.5",
    "attitude.roll_pitch_source=gravity",
    "attitude.mag_floor_deg=0",
]


def _heading_error(traj: object, log: Log, yaw0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    t = traj.t  # type: ignore[attr-defined]
    yaw = traj.rpy[:, 2]  # type: ignore[attr-defined]
    err = np.angle(np.exp(1j * (yaw - yaw0 - YAW_RATE * t)))
    sigma = np.sqrt(traj.cov_entry("yaw", "yaw"))  # type: ignore[attr-defined]
    return err, sigma


def test_the_magnetometer_bounds_the_heading_the_gyro_alone_loses() -> None:
    log = _log()
    gyro = run(log, sets=[*SETS, "attitude.heading_source=gyro"]).trajectory
    mag = run(log, sets=[*SETS, "attitude.heading_source=mag"]).trajectory
    e_gyro, _ = _heading_error(gyro, log)
    e_mag, s_mag = _heading_error(mag, log)
    # The gyro alone turns by its bias (0.004 rad/s over 120 s: 27 deg).
    assert abs(e_gyro[-1]) == pytest.approx(BIAS * (DURATION - 0.003), rel=0.05)
    # With the magnetometer the heading stays within a few degrees and inside its sigma.
    late = mag.t > 20.0
    assert np.degrees(np.abs(e_mag[late])).max() < 3.0
    assert np.mean(np.abs(e_mag) <= 3.0 * s_mag) >= 0.9
    assert np.degrees(s_mag[late]).max() < 5.0
    # The position's error follows: far less cross-track drift.
    truth_end = _track_end(log)
    assert np.linalg.norm(mag.position[-1, :2] - truth_end) < 0.2 * np.linalg.norm(
        gyro.position[-1, :2] - truth_end
    )


def test_a_turned_magnetometer_with_its_iron_reads_as_one_mounted_straight() -> None:
    """A magnetometer mounted upside down and turned 90 deg (`[mag] mount_rpy_deg`) behind
    soft and hard iron, with the iron fitted in the body frame as `calibrate mag` writes it,
    gives the heading of the same field measured straight and clean; undeclared, it does not."""
    from flowodom.calibration.curves import Calibration
    from flowodom.calibration.iron import iron_from_table

    plain = _log()
    mount = [180.0, 0.0, 90.0]  # roll, pitch, yaw (deg, ZYX): sensor -> body
    r = Rotation.from_euler("ZYX", mount[::-1], degrees=True).as_matrix()
    soft = np.array([[1.12, 0.05, -0.02], [0.05, 0.91, 0.03], [-0.02, 0.03, 1.04]])
    hard = np.array([12.0, -30.0, 45.0])
    assert plain.mag is not None
    raw = (plain.mag.b @ r) @ soft.T + hard  # body -> sensor (R^T b), then its iron
    turned = dataclasses.replace(plain, mag=MagStream(plain.mag.t, raw)).validate()
    iron = iron_from_table(
        {"hard_iron_uT": r @ hard, "soft_iron": r @ np.linalg.inv(soft) @ r.T}, "test"
    )
    cal = Calibration(mag=iron)
    sets = [*SETS, "attitude.heading_source=mag"]
    straight = run(plain, sets=sets).trajectory
    mounted = run(turned, {"mag": {"mount_rpy_deg": mount}}, sets=sets, calibration=cal)
    np.testing.assert_allclose(mounted.trajectory.rpy[:, 2], straight.rpy[:, 2], atol=1e-9)
    np.testing.assert_allclose(mounted.trajectory.position, straight.position, atol=1e-9)
    undeclared = run(turned, sets=sets, calibration=cal).trajectory
    e, _ = _heading_error(undeclared, plain)
    assert np.degrees(np.abs(e[undeclared.t > 20.0])).max() > 20.0


def test_an_undated_log_takes_the_models_declination_and_its_uncertainty() -> None:
    """A log with its site but no date (Seattle, a field of 2020): the heading is the truth's,
    where a declination of 0 turns it by the site's +15 deg; the heading's sigma never goes
    below the declination's change over the undated era."""
    import datetime as dt

    from flowodom.geomag import field_at, site_field

    lat, lon = 47.6, -122.3
    field = field_at(lat, lon, 0.0, dt.date(2020, 1, 1))
    plain = _log()
    assert plain.mag is not None
    tm = plain.mag.t
    b = _truth(tm).inv().apply(field.enu_uT())
    b += np.random.default_rng(3).normal(0.0, 0.5, b.shape)
    log = dataclasses.replace(plain, mag=MagStream(tm, b)).validate()
    sets = [
        "attitude.roll_pitch_source=gravity",
        "attitude.mag_floor_deg=0",
        "attitude.heading_source=mag",
        f"site.latitude_deg={lat}",
        f"site.longitude_deg={lon}",
    ]
    res = run(log, sets=sets)
    assert any("no [site] date" in n for n in res.notes), res.notes
    e, s = _heading_error(res.trajectory, log)
    late = res.trajectory.t > 20.0
    assert np.degrees(np.abs(e[late])).max() < 2.0
    known = site_field(res.config["site"])
    assert known is not None and known.declination_sigma_rad > 0.0
    assert s[late].min() >= 0.999 * known.declination_sigma_rad
    zero = run(log, sets=[*sets, "site.declination_deg=0"]).trajectory
    e0, _ = _heading_error(zero, log)
    decl = math.degrees(field.declination_rad)
    assert abs(np.degrees(np.mean(e0[late])) - decl) < 2.0 and decl > 14.0


def test_the_mag_calibration_key_applies_its_files_iron(tmp_path: Path) -> None:
    """`[mag] calibration` names the file whose iron a run applies: the same run as the iron
    handed in; a file without a [mag] table is refused naming it."""
    from flowodom.calibration.curves import Calibration, write_calibration
    from flowodom.calibration.iron import iron_from_table
    from flowodom.errors import InputError

    plain = _log()
    assert plain.mag is not None
    hard = np.array([8.0, -5.0, 3.0])
    log = dataclasses.replace(plain, mag=MagStream(plain.mag.t, plain.mag.b + hard)).validate()
    iron = iron_from_table({"hard_iron_uT": hard, "soft_iron": np.eye(3)}, "test")
    path = tmp_path / "mag.toml"
    write_calibration(path, Calibration(mag=iron))
    sets = [*SETS, "attitude.heading_source=mag"]
    handed = run(log, sets=sets, calibration=Calibration(mag=iron)).trajectory
    named = run(log, sets=[*sets, f"mag.calibration={path}"]).trajectory
    straight = run(plain, sets=sets).trajectory
    np.testing.assert_allclose(named.rpy[:, 2], handed.rpy[:, 2], atol=1e-12)
    np.testing.assert_allclose(named.rpy[:, 2], straight.rpy[:, 2], atol=1e-9)
    # The file holds no scale curve: the default online scale runs with it (it raised "no
    # curve for condition 'day'") and heads as with scale 1.
    online = run(log, sets=[*sets, f"mag.calibration={path}", "speed.scale=online"])
    np.testing.assert_allclose(online.trajectory.rpy[:, 2], handed.rpy[:, 2], atol=1e-9)
    # The run says whose iron its heading is corrected by, or that none is.
    assert any(f"the iron of {path} (" in n for n in online.notes), online.notes
    bare_run = run(plain, sets=sets)
    assert any("no iron calibration" in n for n in bare_run.notes), bare_run.notes
    bare = tmp_path / "bare.toml"
    write_calibration(bare, Calibration())
    with pytest.raises(InputError, match="bare.toml.*no \\[mag\\] table"):
        run(log, sets=[*sets, f"mag.calibration={bare}"])


def _track_end(log: Log) -> np.ndarray:
    t = log.flow.t
    yaw = YAW_RATE * t
    v = 0.5
    x = np.concatenate([[0.0], np.cumsum(v * np.cos(yaw[:-1]) * np.diff(t))])
    y = np.concatenate([[0.0], np.cumsum(v * np.sin(yaw[:-1]) * np.diff(t))])
    return np.array([x[-1], y[-1]])


def test_the_gyro_bias_is_learned_in_motion_from_the_magnetometer() -> None:
    log = _log()
    traj = run(log, sets=[*SETS, "attitude.heading_source=mag"]).trajectory
    # The bias loop (an integral term of time constant 120 s) has taken 1 - exp(-1) of the
    # 0.004 rad/s by the end, and its estimate only grows towards it.
    b = traj.extra["bias_gz"]
    assert 0.45 * BIAS < b[-1] < 0.85 * BIAS
    assert np.all(b[traj.t > 30.0] > 0.0) and b[-1] > b[len(b) // 2]


def test_a_disturbed_field_is_rejected_and_said_with_its_span() -> None:
    log = _log(disturbed=(40.0, 6.0))
    res = run(log, sets=[*SETS, "attitude.heading_source=mag"])
    spans = [w for w in res.warnings if w.startswith("magnetometer:")]
    assert len(spans) == 1, res.warnings
    assert "from t = 40" in spans[0] and "field magnitude" in spans[0]
    length = float(spans[0].split(" for ")[1].split(" s")[0])
    assert 5.5 <= length <= 7.0
    e, _ = _heading_error(res.trajectory, log)
    assert np.degrees(np.abs(e[res.trajectory.t > 20.0])).max() < 3.0


def test_the_headings_variance_stays_on_its_floor_and_honest() -> None:
    # The default floor (6 deg): the heading's sigma never below it once the magnetometer
    # holds the heading, and the error (larger: the loop follows the magnetometer slowly)
    # inside 3 sigma all along.
    log = _log()
    floor = 6.0
    traj = run(log, sets=[*SETS, "attitude.heading_source=mag", f"attitude.mag_floor_deg={floor}"])
    e, s = _heading_error(traj.trajectory, log)
    # The start's heading is known better (0.5 deg): its sigma grows to the floor and stays.
    reached = np.flatnonzero(np.degrees(s) >= floor)
    assert reached.size and traj.trajectory.t[reached[0]] < 60.0
    late = np.arange(len(s)) >= reached[0]
    assert np.degrees(s[late]).min() >= floor * (1.0 - 1e-6)
    assert np.degrees(s[late]).max() < floor + 0.5
    assert np.all(np.abs(e) <= 3.0 * s)
    # Measured: the error's largest 10.5 deg (a 14 deg/min bias the loop learns in 120 s),
    # against 2.3 deg with no floor.
    assert np.degrees(np.abs(e[traj.trajectory.t > 20.0])).max() < 12.0


def test_a_long_rejected_span_feeds_the_bias_no_more_than_the_rate_it_shows() -> None:
    # The magnetometer only for the first 20 s and after 220 s: one correction then holds
    # 200 s of the residual bias's turn, longer than the loop's 120 s time constant.
    log = _log(duration=260.0)
    assert log.mag is not None
    keep = (log.mag.t < 20.0) | (log.mag.t > 220.0)
    log = dataclasses.replace(log, mag=MagStream(log.mag.t[keep], log.mag.b[keep]))
    traj = run(log, sets=[*SETS, "attitude.heading_source=mag"]).trajectory
    b = traj.extra["bias_gz"]
    before = b[traj.t < 219.0][-1]
    after = b[traj.t < 222.0][-1]
    assert before < 0.5 * BIAS < after  # the correction after the span did feed it
    # The turn over 200 s is the residual's mean rate times 200 s: fed back as that rate at
    # most, never as 200 / 120 of it (measured: 1.007 of BIAS, from 0.13 before the span).
    assert after < 1.02 * BIAS


def test_a_wrong_start_heading_is_taken_from_the_magnetometer() -> None:
    yaw0 = math.radians(100.0)
    log = _log(yaw0=yaw0)
    # The start's heading is a guess: initial.rpy_deg's yaw, 0.
    meta = {**log.meta, "initial": {"attitude": "auto"}}
    log = dataclasses.replace(log, orientation=None, meta=meta)
    res = run(log, sets=[*SETS, "attitude.heading_source=mag"])
    assert not any("nothing behind" in w for w in res.warnings)
    e, s = _heading_error(res.trajectory, log, yaw0)
    assert np.degrees(np.abs(e[res.trajectory.t > 1.0])).max() < 3.0
    assert np.mean(np.abs(e) <= 3.0 * s) >= 0.95
    # The gyro alone keeps the guess: 100 deg off, and says it was a guess.
    gyro = run(log, sets=[*SETS, "attitude.heading_source=gyro"])
    assert any("nothing behind" in w for w in gyro.warnings)
    e_gyro, _ = _heading_error(gyro.trajectory, log, yaw0)
    assert np.degrees(abs(e_gyro[0])) == pytest.approx(100.0, abs=0.5)


def test_a_field_too_steep_for_a_heading_is_rejected() -> None:
    log = _log(incl_deg=-87.0)  # tan(87 deg) = 19: near the magnetic pole
    res = run(log, sets=[*SETS, "attitude.heading_source=mag"])
    spans = [w for w in res.warnings if w.startswith("magnetometer:")]
    assert len(spans) == 1 and "too steep" in spans[0] and "from t = 0.01 s" in spans[0]
    gyro = run(log, sets=[*SETS, "attitude.heading_source=gyro"]).trajectory
    np.testing.assert_allclose(res.trajectory.rpy, gyro.rpy, atol=1e-12)


def test_a_mounted_imus_orientation_is_turned_to_the_body_as_its_gyro_is() -> None:
    log = dataclasses.replace(_log(), mag=None)
    mount = [180.0, 0.0, 90.0]  # upside down, turned a quarter
    q_bi = Rotation.from_quat(quat_from_rpy(*np.radians(mount)), scalar_first=True)
    o = log.orientation
    assert o is not None
    q_imu = Rotation.from_quat(o.quat, scalar_first=True) * q_bi
    mounted = dataclasses.replace(
        log,
        imu=dataclasses.replace(
            log.imu, gyro=q_bi.inv().apply(log.imu.gyro), accel=q_bi.inv().apply(log.imu.accel)
        ),
        orientation=dataclasses.replace(o, quat=q_imu.as_quat(scalar_first=True)),
    )
    sets = [
        *SETS[:1],
        "attitude.heading_source=orientation",
        "attitude.roll_pitch_source=orientation",
    ]
    plain = run(log, sets=sets).trajectory
    turned = run(mounted, sets=[*sets, f"imu.mount_rpy_deg={mount}"]).trajectory
    np.testing.assert_allclose(turned.rpy, plain.rpy, atol=1e-9)
    np.testing.assert_allclose(turned.position, plain.position, atol=1e-9)


def test_the_orientation_stream_holds_the_heading_in_any_of_its_conventions() -> None:
    log = _log()
    plain = run(log, sets=[*SETS, "attitude.heading_source=orientation"]).trajectory
    e, s = _heading_error(plain, log)
    assert np.degrees(np.abs(e[plain.t > 5.0])).max() < 0.5
    assert np.mean(np.abs(e) <= 3.0 * s) >= 0.9
    o = log.orientation
    assert o is not None
    # The same attitude as an older driver gives it: body FRD to NED, magnetic north.
    enu_ned = Rotation.from_matrix([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    flu_frd = Rotation.from_euler("x", 180, degrees=True)
    true_to_mag = Rotation.from_euler("z", DECL, degrees=True)  # ENU: magnetic yaw = true + D
    r = enu_ned.inv() * true_to_mag * Rotation.from_quat(o.quat, scalar_first=True) * flu_frd
    ned = dataclasses.replace(
        log, orientation=dataclasses.replace(o, quat=r.as_quat(scalar_first=True))
    )
    sets = ["imu.orientation_frame=ned", "imu.orientation_north=magnetic"]
    conv = run(ned, sets=[*SETS, "attitude.heading_source=orientation", *sets]).trajectory
    np.testing.assert_allclose(conv.rpy, plain.rpy, atol=1e-6)


def test_auto_picks_the_magnetometer_then_the_orientation_and_says_why() -> None:
    cfg = build_config(None)
    assert sources(cfg, True, True)[:2] == ("mag", "orientation")
    assert sources(cfg, False, True)[:2] == ("orientation", "orientation")
    heading, tilt, note = sources(cfg, False, False)
    assert (heading, tilt) == ("gyro", "gravity") and "neither" in note
    res = run(_log(), sets=SETS)
    assert res.config["attitude"]["heading_source"] == "mag"
    assert res.notes and "magnetometer" in res.notes[0]


def test_a_run_never_still_and_unaided_says_its_heading_is_the_gyros() -> None:
    log = dataclasses.replace(_log(), mag=None, orientation=None)
    res = run(log, sets=SETS)
    assert any("never stood still" in w for w in res.warnings)
    # ... and its covariance carries the gyro's unaveraged offset (2e-3 rad/s): the heading
    # error of the 0.004 rad/s bias stays within a few of its sigmas, where the gyro's
    # white noise alone (the old default) claimed 0.2 deg.
    e, s = _heading_error(res.trajectory, log)
    assert abs(e[-1]) < 4.0 * s[-1]


def test_streaming_equals_batch_with_the_aids() -> None:
    aided = _log(disturbed=(40.0, 6.0))
    # A start whose heading is a guess, taken from the magnetometer; an IMU mounted turned.
    guessed = _log(yaw0=math.radians(100.0))
    guessed = dataclasses.replace(
        guessed, orientation=None, meta={**guessed.meta, "initial": {"attitude": "auto"}}
    )
    # ... and the magnetometer's floor (a real vehicle's default) on the guessed start.
    for log, source, tilt, floor in (
        (aided, "mag", "orientation", 0.0),
        (aided, "orientation", "orientation", 0.0),
        (guessed, "mag", "gravity", 6.0),
    ):
        sets = [
            *SETS,
            f"attitude.heading_source={source}",
            f"attitude.roll_pitch_source={tilt}",
            f"attitude.mag_floor_deg={floor}",
        ]
        assert_streaming_equals_batch(log, build_config(log.meta, sets=sets))


def _aid_update(mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """One heading update (`aiding._correct`) of a state whose 7x7 error covariance is a
    random positive definite one: the covariance and position before and after, the gain's
    numerator P h and s."""
    from flowodom import parameters as P
    from flowodom import state as S
    from flowodom.config import Config
    from flowodom.estimator import aiding
    from flowodom.estimator.start import start_vectors

    cfg = Config(build_config(sets=[*SETS, f"attitude.aid_position={mode}"]))
    _, st, prm = start_vectors(cfg, _log(duration=5.0), None)
    st[S.HAS_IMU] = 1.0
    rng = np.random.default_rng(3)
    a = rng.normal(size=(7, 7))
    cov = a @ a.T + 0.1 * np.eye(7)
    for i in range(7):
        for j in range(7):
            st[aiding._p(i, j)] = cov[i, j]
    h = np.array([0.0, 0.0, 0.0, -0.3, 0.2, 1.0, 0.0])
    ph = cov @ h
    st[S.W_PH : S.W_PH + 7] = ph
    s = float(h @ ph) + math.radians(6.0) ** 2
    pos = st[S.POS : S.POS + 3].copy()
    assert prm[P.AID_CONSIDER] == (1.0 if mode == "consider" else 0.0)
    aiding._correct(st, prm, 1.0, s, 0.05)
    after = np.array([[st[aiding._p(i, j)] for j in range(7)] for i in range(7)])
    return cov, after, pos - st[S.POS : S.POS + 3], ph, s


def test_an_aid_update_leaves_the_position_a_consider_state_by_the_joseph_form() -> None:
    # Schmidt's update: the gain's position rows are zero; (I - K H) P (I - K H)^T + K r K^T
    # with that gain is the covariance, whatever the gain (so it stays positive definite).
    cov, after, moved, ph, s = _aid_update("consider")
    k = ph / s
    k[:3] = 0.0
    h = np.array([0.0, 0.0, 0.0, -0.3, 0.2, 1.0, 0.0])
    r = s - h @ cov @ h
    ikh = np.eye(7) - np.outer(k, h)
    joseph = ikh @ cov @ ikh.T + r * np.outer(k, k)
    np.testing.assert_allclose(after, joseph, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(after[:3, :3], cov[:3, :3])
    np.testing.assert_array_equal(moved, 0.0)
    assert np.linalg.eigvalsh(after).min() > 0.0


def test_an_aid_update_of_the_position_is_kalmans() -> None:
    cov, after, moved, ph, s = _aid_update("update")
    np.testing.assert_allclose(after, cov - np.outer(ph, ph) / s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(-moved, ph[:3] * 0.05 / s, rtol=1e-12)
