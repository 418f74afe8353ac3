"""The metrics of one evaluation as typed values (`Metrics`, `evaluate`'s `Evaluation.result`),
read by attribute; `to_json()` is metrics.json's content, exactly (the same keys in the same
order), and `from_json()` reads it back. docs/metrics.md defines each number.

Units follow the JSON's: an error of position in m, of heading in deg (the `unit` of a
`Stats` or an `AxisErrors`, which names its keys: `rmse_m`, `rms_deg`, ...).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

Json = dict[str, Any]
_STATS = ("rmse", "mean", "median", "std", "min", "max")
_AXIS = ("rms", "max_abs", "final", "final_sigma", "median_abs", "median_3sigma")


@dataclass(frozen=True)
class Stats:
    """RMS, mean, median, standard deviation, least and largest of an error, in `unit`."""

    unit: str
    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float

    def to_json(self) -> Json:
        return {f"{n}_{self.unit}": getattr(self, n) for n in _STATS}

    @classmethod
    def from_json(cls, d: Mapping[str, Any], unit: str) -> Stats | None:
        """None for an error of no samples (`{}`)."""
        if f"rmse_{unit}" not in d:
            return None
        return cls(unit, *(d[f"{n}_{unit}"] for n in _STATS))


def _stats_json(s: Stats | None) -> Json:
    return {} if s is None else s.to_json()


@dataclass(frozen=True)
class Ate:
    """Absolute trajectory error: 3-D, horizontal and vertical (m); the rotation's (deg) with a
    reference attitude."""

    translation: Stats | None
    horizontal: Stats | None
    vertical: Stats | None
    rotation: Stats | None = None

    def to_json(self) -> Json:
        out = {
            "translation": _stats_json(self.translation),
            "horizontal": _stats_json(self.horizontal),
            "vertical": _stats_json(self.vertical),
        }
        if self.rotation is not None:
            out["rotation"] = self.rotation.to_json()
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Ate:
        rot = d.get("rotation")
        return cls(
            Stats.from_json(d["translation"], "m"),
            Stats.from_json(d["horizontal"], "m"),
            Stats.from_json(d["vertical"], "m"),
            None if rot is None else Stats.from_json(rot, "deg"),
        )


@dataclass(frozen=True)
class RpeTime:
    """RPE over `delta_s` seconds: `pairs` pairs, translation (m), rotation (deg) with a
    reference attitude."""

    delta_s: float
    pairs: int
    translation: Stats
    rotation: Stats | None

    def to_json(self) -> Json:
        out = {"delta_s": self.delta_s, "pairs": self.pairs, **self.translation.to_json()}
        if self.rotation is not None:
            out.update(self.rotation.to_json())
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> RpeTime:
        tr = Stats.from_json(d, "m")
        assert tr is not None
        return cls(d["delta_s"], d["pairs"], tr, Stats.from_json(d, "deg"))


@dataclass(frozen=True)
class RpeDistance:
    """RPE over `delta_m` metres of reference distance: translation (m and % of the distance),
    rotation per metre (deg/m) with a reference attitude."""

    delta_m: float
    pairs: int
    translation: Stats
    rmse_percent: float
    mean_percent: float
    mean_deg_per_m: float | None = None
    rmse_deg_per_m: float | None = None

    def to_json(self) -> Json:
        out = {
            "delta_m": self.delta_m,
            "pairs": self.pairs,
            **self.translation.to_json(),
            "rmse_percent": self.rmse_percent,
            "mean_percent": self.mean_percent,
        }
        if self.mean_deg_per_m is not None:
            out["mean_deg_per_m"] = self.mean_deg_per_m
            out["rmse_deg_per_m"] = self.rmse_deg_per_m
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> RpeDistance:
        tr = Stats.from_json(d, "m")
        assert tr is not None
        return cls(
            d["delta_m"],
            d["pairs"],
            tr,
            d["rmse_percent"],
            d["mean_percent"],
            d.get("mean_deg_per_m"),
            d.get("rmse_deg_per_m"),
        )


@dataclass(frozen=True)
class Rpe:
    """Relative pose errors over time and over distance (None where no pair spans it)."""

    time: RpeTime | None
    distance: RpeDistance | None

    def to_json(self) -> Json:
        out: Json = {}
        if self.time is not None:
            out["time"] = self.time.to_json()
        if self.distance is not None:
            out["distance"] = self.distance.to_json()
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Rpe:
        t, dist = d.get("time"), d.get("distance")
        return cls(
            None if t is None else RpeTime.from_json(t),
            None if dist is None else RpeDistance.from_json(dist),
        )


@dataclass(frozen=True)
class AxisErrors:
    """One component's error (east, north, up, heading, ...), in `unit`: RMS, largest |error|,
    the final error and its sigma, median |error| and 3-sigma bound, and the fraction of
    samples inside the predicted 3 sigma (None without a covariance)."""

    unit: str
    rms: float
    max_abs: float
    final: float
    final_sigma: float
    median_abs: float
    median_3sigma: float
    fraction_inside_3sigma: float | None

    def to_json(self) -> Json:
        out = {f"{n}_{self.unit}": getattr(self, n) for n in _AXIS}
        out["fraction_inside_3sigma"] = self.fraction_inside_3sigma
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any], unit: str) -> AxisErrors:
        rms, max_abs, final, final_sigma, median_abs, median_3 = (d[f"{n}_{unit}"] for n in _AXIS)
        inside = d["fraction_inside_3sigma"]
        return cls(unit, rms, max_abs, final, final_sigma, median_abs, median_3, inside)


@dataclass(frozen=True)
class NeesAfterSkip:
    """The NEES after the start-up's first `skip_s` seconds."""

    skip_s: float
    samples: int
    mean: float
    median: float

    def to_json(self) -> Json:
        return {
            "skip_s": self.skip_s,
            "samples": self.samples,
            "mean": self.mean,
            "median": self.median,
        }


@dataclass(frozen=True)
class Nees:
    """The NEES summary (`errors.nees_summary`): of `dof` degrees of freedom over `samples`
    samples; the rest None when there are none (no covariance)."""

    dof: int
    samples: int
    mean: float | None = None
    mean_bounds: list[float] | None = None
    mean_within_bounds: bool | None = None
    verdict: str | None = None
    median: float | None = None
    median_expected: float | None = None
    effective_samples: float | None = None
    sample_bounds: list[float] | None = None
    fraction_within_sample_bounds: float | None = None
    bound_3sigma: float | None = None
    fraction_below_3sigma_bound: float | None = None
    after_skip: NeesAfterSkip | None = None

    _FULL = (
        "mean",
        "mean_bounds",
        "mean_within_bounds",
        "verdict",
        "median",
        "median_expected",
        "effective_samples",
        "sample_bounds",
        "fraction_within_sample_bounds",
        "bound_3sigma",
        "fraction_below_3sigma_bound",
    )

    def to_json(self) -> Json:
        out: Json = {"dof": self.dof, "samples": self.samples}
        if not self.samples:
            return out
        out.update({n: getattr(self, n) for n in self._FULL})
        if self.after_skip is not None:
            out["after_skip"] = self.after_skip.to_json()
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Nees:
        late = d.get("after_skip")
        full: dict[str, Any] = {n: d.get(n) for n in cls._FULL}
        after = None if late is None else NeesAfterSkip(**late)
        return cls(d["dof"], d["samples"], **full, after_skip=after)


@dataclass(frozen=True)
class Errors:
    """Each component's error (in the order the series has them), the NEES, and whether the
    consistency (3-sigma fractions, NEES) is of the unaligned errors."""

    axes: dict[str, AxisErrors]
    nees: Nees
    consistency_unaligned: bool

    def to_json(self) -> Json:
        out: Json = {k: a.to_json() for k, a in self.axes.items()}
        out["nees"] = self.nees.to_json()
        out["consistency_unaligned"] = self.consistency_unaligned
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Errors:
        axes = {
            k: AxisErrors.from_json(v, "deg" if k == "heading" else "m")
            for k, v in d.items()
            if k not in ("nees", "consistency_unaligned")
        }
        return cls(axes, Nees.from_json(d["nees"]), d["consistency_unaligned"])


@dataclass(frozen=True)
class DriftRate:
    """A drift rate (per sqrt(h)) with its 95 % interval, the reference's floor it was fitted
    above and the number of windows."""

    rate: float
    ci95: list[float]
    floor: float
    windows: int


_DRIFTS = (("distance", "m"), ("heading", "deg"))


@dataclass(frozen=True)
class DriftRates:
    """The drift block: distance (m/sqrt h) and heading (deg/sqrt h) rates, None where not
    fitted, and the windows (s) of the distance's fit."""

    distance: DriftRate | None
    heading: DriftRate | None
    windows_s: list[float] | None

    def to_json(self) -> Json:
        out: Json = {}
        for name, unit in _DRIFTS:
            f: DriftRate | None = getattr(self, name)
            if f is None:
                out[f"{name}_{unit}_per_sqrt_h"] = None
                continue
            out[f"{name}_{unit}_per_sqrt_h"] = f.rate
            out[f"{name}_ci95_{unit}_per_sqrt_h"] = f.ci95
            out[f"{name}_floor_{unit}"] = f.floor
            out[f"{name}_windows"] = f.windows
        if self.windows_s is not None:
            out["windows_s"] = self.windows_s
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> DriftRates:
        rates: list[DriftRate | None] = []
        for name, unit in _DRIFTS:
            if f"{name}_ci95_{unit}_per_sqrt_h" not in d:
                rates.append(None)
                continue
            rates.append(
                DriftRate(
                    d[f"{name}_{unit}_per_sqrt_h"],
                    d[f"{name}_ci95_{unit}_per_sqrt_h"],
                    d[f"{name}_floor_{unit}"],
                    d[f"{name}_windows"],
                )
            )
        return cls(rates[0], rates[1], d.get("windows_s"))


@dataclass(frozen=True)
class Smoothness:
    """The per-step jump measure's summary (m): RMS, 99th percentile, largest, median, and the
    jumps above `threshold_m` (count, per hour)."""

    rms_m: float
    p99_m: float
    max_m: float
    median_m: float
    jumps: int
    jumps_per_hour: float
    threshold_m: float

    def to_json(self) -> Json:
        return dict(self.__dict__)


@dataclass(frozen=True)
class GlitchSpan:
    """One span of reference glitches (reference times, s)."""

    t0_s: float
    t1_s: float
    samples: int
    kinds: list[str]
    position_m: float | None
    attitude_deg: float | None

    def to_json(self) -> Json:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Glitches:
    """The reference's glitches left out of every statistic, and the sentence saying so."""

    samples: int
    of: int
    typical_offset_m: float | None
    typical_offset_deg: float | None
    spans: list[GlitchSpan]
    text: str | None

    def to_json(self) -> Json:
        return {
            "samples": self.samples,
            "of": self.of,
            "typical_offset_m": self.typical_offset_m,
            "typical_offset_deg": self.typical_offset_deg,
            "spans": [s.to_json() for s in self.spans],
            "text": self.text,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Glitches:
        spans = [GlitchSpan(**s) for s in d["spans"]]
        return cls(
            d["samples"], d["of"], d["typical_offset_m"], d["typical_offset_deg"], spans, d["text"]
        )


@dataclass(frozen=True)
class Metrics:
    """Everything metrics.json holds (docs/metrics.md), in its order. The distance error
    compares `compared_estimate_m` with `compared_reference_m` (both paths smoothed alike);
    the heading's two entries are there with a heading error series."""

    poses: int
    associated: int
    duration_s: float
    alignment_method: str
    alignment_rotation: list[list[float]]
    alignment_translation_m: list[float]
    path_length_m: float
    estimate_path_length_m: float
    final_position_error_m: float
    final_horizontal_error_m: float
    final_vertical_error_m: float
    final_error_percent_of_distance: float | None
    distance_error_percent: float | None
    compared_estimate_m: float
    compared_reference_m: float
    ate: Ate
    rpe: Rpe
    errors: Errors
    drift: DriftRates
    smoothness_estimate: Smoothness
    smoothness_reference: Smoothness
    reference_glitches: Glitches
    final_heading_error_deg: float | None = None
    heading_error_deg_per_m: float | None = None
    has_heading: bool = False

    def to_json(self) -> Json:
        """metrics.json's content (NaN and inf as they are: `metrics.json_safe` writes them
        as null)."""
        out: Json = {
            "poses": self.poses,
            "associated": self.associated,
            "duration_s": self.duration_s,
            "alignment": {
                "method": self.alignment_method,
                "rotation": self.alignment_rotation,
                "translation_m": self.alignment_translation_m,
            },
            "path_length_m": self.path_length_m,
            "estimate_path_length_m": self.estimate_path_length_m,
            "final_position_error_m": self.final_position_error_m,
            "final_horizontal_error_m": self.final_horizontal_error_m,
            "final_vertical_error_m": self.final_vertical_error_m,
            "final_error_percent_of_distance": self.final_error_percent_of_distance,
            "distance_error_percent": self.distance_error_percent,
            "distance_compared_m": {
                "estimate": self.compared_estimate_m,
                "reference": self.compared_reference_m,
            },
            "ate": self.ate.to_json(),
            "rpe": self.rpe.to_json(),
            "errors": self.errors.to_json(),
            "drift": self.drift.to_json(),
            "smoothness": {
                "estimate": self.smoothness_estimate.to_json(),
                "reference": self.smoothness_reference.to_json(),
            },
            "reference_glitches": self.reference_glitches.to_json(),
        }
        if self.has_heading:
            out["final_heading_error_deg"] = self.final_heading_error_deg
            out["heading_error_deg_per_m"] = self.heading_error_deg_per_m
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Metrics:
        al, both, sm = d["alignment"], d["distance_compared_m"], d["smoothness"]
        return cls(
            d["poses"],
            d["associated"],
            d["duration_s"],
            al["method"],
            al["rotation"],
            al["translation_m"],
            d["path_length_m"],
            d["estimate_path_length_m"],
            d["final_position_error_m"],
            d["final_horizontal_error_m"],
            d["final_vertical_error_m"],
            d["final_error_percent_of_distance"],
            d["distance_error_percent"],
            both["estimate"],
            both["reference"],
            Ate.from_json(d["ate"]),
            Rpe.from_json(d["rpe"]),
            Errors.from_json(d["errors"]),
            DriftRates.from_json(d["drift"]),
            Smoothness(**sm["estimate"]),
            Smoothness(**sm["reference"]),
            Glitches.from_json(d["reference_glitches"]),
            d.get("final_heading_error_deg"),
            d.get("heading_error_deg_per_m"),
            "final_heading_error_deg" in d,
        )
