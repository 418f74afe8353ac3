"""A smooth height map: Gaussian hills (and an optional crater bowl) over gentle undulations.

Everything is analytic, so heights and slopes are exact and vectorised over any number of
points: z(x, y) and its gradient (dz/dx, dz/dy), world ENU metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Terrain:
    """z = sum_i A_i exp(-|p - c_i|^2 / (2 s_i^2)) + sum_j a_j sin(k_j . p + phi_j)."""

    centres: Array  # (K, 2) m
    amplitudes: Array  # (K,) m (negative: a depression)
    sigmas: Array  # (K,) m
    wavevectors: Array  # (J, 2) rad/m
    wave_amplitudes: Array  # (J,) m
    phases: Array  # (J,) rad

    def height_and_gradient(self, x: Array, y: Array) -> tuple[Array, Array, Array]:
        """Height z (m) and slope dz/dx, dz/dy (m/m) at the points (x, y)."""
        z = np.zeros_like(x)
        gx = np.zeros_like(x)
        gy = np.zeros_like(x)
        for (cx, cy), a, s in zip(self.centres, self.amplitudes, self.sigmas, strict=True):
            dx, dy = x - cx, y - cy
            e = a * np.exp(-(dx * dx + dy * dy) / (2.0 * s * s))
            z += e
            gx -= e * dx / (s * s)
            gy -= e * dy / (s * s)
        for (kx, ky), a, ph in zip(
            self.wavevectors, self.wave_amplitudes, self.phases, strict=True
        ):
            arg = kx * x + ky * y + ph
            z += a * np.sin(arg)
            c = a * np.cos(arg)
            gx += c * kx
            gy += c * ky
        return z, gx, gy


def make_terrain(p: dict, path_xy: Array, rng: np.random.Generator) -> Terrain:
    """Build the terrain of `p["terrain"]` around a planned planar path (M, 2) m.

    Hills sit beside evenly spaced points of the path, offset sideways by about one sigma, so
    the vehicle drives across their flanks (pitch and roll); a crater is centred on the path.
    """
    t = p["terrain"]
    centres, amps, sigmas = [], [], []
    n = int(t["hills"])
    if n > 0 and len(path_xy) > 1:
        seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        for i in range(n):
            at = s[-1] * (i + 0.5) / n
            c = np.array([np.interp(at, s, path_xy[:, 0]), np.interp(at, s, path_xy[:, 1])])
            angle = rng.uniform(0.0, 2.0 * np.pi)
            offset = 0.8 * t["hill_sigma_m"] * np.array([np.cos(angle), np.sin(angle)])
            centres.append(c + offset)
            amps.append(t["hill_height_m"] * rng.uniform(0.7, 1.0))
            sigmas.append(t["hill_sigma_m"])
    if t["crater_depth_m"] > 0.0:
        centres.append(path_xy.mean(axis=0))
        amps.append(-t["crater_depth_m"])
        sigmas.append(t["crater_radius_m"] / 2.0)
    j = 4 if t["undulation_m"] > 0.0 else 0
    direction = rng.uniform(0.0, 2.0 * np.pi, j)
    k = 2.0 * np.pi / (t["undulation_wavelength_m"] * rng.uniform(0.6, 1.5, j))
    return Terrain(
        centres=np.array(centres, dtype=np.float64).reshape(-1, 2),
        amplitudes=np.array(amps, dtype=np.float64),
        sigmas=np.array(sigmas, dtype=np.float64),
        wavevectors=np.column_stack([k * np.cos(direction), k * np.sin(direction)]),
        wave_amplitudes=t["undulation_m"] * rng.uniform(0.5, 1.0, j) / max(np.sqrt(j / 2), 1.0),
        phases=rng.uniform(0.0, 2.0 * np.pi, j),
    )
