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
from flowodom.config import for_log
from flowodom.estimator import headbias
from flowodom.log import Log
from flowodom.quat import rpy_from_quat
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


def test_a_track_too_noisy_for_its_course_carries_nothing_and_says_so(
    biased: tuple[sim.SimResult, Log, float],
) -> None:
    """A GPS track alone (no attitude) of 0.15 m noise under a rover at 0.3 m/s: a 2 s chord's
    course is good to sqrt(2) 0.15 / 0.6 m = 20 deg, beyond MAX_COURSE_SIGMA, so the run starts
    with no bias, and one note says why."""
    _, log, t0 = biased
    assert log.reference is not None
    bare = replace(log, reference=replace(log.reference, quat=None))
    res = _run(bare, [*GYRO, f"initial.time_s={t0}", "initial.attitude=config"])
    assert res.trajectory.extra["bias_gz"][0] == 0.0
    assert any("chords of the reference's course (no attitude" in n for n in res.notes), res.notes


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
    _assert_streaming_carries_the_batch_bias(log, t0, [*GYRO, f"initial.time_s={t0}"])


def _assert_streaming_carries_the_batch_bias(log: Log, t0: float, sets: list[str]) -> None:
    """The log's first minute from t0 fed to Odometer.for_log: the batch run's bias (most of
    BIAS_Z), poses and notes."""
    # Without the log's stationary flags (they hold their value to the next change: none
    # come in the minute, and none is needed with no stop after the start's).
    short = replace(log.before(t0 + 60.0), stationary=None)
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


def _driven(reverse: float) -> tuple[sim.SimResult, Log, float]:
    """The rover at 1 m/s, 600 m of legs (half of them arcs, `reverse` of them backwards)
    between turns in place, no stop after the start's; its gyro with BIAS_Z alone; a GPS track
    without attitude (0.05 m Gauss-Markov and 0.02 m white noise: sigma_xy 0.054 m); the
    outage half way."""
    path = {"length_m": 600.0, "stop_every": 0, "speed_mps": 1.0, "arc_fraction": 0.5}
    res = sim.simulate(
        "moses-lake-night",
        4,
        {
            "path": {**path, "reverse_fraction": reverse},
            "imu": {"gyro_bias_deg_h": 0.0, "gyro_bias_instability_deg_h": 0.0},
            "reference": {"jumps_per_h": 0.0, "noise_m": 0.05, "white_m": 0.02},
        },
    )
    log = res.log
    assert log.reference is not None
    gyro = log.imu.gyro + np.array([0.0, 0.0, BIAS_Z])
    log = replace(log, imu=replace(log.imu, gyro=gyro), reference=replace(log.reference, quat=None))
    t0 = float(log.imu.t[0] + 0.5 * (log.imu.t[-1] - log.imu.t[0]))
    return res, log, t0


@pytest.fixture(scope="module")
def driven() -> tuple[sim.SimResult, Log, float]:
    return _driven(0.0)


def _course_sets(res: sim.SimResult, t0: float) -> list[str]:
    """Started at t0 on the true attitude (what the run's heading does after it is the
    bias's), roll and pitch held by gravity, the heading the gyro's."""
    k = int(np.searchsorted(res.truth.t, t0))
    roll, pitch, yaw = np.degrees(rpy_from_quat(res.truth.quat[k : k + 1])[0])
    return [
        "attitude.heading_source=gyro",
        "attitude.roll_pitch_source=gravity",
        "noise.gyro_offset_sigma=nan",
        f"initial.time_s={t0}",
        "initial.attitude=config",
        f"initial.rpy_deg=[{roll}, {pitch}, {yaw}]",
    ]


def _course_fit(res: RunResult, log: Log, t0: float) -> tuple[float, headbias.HeadBias]:
    """The z bias the run carried and the course's fit it weighed (`learn_course` over the
    head), checked against the run's one note of it."""
    fit = headbias.learn_course(res.config, log.before(t0))
    assert fit is not None and fit.axis is not None
    notes = [n for n in res.notes if n.startswith("gyro bias carried")]
    assert len(notes) == 1, res.notes
    assert f"from {fit.seconds:.0f} s of the reference's course" in notes[0], notes[0]
    assert f"the fit's 1-sigma {math.degrees(fit.sigma[2]):.2g} deg/s" in notes[0], notes[0]
    assert f"{fit.reversing_s:.0f} s of it reversing" in notes[0], notes[0]
    return float(res.trajectory.extra["bias_gz"][0]), fit


def _truth_z(res: RunResult, p: dict) -> float:
    """The z bias the run should learn: BIAS_Z, and the planet's vertical rate when the run's
    configuration has no latitude to remove it."""
    planet = 7.2921e-5 * math.sin(math.radians(p["site"]["latitude_deg"]))
    return BIAS_Z + (planet if math.isnan(res.config["site"]["latitude_deg"]) else 0.0)


def test_the_bias_learned_from_a_gps_course_is_the_simulated_one_and_holds_the_heading(
    driven: tuple[sim.SimResult, Log, float],
) -> None:
    """A ground vehicle with a GPS track alone: the z bias carried from the course is BIAS_Z
    within 3 of the fit's sigma (which says something: under a tenth of it); over the outage
    the final heading error is under 3 sigma of the bias times the outage plus 3 of the start's
    yaw sigma, where without the carry it grows by BIAS_Z times the outage (more than 5 times
    as much), and the final position error is smaller too; x and y carry (nearly) nothing, the
    note says the course's seconds and sigma, and the heading's process noise is the fit's."""
    res, log, t0 = driven
    truth = res.truth
    sets = _course_sets(res, t0)
    with_bias = _run(log, sets)
    without = _run(log, [*sets, "attitude.estimate_gyro_bias=false"])
    carried, fit = _course_fit(with_bias, log, t0)
    sigma, seconds = fit.sigma[2], fit.seconds
    true_z = _truth_z(with_bias, res.params)
    assert abs(carried - true_z) < 3.0 * sigma, (carried, true_z, sigma)
    assert sigma < 0.1 * BIAS_Z
    # About the heading's axis alone: the others' sigma the prior's (none seen).
    assert np.isinf(fit.sigma[:2]).all() and abs(fit.axis[2]) > 0.999
    extra = with_bias.trajectory.extra
    assert abs(extra["bias_gx"][0]) < 0.02 * BIAS_Z and abs(extra["bias_gy"][0]) < 0.02 * BIAS_Z
    head, outage = t0 - log.imu.t[0], log.imu.t[-1] - t0
    assert 0.5 * head < seconds <= head, (seconds, head)
    carried_sigma = with_bias.config["noise"]["gyro_offset_carried_sigma"]
    assert carried_sigma <= sigma

    def final_error(r: RunResult) -> float:
        tr = r.trajectory
        at = [np.interp(tr.t[-1], truth.t, truth.position[:, i]) for i in (0, 1)]
        return float(np.hypot(*(tr.position[-1, :2] - at)))

    e_with = _heading_error(with_bias, truth)[-1]
    e_without = _heading_error(without, truth)[-1]
    yaw_start = math.radians(with_bias.config["initial"]["sigma_yaw_deg"])
    assert abs(e_with) < 3.0 * (sigma * outage + yaw_start), (e_with, sigma * outage)
    assert abs(e_without) > 0.8 * BIAS_Z * outage > 5.0 * abs(e_with), (e_without, e_with)

    assert final_error(with_bias) < 0.2 * final_error(without), (
        final_error(with_bias),
        final_error(without),
    )
    # The bias's error left is one constant for the whole run: carried as a Gauss-Markov
    # error decorrelating in 30 s the yaw sigma was 1.8 deg at the end against 4.4 deg of
    # error; with the correlation half the run's length the yaw's variance at the end holds
    # the constant error of the carried sigma over the whole run (but for its stops, where
    # the clamped rate turns nothing: 0.96 of it here, and 0.074 before).
    yaw_var = with_bias.trajectory.cov_entry("yaw", "yaw")
    assert yaw_var[-1] > 0.8 * (carried_sigma * (with_bias.trajectory.t[-1] - t0)) ** 2
    assert np.all(np.abs(_heading_error(with_bias, truth)) <= 3.0 * np.sqrt(yaw_var))


def test_a_turn_made_while_the_imu_was_silent_does_not_enter_the_course_fit(
    driven: tuple[sim.SimResult, Log, float],
) -> None:
    """The IMU silent for 20 s over a turn of the head (a logger's hiccup): the chords on
    either side are each good, but the gyro's heading bridges the gap with one step, so a pair
    across it held the whole turn (an 80 deg one took a 0.1 deg/s bias to 0.009, its sigma 18
    times larger). Pairs across an IMU gap are left out, and the gate is in angle, not rate
    (which let a pair far apart through with any error): the bias is the same within 3 sigma,
    its sigma 1.5 times that without the gap (the chain is cut in two; 5.6 times before)."""
    res, log, t0 = driven
    truth = res.truth
    yaw = np.unwrap(np.arctan2(*_fwd(truth.quat)))
    # The 20 s of the head in which the rover turned most.
    t = truth.t[(truth.t > log.imu.t[0] + 60.0) & (truth.t < t0 - 80.0)]
    turned = np.abs(np.interp(t + 20.0, truth.t, yaw) - np.interp(t, truth.t, yaw))
    a = float(t[int(np.argmax(turned))])
    assert turned.max() > math.radians(60.0)
    keep = (log.imu.t < a) | (log.imu.t >= a + 20.0)
    imu = log.imu
    silent = replace(
        log, imu=replace(imu, t=imu.t[keep], gyro=imu.gyro[keep], accel=imu.accel[keep])
    )
    ran = _run(log, _course_sets(res, t0))
    whole = headbias.learn_course(ran.config, log.before(t0))
    gap = headbias.learn_course(ran.config, silent.before(t0))
    assert whole is not None and gap is not None
    true_z = _truth_z(ran, res.params)
    z = float(gap.bias @ gap.axis)
    assert abs(z - true_z) < 3.0 * gap.sigma[2], (z, true_z, gap.sigma[2])
    assert gap.sigma[2] < 2.0 * whole.sigma[2], (gap.sigma[2], whole.sigma[2])


def test_a_reversing_vehicle_s_course_is_turned_by_pi(
    driven: tuple[sim.SimResult, Log, float],
) -> None:
    """A third of the legs driven backwards (their course pi off the heading): the chords found
    reversing are no more than the seconds the truth drove backwards in the head at
    MIN_SPEED or more, and most of them (the rest fail the turn and speed checks); the bias is
    BIAS_Z within 3 of the fit's sigma. The forward drive has none reversing."""
    forward = headbias.learn_course(for_log(driven[1]), driven[1].before(driven[2]))
    assert forward is not None and forward.reversing_s == 0.0
    res, log, t0 = _driven(0.3)
    out = _run(log, _course_sets(res, t0))
    carried, fit = _course_fit(out, log, t0)
    true_z = _truth_z(out, res.params)
    assert abs(carried - true_z) < 3.0 * fit.sigma[2], (carried, true_z, fit.sigma)
    tr = res.truth
    head = tr.t < t0
    backwards = float((tr.speed[head] < -headbias.MIN_SPEED).sum() * np.median(np.diff(tr.t)))
    assert 0.6 * backwards < fit.reversing_s <= backwards + headbias.COURSE_SEGMENT_S, (
        fit.reversing_s,
        backwards,
    )


def test_a_holonomic_vehicle_s_course_carries_nothing(
    driven: tuple[sim.SimResult, Log, float],
) -> None:
    """motion.model = holonomic (a quadrotor need not fly where it points): its course is not
    its heading, so nothing is carried and the note says why."""
    res, log, t0 = driven
    out = _run(log, [*_course_sets(res, t0), "motion.model=holonomic"])
    assert out.trajectory.extra["bias_gz"][0] == 0.0
    assert any("a holonomic vehicle's course is not its heading" in n for n in out.notes)
    assert math.isnan(out.config["noise"]["gyro_offset_carried_sigma"])


def test_streaming_from_initial_time_carries_the_course_s_bias(
    driven: tuple[sim.SimResult, Log, float],
) -> None:
    """Odometer.for_log carries the course's bias as the batch run does: the log's first
    minute from initial.time_s, the same poses, bias and notes."""
    res, log, t0 = driven
    _assert_streaming_carries_the_batch_bias(log, t0, _course_sets(res, t0))
