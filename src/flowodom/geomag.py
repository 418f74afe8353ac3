"""The Earth's main magnetic field at a site and date: declination, inclination, strength.

The model is IGRF-14 (IAGA, 2024), evaluated by `ppigrf`, IAGA's own pure-Python code: the
definitive field (DGRF) from 1900 to 2020 and the forecast from 2020 to 2030. A log of 2014
gets the field that was measured then, not a forecast made years before; WMM2025 and IGRF-14
agree to a few tenths of a degree of declination away from the magnetic poles (tested against
NOAA's published WMM2025 test values), far below the anomaly of a site or a vehicle's iron.

`field_at` is the field of one place and time; `site_field` resolves `[site]` (latitude,
longitude, date, a declination given by hand) into the field a run uses and one line saying
where it came from.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError

MODEL = "IGRF-14"
# IGRF-14's coefficients run from 1900.0 to its forecast's end, 2030.0.
FIRST_DATE = dt.date(1900, 1, 1)
LAST_DATE = dt.date(2030, 1, 1)
# A log without a date is taken to be of these years (the optical-flow sensors' era): the
# model's field in the middle of them, its declination's largest change over them added to
# the heading's uncertainty, as an autopilot's built-in declination table is of one epoch.
UNDATED_YEARS = (2010, 2029)
UNDATED_DAY = dt.date(2020, 1, 1)


@dataclass(frozen=True)
class Field:
    """The main field at one place and time.

    `declination_rad`: magnetic north east of true north (positive east); `inclination_rad`:
    the field below the horizontal (positive down: northern hemisphere); `strength_uT`: its
    magnitude (microtesla)."""

    declination_rad: float
    inclination_rad: float
    strength_uT: float
    model: str = MODEL

    def enu_uT(self) -> NDArray[np.float64]:
        """The field vector in the local ENU frame (east, north, up), microtesla."""
        h = self.strength_uT * math.cos(self.inclination_rad)
        return np.array(
            [
                h * math.sin(self.declination_rad),
                h * math.cos(self.declination_rad),
                -self.strength_uT * math.sin(self.inclination_rad),
            ]
        )

    def text(self) -> str:
        """One line for a person: declination, inclination and strength."""
        return (
            f"declination {math.degrees(self.declination_rad):+.2f} deg, inclination "
            f"{math.degrees(self.inclination_rad):+.2f} deg, {self.strength_uT:.1f} uT"
        )


def parse_date(text: str, where: str = "[site] date") -> dt.date:
    """An ISO date ('2014-08-15') or date and time ('2014-08-15T10:30:00Z') as a date;
    ConfigError naming `where` for anything else."""
    try:
        day = dt.datetime.fromisoformat(text.strip()).date()
    except ValueError:
        raise ConfigError(where, f"{text!r} is not an ISO date (e.g. 2014-08-15)") from None
    return day


def decimal_year(day: dt.date) -> float:
    """The date as a decimal year at its noon (2014-07-02 -> 2014.5)."""
    start = dt.date(day.year, 1, 1)
    length = (dt.date(day.year + 1, 1, 1) - start).days
    return day.year + ((day - start).days + 0.5) / length


def field_at(lat_deg: float, lon_deg: float, alt_m: float, day: dt.date) -> Field:
    """The IGRF-14 main field at geodetic latitude and longitude (deg), height above the
    WGS84 ellipsoid (m), on `day` (1900-01-01 to 2030-01-01). ValueError outside them."""
    if not (FIRST_DATE <= day <= LAST_DATE):
        raise ValueError(f"{day.isoformat()} is outside {MODEL}'s span {FIRST_DATE}..{LAST_DATE}")
    if not (-90.0 <= lat_deg <= 90.0 and math.isfinite(lon_deg) and math.isfinite(alt_m)):
        raise ValueError(f"no field at latitude {lat_deg}, longitude {lon_deg}, height {alt_m}")
    if not -1e3 <= alt_m <= 1e6:
        raise ValueError(f"height {alt_m:g} m is not near the Earth's surface")
    return _field(float(lat_deg), float(lon_deg) % 360.0, float(alt_m), day)


def _enu_nT(
    lat_deg: float, lon_deg: float, alt_m: float, days: list[dt.date]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The field's east, north and up components (nT) on each day's noon: one call of the
    model for all of them (each call reads and interpolates its coefficients, ~60 ms)."""
    import ppigrf  # pandas and the coefficient file: only for the runs that need a field

    noons = [dt.datetime(d.year, d.month, d.day, 12) for d in days]
    be, bn, bu = (np.ravel(c) for c in ppigrf.igrf(lon_deg, lat_deg, alt_m / 1e3, noons))
    return be, bn, bu


@lru_cache(maxsize=64)
def _field(lat_deg: float, lon_deg: float, alt_m: float, day: dt.date) -> Field:
    be, bn, bu = (float(c[0]) for c in _enu_nT(lat_deg, lon_deg, alt_m, [day]))
    horizontal = math.hypot(be, bn)
    return Field(math.atan2(be, bn), math.atan2(-bu, horizontal), math.hypot(horizontal, bu) / 1e3)


@dataclass(frozen=True)
class SiteField:
    """The field a run uses: `declination_rad` (always known when this exists), the model's
    `field` when the site and date are known (None for a declination given by hand alone),
    and `note`, one line saying what was used."""

    declination_rad: float
    field: Field | None
    note: str
    declination_sigma_rad: float = 0.0  # the largest error of an undated log's declination


def site_field(
    site: Mapping[str, Any], alt_m: float = 0.0, where: str = "[site]"
) -> SiteField | None:
    """`[site]` resolved: `declination_deg` when set (the model's inclination and strength
    beside it where the site is known), else the model's field at `latitude_deg`,
    `longitude_deg` and `date` (alt_m: the site's height, m; without a date, UNDATED_DAY's
    field and the declination's largest change over UNDATED_YEARS as its uncertainty). None
    when neither is possible; ConfigError for a date outside the model, naming `where` (where
    `site.date` was set)."""
    lat, lon = float(site["latitude_deg"]), float(site["longitude_deg"])
    text, given = str(site["date"]), float(site["declination_deg"])
    alt = alt_m if math.isfinite(alt_m) else 0.0
    model, sigma, undated = None, 0.0, ""
    if math.isfinite(lat) and math.isfinite(lon):
        day = parse_date(text, where) if text else UNDATED_DAY
        if not FIRST_DATE <= day <= LAST_DATE:
            message = f"site.date {text!r} is outside {MODEL}'s span {FIRST_DATE}..{LAST_DATE}"
            raise ConfigError(where, message, key="site.date")
        try:
            model = field_at(lat, lon, alt, day)
        except ValueError as e:  # the position: the latitude's domain is checked, a height not
            raise ConfigError(where, str(e)) from None
        where = f"{MODEL} at {lat:.4f}, {lon:.4f} on {day.isoformat()}"
        if not text:
            sigma = _undated_sigma(lat, lon, alt, model.declination_rad)
            first, last = UNDATED_YEARS
            undated = (
                f"; no [site] date, so the middle of {first}-{last}, within "
                f"{math.degrees(sigma):.2f} deg of any day of them: set [site] date for the log's"
            )
    if math.isfinite(given):
        note = f"magnetic declination {given:+.2f} deg from [site] declination_deg"
        if model is not None:
            own = math.degrees(model.declination_rad)
            note += f" ({where} says {own:+.2f} deg)"
        return SiteField(math.radians(given), model, note)
    if model is None:
        return None
    note = f"magnetic field: {model.text()} ({where}{undated})"
    return SiteField(model.declination_rad, model, note, sigma)


@lru_cache(maxsize=16)
def _undated_sigma(lat: float, lon: float, alt: float, declination_rad: float) -> float:
    """The declination's largest distance (rad) from `declination_rad` over UNDATED_YEARS,
    from the model on each year's first day and the last year's end."""
    first, last = UNDATED_YEARS
    days = [dt.date(y, 1, 1) for y in range(first, last + 1)] + [dt.date(last, 12, 31)]
    be, bn, _ = _enu_nT(lat, lon % 360.0, alt, days)
    d = np.arctan2(be, bn)
    return float(np.max(np.abs(np.angle(np.exp(1j * (d - declination_rad))))))


def missing_site(site: Mapping[str, Any]) -> str:
    """What `site_field` lacked, for a note: the keys to set."""
    lack = [k for k in ("latitude_deg", "longitude_deg") if not math.isfinite(float(site[k]))]
    keys = ", ".join(f"[site] {k}" for k in lack)
    return f"no magnetic declination: set [site] declination_deg, or {keys} for {MODEL}'s"
