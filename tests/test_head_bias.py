"""The gyro's bias learned from the reference's attitude before `initial.time_s` and carried
through the outage that starts there (issue 30 item 4, `estimator.headbias`)."""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import replace

import numpy as np
import pytest

from flowodom import FlowodomWarning, Odometer, run, sim
from flowodom.batch import RunResult
from flowodom.log import Log
from synth import feed

BIAS_Z = math.radians(0.1)  # rad/s: a MEMS gyro's residual offset, added to the simulated
# The gyro's offset unknown (the simulator's log says 0: its own gyro has none of BIAS_Z).
GYRO = (
    "attitude.heading_source=gyro",
    "attitude.roll_pitch_source=gyro",
    "noise.gyro_offset_sigma=nan",
)


@pytest.fixture(scope="module")
def biased() -> tuple[sim.SimResult, Log, float]:
    """The paper's rover, 300 m with no stop after the start's (a stop would average the bias
    itself), its gyro free of turn-on bias and flicker but for a constant BIAS_Z about its z
    axis, and a GPS-INS reference with the attitude (0.1 deg yaw error, Gauss-Markov); the
    outage starts half way."""
    res = sim.simulate(
        "moses-lake-night",
        4,
        {
            "path": {"length_m": 300.0, "stop_every": 0},
            "imu": {"gyro_bias_deg_h": 0.0, "gyro_bias_instability_deg_h": 0.0},
            "reference": {"jumps_per_h": 0.0},
        },
    )
    log = res.log
    gyro = log.imu.gyro + np.array([0.0, 0.0, BIAS_Z])
    log = replace(log, imu=replace(log.imu, gyro=gyro))
    t0 = float(log.imu.t[0] + 0.5 * (log.imu.t[-1] - log.imu.t[0]))
    return res, log, t0


def _run(log: Log, sets: list[str]) -> RunResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        return run(log, sets=sets)


def _heading_error(res: RunResult, truth: sim.Truth) -> np.ndarray:
    """The run's heading minus the truth's at each pose (rad, wrapped)."""
    tr = res.trajectory
    true_yaw = np.unwrap(np.arctan2(*_fwd(truth.quat)))
    d = tr.rpy[:, 2] - np.interp(tr.t, truth.t, true_yaw)
    return np.arctan2(np.sin(d), np.cos(d))


def _fwd(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w, x, y, z = q.T
    return 2 * (x * y + w * z), 1 - 2 * (y * y + z * z)


def test_the_bias_learned_before_an_outage_is_the_simulated_one_and_holds_the_heading(
    biased: tuple[sim.SimResult, Log, float],
) -> None:
    """The carried z bias is the simulated BIAS_Z within 3 of the fit's bound sqrt(2) sigma_att
    / T (the reference's yaw error at the head's two ends over its length) plus the planet's
    vertical rate the run leaves in (no latitude in the run's configuration: the gyro's own
    reading of it, 15 deg/h sin 47.1 deg). Over the outage the heading error of the gyro
    alone then stays under the bias's error times the outage plus 3 sigma of the start's yaw,
    where without the carry it grows by BIAS_Z times the outage (more than 10 times as much);
    the run's yaw sigma covers it; one note says what was carried."""
    res, log, t0 = biased
    truth, p = res.truth, res.params
    sets = [*GYRO, f"initial.time_s={t0}"]
    with_bias = _run(log, sets)
    without = _run(log, [*sets, "attitude.estimate_gyro_bias=false"])
    head = t0 - log.imu.t[0]
    outage = log.imu.t[-1] - t0
    sigma_att = math.radians(p["reference"]["attitude_noise_deg"][2])
    planet = 7.2921e-5 * math.sin(math.radians(p["site"]["latitude_deg"]))
    latitude = with_bias.config["site"]["latitude_deg"]
    left_in = planet if math.isnan(latitude) else 0.0
    bound = 3.0 * math.sqrt(2.0) * sigma_att / head
    carried = with_bias.trajectory.extra["bias_gz"][0]
    assert abs(carried - (BIAS_Z + left_in)) < bound, (carried, BIAS_Z, left_in, bound)
    assert bound < 0.05 * BIAS_Z  # the bound says something
    e_with = np.abs(_heading_error(with_bias, truth))
    e_without = np.abs(_heading_error(without, truth))
    yaw_start = math.radians(max(with_bias.config["reference"]["sigma_yaw_deg"], 0.1))
    assert e_with.max() < bound * outage + 3.0 * (sigma_att + yaw_start), e_with.max()
    assert e_without[-1] > 0.8 * BIAS_Z * outage > 10.0 * e_with.max(), (e_without[-1], e_with)
    yaw_sigma = np.sqrt(with_bias.trajectory.cov_entry("yaw", "yaw"))
    assert np.all(e_with <= 3.0 * yaw_sigma)
    notes = [n for n in with_bias.notes if n.startswith("gyro bias carried")]
    assert len(notes) == 1, with_bias.notes
    assert f"z {math.degrees(carried):+.4f} deg/s" in notes[0]
    # The head's whole length but its last segment's remainder.
    seconds = float(re.search(r"from (\S+) s of the reference's attitude", notes[0])[1])
    assert head - 2.0 < seconds <= head, (seconds, head)
    # The run's own configuration, run again, carries the same bias (the prior is not the
    # posterior: it carried half of it when the leftover sigma took the prior's key).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        again = run(log, with_bias.config)
    assert [n for n in again.notes if n.startswith("gyro bias carried")] == notes
    np.testing.assert_array_equal(again.trajectory.position, with_bias.trajectory.position)


def test_no_reference_attitude_carries_nothing_and_says_so(
    biased: tuple[sim.SimResult, Log, float],
) -> None:
    """A GPS track alone (no attitude): the run starts with no bias, and one note says the
    reference had none to learn it from."""
    _, log, t0 = biased
    assert log.reference is not None
    bare = replace(log, reference=replace(log.reference, quat=None))
    res = _run(bare, [*GYRO, f"initial.time_s={t0}", "initial.attitude=config"])
    assert res.trajectory.extra["bias_gz"][0] == 0.0
    assert any("has no attitude, so no bias is carried" in n for n in res.notes), res.notes


def test_a_run_from_the_start_is_untouched(biased: tuple[sim.SimResult, Log, float]) -> None:
    """Without initial.time_s there is no head: no bias carried, no note."""
    _, log, _ = biased
    res = _run(log.after(log.imu.t[0] + 400.0), list(GYRO))
    assert not any("gyro bias" in n for n in res.notes)
    assert res.trajectory.extra["bias_gz"][0] == 0.0


def test_streaming_from_initial_time_carries_the_same_bias(
    biased: tuple[sim.SimResult, Log, float],
) -> None:
    """Odometer.for_log with initial.time_s learns and carries the bias as the batch run does:
    fed the log's first minute from there, the same poses and bias, and the same note."""
    _, log, t0 = biased
    # Without the log's stationary flags (they hold their value to the next change: none
    # come in the minute, and none is needed with no stop after the start's).
    short = replace(log.before(t0 + 60.0), stationary=None)
    sets = [*GYRO, f"initial.time_s={t0}"]
    batch = _run(short, sets)
    odo = Odometer.for_log(short, sets=sets, history=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlowodomWarning)
        feed(odo, short.after(t0))
    streamed = odo.trajectory()
    assert batch.trajectory.extra["bias_gz"][0] > 0.9 * BIAS_Z
    np.testing.assert_array_equal(streamed.extra["bias_gz"], batch.trajectory.extra["bias_gz"])
    np.testing.assert_allclose(streamed.position, batch.trajectory.position, rtol=0, atol=1e-9)
    assert odo.notes == batch.notes
