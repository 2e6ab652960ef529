"""WGS84 latitude/longitude <-> UTM, vectorised.

Transverse Mercator by the Krüger series to sixth order in the third flattening
``n`` (Karney 2011, "Transverse Mercator with an accuracy of a few nanometers",
J. Geodesy 85, eqs. 7-11, 15-21, 35-36): far below a millimetre anywhere in a
UTM zone. UTM: scale ``k0 = 0.9996`` on the central meridian, false easting
500 km, false northing 10,000 km in the southern hemisphere.

Zones are strings ``"<number><hemisphere>"`` such as ``"32N"`` or ``"33S"``:
the letter is the hemisphere (N or S), not an MGRS latitude band.
"""

from __future__ import annotations

import re

import numpy as np

from vinelpr.errors import GpsError

# WGS84
A_AXIS = 6378137.0
FLATTENING = 1 / 298.257223563
K0 = 0.9996
FALSE_EASTING = 500_000.0
FALSE_NORTHING_SOUTH = 10_000_000.0
LAT_MIN, LAT_MAX = -80.0, 84.0
#: Explicit zones may be forced on points this far (degrees) from their central meridian.
MAX_LON_OFFSET = 45.0
#: Coordinates accepted as UTM (metres): eastings of the grid, northings from the equator
#: (with 100 km of slack for tracks that cross it) to the pole.
EASTING_RANGE = (0.0, 1_000_000.0)
NORTHING_RANGE = (-100_000.0, 10_100_000.0)

_N = FLATTENING / (2 - FLATTENING)
_E = np.sqrt(FLATTENING * (2 - FLATTENING))  # first eccentricity
_RECTIFYING = A_AXIS / (1 + _N) * (1 + _N**2 / 4 + _N**4 / 64 + _N**6 / 256)


def _series(coefficients: list[list[float]]) -> np.ndarray:
    """Evaluate polynomials in n; row j holds the coefficients of n**1 .. n**6."""
    powers = _N ** np.arange(1, 7)
    return np.array([np.dot(row, powers) for row in coefficients])


# Karney (2011) eq. 35: alpha_j (forward) and eq. 36: beta_j (inverse).
_ALPHA = _series(
    [
        [1 / 2, -2 / 3, 5 / 16, 41 / 180, -127 / 288, 7891 / 37800],
        [0, 13 / 48, -3 / 5, 557 / 1440, 281 / 630, -1983433 / 1935360],
        [0, 0, 61 / 240, -103 / 140, 15061 / 26880, 167603 / 181440],
        [0, 0, 0, 49561 / 161280, -179 / 168, 6601661 / 7257600],
        [0, 0, 0, 0, 34729 / 80640, -3418889 / 1995840],
        [0, 0, 0, 0, 0, 212378941 / 319334400],
    ]
)
_BETA = _series(
    [
        [1 / 2, -2 / 3, 37 / 96, -1 / 360, -81 / 512, 96199 / 604800],
        [0, 1 / 48, 1 / 15, -437 / 1440, 46 / 105, -1118711 / 3870720],
        [0, 0, 17 / 480, -37 / 840, -209 / 4480, 5569 / 90720],
        [0, 0, 0, 4397 / 161280, -11 / 504, -830251 / 7257600],
        [0, 0, 0, 0, 4583 / 161280, -108847 / 3991680],
        [0, 0, 0, 0, 0, 20648693 / 638668800],
    ]
)
_J2 = 2 * np.arange(1, 7, dtype=np.float64)  # 2j for j = 1..6

_ZONE_RE = re.compile(r"^\s*(\d{1,2})\s*([A-Za-z])\s*$")


def parse_utm_zone(zone: str) -> tuple[int, bool]:
    """Parse ``"32N"`` / ``"33s"`` into (zone number 1..60, northern hemisphere?)."""
    if not isinstance(zone, str):
        raise GpsError(f"UTM zone must be a string like '32N', got {zone!r}")
    match = _ZONE_RE.match(zone)
    if not match:
        raise GpsError(f"bad UTM zone {zone!r}: expected a number 1-60 and N or S, e.g. '32N'")
    number, letter = int(match.group(1)), match.group(2).upper()
    if not 1 <= number <= 60:
        raise GpsError(f"bad UTM zone {zone!r}: the zone number must be 1-60")
    if letter not in "NS":
        raise GpsError(
            f"bad UTM zone {zone!r}: the letter must be the hemisphere N or S "
            "(MGRS latitude bands are not accepted)"
        )
    return number, letter == "N"


def _zone_number(lat: float, lon: float) -> int:
    """UTM zone number of one position, with the Norway and Svalbard exceptions."""
    lon = (lon + 180.0) % 360.0 - 180.0
    number = min(int(np.floor((lon + 180.0) / 6.0)) + 1, 60)
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        return 32
    if 72.0 <= lat <= 84.0 and 0.0 <= lon < 42.0:
        if lon < 9.0:
            return 31
        if lon < 21.0:
            return 33
        if lon < 33.0:
            return 35
        return 37
    return number


def _check_latlon(lat: np.ndarray, lon: np.ndarray) -> None:
    bad = ~(np.isfinite(lat) & np.isfinite(lon))
    if bad.any():
        raise GpsError(f"{int(bad.sum())} positions have NaN or infinite latitude/longitude")
    if lat.size and (lat.min() < LAT_MIN or lat.max() > LAT_MAX):
        raise GpsError(
            f"latitude outside the UTM range [{LAT_MIN}, {LAT_MAX}] degrees "
            f"(min {lat.min():.6f}, max {lat.max():.6f}); did you swap latitude and longitude?"
        )
    if lon.size and (lon.min() < -180.0 or lon.max() > 180.0):
        raise GpsError(
            f"longitude outside [-180, 180] degrees (min {lon.min():.6f}, max {lon.max():.6f})"
        )


def utm_zones(lat: np.ndarray | float, lon: np.ndarray | float) -> np.ndarray:
    """The UTM zone of every position (``"32N"``...), as an array of strings."""
    lat_arr, lon_arr = np.broadcast_arrays(
        np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    )
    _check_latlon(lat_arr, lon_arr)
    wrapped = _wrap(lon_arr)
    number = np.minimum(np.floor((wrapped + 180.0) / 6.0).astype(np.int64) + 1, 60)
    norway = (lat_arr >= 56.0) & (lat_arr < 64.0) & (wrapped >= 3.0) & (wrapped < 12.0)
    number = np.where(norway, 32, number)
    svalbard = (lat_arr >= 72.0) & (lat_arr <= 84.0) & (wrapped >= 0.0) & (wrapped < 42.0)
    bands = np.select([wrapped < 9.0, wrapped < 21.0, wrapped < 33.0], [31, 33, 35], 37)
    number = np.where(svalbard, bands, number)
    hemisphere = np.where(lat_arr >= 0.0, "N", "S")
    return np.char.add(number.astype(str), hemisphere)


def utm_zone(lat: np.ndarray | float, lon: np.ndarray | float) -> str:
    """The UTM zone (e.g. ``"32N"``) of the mean position of the data."""
    lat_arr = np.asarray(lat, dtype=np.float64)
    lon_arr = np.asarray(lon, dtype=np.float64)
    lat_arr, lon_arr = np.broadcast_arrays(lat_arr, lon_arr)
    if lat_arr.size == 0:
        raise GpsError("cannot infer a UTM zone from no positions")
    _check_latlon(lat_arr, lon_arr)
    mean_lat = float(lat_arr.mean())
    # Circular mean, so that data on both sides of the antimeridian average correctly.
    rad = np.radians(lon_arr)
    mean_lon = float(np.degrees(np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())))
    number = _zone_number(mean_lat, mean_lon)
    return f"{number}{'N' if mean_lat >= 0 else 'S'}"


def _central_meridian(number: int) -> float:
    return 6.0 * number - 183.0


def _wrap(degrees: np.ndarray) -> np.ndarray:
    return (degrees + 180.0) % 360.0 - 180.0


def _scalar_or_array(value: np.ndarray, scalar: bool) -> np.ndarray | float:
    return float(value) if scalar else value


def latlon_to_utm(
    lat: np.ndarray | float, lon: np.ndarray | float, zone: str | None = None
) -> tuple[np.ndarray | float, np.ndarray | float, str]:
    """Convert WGS84 latitude/longitude (degrees) to UTM (easting, northing, zone).

    Arrays broadcast together and give arrays; scalars give floats. With
    ``zone=None`` all points go into the zone of the data's mean position (Norway
    and Svalbard exceptions included); an explicit zone such as ``"32N"`` forces
    every point into that zone. Raises :class:`GpsError` for NaN/inf, latitudes
    outside [-80, 84], longitudes outside [-180, 180], a bad zone string, or a
    point more than 45 degrees of longitude from the forced zone.
    """
    scalar = np.ndim(lat) == 0 and np.ndim(lon) == 0
    lat_arr, lon_arr = np.broadcast_arrays(
        np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    )
    _check_latlon(lat_arr, lon_arr)
    if zone is None:
        zone = utm_zone(lat_arr, lon_arr)
    number, north = parse_utm_zone(zone)
    zone = f"{number}{'N' if north else 'S'}"

    dlon = _wrap(lon_arr - _central_meridian(number))
    if dlon.size and np.abs(dlon).max() > MAX_LON_OFFSET:
        raise GpsError(
            f"positions lie up to {np.abs(dlon).max():.1f} degrees of longitude from the "
            f"central meridian of zone {zone}; more than {MAX_LON_OFFSET} is not supported"
        )
    phi = np.radians(lat_arr)
    lam = np.radians(dlon)
    # Conformal latitude: tau' = tan(chi) (Karney eq. 7-9).
    sin_phi = np.sin(phi)
    t = np.sinh(np.arctanh(sin_phi) - _E * np.arctanh(_E * sin_phi))
    cos_lam = np.cos(lam)
    xi_p = np.arctan2(t, cos_lam)
    eta_p = np.arcsinh(np.sin(lam) / np.hypot(t, cos_lam))
    # Krüger series (eq. 11), summed over j = 1..6 on a trailing axis.
    arg_xi = _J2 * xi_p[..., None]
    arg_eta = _J2 * eta_p[..., None]
    xi = xi_p + (_ALPHA * np.sin(arg_xi) * np.cosh(arg_eta)).sum(axis=-1)
    eta = eta_p + (_ALPHA * np.cos(arg_xi) * np.sinh(arg_eta)).sum(axis=-1)
    easting = FALSE_EASTING + K0 * _RECTIFYING * eta
    northing = K0 * _RECTIFYING * xi + (0.0 if north else FALSE_NORTHING_SOUTH)
    _check_utm_range(easting, northing, zone)
    return _scalar_or_array(easting, scalar), _scalar_or_array(northing, scalar), zone


def _check_utm_range(easting: np.ndarray, northing: np.ndarray, zone: str) -> None:
    """Refuse coordinates outside the UTM grid (a position far from its zone)."""
    if not easting.size:
        return
    bad = (easting < EASTING_RANGE[0]) | (easting > EASTING_RANGE[1])
    bad |= (northing < NORTHING_RANGE[0]) | (northing > NORTHING_RANGE[1])
    if bad.any():
        first = int(np.flatnonzero(bad.ravel())[0])
        raise GpsError(
            f"{int(bad.sum())} positions fall outside the UTM range of zone {zone} (first: "
            f"easting {easting.ravel()[first]:,.0f} m, northing {northing.ravel()[first]:,.0f} "
            f"m; the range is {EASTING_RANGE[0]:,.0f}..{EASTING_RANGE[1]:,.0f} m east, "
            f"{NORTHING_RANGE[0]:,.0f}..{NORTHING_RANGE[1]:,.0f} m north): positions far from "
            "the zone, or latitude and longitude swapped?"
        )


def _tau_from_conformal(tau_p: np.ndarray) -> np.ndarray:
    """Invert tau' = tau' (tau) by Newton's method (Karney eqs. 19-21)."""
    e2 = _E**2
    tau = tau_p / (1 - e2)
    for _ in range(5):
        hyp = np.hypot(1.0, tau)
        sigma = np.sinh(_E * np.arctanh(_E * tau / hyp))
        tau_p_est = tau * np.hypot(1.0, sigma) - sigma * hyp
        slope = (1 - e2) * np.hypot(1.0, tau_p_est) * hyp / (1 + (1 - e2) * tau**2)
        tau = tau + (tau_p - tau_p_est) / slope
    return tau


def utm_to_latlon(
    easting: np.ndarray | float, northing: np.ndarray | float, zone: str
) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Convert UTM easting/northing (metres) in ``zone`` (e.g. ``"32N"``) to WGS84 degrees.

    Arrays broadcast together and give arrays; scalars give floats. Raises
    :class:`GpsError` for NaN/inf or a bad zone string.
    """
    number, north = parse_utm_zone(zone)
    scalar = np.ndim(easting) == 0 and np.ndim(northing) == 0
    east, nrth = np.broadcast_arrays(
        np.asarray(easting, dtype=np.float64), np.asarray(northing, dtype=np.float64)
    )
    bad = ~(np.isfinite(east) & np.isfinite(nrth))
    if bad.any():
        raise GpsError(f"{int(bad.sum())} UTM positions have NaN or infinite coordinates")
    scale = K0 * _RECTIFYING
    xi = (nrth - (0.0 if north else FALSE_NORTHING_SOUTH)) / scale
    eta = (east - FALSE_EASTING) / scale
    arg_xi = _J2 * xi[..., None]
    arg_eta = _J2 * eta[..., None]
    xi_p = xi - (_BETA * np.sin(arg_xi) * np.cosh(arg_eta)).sum(axis=-1)
    eta_p = eta - (_BETA * np.cos(arg_xi) * np.sinh(arg_eta)).sum(axis=-1)
    sinh_eta = np.sinh(eta_p)
    cos_xi = np.cos(xi_p)
    tau_p = np.sin(xi_p) / np.hypot(sinh_eta, cos_xi)
    lat = np.degrees(np.arctan(_tau_from_conformal(tau_p)))
    lon = _wrap(_central_meridian(number) + np.degrees(np.arctan2(sinh_eta, cos_xi)))
    return _scalar_or_array(lat, scalar), _scalar_or_array(lon, scalar)
