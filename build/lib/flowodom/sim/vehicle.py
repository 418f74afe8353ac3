"""The rover: a waypoint plan (drive, turn in place, stop) and its exact 3-D motion over terrain.

The plan gives the contact point's horizontal speed and the yaw rate as smooth profiles
(raised-cosine ramps, so acceleration is continuous). Heading and the planar path are their
integrals; the body then sits on the terrain: its z axis is the terrain normal, its x axis the
terrain tangent along the heading (so the body velocity is along body x: the non-holonomic
constraint holds), and its origin is `body_height` above the ground along the normal. Body
rates, velocity and acceleration are differentiated from the sampled poses with second-order
central differences, so they integrate back to the poses to O(dt^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import cumulative_trapezoid
from scipy.spatial.transform import Rotation

from .params import Params
from .terrain import Terrain, make_terrain

Array = NDArray[np.float64]

STOP, DRIVE, TURN = 0, 1, 2


@dataclass(frozen=True)
class Plan:
    """Segments in time order. `yaw` is the peak yaw rate of a turn (rad/s) or the curvature
    of a drive (rad/m); `speed` the signed peak speed of a drive (m/s); `ramp` the length of
    each raised-cosine ramp (s). The body height moves from h0 to h1 over [h_start,
    h_start + h_dur] (s into the segment)."""

    t_start: Array
    duration: Array
    kind: NDArray[np.int64]
    speed: Array
    ramp: Array
    yaw: Array
    h0: Array
    h1: Array
    h_start: Array
    h_dur: Array
    surface: NDArray[np.int64]
    surfaces: tuple[str, ...]
    heading0: float

    @property
    def t_end(self) -> float:
        return float(self.t_start[-1] + self.duration[-1])


class _Builder:
    def __init__(self, p: Params, heading0: float) -> None:
        self.p = p
        self.rows: list[
            tuple[float, int, float, float, float, float, float, float, float, int]
        ] = []
        self.t = 0.0
        self.height = float(p["path"]["heights_m"][0])
        self.surface = 0
        self.heading0 = heading0

    def add(
        self,
        kind: int,
        dur: float,
        speed: float = 0.0,
        ramp: float = 0.0,
        yaw: float = 0.0,
        h1: float | None = None,
        h_start: float = 0.0,
        h_dur: float = 0.0,
    ) -> None:
        h1 = self.height if h1 is None else h1
        self.rows.append(
            (dur, kind, speed, ramp, yaw, self.height, h1, h_start, h_dur, self.surface)
        )
        self.height = h1
        self.t += dur

    def stop(self, dur: float, new_height: float | None = None) -> None:
        if new_height is None or abs(new_height - self.height) < 1e-9:
            self.add(STOP, dur)
            return
        rate = self.p["path"]["height_rate_mps"]
        h_dur = math.pi * abs(new_height - self.height) / (2.0 * rate)
        self.add(STOP, max(dur, h_dur + 4.0), h1=new_height, h_start=2.0, h_dur=h_dur)

    def drive(self, length: float, speed: float, curvature: float) -> float:
        """Add a leg of `length` m at peak `speed` (signed); returns its duration (s)."""
        accel = self.p["path"]["accel_mps2"]
        v = abs(speed)
        ramp = math.pi * v / (2.0 * accel)
        if length < v * ramp:  # too short to reach the speed: lower the peak
            v = math.sqrt(2.0 * accel * length / math.pi)
            ramp = math.pi * v / (2.0 * accel)
        dur = length / v + ramp
        self.add(DRIVE, dur, math.copysign(v, speed), ramp, curvature)
        return dur

    def turn(self, angle: float) -> None:
        path = self.p["path"]
        rate = math.radians(path["turn_rate_dps"])
        accel = math.radians(path["turn_accel_dps2"])
        a = abs(angle)
        ramp = math.pi * rate / (2.0 * accel)
        if a < rate * ramp:
            rate = math.sqrt(2.0 * accel * a / math.pi)
            ramp = math.pi * rate / (2.0 * accel)
        self.add(TURN, a / rate + ramp, 0.0, ramp, math.copysign(rate, angle))

    def plan(self) -> Plan:
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 10)
        starts = np.concatenate([[0.0], np.cumsum(a[:, 0])[:-1]]) + self.p["t0_s"]
        return Plan(
            t_start=starts,
            duration=a[:, 0],
            kind=a[:, 1].astype(np.int64),
            speed=a[:, 2],
            ramp=a[:, 3],
            yaw=a[:, 4],
            h0=a[:, 5],
            h1=a[:, 6],
            h_start=a[:, 7],
            h_dur=a[:, 8],
            surface=a[:, 9].astype(np.int64),
            surfaces=tuple(self.p["path"]["surfaces"]),
            heading0=self.heading0,
        )


def plan_drive(p: Params, rng: np.random.Generator) -> Plan:
    """A waypoint drive: legs of random length joined by turns in place, stops every few legs
    (with the next body height), surfaces changing after a given driving time; it ends when
    `path.length_m` is driven or `duration_s` is reached (both scaled by `scale`)."""
    path = p["path"]
    scale = p["scale"]
    length = path["length_m"] * scale
    duration = p["duration_s"] * scale
    b = _Builder(p, float(rng.uniform(-math.pi, math.pi)))
    end_stop = max(path["end_stop_s"] * scale, 2.0)
    b.stop(max(path["start_stop_s"] * scale, 3.0))
    driven = 0.0
    on_surface = 0.0
    leg = 0
    stops = 0
    heights = path["heights_m"]
    while driven < length - 1e-6:
        leg_len = min(rng.uniform(path["leg_min_m"], path["leg_max_m"]), length - driven)
        speed = path["speed_mps"] * (1.0 + path["speed_jitter"] * rng.uniform(-1.0, 1.0))
        if rng.uniform() < path["reverse_fraction"]:
            speed = -speed
        curvature = 0.0
        if rng.uniform() < path["arc_fraction"]:
            curvature = (
                rng.choice([-1.0, 1.0]) * math.radians(path["arc_rate_dps"]) / path["speed_mps"]
            )
        angle = rng.choice([-1.0, 1.0]) * math.radians(
            rng.uniform(path["turn_min_deg"], path["turn_max_deg"])
        )
        # A rough duration of the turn and the leg, to end before `duration`.
        need = abs(angle) / math.radians(path["turn_rate_dps"]) + leg_len / abs(speed) + 30.0
        if duration > 0.0 and b.t + need + end_stop > duration:
            break
        if leg > 0:
            b.turn(angle)
        on_surface += b.drive(leg_len, speed, curvature)
        driven += leg_len
        leg += 1
        if path["surface_change_s"] > 0.0 and on_surface >= path["surface_change_s"] * scale:
            b.surface = (b.surface + 1) % len(path["surfaces"])
            on_surface = 0.0
        if path["stop_every"] > 0 and leg % path["stop_every"] == 0 and driven < length - 1e-6:
            stops += 1
            new_h = heights[stops % len(heights)]
            dur = rng.uniform(path["stop_min_s"], path["stop_max_s"]) * scale
            if duration > 0.0:  # never past the end (a height change may lengthen it)
                dur = min(dur, duration - end_stop - b.t - 60.0)
                if dur < 1.0:
                    break
            b.stop(dur, new_h)
    b.stop(max(end_stop, duration - b.t) if duration > 0.0 else end_stop)
    return b.plan()


def plan_straight(p: Params, length: float, heading: float) -> Plan:
    """One straight calibration run: parked, `length` m straight at the cruise speed, parked."""
    path = p["path"]
    b = _Builder(p, heading)
    b.stop(max(path["start_stop_s"] * p["scale"], 3.0))
    b.drive(length, path["speed_mps"], 0.0)
    b.stop(max(path["end_stop_s"] * p["scale"], 2.0))
    return b.plan()


def _window(tau: Array, dur: Array, ramp: Array) -> Array:
    """1 with raised-cosine ramps of length `ramp` at both ends of [0, dur]."""
    w = np.ones_like(tau)
    r = np.maximum(ramp, 1e-12)
    up = tau < ramp
    w[up] = 0.5 * (1.0 - np.cos(np.pi * tau[up] / r[up]))
    down = tau > dur - ramp
    w[down] = 0.5 * (1.0 - np.cos(np.pi * np.clip(dur[down] - tau[down], 0.0, None) / r[down]))
    return w


def _so3_log(m: Array) -> Array:
    """(N, 3) rotation vectors of rotation matrices m (N, 3, 3) or (3, 3), accurate for small
    angles: the skew part is sin(angle) * axis, so no cancellation."""
    m = m.reshape(-1, 3, 3)
    v = 0.5 * np.stack(
        [m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], axis=1
    )
    s = np.linalg.norm(v, axis=1)
    angle = np.arctan2(s, 0.5 * (np.trace(m, axis1=1, axis2=2) - 1.0))
    factor = np.where(s > 1e-300, angle / np.maximum(s, 1e-300), 1.0)
    return v * factor[:, None]


@dataclass(frozen=True)
class Motion:
    """The true motion sampled at the IMU rate (N samples)."""

    t: Array
    position: Array  # (N, 3) ENU m, the body origin
    rot: Array  # (N, 3, 3) body -> world
    quat: Array  # (N, 4) qw qx qy qz
    vel_world: Array  # (N, 3) m/s
    vel_body: Array  # (N, 3) m/s
    acc_world: Array  # (N, 3) m/s^2
    omega_body: Array  # (N, 3) rad/s
    speed_cmd: Array  # (N,) planned horizontal speed of the contact point (m/s)
    yaw_rate_cmd: Array  # (N,) planned yaw rate (rad/s)
    body_height: Array  # (N,) m
    surface: NDArray[np.int64]  # (N,) index into surfaces
    surfaces: tuple[str, ...]
    parked: NDArray[np.bool_]  # (N,) neither driving nor turning
    terrain: Terrain


def motion(plan: Plan, p: Params, rate_hz: float, rng: np.random.Generator) -> Motion:
    """Sample the plan at `rate_hz` and put the body on a terrain made around its path."""
    dt = 1.0 / rate_hz
    n = int(math.floor((plan.t_end - plan.t_start[0]) * rate_hz + 1e-9)) + 1
    t = plan.t_start[0] + dt * np.arange(n)
    seg = np.clip(np.searchsorted(plan.t_start, t, side="right") - 1, 0, len(plan.kind) - 1)
    tau = t - plan.t_start[seg]
    kind = plan.kind[seg]
    w = _window(tau, plan.duration[seg], plan.ramp[seg])
    speed = np.where(kind == DRIVE, plan.speed[seg] * w, 0.0)
    yaw_rate = np.where(kind == DRIVE, plan.yaw[seg] * speed, 0.0)
    yaw_rate = np.where(kind == TURN, plan.yaw[seg] * w, yaw_rate)
    h_dur = plan.h_dur[seg]
    x = np.clip((tau - plan.h_start[seg]) / np.maximum(h_dur, 1e-12), 0.0, 1.0)
    step = np.where(h_dur > 0.0, 0.5 * (1.0 - np.cos(np.pi * x)), 0.0)
    height = plan.h0[seg] + (plan.h1[seg] - plan.h0[seg]) * step

    psi = plan.heading0 + cumulative_trapezoid(yaw_rate, dx=dt, initial=0.0)
    cx = cumulative_trapezoid(speed * np.cos(psi), dx=dt, initial=0.0)
    cy = cumulative_trapezoid(speed * np.sin(psi), dx=dt, initial=0.0)
    terrain = make_terrain(p, np.column_stack([cx, cy])[:: max(1, int(rate_hz))], rng)
    zg, gx, gy = terrain.height_and_gradient(cx, cy)

    normal = np.column_stack([-gx, -gy, np.ones_like(gx)])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    c, s = np.cos(psi), np.sin(psi)
    fwd = np.column_stack([c, s, gx * c + gy * s])
    fwd /= np.linalg.norm(fwd, axis=1)[:, None]
    left = np.cross(normal, fwd)
    rot = np.stack([fwd, left, normal], axis=2)
    position = np.column_stack([cx, cy, zg]) + height[:, None] * normal

    vel = np.gradient(position, dt, axis=0, edge_order=2)
    acc = np.gradient(vel, dt, axis=0, edge_order=2)
    # Body rate: central difference on SO(3), log(R_{k-1}^T R_{k+1}) / (2 dt) = omega_k + O(dt^2);
    # one-sided at the ends (parked there).
    omega = np.zeros((n, 3))
    if n >= 3:
        omega[1:-1] = _so3_log(np.einsum("nji,njk->nik", rot[:-2], rot[2:])) / (2.0 * dt)
        omega[0] = _so3_log(rot[0].T @ rot[1])[0] / dt
        omega[-1] = _so3_log(rot[-2].T @ rot[-1])[0] / dt
    q = Rotation.from_matrix(rot, assume_valid=True).as_quat()  # orthonormal by construction
    return Motion(
        t=t,
        position=position,
        rot=rot,
        quat=np.ascontiguousarray(q[:, [3, 0, 1, 2]]),
        vel_world=vel,
        vel_body=np.einsum("nji,nj->ni", rot, vel),
        acc_world=acc,
        omega_body=omega,
        speed_cmd=speed,
        yaw_rate_cmd=yaw_rate,
        body_height=height,
        surface=plan.surface[seg],
        surfaces=plan.surfaces,
        parked=(speed == 0.0) & (yaw_rate == 0.0),
        terrain=terrain,
    )
