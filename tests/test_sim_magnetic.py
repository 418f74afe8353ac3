"""The simulator's magnetometer and AHRS (`sim.magnetic`): the site's field through known
iron, recovered by the iron fit; the AHRS's errors against the truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom.calibrate.maglog import log_iron
from flowodom.cli import main as cli_main
from flowodom.config import for_log
from flowodom.errors import ConfigError
from flowodom.sim import simulate, write_sim

# A short drive that turns through every heading (turns in place up to 180 deg).
DRIVE = {
    "mag.enabled": True,
    "ahrs.enabled": True,
    "path.length_m": 200.0,
    "path.turn_max_deg": 180.0,
    "mag.motor_uT": [0.0, 0.0, 0.0],
}


@pytest.fixture(scope="module")
def sim():
    return simulate("moses-lake-night", 1, DRIVE)


def test_off_by_default() -> None:
    r = simulate("moses-lake-night", 0, {"path.length_m": 20.0})
    assert r.log.mag is None and r.log.orientation is None and r.mag is None


def test_the_field_is_the_sites_through_the_iron(sim) -> None:
    """Undo the iron and the truth's attitude: the model's ENU field, up to the noise."""
    t = sim.mag
    log = sim.log
    body = (log.mag.b - t.hard_iron_uT) @ np.linalg.inv(t.soft_iron).T - t.disturbance_uT
    q = np.array([np.interp(log.mag.t, sim.truth.t, sim.truth.quat[:, k]) for k in range(4)]).T
    enu = Rotation.from_quat(q[:, [1, 2, 3, 0]]).apply(body @ t.mount.T)
    err = enu - t.field.enu_uT()
    noise = sim.params["mag"]["noise_uT"]
    assert np.abs(err.mean(axis=0)).max() < 0.05
    assert err.std(axis=0) == pytest.approx([noise] * 3, rel=0.1)


def test_the_iron_fit_recovers_the_simulated_iron(sim) -> None:
    got = log_iron([sim.log], [for_log(sim.log)])
    fit, t = got.fit, sim.mag
    assert fit.method == "level" and fit.verdict is None
    assert np.linalg.norm(fit.hard_iron_uT - t.hard_iron_uT) < 0.3
    assert np.abs(fit.soft_iron - np.linalg.inv(t.soft_iron)).max() < 5e-3
    assert any("IGRF-14 at 47.1000, -119.3000 on 2009-05-15" in n for n in got.notes)


def test_steel_spans_are_left_out() -> None:
    r = simulate(
        "moses-lake-night",
        1,
        {**DRIVE, "mag.steel_per_h": 20.0, "mag.steel_uT": 25.0, "mag.steel_s": 30.0},
    )
    near = r.mag.near_steel
    assert 0.05 < near.mean() < 0.5
    fit = log_iron([r.log], [for_log(r.log)]).fit
    assert fit.n_total - fit.n >= 0.5 * near.sum()
    assert np.linalg.norm(fit.hard_iron_uT - r.mag.hard_iron_uT) < 0.5


def _yaw_error(sim) -> np.ndarray:
    o = sim.log.orientation
    q = np.array([np.interp(o.t, sim.truth.t, sim.truth.quat[:, k]) for k in range(4)]).T
    d = Rotation.from_quat(o.quat[:, [1, 2, 3, 0]]) * Rotation.from_quat(q[:, [1, 2, 3, 0]]).inv()
    return d.as_euler("ZYX")[:, 0]


def test_the_ahrs_errors_are_what_it_claims(sim) -> None:
    err = _yaw_error(sim)
    claimed = sim.log.orientation.sigma[0, 2]
    assert claimed == pytest.approx(math.radians(math.hypot(2.0, 0.5)))
    # One realisation of a slow process: its scatter within a factor of its claim.
    assert 0.2 * claimed < np.sqrt(np.mean(err**2)) < 2.5 * claimed


def test_a_magnetic_ahrs_is_off_by_the_declination() -> None:
    r = simulate(
        "moses-lake-night",
        3,
        {**DRIVE, "ahrs.north": "magnetic", "ahrs.bias_deg": [0.0, 0.0, 0.0]},
    )
    err = _yaw_error(r)
    assert np.degrees(np.mean(err)) == pytest.approx(16.24, abs=0.1)  # IGRF-14 there in 2009


def test_no_field_model_off_the_earth() -> None:
    with pytest.raises(ConfigError, match="site.planet = earth"):
        simulate("lunar-crater", 0, {"mag.enabled": True})


def test_calibrate_mag_command(sim, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = write_sim(sim, tmp_path / "log")[0]
    out = tmp_path / "cal.toml"
    assert (
        cli_main(["calibrate", "mag", str(d), "-o", str(out), "--plot", str(tmp_path / "m.png")])
        == 0
    )
    text = capsys.readouterr().out
    assert "[mag] level fit" in text and "IGRF-14" in text
    assert (tmp_path / "m.png").stat().st_size > 0
    from flowodom.calibration import read_calibration

    fit = read_calibration(out).mag
    assert fit is not None and np.linalg.norm(fit.hard_iron_uT - sim.mag.hard_iron_uT) < 0.3
    # Again into the same file: the iron replaced, said so.
    assert cli_main(["calibrate", "mag", str(d), "-o", str(out)]) == 0
    assert "[mag] replaced" in capsys.readouterr().out


def test_calibrate_mag_without_a_magnetometer(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    r = simulate("moses-lake-night", 0, {"path.length_m": 20.0})
    d = write_sim(r, tmp_path / "log")[0]
    assert cli_main(["calibrate", "mag", str(d), "-o", str(tmp_path / "c.toml")]) == 2
    errors = [x for x in capsys.readouterr().err.splitlines() if "error" in x]
    assert len(errors) == 1 and "has no magnetometer stream" in errors[0]
    assert not (tmp_path / "c.toml").exists()
