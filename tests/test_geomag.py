"""The geomagnetic field model (IGRF-14 through ppigrf) against published values, and `[site]`."""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest

from flowodom.config import build_config
from flowodom.errors import ConfigError
from flowodom.geomag import decimal_year, field_at, parse_date, site_field

# NOAA/NCEI's published test values of WMM2025 (the model report's table,
# WMM2025_FINAL_TEST_VALUES): decimal year, height km, geodetic lat, lon (deg), declination,
# inclination (deg), total intensity F (nT). IGRF-14 and WMM2025 are fitted to the same
# satellite data independently, so they differ by a little: the tolerances below.
WMM2025 = [
    (2025.0, 65, 43, 93, 0.50, 64.10, 55627),
    (2025.0, 51, -33, 109, -5.49, -67.50, 57055),
    (2025.0, 39, -59, -8, -15.75, -58.55, 28590),
    (2025.0, 3, -50, -103, 27.96, -54.89, 38432),
    (2025.0, 94, -29, -110, 15.74, -38.25, 30793),
    (2025.0, 66, 14, 143, -0.19, 12.82, 35899),
    (2025.0, 18, 0, 21, 1.29, -26.06, 32595),
    (2025.5, 69, 38, -144, 12.93, 56.97, 42374),
    (2025.5, 44, 33, -118, 11.10, 57.89, 44543),
    (2026.5, 14, 0, 80, -3.10, -17.15, 41327),
    (2027.0, 44, 22, 174, 6.46, 31.89, 33999),
    (2028.5, 11, 34, 0, 1.57, 46.77, 42471),
    (2029.0, 41, 42, -19, -4.13, 56.44, 44320),
]


def _day(year: float) -> dt.date:
    """The date whose noon is the decimal year (the test table's epochs)."""
    y = int(year)
    length = (dt.date(y + 1, 1, 1) - dt.date(y, 1, 1)).days
    return dt.date(y, 1, 1) + dt.timedelta(days=round((year - y) * length - 0.5))


@pytest.mark.parametrize("row", WMM2025, ids=lambda r: f"{r[0]}-{r[2]}-{r[3]}")
def test_igrf14_against_noaa_wmm2025_test_values(row: tuple) -> None:
    year, h_km, lat, lon, d, i, f = row
    day = _day(year)
    assert abs(decimal_year(day) - year) < 1.5e-3
    got = field_at(lat, lon, h_km * 1e3, day)
    assert math.degrees(got.declination_rad) == pytest.approx(d, abs=0.1)
    assert math.degrees(got.inclination_rad) == pytest.approx(i, abs=0.1)
    assert got.strength_uT * 1e3 == pytest.approx(f, rel=1e-3)


def test_the_field_vector_agrees_with_its_angles() -> None:
    f = field_at(-37.87, 144.76, 0.0, dt.date(2014, 8, 15))
    e, n, u = f.enu_uT()
    assert math.hypot(e, n, u) == pytest.approx(f.strength_uT, rel=1e-12)
    assert math.atan2(e, n) == pytest.approx(f.declination_rad, abs=1e-12)
    # Southern hemisphere: the field points up out of the ground.
    assert u > 0 and f.inclination_rad < 0


def test_melbourne_2014_declination_matches_the_px4flow_logs() -> None:
    """The shared px4flow-quad flights (Aug 2014, -37.87, 144.76): about +11.5 deg east."""
    f = field_at(-37.87, 144.76, 0.0, dt.date(2014, 8, 15))
    assert math.degrees(f.declination_rad) == pytest.approx(11.5, abs=0.3)
    # Its magnetometer's magnitude (the logs' mag.csv): about 60 uT.
    assert 55.0 < f.strength_uT < 65.0


def test_the_definitive_field_moves_with_the_years() -> None:
    """Secular variation: the same place decades apart (Boulder's declination moved west by
    about 4 deg between 1950 and 2020)."""
    old = field_at(40.0, -105.25, 1650.0, dt.date(1950, 1, 1))
    new = field_at(40.0, -105.25, 1650.0, dt.date(2020, 1, 1))
    change = math.degrees(new.declination_rad - old.declination_rad)
    assert -6.0 < change < -2.5


def test_dates_outside_the_model_are_refused() -> None:
    with pytest.raises(ValueError, match="outside IGRF-14"):
        field_at(0.0, 0.0, 0.0, dt.date(2031, 1, 1))
    with pytest.raises(ValueError, match="outside IGRF-14"):
        field_at(0.0, 0.0, 0.0, dt.date(1899, 12, 31))


def test_parse_date_takes_dates_and_times() -> None:
    assert parse_date("2014-08-15") == dt.date(2014, 8, 15)
    assert parse_date("2014-08-15T23:10:00Z") == dt.date(2014, 8, 15)
    with pytest.raises(ConfigError, match=r"\[site\] date.*not an ISO date"):
        parse_date("15/08/2014")


def test_config_checks_the_site_keys() -> None:
    cfg = build_config(sets=["site.date=2014-08-15", "site.longitude_deg=144.76"])
    assert cfg["site"]["date"] == "2014-08-15"
    with pytest.raises(ConfigError, match="site.date.*not an ISO date"):
        build_config(sets=["site.date=yesterday"])
    with pytest.raises(ConfigError, match="declination_deg"):
        build_config(sets=["site.declination_deg=200"])


def _site(**kw: object) -> dict:
    return {**dict(build_config()["site"]), **kw}


def test_site_field_uses_the_model_or_the_given_declination() -> None:
    assert site_field(_site()) is None
    model = site_field(_site(latitude_deg=-37.87, longitude_deg=144.76, date="2014-08-15"))
    assert model is not None and model.field is not None
    assert model.declination_rad == model.field.declination_rad
    assert "IGRF-14 at -37.8700, 144.7600 on 2014-08-15" in model.note
    given = site_field(
        _site(latitude_deg=-37.87, longitude_deg=144.76, date="2014-08-15", declination_deg=11.0)
    )
    assert given is not None and given.declination_rad == pytest.approx(math.radians(11.0))
    assert given.field is not None and "[site] declination_deg" in given.note
    alone = site_field(_site(declination_deg=-14.6))
    assert alone is not None and alone.field is None
    assert np.isclose(math.degrees(alone.declination_rad), -14.6)
    with pytest.raises(ConfigError, match="outside IGRF-14"):
        site_field(_site(latitude_deg=1.0, longitude_deg=2.0, date="2035-01-01"))


def test_an_undated_site_gets_the_middle_of_the_era_and_its_largest_change() -> None:
    """Without a date (most converted logs): IGRF-14 on 2020-01-01, and as the declination's
    uncertainty its largest distance from that over 2010-2029, read here from the model year
    by year; Melbourne's declination moved from +11.45 (2010) to +11.94 deg (2030)."""
    undated = site_field(_site(latitude_deg=-37.87, longitude_deg=144.76))
    assert undated is not None and undated.field is not None
    mid = field_at(-37.87, 144.76, 0.0, dt.date(2020, 1, 1)).declination_rad
    assert undated.declination_rad == mid
    ends = [
        field_at(-37.87, 144.76, 0.0, d).declination_rad
        for d in (dt.date(2010, 1, 1), dt.date(2029, 12, 31))
    ]
    sigma = math.degrees(undated.declination_sigma_rad)
    assert sigma == pytest.approx(max(abs(math.degrees(e - mid)) for e in ends), abs=0.02)
    assert 0.2 < sigma < 0.5
    assert "no [site] date" in undated.note and "2020-01-01" in undated.note
    dated = site_field(_site(latitude_deg=-37.87, longitude_deg=144.76, date="2014-08-15"))
    assert dated is not None and dated.declination_sigma_rad == 0.0


def test_an_undated_declinations_error_is_under_every_magnetic_heading() -> None:
    """The magnetometer's floor and a magnetic orientation stream's heading both carry the
    undated declination's variance; a dated site adds none."""
    from flowodom import parameters as P
    from flowodom.estimator.params import make_params

    site = ["site.latitude_deg=-37.87", "site.longitude_deg=144.76"]
    magnetic = [*site, "imu.orientation_north=magnetic", "attitude.heading_source=orientation"]
    cfg = build_config(sets=magnetic)
    known = site_field(cfg["site"])
    assert known is not None
    var = known.declination_sigma_rad**2
    prm = make_params(cfg, None, 200.0)
    floor = math.radians(cfg["attitude"]["mag_floor_deg"]) ** 2
    assert prm[P.MAG_FLOOR] == pytest.approx(floor + var, rel=1e-12)
    assert prm[P.ORI_TURN_VAR] == pytest.approx(var, rel=1e-12) and var > 0.0
    dated = make_params(build_config(sets=[*magnetic, "site.date=2014-08-15"]), None, 200.0)
    assert dated[P.ORI_TURN_VAR] == 0.0 and dated[P.MAG_FLOOR] == pytest.approx(floor)
    true_north = make_params(build_config(sets=site), None, 200.0)
    assert true_north[P.ORI_TURN_VAR] == 0.0
