"""`[reference] use_attitude` and the variant table of `flowodom compare`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flowodom import build_config, run
from flowodom.config import SCHEMA
from flowodom.errors import InputError
from flowodom.evaluate import variants
from flowodom.log import ReferenceStream
from synth import planar_log

SPEED, RATE = 0.3, 0.02


def circle_reference(t: np.ndarray) -> ReferenceStream:
    yaw = RATE * t
    pos = np.column_stack(
        [SPEED / RATE * np.sin(yaw), SPEED / RATE * (1 - np.cos(yaw)), np.zeros(len(t))]
    )
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()[:, [3, 0, 1, 2]]
    return ReferenceStream(t, pos, q)


def biased_log():
    """A circle driven with a gyro that reads 0.5 deg/s too much about z."""
    log = planar_log(duration=120.0, speed=SPEED, yaw_rate=RATE, flow_offset=0.0)
    gyro = log.imu.gyro.copy()
    gyro[:, 2] += np.radians(0.5)
    imu = dataclasses.replace(log.imu, gyro=gyro)
    return dataclasses.replace(log, imu=imu, reference=circle_reference(np.arange(0, 121.0, 0.05)))


def test_reference_attitude_replaces_the_integrated_one() -> None:
    log = biased_log()
    base = build_config(log.meta, sets=["attitude.estimate_gyro_bias=false"])
    integrated = run(log, base).trajectory
    ins = run(
        log,
        build_config(
            log.meta, sets=["attitude.estimate_gyro_bias=false", "reference.use_attitude=true"]
        ),
    ).trajectory
    truth = circle_reference(ins.t)
    yaw_err = np.angle(np.exp(1j * (ins.yaw - RATE * ins.t)))
    assert np.max(np.abs(yaw_err)) < 1e-9  # the reference's (exact) yaw at every flow time
    assert np.max(np.linalg.norm(ins.position - truth.position, axis=1)) < 2e-3
    # The integrated run drifts by the bias: 0.5 deg/s for 120 s = 60 deg of heading.
    drift = np.angle(np.exp(1j * (integrated.yaw[-1] - RATE * integrated.t[-1])))
    assert abs(np.degrees(drift) - 60.0) < 1.0
    assert np.linalg.norm(integrated.position[-1] - truth.position[-1]) > 5.0


def test_reference_attitude_needs_a_reference_attitude() -> None:
    log = dataclasses.replace(biased_log(), reference=None)
    with pytest.raises(InputError, match="use_attitude"):
        run(log, build_config(log.meta, sets=["reference.use_attitude=true"]))


def test_variants_follow_the_schema_and_the_log() -> None:
    log = biased_log()
    cfg = build_config(log.meta)
    offered, why = variants.offered(log, cfg)
    names = [v.name for v in offered]
    assert names[0] == "full"
    assert "ins-attitude" in names
    assert "wheels" not in names and why["wheels"] == "the log has no wheel odometry"
    assert set(names) | set(why) == set(variants.names())
    for v in offered:
        for section, keys in v.overrides.items():
            for key, value in keys.items():
                assert key in SCHEMA[section][1]
                assert cfg[section][key] != value  # every variant changes something
        applied = variants.apply(cfg, v)
        assert all(applied[s][k] == val for s, kv in v.overrides.items() for k, val in kv.items())
    no_ref = dataclasses.replace(log, reference=None)
    assert variants.offered(no_ref, cfg)[1]["ins-attitude"] == "the log has no reference"


def test_scale_online_learns_against_the_reference_without_wheels() -> None:
    """A log without wheels but with a reference (a flyer with GPS): `compare` runs
    scale-online with `[online] source = reference`; without either it says why not."""
    log = biased_log()
    assert log.wheels is None and log.reference is not None
    cfg = build_config(log.meta, sets=["speed.scale=none"])
    offered, why = variants.offered(log, cfg)
    online = next(v for v in offered if v.name == "scale-online")
    assert online.overrides == {"speed": {"scale": "online"}, "online": {"source": "reference"}}
    assert online.doc.endswith("against the reference")
    bare = dataclasses.replace(log, reference=None)
    assert "no wheel odometry and no reference" in variants.offered(bare, cfg)[1]["scale-online"]
