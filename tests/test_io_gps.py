"""GPS <-> UTM: known points, an independent implementation (PROJ), round trips, zones, errors."""

from __future__ import annotations

import numpy as np
import pytest

from vinelpr.errors import GpsError
from vinelpr.io import latlon_to_utm, parse_utm_zone, utm_to_latlon, utm_zone

SITE_LAT, SITE_LON = 45.372, 7.789  # the TEMPO-VINE vineyard, Piedmont


def test_site_lands_in_32n_near_the_rough_figure() -> None:
    easting, northing, zone = latlon_to_utm(SITE_LAT, SITE_LON)
    assert zone == "32N"
    assert abs(easting - 405_150) < 100
    assert abs(northing - 5_025_050) < 100


def test_site_exact_to_the_millimetre() -> None:
    # Computed with PROJ 9 (pyproj 3.7.2, +proj=utm +zone=32 +datum=WGS84).
    easting, northing, _ = latlon_to_utm(SITE_LAT, SITE_LON)
    assert easting == pytest.approx(405_174.387, abs=1e-3)
    assert northing == pytest.approx(5_024_989.477, abs=1e-3)


def test_published_geoconvert_example() -> None:
    # GeographicLib's GeoConvert manual:
    # "echo 33.3 44.4 | GeoConvert -u" prints "38n 444140.54 3684706.36"
    easting, northing, zone = latlon_to_utm(33.3, 44.4)
    assert zone == "38N"
    assert easting == pytest.approx(444_140.54, abs=0.005)
    assert northing == pytest.approx(3_684_706.36, abs=0.005)


def test_central_meridian_gives_scaled_meridian_arc() -> None:
    # On the central meridian: easting 500 km, northing k0 times the meridian arc
    # (WGS84 arc from the equator to 45 deg: 4,984,944.378 m).
    easting, northing, _ = latlon_to_utm(45.0, 9.0)
    assert easting == pytest.approx(500_000.0, abs=1e-6)
    assert northing == pytest.approx(0.9996 * 4_984_944.378, abs=1e-3)
    easting, northing, _ = latlon_to_utm(0.0, 9.0, zone="32N")
    assert (easting, northing) == (pytest.approx(500_000.0), pytest.approx(0.0, abs=1e-9))


def test_southern_hemisphere_point() -> None:
    # Sydney Opera House; PROJ 9: 56S E 334900.570 N 6252288.753.
    easting, northing, zone = latlon_to_utm(-33.8568, 151.2153)
    assert zone == "56S"
    assert easting == pytest.approx(334_900.570, abs=1e-3)
    assert northing == pytest.approx(6_252_288.753, abs=1e-3)
    lat, lon = utm_to_latlon(easting, northing, zone)
    assert (lat, lon) == (pytest.approx(-33.8568, abs=1e-9), pytest.approx(151.2153, abs=1e-9))
    # just south of the equator: false northing of 10,000 km minus a little
    _, northing, zone = latlon_to_utm(-0.0001, 9.0)
    assert zone == "32S"
    assert 9_999_980 < northing < 10_000_000


def test_swapped_latitude_and_longitude_give_a_far_point() -> None:
    _, good_n, good_zone = latlon_to_utm(SITE_LAT, SITE_LON)
    _, bad_n, bad_zone = latlon_to_utm(SITE_LON, SITE_LAT)
    assert (good_zone, bad_zone) == ("32N", "38N")  # 45.372 E lies in zone 38
    assert abs(bad_n - good_n) > 4_000_000  # 7.8 deg instead of 45.4 deg north
    # forced into the site's zone, the swapped point falls off the UTM grid: refused
    with pytest.raises(GpsError, match="outside the UTM range of zone 32N"):
        latlon_to_utm(SITE_LON, SITE_LAT, zone="32N")


def test_round_trip_everywhere_within_1e9_degrees() -> None:
    rng = np.random.default_rng(11)
    for number in rng.permutation(np.arange(1, 61))[:20]:
        for north in (True, False):
            lat = rng.uniform(0.0, 84.0, 300) if north else rng.uniform(-80.0, 0.0, 300)
            lon = (6.0 * number - 183.0) + rng.uniform(-3.0, 3.0, 300)
            lon = (lon + 180.0) % 360.0 - 180.0
            zone = f"{number}{'N' if north else 'S'}"
            easting, northing, _ = latlon_to_utm(lat, lon, zone=zone)
            back_lat, back_lon = utm_to_latlon(easting, northing, zone)
            np.testing.assert_allclose(back_lat, lat, rtol=0, atol=1e-9)
            dlon = (back_lon - lon + 180.0) % 360.0 - 180.0
            np.testing.assert_allclose(dlon, 0.0, rtol=0, atol=1e-9)


def test_matches_proj_to_the_millimetre() -> None:
    pyproj = pytest.importorskip("pyproj")
    rng = np.random.default_rng(5)
    for number, north in [(32, True), (33, False), (1, True), (60, False), (17, True)]:
        lat = rng.uniform(0.0, 84.0, 2000) if north else rng.uniform(-80.0, 0.0, 2000)
        lon = (6.0 * number - 183.0) + rng.uniform(-3.5, 3.5, 2000)
        lon = (lon + 180.0) % 360.0 - 180.0
        zone = f"{number}{'N' if north else 'S'}"
        crs = f"+proj=utm +zone={number} {'' if north else '+south'} +datum=WGS84"
        proj = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        ref_e, ref_n = proj.transform(lon, lat)
        easting, northing, _ = latlon_to_utm(lat, lon, zone=zone)
        np.testing.assert_allclose(easting, ref_e, rtol=0, atol=1e-3)
        np.testing.assert_allclose(northing, ref_n, rtol=0, atol=1e-3)
        back_lat, back_lon = utm_to_latlon(ref_e, ref_n, zone)
        np.testing.assert_allclose(back_lat, lat, rtol=0, atol=1e-8)
        np.testing.assert_allclose(back_lon, lon, rtol=0, atol=1e-8)


def test_shapes_and_scalars() -> None:
    lat = np.full((2, 3), SITE_LAT)
    easting, northing, zone = latlon_to_utm(lat, SITE_LON)
    assert easting.shape == northing.shape == (2, 3)
    assert zone == "32N"
    easting, northing, _ = latlon_to_utm(SITE_LAT, SITE_LON)
    assert isinstance(easting, float) and isinstance(northing, float)
    lat_back, lon_back = utm_to_latlon([easting, easting], northing, "32N")
    assert lat_back.shape == lon_back.shape == (2,)
    empty_e, empty_n, _ = latlon_to_utm([], [], zone="32N")
    assert empty_e.shape == empty_n.shape == (0,)


@pytest.mark.parametrize(
    ("lat", "lon", "zone"),
    [
        (45.372, 7.789, "32N"),
        (45.0, 2.9, "31N"),
        (60.0, 5.0, "32N"),  # Norway: zone 32 widened west
        (60.0, 2.9, "31N"),
        (55.9, 5.0, "31N"),
        (78.2, 8.9, "31N"),  # Svalbard
        (78.2, 9.1, "33N"),
        (78.2, 25.0, "35N"),
        (78.2, 40.0, "37N"),
        (-33.0, -70.6, "19S"),
        (10.0, 179.99, "60N"),
        (10.0, -180.0, "1N"),
    ],
)
def test_zone_inference(lat: float, lon: float, zone: str) -> None:
    assert utm_zone(lat, lon) == zone
    assert latlon_to_utm(lat, lon)[2] == zone


def test_zone_from_mean_position_and_forced_zone() -> None:
    # a track crossing from zone 32 into 33 stays in one frame: the zone of its mean
    lat = np.full(5, 45.0)
    lon = np.array([11.0, 11.5, 12.0, 12.5, 13.4])
    _, _, zone = latlon_to_utm(lat, lon)
    assert zone == "33N"
    forced_e, _, forced = latlon_to_utm(lat, lon, zone="32N")
    assert forced == "32N"
    assert forced_e[-1] > 800_000  # far east of zone 32's central meridian, but one frame
    # across the antimeridian the mean longitude is near 180, not 0
    assert utm_zone([0.0, 0.0], [179.9, -179.9]) in ("1N", "60N")


@pytest.mark.parametrize("zone", ["32n", " 32N ", "32 S", "1S", "60N"])
def test_zone_strings_accepted(zone: str) -> None:
    number, north = parse_utm_zone(zone)
    assert 1 <= number <= 60 and north == zone.strip().upper().endswith("N")


@pytest.mark.parametrize("zone", ["32", "61N", "0N", "32T", "N32", "", "32NN", 32, None])
def test_bad_zone_strings(zone) -> None:
    with pytest.raises(GpsError, match="UTM zone"):
        parse_utm_zone(zone)


def test_bad_zone_string_in_conversion() -> None:
    with pytest.raises(GpsError, match="MGRS latitude bands are not accepted"):
        latlon_to_utm(SITE_LAT, SITE_LON, zone="32T")


@pytest.mark.parametrize(
    ("lat", "lon", "message"),
    [
        (np.nan, 7.0, "NaN or infinite"),
        (45.0, np.inf, "NaN or infinite"),
        (84.5, 7.0, "outside the UTM range"),
        (-80.5, 7.0, "outside the UTM range"),
        (95.0, 45.0, "did you swap latitude and longitude"),
        (45.0, 190.0, "longitude outside"),
    ],
)
def test_bad_positions(lat: float, lon: float, message: str) -> None:
    with pytest.raises(GpsError, match=message):
        latlon_to_utm([45.0, lat], [7.0, lon])


def test_other_errors() -> None:
    with pytest.raises(GpsError, match="from no positions"):
        latlon_to_utm([], [])
    with pytest.raises(GpsError, match="degrees of longitude from the central meridian"):
        latlon_to_utm(45.0, 60.0, zone="32N")
    with pytest.raises(GpsError, match="NaN or infinite"):
        utm_to_latlon([400_000.0, np.nan], 5_000_000.0, "32N")
    with pytest.raises(GpsError, match="bad UTM zone"):
        utm_to_latlon(400_000.0, 5_000_000.0, "32X")
