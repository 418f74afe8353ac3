"""The hard iron refined while running (`estimator.iron_online`): a magnetometer whose offset
no calibration removed is recovered from the site's field and then holds the heading; a clean
one is left alone by `auto`; the heading's variance carries the offset's uncertainty."""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import run
from flowodom.geomag import field_at
from flowodom.log import Log, MagStream
from synth import planar_log

LAT, LON, DAY = 47.1, -119.3, dt.date(2009, 5, 15)
SITE = ["site.latitude_deg=47.1", "site.longitude_deg=-119.3", "site.date=2009-05-15"]
# The synthetic magnetometer's errors are white: no floor (as tests/test_aiding.py).
SETS = [*SITE, "attitude.heading_source=mag", "attitude.roll_pitch_source=gravity"]
SETS += ["attitude.mag_floor_deg=0"]
HARD = np.array([8.0, -5.0, 12.0])  # uT, body: the simulator's default vehicle
BIAS = 0.004  # rad/s on the gyro's z
DURATION = 150.0


def _log(hard: np.ndarray, yaw_rate: float = 0.05) -> Log:
    """A planar drive turning at `yaw_rate` (rad/s) with a biased gyro and a magnetometer of
    hard iron `hard` (uT, body) in the site's field."""
    rng = np.random.default_rng(11)
    log = planar_log(duration=DURATION, speed=0.5, yaw_rate=yaw_rate, gyro_noise=2e-4, rng=rng)
    gyro = log.imu.gyro.copy()
    gyro[:, 2] += BIAS
    tm = np.arange(0.01, DURATION, 0.05)
    truth = Rotation.from_euler("z", (yaw_rate * tm)[:, None])
    b = truth.inv().apply(field_at(LAT, LON, 0.0, DAY).enu_uT()) + hard
    b += rng.normal(0.0, 0.3, (len(tm), 3))
    meta = {k: v for k, v in log.meta.items() if k != "noise"}
    return dataclasses.replace(
        log, meta=meta, imu=dataclasses.replace(log.imu, gyro=gyro), mag=MagStream(tm, b)
    ).validate()


def _heading_error(traj: object, yaw_rate: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    t = traj.t  # type: ignore[attr-defined]
    err = np.angle(np.exp(1j * (traj.rpy[:, 2] - yaw_rate * t)))  # type: ignore[attr-defined]
    return err, np.sqrt(traj.cov_entry("yaw", "yaw"))  # type: ignore[attr-defined]


def _found(warnings: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The offset and its sigma a run's warning says it found."""
    (line,) = [w for w in warnings if "hard iron" in w]
    pairs = re.findall(r"([+-][\d.]+) \+- ([\d.]+)", line)
    return np.array([float(a) for a, _ in pairs]), np.array([float(s) for _, s in pairs])


def test_an_uncalibrated_hard_iron_is_found_and_the_heading_held() -> None:
    log = _log(HARD)
    off = run(log, sets=[*SETS, "mag.online_iron=off"])
    auto = run(log, sets=SETS)
    # Without it, 15 uT of iron puts every sample off the site's inclination: all rejected,
    # the heading the biased gyro's (0.004 rad/s over 150 s: 34 deg).
    assert any("rejected from t = 0.01 s for 150 s" in w for w in off.warnings), off.warnings
    e_off, _ = _heading_error(off.trajectory)
    assert np.degrees(abs(e_off[-1])) > 30.0
    # With it: 20 samples in a row fail (10 s at mag_interval_s = 0.5), then the offset is
    # refined (to the noise over the samples: 0.3 uT / sqrt(~280), far below 0.5 uT) and
    # the magnetometer holds the heading, inside its 3 sigma throughout.
    d, sig = _found(auto.warnings)
    assert np.abs(d - HARD).max() < 0.5
    assert np.all(sig < 0.5)
    # Until the field has turned 120 deg in the body (42 s at 0.05 rad/s) the horizontal
    # offset is not refined and samples still fail the checks; none after.
    spans = [w for w in auto.warnings if w.startswith("magnetometer: rejected")]
    ends = [
        float(a) + float(b)
        for a, b in (re.findall(r"t = ([\d.]+) s for ([\d.]+) s", w)[0] for w in spans)
    ]
    assert spans and "from t = 0.01 s" in spans[0] and max(ends) < 60.0, auto.warnings
    # The heading the gyro turned by then (10 deg at 45 s) is taken back within seconds of the
    # offset's being seen; measured: 1.8 deg at 60 s, 0.5 at the end.
    e, s = _heading_error(auto.trajectory)
    late = auto.trajectory.t > 100.0
    assert np.degrees(np.abs(e[late])).max() < 4.0
    assert np.degrees(abs(e[-1])) < 1.5
    assert np.all(np.abs(e) <= 3.0 * s)


def test_auto_leaves_a_clean_magnetometer_alone() -> None:
    # A magnetometer that passes the field checks never starts the refinement: the same
    # numbers as without it.
    log = _log(np.zeros(3))
    auto = run(log, sets=SETS).trajectory
    off = run(log, sets=[*SETS, "mag.online_iron=off"]).trajectory
    np.testing.assert_array_equal(auto.position, off.position)
    np.testing.assert_array_equal(auto.cov_upper, off.cov_upper)


def test_an_offset_never_seen_leaves_the_heading_the_gyros_and_says_so() -> None:
    # Driving straight, the horizontal offset cannot be told from the heading: its prior
    # (20 uT against a 19 uT horizontal field) stays, the headings it would turn are too
    # weak to move the heading, which stays the gyro's (as with every sample rejected), inside
    # its sigma, and the run says why.
    log = _log(HARD, yaw_rate=0.0)
    sets = [*SETS, "noise.gyro_offset_sigma=0.004"]
    res = run(log, sets=[*sets, "mag.online_iron=on"])
    gyro = run(log, sets=[*sets, "mag.online_iron=off"])
    assert any("was not seen while running" in w for w in res.warnings), res.warnings
    e, s = _heading_error(res.trajectory, 0.0)
    e_gyro, _ = _heading_error(gyro.trajectory, 0.0)
    assert np.degrees(np.abs(e - e_gyro)).max() < 1.0
    assert np.degrees(abs(e[-1])) > 30.0
    assert np.all(np.abs(e) <= 3.0 * s)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_headings_variance_from_the_offset_is_its_gradients(seed: int) -> None:
    # heading_var = j P j^T, j = d psi / d d: against a central difference of the levelled
    # field's heading, at a random tilted attitude, field and offset covariance.
    from flowodom import state as S
    from flowodom.estimator import iron_online

    rng = np.random.default_rng(seed)
    st = np.zeros(S.SIZE)
    q = Rotation.from_euler("xyz", rng.uniform(-0.3, 0.3, 3) + [0, 0, rng.uniform(-3, 3)])
    st[S.Q : S.Q + 4] = q.as_quat(scalar_first=True)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T
    st[S.IRON : S.IRON + 3] = rng.normal(0.0, 2.0, 3)
    st[S.IRON_COV : S.IRON_COV + 9] = cov.ravel()
    st[S.IRON_N] = 5.0
    b = rng.normal(0.0, 30.0, 3)

    def psi(d: np.ndarray) -> float:
        m = Rotation.from_euler("z", -q.as_euler("ZYX")[0]) * q  # the tilt alone
        lvl = m.apply(b - d)
        return math.atan2(lvl[1], lvl[0])

    d0, j = st[S.IRON : S.IRON + 3].copy(), np.zeros(3)
    for i in range(3):
        step = np.zeros(3)
        step[i] = 1e-5
        j[i] = np.angle(np.exp(1j * (psi(d0 + step) - psi(d0 - step)))) / 2e-5
    got = iron_online.heading_var(st, *b)
    assert got == pytest.approx(j @ cov @ j, rel=1e-5)


def test_streaming_equals_batch_while_the_iron_is_refined() -> None:
    from flowodom.config import build_config
    from synth import assert_streaming_equals_batch

    log = _log(HARD)
    batch = assert_streaming_equals_batch(log, build_config(log.meta, sets=SETS))
    assert any("found a hard iron" in w for w in batch.warnings)


@pytest.mark.parametrize(
    ("hard", "sets"),
    [
        # Beyond the horizontal field (19 uT): the raw field's direction then stays within a
        # sector however far the vehicle turns, and a filter started at 0 settled far off.
        (np.array([30.0, 0.0, 0.0]), []),
        (np.array([22.0, 0.0, 0.0]), []),
        # A prior set far too small: every residual beyond the gate until the offset restarts.
        (np.array([0.0, 0.0, 10.0]), ["mag.iron_prior_uT=2"]),
        (HARD, ["mag.iron_prior_uT=2"]),
    ],
)
def test_an_offset_beyond_the_field_or_its_prior_is_found(
    hard: np.ndarray, sets: list[str]
) -> None:
    res = run(_log(hard), sets=[*SETS, *sets])
    d, _ = _found(res.warnings)
    assert np.abs(d - hard).max() < 0.5, res.warnings
    e, s = _heading_error(res.trajectory)
    assert np.degrees(abs(e[-1])) < 1.5
    assert np.all(np.abs(e) <= 3.0 * s)


def test_auto_starts_from_the_uncalibrated_prior_whatever_the_calibration() -> None:
    # auto starts only when the field checks fail, i.e. the calibration is off by more than
    # one leaves: its prior is the uncalibrated one; `on` trusts a calibration's iron.
    from flowodom import parameters as P
    from flowodom.estimator import iron_online

    prm = np.zeros(P.SIZE)
    mag = {"iron_prior_uT": math.nan, "iron_noise_uT": 1.0, "iron_walk_uT": 0.01}
    for mode, calibrated, prior in (("auto", True, 20.0), ("on", True, 2.0), ("on", False, 20.0)):
        iron_online.fill_params(prm, {**mag, "online_iron": mode}, calibrated)
        assert prm[P.IRON_PRIOR_VAR] == prior**2
