"""Calibration curves s(h) and the calibration file (paper section 2.3, eq. 8 and Fig. 9).

A `ScaleCurve` is a polynomial s(h) of at most degree 2 in height with its coefficient
covariance; a `Calibration` holds one per condition class (`default`, the simulator's day and
night lightings, ...; `Calibration.applies` the rule for a file without the run's), the wheels' base
slip when the calibration runs had wheels, and for a batch fit the log's segments (surfaces).
The calibration file is TOML (`write_calibration`, `read_calibration`); `with_curves` adds
curves to a calibration, and `merge` merges a new one into an existing file's content, saying
what changed; `describe` and `implausible` are what a person reads of a fit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from ..atomic import write_atomic_text
from ..errors import ConfigError, InputError
from ..numfmt import polynomial, sig
from . import limits
from .iron import IronFit, iron_from_table, iron_table

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ScaleCurve:
    """s(h) = c0 + c1 h + c2 h^2 fitted to points (height m, scale), valid over height_range.

    `covariance` is the coefficients' (3x3, zero rows for unused degrees), `residual_std` the
    scatter of the points about the curve. `variable` is what h is: "height" (m, the paper's
    s(h)), or "rate", the image-motion rate (rad/s) an angular sensor's response bends with
    (fitted against a reference, `calibrate.reference`); `heights` and `height_range` then
    hold rates.
    """

    coefficients: Array
    covariance: Array
    residual_std: float
    height_range: tuple[float, float]
    heights: Array
    scales: Array
    labels: tuple[str, ...] = ()
    variable: str = "height"

    def __call__(self, h: Array | float) -> Array:
        """Scale at heights h (m), clamped into the fitted range."""
        hc = np.clip(np.asarray(h, dtype=np.float64), *self.height_range)
        c = self.coefficients
        return np.asarray(c[0] + c[1] * hc + c[2] * hc * hc)

    def design(self, h: Array | float) -> Array:
        """(N, 3) derivatives of s at heights h (m) by the coefficients: 1, h, h^2 clamped."""
        hc = np.clip(np.atleast_1d(np.asarray(h, dtype=np.float64)), *self.height_range)
        return np.column_stack([np.ones_like(hc), hc, hc * hc])

    def std(self, h: Array | float) -> Array:
        """Standard deviation of the curve itself at heights h (m) (coefficient covariance)."""
        g = self.design(h)
        return np.sqrt(np.einsum("ni,ij,nj->n", g, self.covariance, g))

    @property
    def residuals(self) -> Array:
        return self.scales - self(self.heights)


def fit_curve(
    heights: Sequence[float] | Array,
    scales: Sequence[float] | Array,
    labels: Sequence[str] = (),
    degree: int = 2,
    variable: str = "height",
) -> ScaleCurve:
    """Least-squares polynomial s(h) of at most `degree` (lower when the points cannot support
    it: degree + 2 points at degree + 1 distinct heights are needed so a residual variance
    remains), with covariance sigma^2 (X^T X)^-1; h is the `variable` (ScaleCurve)."""
    h = np.asarray(heights, dtype=np.float64)
    s = np.asarray(scales, dtype=np.float64)
    if h.size == 0:
        raise InputError("calibration", "no calibration points to fit")
    distinct = len(np.unique(np.round(h, 4)))
    deg = max(0, min(degree, distinct - 1, h.size - 2))
    x = np.vander(h, deg + 1, increasing=True)
    coef, *_ = np.linalg.lstsq(x, s, rcond=None)
    resid = s - x @ coef
    dof = h.size - deg - 1
    sigma2 = float(resid @ resid) / dof if dof > 0 else 0.0
    cov = np.zeros((3, 3))
    cov[: deg + 1, : deg + 1] = sigma2 * np.linalg.inv(x.T @ x)
    c3 = np.zeros(3)
    c3[: deg + 1] = coef
    return ScaleCurve(
        coefficients=c3,
        covariance=cov,
        residual_std=math.sqrt(sigma2),
        height_range=(float(h.min()), float(h.max())),
        heights=h,
        scales=s,
        labels=tuple(labels),
        variable=variable,
    )


@dataclass(frozen=True)
class Segment:
    """A piece of a log (t_start..t_end s) with its own batch-fitted curve (a surface)."""

    t_start: float
    t_end: float
    curve: ScaleCurve
    trusted: bool = True  # False: too few accepted windows, fitted to refused moving ones


@dataclass(frozen=True)
class WheelSlip:
    """The wheels' base slip on the calibration runs' terrain: wheel distance over true
    distance, minus 1; mean over the runs, its standard error, and each run's value."""

    slip: float
    std: float
    runs: Array
    labels: tuple[str, ...] = ()
    left_out: tuple[str, ...] = ()  # runs whose wheel distance is implausible (not saved)


# The condition of a run that names none (`[speed] condition`): a platform calibrated in one
# condition, e.g. an indoor flight. Earlier versions' default, and so the label of their files'
# curves, was the simulator's lighting "day".
DEFAULT_CONDITION = "default"
EARLIER_DEFAULT = "day"


@dataclass(frozen=True)
class Calibration:
    """What a calibration file holds: a curve per condition class, the wheels' base slip when
    the runs had wheels, for a batch fit the log's segments, and the magnetometer's iron
    (`calibrate mag`)."""

    curves: dict[str, ScaleCurve] = field(default_factory=dict)
    segments: tuple[Segment, ...] = ()
    source: str = "<memory>"
    wheels: WheelSlip | None = None
    mag: IronFit | None = None

    def curve(self, condition: str) -> ScaleCurve:
        """The curve a run of `condition` applies (`applies`)."""
        return self.curves[self.applies(condition)[0]]

    def applies(self, condition: str) -> tuple[str, str]:
        """The name of the curve a run of `condition` applies, and a note when it is another's:
        the curve of that name; for the default condition in a file without it, its `day`
        curve (earlier versions' default, so their files' label), and for `day` in a file
        written since, its `default` curve. InputError naming the file and its conditions for
        any other condition it lacks: no other curve stands in for a named one."""
        if condition in self.curves:
            return condition, ""
        known = ", ".join(self.curves) or "none"
        twins = {DEFAULT_CONDITION: EARLIER_DEFAULT, EARLIER_DEFAULT: DEFAULT_CONDITION}
        name = twins.get(condition)
        if name is not None and name in self.curves:
            why = (
                "the default condition's name when it was written"
                if condition == DEFAULT_CONDITION
                else f"the default condition's curve, named {EARLIER_DEFAULT} before"
            )
            return name, (
                f"{self.source} has no [condition.{condition}]: its [condition.{name}] applies "
                f"({why}; --set speed.condition={name} says so)"
            )
        hint = ": set [speed] condition to one of them" if self.curves else ""
        raise InputError(
            self.source, f"no curve for speed.condition = '{condition}' (has: {known}){hint}"
        )


# The names of a curve's range and points by its variable: a height's in m, an image rate's
# in rad/s.
_VARIABLE_KEYS = {
    "height": ("height_range_m", "points_height_m"),
    "rate": ("rate_range_rad_s", "points_rate_rad_s"),
}


def _curve_table(c: ScaleCurve) -> dict[str, Any]:
    range_key, points_key = _VARIABLE_KEYS[c.variable]
    return {
        "coefficients": [float(x) for x in c.coefficients],
        "covariance": [[float(x) for x in row] for row in c.covariance],
        "residual_std": float(c.residual_std),
        range_key: [float(c.height_range[0]), float(c.height_range[1])],
        "n_points": int(c.heights.size),
        points_key: [float(x) for x in c.heights],
        "points_scale": [float(x) for x in c.scales],
        "points_residual": [float(x) for x in c.residuals],
        "points_label": list(c.labels),
        # h is this: "height" (m) or "rate" (image-motion rate, rad/s).
        "variable": c.variable,
    }


def _numbers(t: Any, key: str, where: str, default: Any = None) -> NDArray[np.float64]:
    """`t[key]` as floats, or an InputError naming the key (missing, or not numbers)."""
    if key not in t and default is None:
        raise InputError(where, f"{key} is missing")
    try:
        return np.asarray(t.get(key, default), dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(where, f"{key} must be numbers, not {t[key]!r}"[:200]) from None


def _labels(t: Any, where: str) -> tuple[str, ...]:
    """`t["points_label"]` (the calibration runs' names) as strings, or an InputError."""
    labels = t.get("points_label", [])
    if not isinstance(labels, list):
        raise InputError(where, f"points_label must be a list of names, not {labels!r}"[:200])
    return tuple(str(x) for x in labels)


def _curve_from_table(t: Any, where: str) -> ScaleCurve:
    variable = t.get("variable", "height")
    if variable not in ("height", "rate"):
        raise InputError(where, f"variable {variable!r} is not height or rate")
    # Files written before the rate's own names hold it under the height's.
    range_key, points_key = _VARIABLE_KEYS[variable]
    if range_key not in t:
        range_key, points_key = _VARIABLE_KEYS["height"]
    coef, cov = _numbers(t, "coefficients", where), _numbers(t, "covariance", where)
    span = _numbers(t, range_key, where)
    heights = _numbers(t, points_key, where, [])
    scales = _numbers(t, "points_scale", where, [])
    resid = _numbers(t, "residual_std", where, 0.0)
    labels = _labels(t, where)
    if coef.shape != (3,):
        raise InputError(where, f"coefficients need 3 numbers, got shape {coef.shape}")
    if cov.shape != (3, 3):
        raise InputError(where, f"covariance needs 3x3 numbers, got shape {cov.shape}")
    if span.shape != (2,) or resid.shape != ():
        bad = range_key if span.shape != (2,) else "residual_std"
        raise InputError(where, f"{bad} needs {2 if bad == range_key else 1} number(s)")
    if heights.shape != scales.shape:
        raise InputError(where, f"{points_key} and points_scale need as many numbers")
    lo, hi, std = float(span[0]), float(span[1]), float(resid)
    for key, value in (("coefficients", coef), ("covariance", cov), (range_key, span)):
        if not np.all(np.isfinite(value)):
            raise InputError(where, f"{key} must be finite")
    curve = ScaleCurve(coef, cov, std, (lo, hi), heights, scales, labels, variable)
    limits.check_curve(curve, where)
    return curve


def calibration_to_toml(cal: Calibration) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "format": "flowodom-calibration",
        "version": 1,
        "model": "s(h) = c0 + c1 h + c2 h^2, h the curve's variable (height in m, or image "
        "rate in rad/s), clamped into height_range_m (rate_range_rad_s)",
        "condition": {name: _curve_table(c) for name, c in cal.curves.items()},
    }
    if cal.wheels is not None:
        w = cal.wheels
        doc["wheels"] = {
            "slip": float(w.slip),
            "slip_std": float(w.std),
            "points_slip": [float(x) for x in w.runs],
            "points_label": list(w.labels),
        }
    if cal.mag is not None:
        doc["mag"] = iron_table(cal.mag)
    if cal.segments:
        doc["segment"] = [
            {"t_start": s.t_start, "t_end": s.t_end, "trusted": s.trusted, **_curve_table(s.curve)}
            for s in cal.segments
        ]
    return doc


def write_calibration(path: str | Path, cal: Calibration) -> None:
    """Write a calibration TOML file atomically."""
    import tomli_w

    text = tomli_w.dumps(calibration_to_toml(cal))

    def write(f: IO[str]) -> None:
        f.write(text)

    write_atomic_text(path, write)


# `[speed] calibration = "flowodom:NAME"` names a calibration shipped with flowodom
# (calibration/builtin/NAME.toml): a platform's measured sensor response, which its reader sets.
BUILTIN = "flowodom:"


def builtin_calibrations() -> tuple[str, ...]:
    """The names of the calibrations shipped with flowodom (`flowodom:NAME`)."""
    return tuple(sorted(f.stem for f in (Path(__file__).parent / "builtin").glob("*.toml")))


def calibration_file(name: str | Path) -> Path:
    """The file `[speed] calibration` names: a path, or `flowodom:NAME`, a shipped one."""
    text = str(name)
    if not text.startswith(BUILTIN):
        return Path(name)
    stem = text[len(BUILTIN) :]
    if stem not in builtin_calibrations():
        known = ", ".join(BUILTIN + n for n in builtin_calibrations())
        raise InputError(text, f"no such built-in calibration (built in: {known})")
    return Path(__file__).parent / "builtin" / f"{stem}.toml"


def read_calibration(path: str | Path) -> Calibration:
    """Read a calibration file written by `flowodom calibrate` (or a built-in one,
    `flowodom:NAME`)."""
    from ..config import read_toml

    p = calibration_file(path)
    try:
        # The checks every TOML input gets: special files, directories, encoding, depth.
        doc = read_toml(p, "calibration file")
    except ConfigError as e:
        raise InputError(str(p), str(e).removeprefix(f"{p}: ")) from None
    if doc.get("format") != "flowodom-calibration":
        raise InputError(str(p), "not a flowodom calibration file (format key missing)")
    curves = {
        str(k): _curve_from_table(v, f"{p} [condition.{k}]")
        for k, v in limits.table(doc, "condition", str(p), "tables").items()
    }
    segments = []
    for i, s in enumerate(limits.table(doc, "segment", str(p), "array")):
        where = f"{p} [[segment]] {i + 1}"
        try:
            t0, t1 = float(s["t_start"]), float(s["t_end"])
        except (KeyError, TypeError, ValueError):
            raise InputError(where, "needs numeric t_start and t_end") from None
        limits.check_span(t0, t1, where)
        trusted = s.get("trusted", True)
        if not isinstance(trusted, bool):
            raise InputError(where, f"trusted must be true or false, not {trusted!r}")
        segments.append(Segment(t0, t1, _curve_from_table(s, where), trusted))
    wheels = None
    if "wheels" in doc:
        w = limits.table(doc, "wheels", str(p))
        try:
            slip, std = float(w["slip"]), float(w.get("slip_std", "nan"))
            runs = np.asarray(w.get("points_slip", []), dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{p} [wheels]", "needs a numeric slip") from None
        if not -1.0 < slip < 1.0:
            raise InputError(f"{p} [wheels]", f"slip {slip!r} must lie in (-1, 1)")
        limits.check_slip_std(std, f"{p} [wheels]")
        labels = _labels(w, f"{p} [wheels]")
        wheels = WheelSlip(slip, std, runs, labels)
    mag = iron_from_table(doc["mag"], f"{p} [mag]") if "mag" in doc else None
    return Calibration(curves, tuple(segments), str(path), wheels, mag)


def load_calibration(cfg: Mapping[str, Mapping[str, Any]]) -> Calibration | None:
    """The calibration a run uses: the file `[speed] calibration` names, with the iron of
    `[mag] calibration`'s file when that is set (InputError when it has no [mag] table), else
    its own [mag] table; None when neither is set."""
    path, iron = str(cfg["speed"]["calibration"]), str(cfg["mag"]["calibration"])
    cal = read_calibration(path) if path else None
    if not iron:
        return cal
    fit = read_calibration(iron).mag
    if fit is None:
        raise InputError(iron, "has no [mag] table (`flowodom calibrate mag` writes one)")
    return replace(cal if cal is not None else Calibration(source=iron), mag=fit)


def with_curves(
    cal: Calibration | None, curves: Mapping[str, ScaleCurve], wheels: WheelSlip | None = None
) -> Calibration:
    """`cal` with `curves` added or replacing its curves of the same conditions, and with
    `wheels` when given."""
    base = cal if cal is not None else Calibration()
    return replace(
        base, curves={**base.curves, **curves}, wheels=wheels if wheels is not None else base.wheels
    )


# A velocity scale outside this range is no sensor's; a wheel slip beyond this is a fault or
# a wrong --distance (sand slips about 0.5 %).
PLAUSIBLE_SCALE = (0.5, 2.0)
PLAUSIBLE_SLIP = 0.05


def _symbol(c: ScaleCurve) -> tuple[str, str]:
    """The curve's variable as written and its unit: height h (m) or image rate r (rad/s)."""
    return ("h", "m") if c.variable == "height" else ("r", "rad/s")


def curve_text(c: ScaleCurve) -> str:
    """`s(h) = 1.261 - 0.840 h + 0.982 h^2` (h in m; `s(r)` of the image rate r in rad/s)."""
    x, _ = _symbol(c)
    return f"s({x}) = {polynomial([float(v) for v in c.coefficients], x)}"


def describe(c: ScaleCurve) -> str:
    """The curve, where it holds, how well it is known and how well it fits its points."""
    lo, hi = c.height_range
    grid = np.linspace(lo, hi, 21)
    worst = float(np.max(c.std(grid)))
    x, unit = _symbol(c)
    return (
        f"{curve_text(c)} for {x} {sig(lo)}-{sig(hi)} {unit} from {c.heights.size} points: "
        f"+- {sig(worst, 2)} (1 sigma, worst over that range), residual std "
        f"{sig(c.residual_std, 2)}"
    )


def segment_text(i: int, s: Segment) -> str:
    """`segment 2: from 120.0 s to the end (untrusted: ...)` in the log's time."""
    start = "from the start" if not math.isfinite(s.t_start) else f"from {s.t_start:.1f} s"
    end = "to the end" if not math.isfinite(s.t_end) else f"to {s.t_end:.1f} s"
    span = (
        "the whole log"
        if not (math.isfinite(s.t_start) or math.isfinite(s.t_end))
        else (f"{start} {end}")
    )
    trust = "" if s.trusted else " (untrusted: too few accepted windows, fitted to refused ones)"
    return f"segment {i}, {span}{trust}: {describe(s.curve)}"


def slip_text(w: WheelSlip) -> str:
    return f"wheel slip {sig(100 * w.slip, 2)} % +- {sig(100 * w.std, 2)} % from {w.runs.size} runs"


def implausible(cal: Calibration) -> list[str]:
    """One message per fitted value that is implausible or less certain than itself."""
    out = []
    for name, c in cal.curves.items():
        s = c(np.asarray(c.height_range))
        if np.any(s < PLAUSIBLE_SCALE[0]) or np.any(s > PLAUSIBLE_SCALE[1]):
            out.append(
                f"[{name}] scale {sig(float(s.min()))}-{sig(float(s.max()))} is implausible "
                f"(a flow sensor's lies within {PLAUSIBLE_SCALE[0]}-{PLAUSIBLE_SCALE[1]}): "
                "check the runs' distances or references"
            )
    w = cal.wheels
    if w is not None:
        if abs(w.slip) > PLAUSIBLE_SLIP:
            out.append(
                f"{slip_text(w)} is implausible (sand slips about 0.5 %, more than "
                f"{sig(100 * PLAUSIBLE_SLIP)} % is a fault): check the --distance values"
            )
        elif math.isfinite(w.std) and w.std > abs(w.slip):
            out.append(
                f"{slip_text(w)}: its uncertainty is larger than itself, so it says little; "
                "check the --distance values or drive longer runs"
            )
    return out


def read_existing(path: str | Path) -> Calibration | None:
    """The calibration already at `path` (None when there is no file), to merge into; a
    file there that is not a calibration file is refused, never overwritten."""
    p = Path(path)
    if not p.exists():
        return None
    try:
        return read_calibration(p)
    except InputError as e:
        raise InputError(
            str(p), f"exists and is not a flowodom calibration file, so it is not overwritten ({e})"
        ) from None


def _same_slip(a: WheelSlip, b: WheelSlip) -> bool:
    return a.slip == b.slip and (a.std == b.std or math.isnan(a.std) and math.isnan(b.std))


def merge(old: Calibration | None, new: Calibration) -> tuple[Calibration, list[str]]:
    """`new` merged into `old`: a condition's curve is replaced only by the same condition's,
    other conditions are kept; the wheel slip and the segments are new's when it has them,
    else old's. Returns the merged calibration and one line per change or kept part."""
    if old is None:
        return new, []
    said = []
    for name in new.curves:
        if name in old.curves:
            said.append(f"[{name}] replaced (was {curve_text(old.curves[name])})")
        else:
            said.append(f"[{name}] added")
    said += [
        f"[{name}] kept: {curve_text(c)}"
        for name, c in old.curves.items()
        if name not in new.curves
    ]
    wheels = new.wheels if new.wheels is not None else old.wheels
    if old.wheels is not None:
        said.append(
            f"{slip_text(old.wheels)} "
            + ("kept" if new.wheels is None or _same_slip(new.wheels, old.wheels) else "replaced")
        )
    segments = new.segments or old.segments
    if old.segments:
        said.append(f"{len(old.segments)} segment(s) " + ("replaced" if new.segments else "kept"))
    if new.mag is not None:
        said.append("[mag] " + ("replaced" if old.mag is not None else "added"))
    elif old.mag is not None:
        said.append(f"[mag] kept: {old.mag.text()}")
    mag = new.mag if new.mag is not None else old.mag
    merged = Calibration({**old.curves, **new.curves}, segments, new.source, wheels, mag)
    return merged, said
