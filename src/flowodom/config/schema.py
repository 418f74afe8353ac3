"""The configuration table: every key, its default, its meaning and its domain.

One place documents and checks every key: the CLI, meta.toml, `--config` files and the Python
API all go through it (`flowodom.config`). A key's `domain` is an interval such as "[0, 10]"
or "(0, inf)" (each number of a list must lie in it); a number outside it, NaN, or infinity
(unless the interval includes it) is refused. NaN is a value only where the default is NaN.
"""

from __future__ import annotations

from .key import Key
from .sections_around import AROUND
from .sections_calibration import CALIBRATION
from .sections_estimator import ESTIMATOR
from .sections_mag import MAG

__all__ = ["RENAMED", "SCHEMA", "Key"]

# Section order is the table's order (docs, `flowodom config`).
SCHEMA: dict[str, tuple[str, dict[str, Key]]] = {**ESTIMATOR, **CALIBRATION, **MAG, **AROUND}

# Keys that moved, old (section, key) -> new; configuration files written before still work.
RENAMED: dict[tuple[str, str], tuple[str, str]] = {
    **{("autocal", k): ("online", k) for k in SCHEMA["online"][1]},
    ("autocal", "wheel_slip"): ("wheels", "slip"),
}
