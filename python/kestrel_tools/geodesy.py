"""The WGS-84 tangent plane the plant's truth and the autopilot's NED frame are on
(src/model/geodesy.rs): north/east metres between geodetic points, and back."""

import math

# WGS-84, as the plant and the autopilot (src/model/geodesy.rs)
WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3


def radii(lat_deg):
    """The WGS-84 meridian and prime-vertical radii at `lat_deg`, m: the tangent plane the plant's
    truth and the autopilot's NED frame are on (src/model/geodesy.rs)."""
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A * (1.0 - WGS84_E2) / w ** 1.5, WGS84_A / math.sqrt(w)


def offset(lat_deg, lon_deg, north_m, east_m):
    """The point `north_m`, `east_m` from (lat, lon), degrees, on the tangent plane at (lat, lon)."""
    meridian, prime_vertical = radii(lat_deg)
    lat = lat_deg + math.degrees(north_m / meridian)
    lon = lon_deg + math.degrees(east_m / (prime_vertical * math.cos(math.radians(lat_deg))))
    return lat, lon


def ne_between(lat0, lon0, lat1, lon1):
    """(north, east) metres from point 0 to point 1, degrees, on the tangent plane at point 0."""
    meridian, prime_vertical = radii(lat0)
    return (math.radians(lat1 - lat0) * meridian,
            math.radians(lon1 - lon0) * prime_vertical * math.cos(math.radians(lat0)))
