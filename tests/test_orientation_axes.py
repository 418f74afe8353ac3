"""`check-axes --imu` tells an orientation stream's world frame (ENU or NED) and north (true or
magnetic) from the data: the heading's turns against the gyro's, its offset from the
reference's attitude against the site's declination (`orientation_axes`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom.cli.check_axes import render_orientation
from flowodom.config import for_log
from flowodom.io.recording import FRD_TO_FLU, NED_TO_ENU
from flowodom.log import Log, OrientationStream
from flowodom.orientation_axes import orientation_axes
from flowodom.sim import simulate

# A short drive with turns; an AHRS with a small heading bias (its Gauss-Markov error).
DRIVE = {
    "ahrs.enabled": True,
    "path.length_m": 120.0,
    "path.turn_max_deg": 120.0,
    "ahrs.bias_deg": [0.2, 0.2, 0.5],
}
UP = np.array([0.0, 0.0, 1.0])  # the simulated IMU is the body


def _as_ned(o: OrientationStream) -> OrientationStream:
    """The same attitudes as an older driver writes them: body FRD to NED."""
    r = (
        Rotation.from_matrix(NED_TO_ENU).inv()
        * Rotation.from_quat(o.quat[:, [1, 2, 3, 0]])
        * Rotation.from_matrix(FRD_TO_FLU).inv()
    )
    q = r.as_quat()[:, [3, 0, 1, 2]]
    return dataclasses.replace(o, quat=q)


@pytest.fixture(scope="module")
def logs() -> dict[str, Log]:
    true = simulate("moses-lake-night", 2, DRIVE).log
    magnetic = simulate("moses-lake-night", 2, {**DRIVE, "ahrs.north": "magnetic"}).log
    assert true.orientation is not None and magnetic.orientation is not None
    return {
        "enu true": true,
        "enu magnetic": magnetic,
        "ned magnetic": dataclasses.replace(magnetic, orientation=_as_ned(magnetic.orientation)),
    }


@pytest.mark.parametrize("case", ["enu true", "enu magnetic", "ned magnetic"])
def test_the_frame_and_north_are_told_from_the_motion(logs: dict[str, Log], case: str) -> None:
    log = logs[case]
    cfg = for_log(log)
    rep = orientation_axes(log, cfg, UP)
    assert rep is not None
    frame, north = case.split()
    assert rep.frame == frame and rep.north == north, rep
    assert abs(rep.correlation) > 0.85 and rep.declination_deg > 10.0  # Moses Lake: +16 deg
    expected = rep.declination_deg if north == "magnetic" else 0.0
    assert rep.offset_deg == pytest.approx(expected, abs=1.5)
    text = render_orientation(rep, cfg["imu"])
    want = [f"imu.orientation_{k}={v}" for k, v in (("frame", frame), ("north", north))]
    defaults = ("imu.orientation_frame=enu", "imu.orientation_north=true")
    for key, default in zip(want, defaults, strict=True):
        assert (f"--set {key}" in text) == (key != default), text


def test_a_log_that_never_turns_decides_nothing(logs: dict[str, Log]) -> None:
    log = logs["ned magnetic"]
    still = dataclasses.replace(log, imu=dataclasses.replace(log.imu, gyro=0.0 * log.imu.gyro))
    rep = orientation_axes(still, for_log(still), UP)
    assert rep is not None and rep.frame is None and rep.north is None
    text = render_orientation(rep, for_log(still)["imu"])
    assert "undecided" in text and "--set" not in text


def test_without_an_orientation_stream_there_is_no_report(logs: dict[str, Log]) -> None:
    log = dataclasses.replace(logs["enu true"], orientation=None)
    assert orientation_axes(log, for_log(log), UP) is None
