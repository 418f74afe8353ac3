"""The log directory's `mag.csv` and `orientation.csv`: read, written, checked, and the shared
PX4Flow quadrotor flights that carry both."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from flowodom.errors import InputError
from flowodom.io import read_log_dir, write_log_dir
from flowodom.io.logdir import read_log_dir_chunks
from flowodom.log import Log, MagStream, OrientationStream
from synth import planar_log

REAL = os.environ.get("FLOWODOM_REAL_DATA")


def _log_with_streams() -> Log:
    log = planar_log(duration=2.0)
    t = np.linspace(log.t_start, log.t_end, 21)
    yaw = 0.3 * t
    q = np.column_stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)])
    sigma = np.column_stack([np.full(21, 0.01), np.full(21, 0.02), np.full(21, np.nan)])
    b = np.column_stack([20 * np.cos(yaw), -20 * np.sin(yaw), np.full(21, -45.0)])
    return dataclasses.replace(log, orientation=OrientationStream(t, q, sigma), mag=MagStream(t, b))


def test_mag_and_orientation_round_trip_through_a_log_directory(tmp_path: Path) -> None:
    log = _log_with_streams()
    write_log_dir(log, tmp_path)
    header = (tmp_path / "orientation.csv").read_text().splitlines()[0]
    # Sigmas in degrees in the file, radians in the stream; one never reported is left out.
    assert header == "t,qw,qx,qy,qz,sigma_roll_deg,sigma_pitch_deg"
    assert (tmp_path / "mag.csv").read_text().splitlines()[0] == "t,mx,my,mz"
    for back in (read_log_dir(tmp_path), read_log_dir_chunks(tmp_path)[0]):
        assert back.mag is not None and back.orientation is not None
        assert log.mag is not None and log.orientation is not None
        np.testing.assert_allclose(back.mag.b, log.mag.b, rtol=1e-6)
        np.testing.assert_allclose(back.orientation.quat, log.orientation.quat, atol=1e-7)
        np.testing.assert_allclose(back.orientation.sigma, log.orientation.sigma, rtol=1e-6)
        assert np.isnan(back.orientation.sigma[:, 2]).all()


def test_a_bad_mag_or_orientation_row_is_named(tmp_path: Path) -> None:
    write_log_dir(_log_with_streams(), tmp_path)
    p = tmp_path / "mag.csv"
    lines = p.read_text().splitlines()
    p.write_text(
        "\n".join(
            [lines[0], *(",".join(r.split(",")[:1] + ["0.2", "0.1", "-0.45"]) for r in lines[1:])]
        )
        + "\n"
    )
    with pytest.raises(InputError, match="looks like gauss") as e:
        read_log_dir(tmp_path)
    assert "mag.csv" in str(e.value)
    write_log_dir(_log_with_streams(), tmp_path)
    p = tmp_path / "orientation.csv"
    lines = p.read_text().splitlines()
    lines[4] = ",".join([*lines[4].split(",")[:5], "-1", "1"])
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="must be > 0 deg") as e:
        read_log_dir(tmp_path)
    assert "orientation.csv, row 5, field 'sigma_roll_deg'" in str(e.value)


@pytest.mark.skipif(not REAL, reason="FLOWODOM_REAL_DATA not set")
@pytest.mark.parametrize("name", ["quad122a", "quad123"])
def test_the_px4flow_quad_flights_carry_a_magnetometer_and_the_autopilot_attitude(
    name: str,
) -> None:
    d = Path(str(REAL)) / "px4flow-quad" / name
    if not d.is_dir():
        pytest.skip(f"{d} not available")
    log = read_log_dir(d)
    assert log.mag is not None and log.orientation is not None
    # Melbourne's field in 2014 was about 60 uT, inclined 68 deg upward (the southern
    # hemisphere): in a level body, mostly along +z (FLU). The iron is uncorrected: roughly.
    norm = np.linalg.norm(log.mag.b, axis=1)
    assert 40.0 < float(np.median(norm)) < 80.0
    assert float(np.median(log.mag.b[:, 2])) > 30.0
    assert np.isnan(log.orientation.sigma).all()
    assert log.orientation.t[0] < log.imu.t[0] + 1.0
