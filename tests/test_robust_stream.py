"""Issue 14, the streaming Odometer: a sample or a start pose that a file would be refused for
is refused in one line, by the same bounds (log.py), and leaves the odometer as it was."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowodom import Odometer
from flowodom.errors import ConfigError, FlowodomError, InputError
from flowodom.log import FlowStream, ImuStream, WheelStream

G = (0.0, 0.0, 9.81)


def odometer(**kw) -> Odometer:
    cfg = {"speed": {"scale": "none"}, "attitude": {"gravity_tilt": False}}
    return Odometer(cfg, attitude0=kw.get("q", [1, 0, 0, 0]), position0=kw.get("p", [0, 0, 0]))


def drive(o: Odometer, t0: float = 0.0, n: int = 40) -> None:
    for i in range(n):
        t = t0 + i * 0.01
        o.add_imu(t, (0.0, 0.0, 0.01), G)
        o.add_flow(t + 0.001, 0.3, 0.0, 0.4, 0.8)


def one_line(e: pytest.ExceptionInfo[FlowodomError]) -> str:
    text = str(e.value)
    assert "\n" not in text and "np.float64" not in text, text
    return text


@pytest.mark.parametrize(
    ("feed", "expect", "in_file"),
    [
        (
            lambda o, t: o.add_imu(t, (0, 0, 1e300), G),
            "field 'gz': gyro value 1e+300 exceeds 40 rad/s",
            lambda: ImuStream(np.zeros(1), np.array([[0, 0, 1e300]]), np.array([G])),
        ),
        (
            lambda o, t: o.add_imu(t, (0, 0, 0), (0, 0, 5000.0)),
            "field 'az': accelerometer value 5000 exceeds 2000 m/s^2",
            lambda: ImuStream(np.zeros(1), np.zeros((1, 3)), np.array([[0, 0, 5000.0]])),
        ),
        (
            lambda o, t: o.add_flow(t, 25.0, 0.0, 0.4),
            "field 'vx': flow velocity 25 exceeds 20 m/s",
            lambda: FlowStream(np.zeros(1), np.array([[25.0, 0]]), np.ones(1), np.full(1, 0.5)),
        ),
        (
            lambda o, t: o.add_flow(t, 0.3, 0.0, 1e300),
            "field 'height': height 1e+300 exceeds 1000 m",
            lambda: FlowStream(  # one sample among ordinary ones: the median is fine
                np.arange(3.0), np.zeros((3, 2)), np.array([0.4, 0.4, 1e300]), np.full(3, 0.5)
            ),
        ),
        (
            lambda o, t: o.add_flow(t, 0.3, 0.0, 0.4, 255.0),
            "field 'quality': quality 255 is outside 0..1",
            lambda: FlowStream(np.zeros(1), np.zeros((1, 2)), np.ones(1), np.full(1, 255.0)),
        ),
        (
            lambda o, t: o.add_wheels(t, [0.3, 1e300]),
            "field 'wheel 1': wheel speed 1e+300 exceeds 50 m/s",
            lambda: WheelStream(np.zeros(1), np.array([[0.3, 1e300]]), ("wheel 0", "wheel 1")),
        ),
        (
            lambda o, t: o.add_imu(1e308, (0, 0, 0), G),
            "field 't': time 1e+308 exceeds 1e+10 s",
            lambda: ImuStream(np.array([1e308]), np.zeros((1, 3)), np.array([G])),
        ),
    ],
    ids=["gyro", "accel", "flow", "height", "quality", "wheels", "time"],
)
def test_a_sample_a_file_would_refuse_is_refused_and_changes_nothing(feed, expect, in_file):
    o, clean = odometer(), odometer()
    drive(o)
    drive(clean)
    with pytest.raises(InputError) as e:
        feed(o, 0.5)
    assert one_line(e).startswith("Odometer, ") and expect in str(e.value)
    with pytest.raises(InputError) as f:  # the file's message, after its location
        in_file().validate()
    assert str(f.value).split(": ", 1)[1] == str(e.value).split(": ", 1)[1]
    drive(o, 0.5)
    drive(clean, 0.5)
    np.testing.assert_array_equal(o.pose.row, clean.pose.row)
    assert np.isfinite(o.pose.row).all()


@pytest.mark.parametrize(
    ("kw", "expect"),
    [
        ({"q": [0, 0, 0, 0]}, "Odometer, field 'qw': quaternion norm 0 is not 1"),
        ({"q": [math.nan, 0, 0, 0]}, "Odometer, field 'qw': value nan is not finite"),
        ({"q": [1, 0, 0]}, "Odometer: attitude0 must be 4 numbers, got shape (3,)"),
        ({"p": [math.nan, 0, 0]}, "Odometer, field 'x': value nan is not finite"),
        ({"p": [1e300, 0, 0]}, "Odometer, field 'x': position 1e+300 exceeds 1e+07 m"),
        ({"p": [0, 0]}, "Odometer: position0 must be 3 numbers, got shape (2,)"),
    ],
)
def test_an_impossible_start_pose_is_one_line(kw, expect) -> None:
    with pytest.raises(InputError) as e:
        odometer(**kw)
    assert one_line(e).startswith(expect)


@pytest.mark.parametrize(
    "noise", [{"speed_density": math.nan}, {"gyro_density": math.inf}, {"speed_density": 1e200}]
)
def test_a_configuration_with_nonsense_densities_is_refused(noise) -> None:
    with pytest.raises(ConfigError) as e:
        Odometer({"noise": noise}, attitude0=[1, 0, 0, 0], position0=[0, 0, 0])
    assert one_line(e).startswith("configuration: noise.")


def test_a_time_repeated_within_a_stream_is_refused_as_in_a_file() -> None:
    o = odometer()
    o.add_imu(0.0, (0, 0, 0), G)
    o.add_flow(0.0, 0.3, 0.0, 0.4)  # equal times across streams are ordinary
    o.add_wheels(0.0, [0.3])
    with pytest.raises(InputError) as e:
        o.add_flow(0.0, 0.3, 0.0, 0.4)
    assert one_line(e) == (
        "Odometer, field 't': time 0.0 s is duplicated in the flow stream: time must strictly "
        "increase within a stream"
    )
    with pytest.raises(InputError, match="duplicated in the IMU stream"):
        o.add_imu(0.0, (0, 0, 0), G)
    assert o.count == 1  # the refused samples made no pose
    o.add_imu(0.01, (0, 0, 0), G)
    assert o.add_flow(0.01, 0.3, 0.0, 0.4) is not None


def test_an_accelerometer_in_g_shows_in_the_start_up_window() -> None:
    o = Odometer({"speed": {"scale": "none"}})  # the tilt waits for the start-up window
    with pytest.raises(InputError) as e:
        for i in range(100):
            o.add_imu(i * 0.01, (0, 0, 0), (0, 0, 1.0))
    assert "median accelerometer magnitude 1 is below 1.3: looks like g" in one_line(e)
    # The refused sample changed nothing: fed again at its time, it meets the same window
    # (not "duplicated"), and the odometer has not started.
    with pytest.raises(InputError) as again:
        o.add_imu(0.5, (0, 0, 0), (0, 0, 9.8))
    assert "looks like g" in one_line(again) and o.pose is None


# Found by the property suite (test_robust_odometer.py), each kept as a regression test.


def _state(o: Odometer) -> np.ndarray:
    assert o._st is not None
    return o._st.copy()


def test_a_refused_split_leaves_no_trace_in_the_state() -> None:
    o = odometer()
    drive(o)
    before = _state(o)
    with pytest.raises(InputError, match="a gap of 10000 s over gaps.split_s"):
        o.add_imu(1e4, (0, 0, 0), G)
    np.testing.assert_array_equal(_state(o), before)  # the refused split's record too


@pytest.mark.parametrize("t", [math.inf, math.nan, 1e308])
def test_pose_at_a_time_no_sample_could_have_is_refused(t) -> None:
    o = odometer()
    drive(o)
    with pytest.raises(InputError) as e:
        o.pose_at(t)  # the covariance grown to it was inf
    assert one_line(e).startswith("Odometer, field 't': ")
    assert o.pose_at(-math.inf).t == o.pose.t  # `t_last` before any sample: the latest pose
    assert Odometer(attitude0=[1, 0, 0, 0]).pose_at(math.nan) is None  # no pose yet


def test_a_configuration_the_set_up_refuses_is_refused_at_once() -> None:
    # The tilt waits for the start-up window; the configuration's own error does not.
    with pytest.raises(ConfigError, match="fixed_height_m > 0"):
        Odometer({"flow": {"height_source": "fixed"}})
    with pytest.raises(InputError, match="'track' .*needs a reference"):
        Odometer({"initial": {"attitude": "track"}})


def test_a_start_up_window_refused_by_the_imu_rate_changes_nothing() -> None:
    # A 1000 Hz tilt cutoff is valid, but not for this 100 Hz IMU: known at the window's end.
    o = Odometer({"speed": {"scale": "none"}, "attitude": {"tilt_cutoff_hz": 1000.0}})
    for i in range(50):
        o.add_imu(i * 0.01, (0, 0, 0), G)
    with pytest.raises(InputError) as e:
        o.add_imu(0.5, (0, 0, 0), G)
    assert one_line(e).startswith(
        "Odometer: attitude.tilt_cutoff_hz = 1000.0 must lie in (0, 50) Hz"
    )
    assert o._st is None and len(o._pending) == 50 and o.t_last == 0.49


def test_a_split_at_the_start_up_windows_release_changes_nothing() -> None:
    o = Odometer({"speed": {"scale": "none"}, "attitude": {"gravity_tilt": False}})
    o.add_imu(0.0, (0, 0, 0), G)
    with pytest.raises(InputError, match="a gap of 100 s over gaps.split_s"):
        o.add_imu(100.0, (0, 0, 0), G)  # releases the window, and ends a split
    assert o._st is None and len(o._pending) == 1 and o.t_last == 0.0 and o.pose is None


def test_a_height_too_small_to_be_a_range_is_refused() -> None:
    o = odometer()
    drive(o)
    with pytest.raises(InputError) as e:
        o.add_flow(0.5, 0.3, 0.0, 5e-324)  # its image-motion rate was inf
    assert "height 4.941e-324 must be > 0 m (at least 0.0001 m" in one_line(e)
    flow = FlowStream(np.arange(2.0), np.zeros((2, 2)), np.array([0.4, 5e-324]), np.full(2, 0.5))
    with pytest.raises(InputError, match="sample 1, field 'height': height 4.941e-324 must be > 0"):
        flow.validate()


def test_a_refused_release_keeps_the_held_samples_as_fed() -> None:
    # The step turns an IMU payload into the body frame in place: the held rows came back
    # turned, and were turned again at the next release.
    cfg = {"speed": {"scale": "none"}, "attitude": {"gravity_tilt": False}}
    cfg["imu"] = {"mount_rpy_deg": [0.0, 0.0, 90.0]}
    o = Odometer(cfg)
    o.add_imu(0.0, (0.01, 0.0, 0.0), (1.0, 0.0, 9.8))
    with pytest.raises(InputError, match="a gap of 100 s"):
        o.add_imu(100.0, (0, 0, 0), G)
    np.testing.assert_array_equal(o._pending[0][2][:6], [0.01, 0, 0, 1.0, 0, 9.8])
