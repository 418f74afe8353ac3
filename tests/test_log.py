"""`Log` validation: each unit mistake and malformed stream named by file, row and field."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flowodom.checks import Origin
from flowodom.errors import InputError
from flowodom.log import (
    FlowStream,
    ImuStream,
    Log,
    MagStream,
    OrientationStream,
    ReferenceStream,
    WheelStream,
)
from synth import planar_log


def _log() -> Log:
    return planar_log(duration=2.0)


def _with(log: Log, stream: str, **changes: object) -> Log:
    return dataclasses.replace(
        log, **{stream: dataclasses.replace(getattr(log, stream), **changes)}
    )


def test_a_good_log_validates_and_spans_its_streams() -> None:
    log = _log()
    assert log.validate() is log
    assert log.t_start == min(log.imu.t[0], log.flow.t[0])
    assert log.t_end == max(log.imu.t[-1], log.flow.t[-1])


@pytest.mark.parametrize(
    ("stream", "field", "change", "message"),
    [
        ("imu", "gyro", lambda a: a * 0 + 50.0, "looks like deg/s"),
        ("imu", "accel", lambda a: a / 9.80665, "looks like g"),
        ("flow", "height", lambda a: a * 1000.0, "looks like mm"),
        ("flow", "v", lambda a: a * 0 + 300.0, "looks like mm/s"),
        ("flow", "height", lambda a: -a, "must be > 0"),
    ],
)
def test_unit_mistakes_are_named(stream, field, change, message) -> None:  # type: ignore[no-untyped-def]
    log = _log()
    broken = _with(log, stream, **{field: change(getattr(getattr(log, stream), field))})
    with pytest.raises(InputError, match=message):
        broken.validate()


def test_time_must_strictly_increase_and_values_be_finite() -> None:
    log = _log()
    t = log.imu.t.copy()
    t[3] = t[2]
    with pytest.raises(InputError, match="duplicated"):
        _with(log, "imu", t=t).validate()
    t[3] = t[2] - 1.0
    with pytest.raises(InputError, match="decreasing"):
        _with(log, "imu", t=t).validate()
    g = log.imu.gyro.copy()
    g[4, 1] = np.nan
    with pytest.raises(InputError, match="not finite") as e:
        _with(log, "imu", gyro=g).validate()
    assert "field 'gy'" in str(e.value) and "sample 4" in str(e.value)


def test_origin_names_file_and_row() -> None:
    o = Origin("imu.csv", "row", 2)
    err = o.error("bad", 5, "gx")
    assert str(err) == "imu.csv, row 7, field 'gx': bad"
    o = Origin("bag", "/imu message", 0, np.array([10, 20, 30]))
    assert o.row(1) == 20


def test_wheels_and_reference_are_checked() -> None:
    t = np.arange(5.0)
    with pytest.raises(InputError, match="at most 8"):
        WheelStream(t, np.zeros((5, 9)), tuple("abcdefghi")).validate()
    with pytest.raises(InputError, match="looks like rad/s"):
        WheelStream(t, np.full((5, 1), 60.0), ("w",)).validate()
    q = np.tile([2.0, 0.0, 0.0, 0.0], (5, 1))
    with pytest.raises(InputError, match="norm 2 is not 1"):
        ReferenceStream(t, np.zeros((5, 3)), q).validate()


def test_empty_streams_are_refused() -> None:
    with pytest.raises(InputError, match="empty"):
        ImuStream(np.empty(0), np.empty((0, 3)), np.empty((0, 3))).validate()
    with pytest.raises(InputError, match="empty"):
        FlowStream(np.empty(0), np.empty((0, 2)), np.empty(0), np.empty(0)).validate()


def test_mag_stream_is_checked_for_its_units() -> None:
    t = np.arange(5.0)
    earth = np.tile([20.0, 5.0, -45.0], (5, 1))  # uT
    MagStream(t, earth).validate()
    with pytest.raises(InputError, match="looks like gauss"):
        MagStream(t, earth / 100.0).validate()
    with pytest.raises(InputError, match="looks like milligauss"):
        MagStream(t, earth * 10.0).validate()
    with pytest.raises(InputError, match="looks like nT"):
        MagStream(t, earth * 1000.0).validate()
    b = earth.copy()
    b[2, 1] = np.inf
    with pytest.raises(InputError, match="not finite") as e:
        MagStream(t, b).validate()
    assert "field 'my'" in str(e.value)


def test_mag_and_orientation_travel_with_the_log_and_are_cut_with_it() -> None:
    log = _log()
    t = np.linspace(log.t_start, log.t_end, 11)
    mag = MagStream(t, np.tile([20.0, 5.0, -45.0], (11, 1)))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (11, 1))
    o = OrientationStream(t, q, np.full((11, 3), np.nan))
    both = dataclasses.replace(log, mag=mag, orientation=o).validate()
    later = both.after(t[5])
    assert later.mag is not None and later.orientation is not None
    assert np.array_equal(later.mag.t, t[5:]) and len(later.orientation.quat) == 6
    assert later.mag.origin.row(0) == mag.origin.row(5)
    with pytest.raises(InputError, match="norm 2 is not 1"):
        dataclasses.replace(log, orientation=dataclasses.replace(o, quat=2 * q)).validate()
    with pytest.raises(InputError, match="looks like gauss"):
        dataclasses.replace(log, mag=dataclasses.replace(mag, b=mag.b * 1e-6)).validate()
