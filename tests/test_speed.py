"""Speed from flow (paper eq. 3): mounting and lever arm, the signed speed rule, and the speed
the estimator integrates (wheels as the source, the stationary clamp)."""

from __future__ import annotations

import numpy as np
import pytest

from flowodom import parameters as P
from flowodom import state as S
from flowodom.config import build_config
from flowodom.estimator import speed
from flowodom.estimator.params import make_params
from flowodom.rotations import matrix_from_quat, quat_from_rpy


def _params(*sets: str) -> np.ndarray:
    return make_params(build_config(sets=["attitude.gravity_tilt=false", *sets]))


def test_body_velocity_rotates_and_removes_the_lever_arms_rotation() -> None:
    prm = _params("flow.mount_rpy_deg=[0, 0, 90]", "flow.lever_arm_m=[0.5, 0, 0]")
    st = np.zeros(S.SIZE)
    st[S.W + 2] = 0.2  # turning left at 0.2 rad/s: the sensor 0.5 m ahead moves left at 0.1
    speed.body_velocity(prm, st, 0.1, -0.3)  # sensor x = body y, sensor y = -body x
    np.testing.assert_allclose(st[S.W_VB : S.W_VB + 3], [0.3, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize(("vx", "vy", "expect"), [(0.3, 0.4, 0.5), (-0.3, 0.4, -0.5)])
def test_signed_speed_is_the_norm_signed_by_the_forward_axis(vx, vy, expect) -> None:  # type: ignore[no-untyped-def]
    prm = _params()
    st = np.zeros(S.SIZE)
    st[S.W_VB], st[S.W_VB + 1] = vx, vy
    assert speed.signed_speed(prm, st) == pytest.approx(expect, abs=1e-15)


def test_forward_axis_is_the_sensor_axis_nearest_body_forward() -> None:
    for yaw, want in ((0, [1, 0, 0]), (90, [1, 0, 0]), (180, [1, 0, 0]), (-90, [1, 0, 0])):
        r = matrix_from_quat(quat_from_rpy(0.0, 0.0, np.radians(yaw)))
        np.testing.assert_allclose(speed.forward_axis(r), want, atol=1e-12)
    r = matrix_from_quat(quat_from_rpy(0.0, 0.0, np.radians(30.0)))
    assert speed.forward_axis(r)[0] == pytest.approx(np.cos(np.radians(30.0)))


def test_measured_speed_takes_the_wheels_and_clamps_while_parked() -> None:
    st = np.zeros(S.SIZE)
    st[S.W_VB : S.W_VB + 3] = (0.3, 0.1, 0.0)
    st[S.WHEEL_SPEED] = 0.25
    wheels = _params("speed.source=wheels")
    assert wheels[P.SPEED_SOURCE] == 1.0
    assert speed.measured_speed(st, wheels, 0.3) == 0.25
    np.testing.assert_array_equal(st[S.W_VB : S.W_VB + 3], [0.25, 0.0, 0.0])
    st[S.STATIONARY] = 1.0
    assert speed.measured_speed(st, _params(), 0.3) == 0.0
    np.testing.assert_array_equal(st[S.W_VB : S.W_VB + 3], 0.0)
    free = _params("speed.clamp_when_stationary=false")
    assert speed.measured_speed(st, free, 0.3) == 0.3


def test_wheel_slip_from_config_or_calibration_file() -> None:
    prm = np.zeros(P.SIZE)
    speed.fill_params(prm, build_config(), 0.01)
    assert prm[P.WHEEL_SLIP] == 0.01  # nan in the config: the file's
    speed.fill_params(prm, build_config(sets=["wheels.slip=0.02"]), 0.01)
    assert prm[P.WHEEL_SLIP] == 0.02
    speed.fill_params(prm, build_config(), float("nan"))
    assert prm[P.WHEEL_SLIP] == 0.0
