"""A simulated Scarab-like rover with its sensors: the project's stand-in for the paper's data.

`simulate(preset, seed, overrides)` returns a `SimResult`: a validated `Log` (IMU, optical flow,
wheels, stationary flag, GPS-INS reference, meta.toml settings) and the `Truth` at the IMU rate.
`simulate_runs` does the same for presets made of several logs (`calibration-heights`: one log
per straight run). `write_sim` writes log directories plus `truth.csv` (and `runs.csv` for
several runs). The simulator is deterministic per seed; see docs/simulator.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..calibration.curves import Calibration
from ..config import build_config
from ..errors import ConfigError, InputError
from ..io import write_log_dir
from ..io.tables import read_table, write_table
from ..log import Log
from ..quat import rpy_from_quat
from . import magnetic, sensors
from .magnetic import MagTruth
from .params import (
    IDEAL,
    PRESETS,
    Params,
    leaves,
    parameter_table,
    parse_set,
    preset_names,
    resolve,
)
from .sensors import flow_scale, gauss_markov, gm_allan_var, imu_errors
from .terrain import Terrain
from .vehicle import Motion, Plan, motion, plan_drive, plan_straight

Array = NDArray[np.float64]

__all__ = [
    "IDEAL",
    "PRESETS",
    "SimResult",
    "Truth",
    "flow_scale",
    "gauss_markov",
    "gm_allan_var",
    "imu_errors",
    "manual_calibration",
    "output_dir",
    "parameter_table",
    "parse_set",
    "preset_names",
    "read_truth",
    "resolve",
    "simulate",
    "simulate_runs",
    "write_sim",
]

TRUTH_TEXT = ("surface", "lighting")


@dataclass(frozen=True)
class Truth:
    """The true state at every IMU sample. Body frame x forward, y left, z up; world ENU."""

    t: Array
    position: Array  # (N, 3) m, body origin
    quat: Array  # (N, 4) qw qx qy qz, body to world
    vel_body: Array  # (N, 3) m/s
    omega_body: Array  # (N, 3) rad/s
    speed: Array  # (N,) signed forward speed (m/s)
    body_height: Array  # (N,) m
    sensor_height: Array  # (N,) flow sensor to ground along its axis (m)
    surface: NDArray[np.int64]  # (N,) index into `surfaces`
    surfaces: tuple[str, ...]
    lighting: str
    flow_scale: Array  # (N,) true scale s of eq. 8
    slip: NDArray[np.bool_]  # (N,) wheels slipping or skidding (truth label)
    slip_ratio: Array  # (N,) mean longitudinal slip ratio
    stationary: NDArray[np.bool_]  # (N,) parked (neither driving nor turning)

    def columns(self, every: int = 1) -> dict[str, Any]:
        """truth.csv columns, every `every`-th sample."""
        s = slice(None, None, every)
        cols: dict[str, Any] = {"t": self.t[s]}
        for i, n in enumerate("xyz"):
            cols[n] = self.position[s, i]
        for i, n in enumerate(("qw", "qx", "qy", "qz")):
            cols[n] = self.quat[s, i]
        cols["speed"] = self.speed[s]
        cols["body_height"] = self.body_height[s]
        cols["sensor_height"] = self.sensor_height[s]
        cols["surface"] = np.array(self.surfaces, dtype=object)[self.surface[s]]
        cols["lighting"] = np.full(len(cols["t"]), self.lighting, dtype=object)
        cols["flow_scale"] = self.flow_scale[s]
        cols["slip"] = self.slip[s].astype(np.int8)
        cols["slip_ratio"] = self.slip_ratio[s]
        cols["stationary"] = self.stationary[s].astype(np.int8)
        for i, n in enumerate(("vx", "vy", "vz")):
            cols[n] = self.vel_body[s, i]
        for i, n in enumerate(("wx", "wy", "wz")):
            cols[n] = self.omega_body[s, i]
        return cols

    @property
    def distance(self) -> float:
        """Distance travelled by the body origin (m)."""
        return float(np.sum(np.linalg.norm(np.diff(self.position, axis=0), axis=1)))


@dataclass(frozen=True)
class SimResult:
    """One simulated log with its truth. `info` summarises it (distance, heights, lighting,
    the true mean flow scale while driving, ...); `params` is the full resolved parameter tree."""

    name: str
    log: Log
    truth: Truth
    params: Params
    info: dict[str, Any] = field(default_factory=dict)
    terrain: Terrain | None = None
    mag: MagTruth | None = None  # what the magnetometer's samples were made of


def _check(p: Params, preset: str | None, over: Mapping[str, Any], where: str) -> None:
    """What the parameters cannot make together, named by where the first key was set: the
    overrides (`where`: `--set` on the command line) or the preset."""
    given = set(dict(leaves(over)))

    def error(message: str, *keys: str) -> ConfigError:
        by = where if given.intersection(keys) else f"preset {preset or 'default'}"
        return ConfigError(by, message, key=keys[0])

    if p["kind"] == "drive" and not math.isfinite(p["path"]["length_m"]) and p["duration_s"] <= 0:
        message = "path.length_m = inf needs duration_s > 0 (the drive would not end)"
        raise error(message, "path.length_m", "duration_s")
    if not 0.0 < p["scale"] < math.inf:
        raise error(f"scale must be a finite number > 0, got {p['scale']}", "scale")
    for key in ("imu", "flow", "wheels", "reference", "truth", "mag", "ahrs"):
        rate = p[key]["rate_hz"]
        if rate <= 0.0:
            raise error(f"{key}.rate_hz must be > 0", f"{key}.rate_hz")
        k = p["imu"]["rate_hz"] / rate
        if key not in ("imu", "mag", "ahrs") and abs(k - round(k)) > 1e-9:
            message = (
                f"{key}.rate_hz = {rate:g} Hz must divide imu.rate_hz = {p['imu']['rate_hz']:g} Hz"
            )
            raise error(message, f"{key}.rate_hz", "imu.rate_hz")
    if (p["mag"]["enabled"] or p["ahrs"]["north"] == "magnetic") and p["site"]["planet"] != "earth":
        message = "mag.enabled and ahrs.north = magnetic need site.planet = earth (IGRF)"
        raise error(message, "mag.enabled", "ahrs.north", "site.planet")
    for key in ("hard_iron_uT", "soft_iron_diag", "soft_iron_offdiag", "motor_uT"):
        if len(p["mag"][key]) != 3:
            raise error(f"mag.{key} needs 3 values, got {len(p['mag'][key])}", f"mag.{key}")


def _meta(
    p: Params,
    m: Motion,
    lighting: str,
    has_reference: bool,
    speed_density: float,
    gyro_density: float,
    rng: np.random.Generator,
) -> dict[str, Any]:
    """meta.toml: the platform (mounting, site, honest noise densities, lighting condition),
    the reference's own error, and where dead reckoning starts."""
    meta: dict[str, Any] = {
        "flow": {
            "kind": "metric",
            "mount_rpy_deg": list(p["flow"]["mount_rpy_deg"]),
            "lever_arm_m": list(p["flow"]["lever_arm_m"]),
            "min_quality": p["flow"]["min_quality"],
        },
        "site": {"planet": p["site"]["planet"], "latitude_deg": p["site"]["latitude_deg"]},
        # The density already carries the turn-on bias where the drive never stops.
        "noise": {
            "speed_density": speed_density,
            "gyro_density": gyro_density,
            "gyro_offset_sigma": 0.0,
        },
        "speed": {"condition": lighting},  # which calibration curve applies
    }
    if p["site"]["planet"] == "earth":
        meta["site"].update(longitude_deg=p["site"]["longitude_deg"], date=p["site"]["date"])
    if p["mag"]["enabled"]:
        meta["mag"] = {"mount_rpy_deg": list(p["mag"]["mount_rpy_deg"])}
    if p["site"]["planet"] == "custom":
        meta["site"]["rotation_rate"] = p["site"]["rotation_rate"]
        meta["site"]["gravity"] = p["site"]["gravity"]
    if has_reference:
        r = p["reference"]
        sigma_xy = math.hypot(r["noise_m"], r["white_m"])
        sigma_z = math.hypot(r["noise_up_m"], r["white_m"])
        meta["reference"] = {
            "sigma_xy_m": sigma_xy,
            "sigma_z_m": sigma_z,
            "sigma_yaw_deg": r["attitude_noise_deg"][2],
        }
        # Dead reckoning starts at the reference's first fix, which carries the same error.
        meta["initial"] = {"sigma_xyz_m": max(sigma_xy, sigma_z)}
    else:
        # The start position is the map origin; the heading comes with an error (star tracker).
        yaw0 = math.degrees(float(rpy_from_quat(m.quat[:1])[0, 2]))
        sigma = p["initial_heading_sigma_deg"]
        meta["initial"] = {
            "position": "config",
            "xyz_m": m.position[0].tolist(),
            "rpy_deg": [0.0, 0.0, yaw0 + sigma * float(rng.standard_normal())],
            "sigma_yaw_deg": sigma,
        }
    return meta


def _one(
    name: str, plan: Plan, p: Params, lighting: str, seeds: np.random.SeedSequence
) -> SimResult:
    # Children keep their index: the streams added later (7, 8) leave the others' draws alone.
    rngs = [np.random.default_rng(s) for s in seeds.spawn(7)]
    m: Motion = motion(plan, p, p["imu"]["rate_hz"], rngs[0])
    imu, _ = sensors.imu(m, p, rngs[1])
    flow, ft = sensors.flow(m, p, lighting, rngs[2])
    wheels, wt = sensors.wheels(m, p, rngs[3])
    ref = sensors.reference(m, p, rngs[4]) if p["reference"]["enabled"] else None
    speed_density, gyro_density = sensors.honest_densities(m, p)
    meta = _meta(p, m, lighting, ref is not None, speed_density, gyro_density, rngs[4])
    build_config(meta, meta_source=f"simulator meta of {name}")  # keys must exist in SCHEMA
    mag, mag_truth = magnetic.magnetometer(m, p, rngs[5]) if p["mag"]["enabled"] else (None, None)
    orientation = None
    if p["ahrs"]["enabled"]:
        north = p["ahrs"]["north"] == "magnetic"
        declination = magnetic.site_field(p).declination_rad if north else 0.0
        orientation = magnetic.ahrs(m, p, declination, rngs[6])
    stationary = sensors.stationary(m, p)
    log = Log(
        imu, flow, wheels, stationary, ref, meta, f"<sim {name}>", orientation, mag
    ).validate()
    truth = Truth(
        t=m.t,
        position=m.position,
        quat=m.quat,
        vel_body=m.vel_body,
        omega_body=m.omega_body,
        speed=m.vel_body[:, 0],
        body_height=m.body_height,
        sensor_height=ft.sensor_height,
        surface=m.surface,
        surfaces=m.surfaces,
        lighting=lighting,
        flow_scale=ft.scale,
        slip=wt.slip,
        slip_ratio=wt.slip_ratio,
        stationary=m.parked,
    )
    driving = m.speed_cmd != 0.0
    info = {
        "name": name,
        "lighting": lighting,
        "surfaces": " ".join(dict.fromkeys(m.surfaces[i] for i in np.unique(m.surface))),
        "duration_s": float(m.t[-1] - m.t[0]),
        "distance_m": truth.distance,
        "driving_s": float(np.count_nonzero(driving)) / p["imu"]["rate_hz"],
        "body_height_m": float(np.mean(m.body_height[driving])) if driving.any() else math.nan,
        "sensor_height_m": float(np.mean(ft.sensor_height[driving])) if driving.any() else math.nan,
        "scale_true": float(np.mean(ft.scale[driving])) if driving.any() else math.nan,
        "speed_density": speed_density,
        "gyro_density": gyro_density,
    }
    return SimResult(name, log, truth, p, info, m.terrain, mag_truth)


def simulate_runs(
    preset: str | None,
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    scale: float | None = None,
    where: str = "simulator parameter",
) -> list[SimResult]:
    """Every log of a preset (one for a drive, one per run for `calibration-heights`).

    `overrides`: dotted parameter names (or nested tables) to values, e.g.
    {"imu.grade": "mems", "duration_s": 600}; `scale` shortens the preset (tests); `where`
    names the overrides in errors (the command line's `--set`).
    """
    over = dict(overrides or {})
    if scale is not None:
        over["scale"] = scale
    p = resolve(preset, over, where)
    _check(p, preset, over, where)
    name = preset or "default"
    root = np.random.SeedSequence(seed)
    if p["kind"] == "drive":
        plan_seed, sensor_seed = root.spawn(2)
        plan = plan_drive(p, np.random.default_rng(plan_seed))
        return [_one(name, plan, p, p["lighting"], sensor_seed)]
    c = p["calibration"]
    runs = [
        (light, h, k)
        for light in c["lightings"]
        for h in c["heights_m"]
        for k in range(int(c["repeats"]))
    ]
    out = []
    for n, ((light, h, k), seeds) in enumerate(zip(runs, root.spawn(len(runs)), strict=True)):
        rp = resolve(preset, {**over, "path.heights_m": [h], "lighting": light})
        rng = np.random.default_rng(seeds.spawn(1)[0])
        length = rng.uniform(c["run_min_m"], c["run_max_m"])
        plan = plan_straight(rp, length, float(rng.uniform(-math.pi, math.pi)))
        run_name = f"run-{n + 1:02d}-{light}-h{h:.2f}-{k + 1}"
        out.append(_one(run_name, plan, rp, light, seeds))
    return out


def simulate(
    preset: str | None = "moses-lake-night",
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    scale: float | None = None,
) -> SimResult:
    """Simulate one log of a single-log preset (see `simulate_runs` for the arguments)."""
    runs = simulate_runs(preset, seed, overrides, scale)
    if len(runs) != 1:
        raise ConfigError(
            f"preset {preset!r}",
            f"makes {len(runs)} logs: use simulate_runs (or the simulate "
            "command, which writes one directory per run)",
        )
    return runs[0]


def write_sim(result: SimResult | Sequence[SimResult], directory: str | Path) -> list[Path]:
    """Write a log directory (`flowodom.io.write_log_dir`) plus `truth.csv` at `truth.rate_hz`.

    For several runs: one sub-directory per run and `runs.csv` indexing them. Returns the log
    directories written.
    """
    d = output_dir(directory)
    if isinstance(result, SimResult):
        _write_one(result, d)
        return [d]
    dirs = []
    for r in result:
        _write_one(r, d / r.name)
        dirs.append(d / r.name)
    keys = (
        "name",
        "lighting",
        "surfaces",
        "distance_m",
        "body_height_m",
        "sensor_height_m",
        "scale_true",
        "duration_s",
    )
    text = ("name", "lighting", "surfaces")
    # Rounded to 12 significant digits: a height of 0.12 + 0.08 m is 0.2, not the
    # 0.19999999999999998 its sum rounds to (the parameters have far fewer digits).
    write_table(
        d / "runs.csv",
        {
            k: np.array([r.info[k] for r in result], dtype=object)
            if k in text
            else np.array([float(f"{r.info[k]:.12g}") for r in result])
            for k in keys
        },
    )
    return dirs


def output_dir(path: str | Path) -> Path:
    """`path` as a directory to write into; InputError when it exists and is not one."""
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise InputError(str(d), "exists and is not a directory (a log is a directory)")
    return d


def _write_one(r: SimResult, d: Path) -> None:
    k = r.params["imu"]["rate_hz"] / r.params["truth"]["rate_hz"]
    if abs(k - round(k)) > 1e-9:
        # `_check` refused it first; a SimResult made by hand is checked here.
        message = f"truth.rate_hz = {r.params['truth']['rate_hz']:g} Hz must divide imu.rate_hz"
        raise ConfigError(r.name, message, key="truth.rate_hz")
    write_log_dir(r.log, d)
    write_table(d / "truth.csv", r.truth.columns(int(round(k))))


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a truth.csv (or of the truth.csv in a log directory)."""
    p = Path(path)
    if p.is_dir():
        p = p / "truth.csv"
    return read_table(p, ("t", "x", "y", "z", "qw", "qx", "qy", "qz"), TRUTH_TEXT)


def manual_calibration(seed: int, lightings: Sequence[str] = ("night",)) -> Calibration:
    """The paper's manual calibration trials, simulated: straight runs at several body
    heights (the calibration-heights preset) in each lighting, their scales fitted by a
    quadratic s(h) per condition (`calibrate.runs`)."""
    from ..calibrate.runs import fit_manual, run_scale
    from ..calibration import with_curves

    runs = simulate_runs("calibration-heights", seed, {"calibration.lightings": list(lightings)})
    scales = [run_scale(r.log, build_config(r.log.meta), label=r.name) for r in runs]
    return with_curves(None, fit_manual(scales))
