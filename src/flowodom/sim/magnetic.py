"""The simulated rover's magnetometer and AHRS, driven by its true `Motion`.

The magnetometer sees the site's field (`geomag`, the same model the estimator uses) turned
into the body, distorted by the vehicle's iron (m = A b + h), plus the field its motors make
(proportional to their current: the commanded speed and turn rate), the anomalies of steel
beside the path (spans of a fixed world-frame offset), white noise, and its own mounting. The
AHRS reports the true attitude with its own slow (Gauss-Markov) and white errors, and the
1-sigma it claims; its yaw is referenced to magnetic north when `ahrs.north = magnetic`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..geomag import Field, field_at, parse_date
from ..log import MagStream, OrientationStream
from .params import Params
from .sensors import _every, gauss_markov
from .vehicle import Motion

Array = NDArray[np.float64]


@dataclass(frozen=True)
class MagTruth:
    """What the magnetometer's samples were made of: the site's `field`, the iron
    (`hard_iron_uT`, `soft_iron` A: m = A b + h, in the sensor's frame), the sensor's
    `mount` (sensor to body), and per sample the disturbance (uT, sensor frame) and whether
    steel was near (`near_steel`)."""

    field: Field
    hard_iron_uT: Array
    soft_iron: Array
    mount: Array
    disturbance_uT: Array
    near_steel: NDArray[np.bool_]


def site_field(p: Params) -> Field:
    """The simulated site's field: IGRF-14 at `site` latitude, longitude and date."""
    s = p["site"]
    return field_at(s["latitude_deg"], s["longitude_deg"], 0.0, parse_date(s["date"]))


def soft_iron(m: Params) -> Array:
    """`mag.soft_iron_diag` and `mag.soft_iron_offdiag` (xy, xz, yz) as the symmetric A."""
    d, (xy, xz, yz) = m["soft_iron_diag"], m["soft_iron_offdiag"]
    return np.array([[d[0], xy, xz], [xy, d[1], yz], [xz, yz, d[2]]], dtype=np.float64)


def magnetometer(m: Motion, p: Params, rng: np.random.Generator) -> tuple[MagStream, MagTruth]:
    """Raw magnetometer samples (uT, the sensor's own frame as the reader delivers it)."""
    c = p["mag"]
    i = _every(m, c["rate_hz"], "mag.rate_hz", p)
    field = site_field(p)
    mount = Rotation.from_euler("ZYX", np.radians(c["mount_rpy_deg"][::-1])).as_matrix()
    b_body = np.einsum("nji,j->ni", m.rot[i], field.enu_uT())
    # Motor current grows with the commanded speed and turn rate (a turn in place skids).
    current = np.abs(m.speed_cmd[i]) / max(p["path"]["speed_mps"], 1e-9)
    current += np.abs(m.yaw_rate_cmd[i]) / math.radians(max(p["path"]["turn_rate_dps"], 1e-9))
    motors = current[:, None] * np.asarray(c["motor_uT"], dtype=np.float64)
    steel = np.zeros((len(i), 3))
    near = np.zeros(len(i), dtype=bool)
    t = m.t[i]
    k = rng.poisson(c["steel_per_h"] * (t[-1] - t[0]) / 3600.0)
    for t0 in rng.uniform(t[0], t[-1], k):
        span = (t >= t0) & (t < t0 + c["steel_s"] * rng.uniform(0.5, 1.5))
        offset = c["steel_uT"] * rng.standard_normal(3) / math.sqrt(3.0)
        steel[span] = np.einsum("nji,j->ni", m.rot[i][span], offset)
        near |= span
    disturbance = motors + steel
    sensor = (b_body + disturbance) @ mount  # body -> sensor: mount^T b
    a = soft_iron(c)
    h = np.asarray(c["hard_iron_uT"], dtype=np.float64)
    raw = sensor @ a.T + h + rng.standard_normal(sensor.shape) * c["noise_uT"]
    truth = MagTruth(field, h, a, mount, disturbance @ mount, near)
    return MagStream(t, raw), truth


def ahrs(
    m: Motion, p: Params, declination_rad: float, rng: np.random.Generator
) -> OrientationStream:
    """The AHRS's attitude (body to ENU, qw first): the truth with Gauss-Markov (`bias_deg`,
    `tau_s`) and white (`noise_deg`) roll, pitch, yaw errors, turned by the declination when
    its north is magnetic; `sigma` the 1-sigma it reports (rad)."""
    c = p["ahrs"]
    i = _every(m, c["rate_hz"], "ahrs.rate_hz", p)
    n = len(i)
    slow = gauss_markov(n, 1.0 / c["rate_hz"], np.radians(c["bias_deg"]), c["tau_s"], rng, 3)
    err = slow + rng.standard_normal((n, 3)) * np.radians(c["noise_deg"])
    if c["north"] == "magnetic":
        # Yaw from magnetic north: a body facing magnetic north (true azimuth D) reads north.
        err[:, 2] += declination_rad
    rot = Rotation.from_rotvec(err[:, 2:3] * np.array([0.0, 0.0, 1.0]))
    rot = rot * Rotation.from_quat(m.quat[i][:, [1, 2, 3, 0]])
    rot = rot * Rotation.from_rotvec(np.column_stack([err[:, :2], np.zeros(n)]))
    q = rot.as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
    claimed = np.radians(np.hypot(c["bias_deg"], c["noise_deg"]))
    return OrientationStream(m.t[i], q, np.tile(claimed, (n, 1)))
