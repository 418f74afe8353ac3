"""A ground robot's bag as they come (tests/ground_bag.py): the IMU mounted rotated with no
static transform recorded, its own orientation, wheel odometry and GPS with covariances.
What the frames, the start and the evaluation make of it, against the drive's truth."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import FlowodomWarning, run
from flowodom.cli import main
from flowodom.evaluate import evaluate
from flowodom.imu_axes import imu_axes
from flowodom.io import ReadOptions, read_log, read_recording
from ground_bag import (
    GPS_SIGMA,
    MOUNT,
    ORIENT_SIGMA,
    SPEED_SIGMA,
    STATIC,
    T0,
    WHEEL_HZ,
    YAW0_DEG,
    Truth,
    drive,
    write_ground_bag,
)

# The start and the gyro's heading are what these tests are about: the IMU's own orientation
# only starts the run here (its use as a measurement all along: test_aiding).
MOUNTED = [
    "imu.mount_rpy_deg=[90, 0, -90]",  # first: the static transform's stand-in
    "attitude.heading_source=gyro",
    "attitude.roll_pitch_source=gravity",
    # The bag's gyro has no bias, and its wheel twist's noise (0.02 m/s) keeps the stop from
    # counting as still (stationary.flow_threshold 0.01): its offset is known, not guessed.
    "noise.gyro_offset_sigma=0",
]


@pytest.fixture(scope="module")
def truth() -> Truth:
    return drive()


@pytest.fixture(scope="module")
def bag(truth: Truth, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_ground_bag(tmp_path_factory.mktemp("ground") / "husky.bag", truth)


def _run(log, sets):  # type: ignore[no-untyped-def]
    with warnings.catch_warnings():
        warnings.simplefilter("error", FlowodomWarning)
        return run(log, sets=sets)


def _truth_at(truth: Truth, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pos = np.column_stack([np.interp(t, truth.t, truth.position[:, k]) for k in range(3)])
    return pos, np.interp(t, truth.t, np.unwrap(truth.yaw))


def test_the_imu_axes_come_from_gravity_and_the_wheels(bag: Path) -> None:
    rep = imu_axes(read_log(bag))
    assert rep.up == "+y" and rep.forward == "-z"
    np.testing.assert_allclose(rep.r_bi_axes, MOUNT.as_matrix(), atol=1e-12)
    assert rep.tilt_deg < 0.1 and rep.still_s > 3.0  # parked 5 s, less the edges
    assert rep.margin > 0.5


def test_check_axes_imu_says_which_key_to_set(
    bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check-axes", "--imu", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "up = IMU +y" in out and "--set imu.mount_rpy_deg=[90,0,-90]" in out
    assert main(["check-axes", "--imu", str(bag), "--set", MOUNTED[0].replace(" ", "")]) == 0
    assert "does not match" not in capsys.readouterr().out


def test_a_static_transform_in_the_config_equals_the_mount_key(bag: Path) -> None:
    raw = read_recording(bag)
    assert any("no static transform from imu_link to base_link" in n for n in raw.notes)
    rotated = read_recording(bag, ReadOptions(static=(STATIC,)))
    assert any(
        "rotated from imu_link into base_link by [frames] static" in n for n in rotated.notes
    )
    assert raw.imu is not None and rotated.imu is not None
    np.testing.assert_allclose(rotated.imu.gyro, MOUNT.apply(raw.imu.gyro), atol=1e-12)
    np.testing.assert_allclose(rotated.imu.accel, MOUNT.apply(raw.imu.accel), atol=1e-12)
    # The orientation too: the body's, not the IMU frame's.
    assert raw.orientation is not None and rotated.orientation is not None
    body = Rotation.from_quat(rotated.orientation.quat, scalar_first=True)
    imu = Rotation.from_quat(raw.orientation.quat, scalar_first=True)
    assert np.max((body.inv() * imu * MOUNT.inv()).magnitude()) < 1e-9
    sets = ["initial.attitude=imu"]
    by_key = _run(read_log(bag), [*MOUNTED, *sets]).trajectory
    by_tf = _run(read_log(bag, ReadOptions(static=(STATIC,))), [*MOUNTED[1:], *sets]).trajectory
    np.testing.assert_allclose(by_tf.position, by_key.position, atol=1e-6)
    np.testing.assert_allclose(by_tf.cov, by_key.cov, atol=1e-9)


def test_the_messages_covariances_become_the_noise_keys(bag: Path) -> None:
    rec = read_recording(bag)
    assert rec.meta["reference"]["sigma_xy_m"] == pytest.approx(GPS_SIGMA, rel=1e-12)
    assert rec.meta["reference"]["sigma_z_m"] == pytest.approx(GPS_SIGMA, rel=1e-12)
    # A speed sigma per message at 10 Hz is a density of sigma / sqrt(rate).
    density = SPEED_SIGMA / math.sqrt(WHEEL_HZ)
    assert rec.meta["noise"]["speed_density"] == pytest.approx(density, rel=1e-6)
    assert rec.meta["speed"]["scale"] == "none"  # a wheel controller's odometry
    assert "wheel controller" in rec.why["speed.scale"]
    assert rec.orientation is not None
    np.testing.assert_allclose(
        rec.orientation.sigma, np.tile(ORIENT_SIGMA, (len(rec.orientation.t), 1))
    )


def test_an_unmounted_imu_is_a_warning(bag: Path) -> None:
    res = run(read_log(bag), sets=["initial.attitude=accel"])
    assert any("check-axes --imu" in w and "90 deg" in w for w in res.warnings)
    assert not _run(read_log(bag), [*MOUNTED, "initial.attitude=accel"]).warnings


@pytest.mark.parametrize("mode", ["imu", "track"])
def test_the_start_heading_from_the_imu_or_the_gps_track(
    bag: Path, truth: Truth, mode: str
) -> None:
    """The heading the run starts on is the truth's within its reported 3 sigma, and so is
    the position at every GPS fix, east and north; starting on yaw 0 is 40 deg off and far
    outside."""
    log = read_log(bag)
    tr = _run(log, [*MOUNTED, f"initial.attitude={mode}"]).trajectory
    pos, yaw = _truth_at(truth, tr.t)
    sigma_yaw = math.sqrt(tr.cov[0, 5, 5])
    if mode == "imu":
        assert sigma_yaw >= ORIENT_SIGMA[2]
    assert abs(tr.rpy[0, 2] - yaw[0]) < 3.0 * sigma_yaw < math.radians(12.0)
    err = tr.position[:, :2] - pos[:, :2]
    z = err / np.sqrt(np.stack([tr.cov[:, 0, 0], tr.cov[:, 1, 1]], axis=1))
    assert np.mean(np.abs(z[len(z) // 10 :]) < 3.0) > 0.95
    yaw0 = _run(log, [*MOUNTED, "initial.attitude=accel"]).trajectory
    z0 = (yaw0.position[-1, :2] - pos[-1, :2]) / np.sqrt(np.diag(yaw0.cov[-1])[:2])
    assert abs(math.degrees(yaw0.rpy[0, 2] - yaw[0])) == pytest.approx(YAW0_DEG, abs=1.0)
    assert np.max(np.abs(z0)) > 10.0


def test_starting_at_a_time_takes_the_course_before_it(bag: Path, truth: Truth) -> None:
    """initial.time_s = 85 s into the drive, after 20 m straight: the run starts there, on
    the GPS position and the course that led to it."""
    t0 = T0 + 85.0
    log = read_log(bag)
    sets = [*MOUNTED, "initial.attitude=track", f"initial.time_s={t0}"]
    tr = _run(log, sets).trajectory
    assert t0 <= tr.t[0] < t0 + 0.2
    _, yaw = _truth_at(truth, tr.t[:1])
    ref = log.reference
    assert ref is not None
    at = [np.interp(t0, ref.t, ref.position[:, k]) for k in range(2)]
    moved = float(np.hypot(*(tr.position[0, :2] - at)))
    assert moved <= 1.0 * (tr.t[0] - t0) + 1e-9  # at 1 m/s since, at most
    sigma_yaw = math.sqrt(tr.cov[0, 5, 5])
    assert abs(tr.rpy[0, 2] - yaw[0]) < 3.0 * sigma_yaw < math.radians(6.0)
    assert tr.cov[0, 0, 0] == pytest.approx(GPS_SIGMA**2, rel=1e-5)  # and 3 ms of wheels


def test_the_gps_distance_and_errors(bag: Path, truth: Truth) -> None:
    """Against the 5 Hz GPS the path length is the truth's within 1 % (its 0.5 m noise
    smoothed away, though it is associated at the wheels' 10 Hz), and the errors' bounds
    include the GPS's own sigma from its covariance."""
    log = read_log(bag)
    res = _run(log, [*MOUNTED, "initial.attitude=track"])
    assert log.reference is not None
    m = evaluate(res.trajectory, log.reference, res.config).result.to_json()
    true_length = float(np.sum(np.linalg.norm(np.diff(truth.position, axis=0), axis=1)))
    assert m["path_length_m"] == pytest.approx(true_length, rel=0.01)
    assert abs(m["distance_error_percent"]) < 1.0
    for axis in ("east", "north"):
        e = m["errors"][axis]
        assert e["fraction_inside_3sigma"] > 0.95
        assert e["median_3sigma_m"] > 3.0 * GPS_SIGMA


def test_check_axes_imu_gives_no_set_line_on_weak_evidence(bag: Path) -> None:
    """Weak evidence (forward correlations close together, as on the AR.Drone bag) advises
    nothing to set: it says what log would decide it."""
    from dataclasses import replace

    from flowodom.cli.check_axes import render_imu

    rep = imu_axes(read_log(bag))
    strong = render_imu(rep, (0.0, 0.0, 0.0))
    assert "--set imu.mount_rpy_deg=[90,0,-90]" in strong
    first, second, *rest = rep.candidates
    close = (first, replace(second, along=first.along - 0.1, across=first.across - 0.1), *rest)
    weak = render_imu(replace(rep, candidates=close), (0.0, 0.0, 0.0))
    assert "weak evidence" in weak and "--set" not in weak
    assert "speeds up, slows down and turns" in weak


def test_check_axes_imu_says_a_flyers_lean_is_no_levelling(bag: Path) -> None:
    """A log never still measures no tilt: its up axis's offset is the thrust's lean, and no
    'levelled' mounting is printed beside it (it said 8.25 deg off beside [0, 0, 0])."""
    from dataclasses import replace

    from flowodom.cli.check_axes import render_imu

    rep = imu_axes(read_log(bag))
    still = render_imu(rep, (0.0, 0.0, 0.0))
    assert "levelled: [" in still and "lean" not in still
    flying = render_imu(replace(rep, still_s=0.0, tilt_deg=8.25), (0.0, 0.0, 0.0))
    assert "8.25 deg off that axis, the thrust's lean: no tilt is measured" in flying
    assert "levelled" not in flying
