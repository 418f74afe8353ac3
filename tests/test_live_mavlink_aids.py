"""`flowodom live --mavlink`'s heading aids (issue 30): the magnetometer the IMU messages carry
and the autopilot's attitude reach the Odometer in uT, FLU and ENU, continuously; a heading
from them is the tlog run's of the same messages; a bad reading costs itself. The link is a
list of messages delivered in process (no network)."""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from scipy.spatial.transform import Rotation

from flowodom import build_config, read_log, run
from flowodom.errors import InputError
from flowodom.geomag import field_at
from flowodom.live import Pipeline
from flowodom.live.reorder import IMU, MAG, ORIENTATION
from flowodom.live.status import Status
from mavlink_sender import ALT0, BOOT_US, LAT0, LON0, messages, rover_log, write_tlog
from test_live_heading import Poses
from test_live_mavlink import _Ends, _Messages

G = 9.80665
YAW_RATE = 0.05  # rad/s, rover_log's: its heading is YAW_RATE t, east at t = 0
DATE = "2023-11-14"  # the day of mavlink_sender.UNIX_US, the tlog's receive clock
FIELD_ENU = field_at(LAT0, LON0, ALT0, dt.date.fromisoformat(DATE)).enu_uT()
HIGHRES_ALL = 0x1FF  # HIGHRES_IMU.fields_updated: accel, gyro, mag
HIGHRES_NO_MAG = 0x3F


def field_flu(t: np.ndarray) -> np.ndarray:
    """The site's field (uT) in the rover's level body, FLU, at its times t (s, log time)."""
    return Rotation.from_euler("z", YAW_RATE * np.asarray(t)[:, None]).inv().apply(FIELD_ENU)


def imu_message(
    kind: str, t_us: int, gyro: list[float], accel: list[float], mag: np.ndarray
) -> Any:
    """One IMU message of `kind` from FLU gyro (rad/s), accel (m/s^2) and field (uT): FRD, in
    the message's units (gauss for HIGHRES_IMU; milli-g, milli-rad/s, milligauss else)."""
    frd = np.array([1.0, -1.0, -1.0])
    g, a, b = np.array(gyro) * frd, np.array(accel) * frd, mag * frd
    if kind == "HIGHRES_IMU":
        return mavlink.MAVLink_highres_imu_message(
            t_us, *a, *g, *(b / 100.0), 0, 0, 0, 20.0, HIGHRES_ALL
        )
    ints = [int(round(x)) for x in (*(a / G * 1e3), *(g * 1e3), *(b * 10.0))]
    if kind == "RAW_IMU":
        return mavlink.MAVLink_raw_imu_message(t_us, *ints, 0, 0)
    make = getattr(mavlink, f"MAVLink_{kind.lower()}_message")
    return make(t_us // 1000, *ints, 0)


def attitude_message(kind: str, t_us: int, roll: float, pitch: float, yaw: float) -> Any:
    """The autopilot's attitude, FRD in NED (ZYX angles, rad), as `kind`."""
    if kind == "ATTITUDE":
        return mavlink.MAVLink_attitude_message(t_us // 1000, roll, pitch, yaw, 0, 0, 0)
    q = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat(scalar_first=True)
    return mavlink.MAVLink_attitude_quaternion_message(t_us // 1000, *q, 0, 0, 0)


def aided(
    duration: float, imu: str, attitude: str, tilt: tuple[float, float] = (0.0, 0.0)
) -> list[tuple[int, Any]]:
    """The rover's link (mavlink_sender) with its IMU as `imu` messages carrying the site's
    field, and the autopilot's attitude at 20 Hz: its heading, roll and pitch `tilt` (rad,
    FRD/NED)."""
    log = rover_log(duration)
    sent = [(t, m) for t, m in messages(log) if m.get_type() != "HIGHRES_IMU"]
    us = [BOOT_US + int(round(t * 1e6)) for t in log.imu.t.tolist()]
    for t_us, g, a, b in zip(
        us, log.imu.gyro.tolist(), log.imu.accel.tolist(), field_flu(log.imu.t), strict=True
    ):
        sent.append((t_us, imu_message(imu, t_us, g, a, b)))
    for t in np.arange(0.0, duration, 0.05):
        t_us = BOOT_US + int(round(t * 1e6))
        sent.append((t_us, attitude_message(attitude, t_us, *tilt, math.pi / 2 - YAW_RATE * t)))
    # As they come off the wire (float32 fields), which is what a tlog of them holds.
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    wire = [(t, mav.decode(bytearray(m.pack(mav)))) for t, m in sent]
    return sorted(wire, key=lambda e: e[0])


def live(sent: list[tuple[int, Any]], sets: list[str]) -> tuple[Poses, Any]:
    """The poses and aids a live run of the link `sent` applies, and its summary; the
    source counts what it drops in the run's status, as `flowodom live` has it."""
    cfg = build_config(None, sets=["live.start_wait_s=0", *sets])
    sink, status = Poses(), Status(cfg["live"]["stale_s"])
    source = _Ends("test link", cfg, connection=_Messages(sent))
    source.status = status
    return sink, Pipeline(source, [sink], cfg, status).run()


@pytest.mark.parametrize(
    ("imu", "attitude"),
    [
        ("SCALED_IMU", "ATTITUDE_QUATERNION"),
        ("SCALED_IMU2", "ATTITUDE"),
        ("SCALED_IMU3", "ATTITUDE_QUATERNION"),
        ("RAW_IMU", "ATTITUDE"),
        ("HIGHRES_IMU", "ATTITUDE_QUATERNION"),
    ],
)
def test_the_links_magnetometer_and_attitude_reach_the_odometer_in_ut_flu_and_enu(
    imu: str, attitude: str
) -> None:
    """Every IMU message's field (milligauss, gauss; FRD) arrives as the true field in uT,
    FLU, within the message's resolution; every attitude (FRD in NED: roll 0.05, pitch 0.1,
    heading from north) as FLU in ENU: roll 0.05, pitch -0.1, yaw pi/2 - heading."""
    sent = aided(3.0, imu, attitude, tilt=(0.05, 0.1))
    sink, summary = live(sent, [f"site.date={DATE}"])
    n_imu = sum(1 for _, m in sent if m.get_type() == imu)
    n_att = sum(1 for _, m in sent if m.get_type() == attitude)
    mags = [s for s in sink.aids if s[1] == MAG]
    oris = [s for s in sink.aids if s[1] == ORIENTATION]
    assert len(mags) == summary.arrived[MAG] == n_imu
    assert len(oris) == summary.arrived[ORIENTATION] == n_att
    t_mag = np.array([s[0] for s in mags]) - BOOT_US * 1e-6
    # 0.1 uT a milligauss step (half of it by rounding); gauss in float32.
    tol = 2e-4 if imu == "HIGHRES_IMU" else 0.05 + 1e-6
    np.testing.assert_allclose(np.array([s[3] for s in mags]), field_flu(t_mag), rtol=0, atol=tol)
    q = np.array([s[3][:4] for s in oris])
    assert all(math.isnan(x) for s in oris for x in s[3][4:])  # no sigma on the link
    yaw, pitch, roll = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX").T
    t_ori = np.array([s[0] for s in oris]) - BOOT_US * 1e-6
    np.testing.assert_allclose(roll, 0.05, atol=1e-7)
    np.testing.assert_allclose(pitch, -0.1, atol=1e-7)
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - YAW_RATE * t_ori))), 0.0, atol=1e-7)
    # auto: the heading from the magnetometer, roll and pitch from the attitude, and the
    # field of the site at the first GPS fix on the configured date.
    assert summary.notes == (
        "attitude: the heading from the magnetometer (the link has a magnetometer); roll and "
        "pitch from the orientation stream (the link has one); magnetic field: "
        + field_at(LAT0, LON0, 0.0, dt.date.fromisoformat(DATE)).text()
        + f" (IGRF-14 at {LAT0:.4f}, {LON0:.4f} on {DATE}); no iron calibration: the "
        "magnetometer's samples as measured (calibrate mag fits one); its hard iron refined "
        "while running if the field checks fail",
    )


@pytest.mark.parametrize("heading", ["mag", "gyro"])
def test_a_live_heading_from_the_links_magnetometer_is_the_tlogs_run(
    tmp_path: Path, heading: str
) -> None:
    """The start's heading is a guess 40 deg off: with heading_source = mag the link's
    magnetometer puts it on the truth, with the gyro it stays off; either way the live poses
    are those `flowodom run` makes of the same messages as a .tlog."""
    sent = aided(12.0, "SCALED_IMU", "ATTITUDE_QUATERNION")
    sets = [
        f"site.date={DATE}",
        f"attitude.heading_source={heading}",
        "initial.attitude=accel",
        "initial.rpy_deg=[0, 0, 40]",
    ]
    sink, summary = live(sent, sets)
    cfg = build_config(None, sets=sets)
    batch = run(read_log(write_tlog(sent, tmp_path / "a.tlog")), cfg)
    traj = batch.trajectory
    assert len(sink.poses) == len(traj) > 1000
    sink.equal_to(traj)
    yaw = np.array([p.rpy[2] for p in sink.poses])
    err = np.degrees(np.angle(np.exp(1j * (yaw - YAW_RATE * (traj.t - BOOT_US * 1e-6)))))
    if heading == "mag":
        assert np.abs(err[len(err) // 10 :]).max() < 1.0
        # The site's field at the same fix on the same day, in the same words.
        assert [n.replace("the link", "the log") for n in summary.notes] == list(batch.notes)
    else:
        np.testing.assert_allclose(err, 40.0, atol=1.0)


def test_the_site_field_is_at_the_first_fix_on_the_ground_stations_date() -> None:
    """Without [site] date, the day of the clock the link is received on (as a tlog's)."""
    before = dt.datetime.now(dt.UTC).date().isoformat()
    _, summary = live(aided(2.0, "HIGHRES_IMU", "ATTITUDE"), ["attitude.heading_source=mag"])
    after = dt.datetime.now(dt.UTC).date().isoformat()
    where = f"IGRF-14 at {LAT0:.4f}, {LON0:.4f} on "
    assert any(f"{where}{before})" in n or f"{where}{after})" in n for n in summary.notes)


def test_a_bad_magnetometer_reading_or_attitude_costs_itself(tmp_path: Path) -> None:
    """A finite field beyond the magnetometer's range (60 gauss) is refused by the Odometer,
    counted and said once; an attitude that is no rotation is dropped at the link, counted:
    the poses are those of the link without either. The tlog reader leaves out that one
    reading too (it left out the whole stream), with a note naming it."""
    clean = aided(4.0, "HIGHRES_IMU", "ATTITUDE_QUATERNION")
    dirty = aided(4.0, "HIGHRES_IMU", "ATTITUDE_QUATERNION")
    k_imu = [i for i, (_, m) in enumerate(clean) if m.get_type() == "HIGHRES_IMU"][500]
    k_att = [i for i, (_, m) in enumerate(clean) if m.get_type() == "ATTITUDE_QUATERNION"][40]
    clean[k_imu][1].fields_updated = HIGHRES_NO_MAG
    dirty[k_imu][1].xmag = 60.0
    del clean[k_att]
    dirty[k_att][1].q1 = 2.0
    ok, ok_summary = live(clean, [])
    bad, summary = live(dirty, [])
    np.testing.assert_array_equal([p.row for p in bad.poses], [p.row for p in ok.poses])
    assert summary.invalid[MAG] == 1 and summary.invalid[ORIENTATION] == 1
    assert sum(summary.invalid) == 2 and sum(ok_summary.invalid) == 0
    refused = [w for w in summary.warnings if "refused and skipped" in w]
    assert len(refused) == 1 and "1 sample(s)" in refused[0] and "magnetometer" in refused[0]
    from flowodom.io import read_recording

    path = write_tlog(dirty, tmp_path / "dirty.tlog")
    rec = read_recording(path)
    n_mag = sum(1 for _, m in dirty if m.get_type() == "HIGHRES_IMU")
    assert rec.mag is not None and len(rec.mag.t) == n_mag - 1
    assert any("1 sample(s) beyond 5000 uT left out" in n for n in rec.notes), rec.notes


def test_topics_choose_the_magnetometer_and_the_attitude_as_for_a_tlog() -> None:
    """HIGHRES_IMU and SCALED_IMU2 both carry the field: the first of the readers' order by
    default, `[topics] mag` another, '-' none (then the heading is the attitude's)."""
    both = sorted(
        aided(2.0, "HIGHRES_IMU", "ATTITUDE")
        + [e for e in aided(2.0, "SCALED_IMU2", "ATTITUDE") if e[1].get_type() == "SCALED_IMU2"],
        key=lambda e: e[0],
    )
    n = {k: sum(1 for _, m in both if m.get_type() == k) for k in ("HIGHRES_IMU", "SCALED_IMU2")}
    by: dict[tuple[str, ...], Any] = {}
    for topics in ([], ["topics.mag=SCALED_IMU2"], ["topics.mag=-"], ["topics.orientation=-"]):
        sink, summary = live(both, [f"site.date={DATE}", *topics])
        by[tuple(topics)] = summary
        mags = [s for s in sink.aids if s[1] == MAG]
        t_mag = np.array([s[0] for s in mags]) - BOOT_US * 1e-6
        if mags:  # either type's field, each in its own resolution
            np.testing.assert_allclose([s[3] for s in mags], field_flu(t_mag), atol=0.051)
    assert by[()].arrived[MAG] == n["HIGHRES_IMU"] == by[()].arrived[IMU]
    assert by[("topics.mag=SCALED_IMU2",)].arrived[MAG] == n["SCALED_IMU2"]
    assert by[("topics.mag=SCALED_IMU2",)].arrived[IMU] == n["HIGHRES_IMU"]  # still the IMU
    no_mag = by[("topics.mag=-",)]
    assert no_mag.arrived[MAG] == 0 and no_mag.arrived[ORIENTATION] == 40
    assert (
        "the heading from the orientation stream (the link has an orientation stream, no "
        in (no_mag.notes[0])
    )
    no_att = by[("topics.orientation=-",)]
    assert no_att.arrived[ORIENTATION] == 0 and no_att.arrived[MAG] == n["HIGHRES_IMU"]
    assert "the heading from the magnetometer" in no_att.notes[0]
    assert "roll and pitch from the accelerometer's gravity (no orientation" in no_att.notes[0]
    with pytest.raises(InputError, match="topics.mag = 'ATTITUDE': expected one of"):
        live(both, ["topics.mag=ATTITUDE"])


def test_a_magnetometer_in_the_wrong_unit_is_left_out_as_from_a_tlog(tmp_path: Path) -> None:
    """HIGHRES_IMU's field sent in milligauss where gauss is due (a thousandth of it: a median
    of 0.06 uT): the tlog reader leaves the stream out with a note, and so does the link,
    whose heading then is the attitude's; its poses are the tlog run's."""
    sent = aided(6.0, "HIGHRES_IMU", "ATTITUDE_QUATERNION")
    for _, m in sent:
        if m.get_type() == "HIGHRES_IMU":
            m.xmag, m.ymag, m.zmag = m.xmag / 1e3, m.ymag / 1e3, m.zmag / 1e3
    sets = [f"site.date={DATE}"]
    sink, summary = live(sent, sets)
    assert not [s for s in sink.aids if s[1] == MAG]
    left = [n for n in summary.notes if n.startswith("magnetometer left out")]
    assert len(left) == 1 and "uT" in left[0], summary.notes
    assert any("the heading from the orientation stream" in n for n in summary.notes)
    log = read_log(write_tlog(sent, tmp_path / "a.tlog"))
    assert log.mag is None
    traj = run(log, build_config(None, sets=sets)).trajectory
    np.testing.assert_array_equal(np.array([p.position for p in sink.poses]), traj.position)
