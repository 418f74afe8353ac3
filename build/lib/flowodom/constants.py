"""Physical constants the configuration, the estimator and the simulator share.

Planets: sidereal rotation rate (rad/s) and surface gravity (m/s^2). Earth: 15.04 deg/h and
9.80665; the Moon: 0.549 deg/h and 1.62 (about 0.165 g).
"""

from __future__ import annotations

PLANETS: dict[str, tuple[float, float]] = {
    "earth": (7.292115e-5, 9.80665),
    "moon": (2.6617e-6, 1.62),
}
STANDARD_GRAVITY = PLANETS["earth"][1]  # m/s^2: the unit "g" of accelerometers
