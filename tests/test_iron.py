"""The magnetometer's iron fit (`calibration.iron`) against synthetic iron with known answers,
the calibration file's [mag] table, and the shared px4flow-quad flights."""

from __future__ import annotations

import datetime as dt
import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import calibration as cal
from flowodom.calibration.iron import IronFit, fit_iron, iron_from_table, iron_table
from flowodom.errors import InputError
from flowodom.geomag import field_at

FIELD = field_at(-37.87, 144.76, 0.0, dt.date(2014, 8, 15))
F, INCL = FIELD.strength_uT, FIELD.inclination_rad
HARD = np.array([12.0, -7.0, 20.0])
SOFT_3D = np.array([[1.05, 0.03, -0.02], [0.03, 0.97, 0.04], [-0.02, 0.04, 1.02]])
# What level samples can observe: the horizontal block (and no vertical coupling).
SOFT_2D = np.array([[1.05, 0.03, 0.0], [0.03, 0.97, 0.0], [0.0, 0.0, 1.0]])
NOISE_UT = 0.3


def _measure(rots: Rotation, soft: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Raw samples m = A b + h + noise of the site's field seen by a body turned by `rots`,
    and the true body-frame field b."""
    body = rots.inv().apply(FIELD.enu_uT())
    rng = np.random.default_rng(seed)
    return body @ soft.T + HARD + NOISE_UT * rng.standard_normal(body.shape), body


def _level_motion(n: int, turns: float, tilt_deg: float) -> tuple[Rotation, np.ndarray]:
    """A vehicle yawing through `turns` circles while rocking +-tilt_deg; its tilts."""
    yaw = np.linspace(0.0, 2 * np.pi * turns, n)
    pitch = np.radians(tilt_deg) * np.cos(2 * yaw)
    roll = np.radians(tilt_deg) * np.sin(3 * yaw)
    rots = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))
    return rots, Rotation.from_euler("YX", np.column_stack([pitch, roll])).as_matrix()


def _heading_error_deg(fit: IronFit, m: np.ndarray, body: np.ndarray, tilt: np.ndarray) -> float:
    """RMS of the corrected samples' levelled heading against the true field's (deg)."""
    got = np.einsum("nij,nj->ni", tilt, fit.correct(m))
    true = np.einsum("nij,nj->ni", tilt, body)
    d = np.arctan2(got[:, 1], got[:, 0]) - np.arctan2(true[:, 1], true[:, 0])
    return float(np.degrees(np.sqrt(np.mean(np.angle(np.exp(1j * d)) ** 2))))


def test_ellipsoid_recovers_hard_and_soft_iron() -> None:
    m, _ = _measure(Rotation.random(3000, random_state=2), SOFT_3D, 1)
    fit = fit_iron(m, F, INCL)
    assert fit.method == "ellipsoid" and fit.verdict is None
    assert np.linalg.norm(fit.hard_iron_uT - HARD) < 0.1
    assert np.abs(fit.soft_iron - np.linalg.inv(SOFT_3D)).max() < 3e-3
    # The corrected magnitude scatters by the noise alone.
    assert fit.residual_uT == pytest.approx(NOISE_UT, rel=0.1)


def test_ellipsoid_without_a_model_keeps_the_samples_scale() -> None:
    m, _ = _measure(Rotation.random(2000, random_state=3), np.eye(3) * 1.1, 4)
    fit = fit_iron(m, method="ellipsoid")
    assert np.linalg.norm(fit.hard_iron_uT - HARD) < 0.1
    # Without F the sphere's radius is the raw one: 1.1 F.
    assert fit.field_uT == pytest.approx(1.1 * F, rel=5e-3)


def test_level_fit_with_tilts_recovers_the_observable_iron() -> None:
    rots, tilt = _level_motion(3000, 2.0, 3.0)
    m, body = _measure(rots, SOFT_2D, 5)
    fit = fit_iron(m, F, INCL, tilt=tilt)
    assert fit.method == "level" and fit.verdict is None
    assert fit.spread < 0.25
    assert np.linalg.norm(fit.hard_iron_uT - HARD) < 0.05
    assert np.abs(fit.soft_iron - np.linalg.inv(SOFT_2D)).max() < 3e-3
    # What is left is the noise over the horizontal field: 0.3 / 21.7 uT ~ 0.8 deg.
    noise_deg = math.degrees(NOISE_UT / (F * math.cos(INCL)))
    assert _heading_error_deg(fit, m, body, tilt) < 1.2 * noise_deg


def test_level_fit_of_full_iron_corrects_the_heading() -> None:
    """Vertical coupling is not observable level; taken as hard iron, the heading is right."""
    rots, tilt = _level_motion(3000, 2.0, 3.0)
    m, body = _measure(rots, SOFT_3D, 6)
    fit = fit_iron(m, F, INCL, tilt=tilt)
    raw = IronFit(np.zeros(3), np.eye(3), "level", F, 0.0, 0.0, 1, 1)
    assert _heading_error_deg(raw, m, body, tilt) > 20.0
    assert _heading_error_deg(fit, m, body, tilt) < 1.5


def test_an_arc_gives_the_hard_iron_alone() -> None:
    rots, tilt = _level_motion(2000, 0.7, 2.0)
    m, body = _measure(rots, np.eye(3), 7)
    fit = fit_iron(m, F, INCL, tilt=tilt)
    assert fit.method == "level-hard"
    assert np.linalg.norm(fit.hard_iron_uT - HARD) < 0.2
    assert np.array_equal(fit.soft_iron, np.eye(3))


def test_too_short_a_turn_is_refused() -> None:
    rots, tilt = _level_motion(500, 0.2, 2.0)
    m, _ = _measure(rots, np.eye(3), 8)
    with pytest.raises(InputError, match="turn through 7[0-9] deg of heading"):
        fit_iron(m, F, INCL, tilt=tilt, where="log.csv")
    rots, tilt = _level_motion(500, 0.4, 2.0)
    m, _ = _measure(rots, np.eye(3), 8)
    assert fit_iron(m, F, INCL, tilt=tilt).method == "level-hard"
    with pytest.raises(InputError, match="at least 180 deg .*without the site's field"):
        fit_iron(m, tilt=tilt, method="level")
    with pytest.raises(InputError, match="needs at least 50"):
        fit_iron(m[:10], F, INCL)


def test_disturbed_samples_are_left_out_and_judged() -> None:
    m, _ = _measure(Rotation.random(3000, random_state=9), SOFT_3D, 10)
    # A motor's current: 15 uT along one body axis in 10 % of the samples.
    m[::10] += np.array([0.0, 15.0, 0.0])
    fit = fit_iron(m, F, INCL)
    # A disturbance across the field barely changes its magnitude: most, not all, are seen.
    assert 250 <= fit.n_total - fit.n <= 310
    assert np.linalg.norm(fit.hard_iron_uT - HARD) < 0.15
    assert fit.verdict is None
    m[: len(m) // 3] *= 1.5  # a third of them from a sensor in another unit
    bad = fit_iron(m, F, INCL)
    assert bad.verdict is not None


def test_the_verdict_names_implausible_iron() -> None:
    m, _ = _measure(Rotation.random(2000, random_state=11), np.eye(3) * 3.0, 12)
    fit = fit_iron(m, F, INCL)
    assert fit.verdict is not None and "soft iron stretches" in fit.verdict


def test_calibration_file_keeps_the_iron_and_merges_it(tmp_path: Path) -> None:
    m, _ = _measure(Rotation.random(1000, random_state=13), SOFT_3D, 14)
    fit = fit_iron(m, F, INCL)
    path = tmp_path / "cal.toml"
    cal.write_calibration(path, cal.Calibration(mag=fit))
    back = cal.read_calibration(path).mag
    assert back is not None
    assert np.array_equal(back.hard_iron_uT, fit.hard_iron_uT)
    assert np.array_equal(back.soft_iron, fit.soft_iron)
    assert (back.method, back.n, back.n_total) == (fit.method, fit.n, fit.n_total)
    # A scale calibration merged in later keeps the iron, and says so.
    merged, said = cal.merge(cal.read_calibration(path), cal.Calibration())
    assert merged.mag is not None and any(line.startswith("[mag] kept") for line in said)
    merged, said = cal.merge(cal.read_calibration(path), cal.Calibration(mag=fit))
    assert "[mag] replaced" in said


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"hard_iron_uT": [1.0, 2.0]}, "hard_iron_uT needs 3"),
        ({"soft_iron": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}, "soft_iron needs a 3x3"),
        ({"soft_iron": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]]}, "handedness"),
        ({"hard_iron_uT": [1.0, float("nan"), 0.0]}, "3 finite"),
        ({"method": "guess"}, "not one of"),
        ({"n_samples": "many"}, "not a valid iron"),
    ],
)
def test_a_bad_mag_table_is_refused(change: dict, message: str) -> None:
    fit = IronFit(HARD, np.eye(3), "ellipsoid", F, 0.3, 0.5, 100, 100)
    with pytest.raises(InputError, match=message):
        iron_from_table({**iron_table(fit), **change}, "cal.toml [mag]")
    with pytest.raises(InputError, match="needs soft_iron"):
        iron_from_table({"hard_iron_uT": [0.0, 0.0, 0.0]}, "cal.toml [mag]")


REAL = os.environ.get("FLOWODOM_REAL_DATA")


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
@pytest.mark.parametrize("name", ["quad122a", "quad123"])
def test_px4flow_quad_iron_agrees_with_the_autopilots_attitude(name: str) -> None:
    """The level fit of the real flights, with the autopilot's tilts: its hard iron is
    within 1.5 uT (quad123: 0.2 uT, quad122a: 1.4 uT, whose autopilot heading wanders by
    +-10 deg) of the mean difference between the samples and the field the autopilot's own
    attitude predicts (independent of the fit: no ellipse in it)."""
    d = Path(str(REAL)) / "px4flow-quad" / name
    if not (d / "mag.csv").exists():
        pytest.skip(f"{d} missing")
    m = np.loadtxt(d / "mag.csv", delimiter=",", skiprows=1)
    o = np.loadtxt(d / "orientation.csv", delimiter=",", skiprows=1)
    q = np.column_stack([np.interp(m[:, 0], o[:, 0], o[:, k]) for k in (2, 3, 4, 1)])
    att = Rotation.from_quat(q)
    ypr = att.as_euler("ZYX")
    tilt = Rotation.from_euler("YX", ypr[:, 1:]).as_matrix()
    site = field_at(-37.8703, 144.676, 0.0, dt.date(2014, 8, 15))
    fit = fit_iron(m[:, 1:], site.strength_uT, site.inclination_rad, tilt=tilt)
    assert fit.method in ("level", "level-hard") and fit.verdict is None
    assert fit.residual_uT < 0.02 * site.strength_uT
    predicted = att.inv().apply(site.enu_uT())
    offset = np.mean(m[:, 1:] - predicted @ np.linalg.inv(fit.soft_iron).T, axis=0)
    assert np.linalg.norm(fit.hard_iron_uT - offset) < 1.5
