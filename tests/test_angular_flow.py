"""The angular-flow sensor model against analytic cases, and check-axes on synthetic data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import Odometer, run
from flowodom.axes import check_axes, mount_rpy_deg, signed_permutations
from flowodom.config import build_config
from flowodom.log import FlowStream, ImuStream, Log
from synth import feed

G = 9.80665
# Only the section 2.1 pipeline: no accelerometer tilt, bias or stationary logic in the way.
PLAIN = [
    "attitude.gravity_tilt=false",
    "attitude.estimate_gyro_bias=false",
    "attitude.remove_planet_rate=false",
    "attitude.clamp_rate_when_stationary=false",
    "motion.model=holonomic",
    "flow.kind=angular",
    "initial.attitude=config",
]
CF_MOUNT = [180.0, 0.0, 180.0]


def _r_bs(rpy: list[float]) -> np.ndarray:
    return Rotation.from_euler("ZYX", rpy[::-1], degrees=True).as_matrix()


def angular_log(
    rate: np.ndarray,
    v_world: np.ndarray,
    height: float,
    mount: list[float],
    rpy0_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
    duration: float = 5.0,
) -> Log:
    """Constant body rate (rad/s) and constant world velocity (m/s) over flat ground at
    `height` (m), seen by an angular flow sensor with mounting `mount` (roll, pitch, yaw deg).
    Flow is the exact model: rates about the sensor axes, range along the optical axis."""
    ti = np.arange(0.0, duration, 0.005)
    tf = np.arange(0.003, duration, 0.01)
    r0 = Rotation.from_euler("ZYX", rpy0_deg[::-1], degrees=True)
    att = r0 * Rotation.from_rotvec(np.outer(tf, rate))  # exact for a constant body rate
    r_bs = _r_bs(mount)
    s = 1.0 if r_bs[2, 2] <= 0 else -1.0
    d_body = s * r_bs[:, 2]
    cos_tilt = -att.apply(d_body)[:, 2]
    rng = height / cos_tilt
    vb = att.inv().apply(v_world)
    rot = np.tile(rate @ r_bs[:, :2], (len(tf), 1))
    trans = np.column_stack([-s * vb @ r_bs[:, 1], s * vb @ r_bs[:, 0]]) / rng[:, None]
    imu = ImuStream(ti, np.tile(rate, (len(ti), 1)), np.tile([0.0, 0.0, G], (len(ti), 1)))
    flow = FlowStream(tf, rot + trans, rng, np.full(len(tf), np.nan), kind="angular")
    return Log(imu, flow).validate()


def _cfg(mount: list[float], rpy0: tuple[float, float, float] = (0, 0, 0), *extra: str):
    return build_config(
        None,
        sets=[
            *PLAIN,
            f"flow.mount_rpy_deg=[{', '.join(map(str, mount))}]",
            f"initial.rpy_deg=[{', '.join(map(str, rpy0))}]",
            *extra,
        ],
    )


def test_pure_rotation_gives_zero_velocity_after_compensation() -> None:
    rate = np.array([0.3, -0.2, 0.1])
    log = angular_log(rate, np.zeros(3), 1.0, CF_MOUNT, duration=2.0)
    tr = run(log, _cfg(CF_MOUNT)).trajectory
    assert np.abs(tr.position).max() < 1e-9
    # Without compensation the same rocking reads as motion: the test can fail.
    raw = run(log, _cfg(CF_MOUNT, (0, 0, 0), "flow.gyro_compensation=false")).trajectory
    assert np.linalg.norm(raw.position[-1]) > 0.3


@pytest.mark.parametrize("mount", [CF_MOUNT, [0.0, 0.0, 0.0], [180.0, 0.0, -90.0]])
def test_translation_at_known_height_gives_rate_times_height(mount: list[float]) -> None:
    v = np.array([0.4, -0.25, 0.0])
    h = 1.2
    log = angular_log(np.zeros(3), v, h, mount)
    # The model: the flow magnitude is |v| / h.
    assert np.allclose(np.linalg.norm(log.flow.v, axis=1), np.linalg.norm(v) / h)
    tr = run(log, _cfg(mount)).trajectory
    span = tr.t[-1] - tr.t[0]
    assert np.allclose(tr.position[-1], v * span, atol=1e-9)
    assert np.allclose(tr.speed, np.linalg.norm(v), atol=1e-12)


def test_tilt_fixed_height_and_projection() -> None:
    """A sensor rolled 12 deg, flying level at 0.5 m/s with a fixed 1.5 m height: the range is
    h / cos(tilt) and the unseen along-axis velocity keeps the motion level."""
    v = np.array([0.5, 0.2, 0.0])
    rpy0 = (12.0, -5.0, 30.0)
    log = angular_log(np.zeros(3), v, 1.5, CF_MOUNT, rpy0)
    cos_tilt = np.cos(np.radians(12.0)) * np.cos(np.radians(5.0))
    assert np.allclose(log.flow.height, 1.5 / cos_tilt)
    fixed = ("flow.height_source=fixed", "flow.fixed_height_m=1.5")
    tr = run(log, _cfg(CF_MOUNT, rpy0, *fixed)).trajectory
    span = tr.t[-1] - tr.t[0]
    assert np.allclose(tr.position[-1], v * span, atol=1e-9)
    assert np.allclose(tr.extra["height"], 1.5 / cos_tilt)
    # The logged range gives the same answer.
    assert np.allclose(run(log, _cfg(CF_MOUNT, rpy0)).trajectory.position[-1], v * span, atol=1e-9)


def test_min_height_drops_samples() -> None:
    log = angular_log(np.zeros(3), np.array([0.3, 0.0, 0.0]), 0.05, CF_MOUNT, duration=1.0)
    assert len(run(log, _cfg(CF_MOUNT, (0, 0, 0), "flow.min_height_m=0.08")).trajectory) == 0
    assert len(run(log, _cfg(CF_MOUNT)).trajectory) == len(log.flow.t)


def test_streaming_equals_batch_for_angular_flow() -> None:
    rate = np.array([0.05, -0.08, 0.2])
    log = angular_log(rate, np.array([0.3, 0.1, 0.0]), 0.8, CF_MOUNT, (3.0, -2.0, 10.0), 2.0)
    cfg = _cfg(CF_MOUNT, (3.0, -2.0, 10.0))
    batch = run(log, cfg).trajectory
    odo = Odometer(cfg, history=None)
    feed(odo, log)
    stream = odo.trajectory()
    assert np.allclose(stream.position, batch.position, atol=1e-9, rtol=0)


@pytest.mark.parametrize("k", range(8))
def test_check_axes_recovers_each_signed_permutation(k: int) -> None:
    r_true = signed_permutations()[k]
    rng = np.random.default_rng(k)
    ti = np.arange(0.0, 20.0, 0.001)
    # Rocking about x and y (a few Hz) over slow drifting translation, like a hovering drone.
    w = np.column_stack(
        [0.4 * np.sin(2 * np.pi * 2.3 * ti), 0.3 * np.sin(2 * np.pi * 3.1 * ti + 1), 0 * ti]
    )
    tf = np.arange(0.0005, 20.0, 0.01)
    wf = np.column_stack([np.interp(tf, ti, w[:, i]) for i in range(3)])
    slow = np.column_stack([0.2 * np.sin(0.3 * tf), 0.2 * np.cos(0.2 * tf)])
    flow = wf @ r_true[:, :2] + slow + rng.normal(0, 0.05, (len(tf), 2))
    log = Log(
        ImuStream(ti, w, np.tile([0.0, 0.0, G], (len(ti), 1))),
        FlowStream(tf, flow, np.ones(len(tf)), np.full(len(tf), np.nan), kind="angular"),
    ).validate()
    rep = check_axes(log)
    assert np.array_equal(rep.best.r_bs, r_true)
    assert rep.best.mount_rpy_deg == mount_rpy_deg(r_true)
    assert rep.margin > 0.5
    assert rep.best.gain == pytest.approx(1.0, abs=0.05)
    assert abs(rep.yaw_offset_deg) < 2.0


def test_check_axes_finds_a_small_yaw_offset() -> None:
    r_true = signed_permutations()[3] @ Rotation.from_euler("z", 7.0, degrees=True).as_matrix()
    ti = np.arange(0.0, 20.0, 0.001)
    w = np.column_stack(
        [0.4 * np.sin(2 * np.pi * 2.3 * ti), 0.3 * np.sin(2 * np.pi * 3.1 * ti + 1), 0 * ti]
    )
    tf = np.arange(0.0005, 20.0, 0.01)
    wf = np.column_stack([np.interp(tf, ti, w[:, i]) for i in range(3)])
    log = Log(
        ImuStream(ti, w, np.tile([0.0, 0.0, G], (len(ti), 1))),
        FlowStream(tf, wf @ r_true[:, :2], np.ones(len(tf)), np.full(len(tf), np.nan), "angular"),
    ).validate()
    rep = check_axes(log)
    assert np.array_equal(rep.best.r_bs, signed_permutations()[3])
    assert rep.yaw_offset_deg == pytest.approx(7.0, abs=0.2)
    refined = _r_bs(list(rep.refined_mount_rpy_deg))
    assert np.allclose(refined, r_true, atol=5e-3)


def test_config_errors_are_caught() -> None:
    from flowodom.errors import ConfigError

    log = angular_log(np.zeros(3), np.array([0.3, 0.0, 0.0]), 1.0, CF_MOUNT, duration=0.5)
    with pytest.raises(ConfigError, match="fixed_height_m > 0"):
        run(log, _cfg(CF_MOUNT, (0, 0, 0), "flow.height_source=fixed"))
    with pytest.raises(ConfigError, match="the log's flow is angular"):
        run(log, _cfg(CF_MOUNT, (0, 0, 0), "flow.kind=metric"))


def test_check_axes_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from flowodom.cli import main as cli
    from flowodom.io import write_log_dir

    r_true = signed_permutations()[5]
    ti = np.arange(0.0, 10.0, 0.002)
    w = np.column_stack([0.4 * np.sin(13 * ti), 0.3 * np.sin(19 * ti + 1), 0 * ti])
    tf = np.arange(0.001, 10.0, 0.01)
    wf = np.column_stack([np.interp(tf, ti, w[:, i]) for i in range(3)])
    log = Log(
        ImuStream(ti, w, np.tile([0.0, 0.0, G], (len(ti), 1))),
        FlowStream(tf, wf @ r_true[:, :2], np.ones(len(tf)), np.full(len(tf), np.nan), "angular"),
        meta={"flow": {"kind": "angular"}},
    ).validate()
    write_log_dir(log, tmp_path / "log")
    assert cli(["check-axes", str(tmp_path / "log")]) == 0
    out = capsys.readouterr().out
    rpy = ", ".join(f"{a:g}" for a in mount_rpy_deg(r_true))
    assert f"best: mount_rpy_deg = [{rpy}]" in out
    assert "the current config does not match" in out
    assert len([ln for ln in out.splitlines() if "sensor x = body" in ln]) == 9  # 8 + verdict
    metric = Log(log.imu, FlowStream(tf, wf[:, :2], np.ones(len(tf)), np.full(len(tf), np.nan)))
    write_log_dir(metric, tmp_path / "metric")
    assert cli(["check-axes", str(tmp_path / "metric")]) == 2


def test_reference_attitude_is_used_for_the_tilt() -> None:
    """With [reference] use_attitude, the tilt and the along-axis velocity use the reference's
    attitude: a wrong integrated start attitude does not matter."""
    from dataclasses import replace

    from flowodom.log import ReferenceStream

    v = np.array([0.5, 0.2, 0.0])
    rpy0 = (12.0, -5.0, 30.0)
    log = angular_log(np.zeros(3), v, 1.5, CF_MOUNT, rpy0)
    tq = Rotation.from_euler("ZYX", rpy0[::-1], degrees=True).as_quat()
    t = np.array([0.0, 5.0])
    ref = ReferenceStream(t, np.outer(t, v), np.tile(tq[[3, 0, 1, 2]], (2, 1)))
    log = replace(log, reference=ref).validate()
    fixed = ("flow.height_source=fixed", "flow.fixed_height_m=1.5", "initial.position=config")
    wrong = _cfg(CF_MOUNT, (0.0, 0.0, 0.0), *fixed)
    span = log.flow.t[-1] - log.flow.t[0]
    assert np.linalg.norm(run(log, wrong).trajectory.position[-1] - v * span) > 0.1
    tr = run(log, _cfg(CF_MOUNT, (0.0, 0.0, 0.0), *fixed, "reference.use_attitude=true")).trajectory
    assert np.allclose(tr.position[-1], v * span, atol=1e-9)
