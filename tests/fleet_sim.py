"""Simulated logs whose covariance is right, for the fleet tests."""

from __future__ import annotations

from pathlib import Path

from flowodom.sim import simulate, write_sim

# A drive whose only errors are white flow noise and gyro angle random walk, started on an
# almost exact reference, so the honest densities the simulator declares are the truth.
WHITE = {
    "path.length_m": 60.0,
    "path.leg_min_m": 4.0,
    "path.leg_max_m": 10.0,
    "path.stop_every": 0,
    "path.start_stop_s": 3.0,
    "path.end_stop_s": 2.0,
    "flow.day_curve": [1.0, 0.0, 0.0],
    "flow.night_curve": [1.0, 0.0, 0.0],
    "surface.sand.scale": 1.0,
    "flow.scale_wander": 0.0,
    "flow.bias_mps": 0.0,
    "flow.noise_mps": 0.05,
    "flow.mount_error_deg": [0.0, 0.0, 0.0],
    "imu.gyro_arw_deg_sqrt_h": 1.0,
    "imu.gyro_bias_instability_deg_h": 0.0,
    "imu.gyro_scale_ppm": 0.0,
    "imu.gyro_bias_deg_h": 0.0,
    "reference.noise_m": 0.005,
    "reference.noise_up_m": 0.005,
    "reference.white_m": 0.001,
    "reference.jumps_per_h": 0.0,
    "reference.attitude_noise_deg": [0.01, 0.01, 0.01],
}
# The estimator for it: no scale to learn, the flow's 2-D vector (no |v| bias from lateral
# noise), the start as exact as the reference, no bias from a 3 s stop.
ESTIMATOR = [
    "speed.scale=none",
    "speed.uncalibrated_sigma=0",
    "motion.model=holonomic",
    "initial.sigma_yaw_deg=0.01",
    "initial.sigma_xyz_m=0.005",
    "attitude.estimate_gyro_bias=false",
]


def write_logs(root: Path, seeds: range, length_m: float) -> list[str]:
    out = []
    for s in seeds:
        d = root / f"log{s}"
        write_sim(simulate("moses-lake-night", s, {**WHITE, "path.length_m": length_m}), d)
        out.append(str(d))
    return out
