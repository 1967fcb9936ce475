"""The Earth seen from a few square metres: normal gravity, Earth rate, geomagnetic field.

Used by the simulator to synthesise the IMU and magnetometer, and by the processing (strapdown
mechanisation, compass, magnetometer calibration), so both sides share one model.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
from numpy.typing import NDArray

#: WGS 84 constants (NIMA TR8350.2).
WGS84_A = 6378137.0  # semi-major axis [m]
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared
GAMMA_E = 9.7803253359  # normal gravity at the equator [m/s^2]
SOMIGLIANA_K = 1.931852652458e-3
EARTH_RATE = 7.292115e-5  # [rad/s]


def normal_gravity(latitude: float, altitude_m: float = 0.0) -> float:
    """Magnitude of normal gravity [m/s^2] (Somigliana formula with the free-air gradient).

    Parameters
    ----------
    latitude : float
        Geodetic latitude [rad].
    altitude_m : float
        Height above the ellipsoid [m].

    References
    ----------
    NIMA TR8350.2 (WGS 84), eqs. 4-1 and 4-3 (second-order free-air correction).
    """
    s2 = math.sin(latitude) ** 2
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / math.sqrt(1.0 - WGS84_E2 * s2)
    return g0 * (
        1.0
        - 2.0 * altitude_m / WGS84_A * (1.0 + 0.00335281 - 2 * 0.00335281 * s2)
        + 3.0 * altitude_m**2 / WGS84_A**2
    )


def gravity_n(latitude: float, altitude_m: float = 0.0) -> NDArray[np.float64]:
    """Gravity vector in the site frame (east, north, up) [m/s^2]: ``(0, 0, -g)``."""
    return np.array([0.0, 0.0, -normal_gravity(latitude, altitude_m)])


def earth_rate_n(latitude: float) -> NDArray[np.float64]:
    """Earth's angular rate in the site frame [rad/s]: ``Omega (0, cos(lat), sin(lat))``.

    At 7.3e-5 rad/s (0.004 deg/s) it is below the ADIS16405's in-run gyro bias (0.007 deg/s)
    and far below its noise over a sweep, which is why the navigation may leave it out.
    """
    return EARTH_RATE * np.array([0.0, math.cos(latitude), math.sin(latitude)])


def geomagnetic_field_n(
    latitude: float, longitude: float, altitude_m: float, date: dt.date
) -> NDArray[np.float64]:
    """Main geomagnetic field at the site from IGRF (ppigrf), site frame ENU [uT].

    Parameters
    ----------
    latitude, longitude : float
        Geodetic coordinates [rad].
    altitude_m : float
        Height [m].
    date : datetime.date
        Epoch of the field model.

    Returns
    -------
    (3,) float
        (east, north, up) components [uT], true-north referenced.
    """
    import ppigrf  # imported here: loading its coefficient file costs ~0.2 s

    when = dt.datetime(date.year, date.month, date.day)
    be, bn, bu = ppigrf.igrf(
        math.degrees(longitude), math.degrees(latitude), altitude_m / 1000.0, when
    )
    return np.array([float(np.ravel(be)[0]), float(np.ravel(bn)[0]), float(np.ravel(bu)[0])]) * 1e-3


def declination(field_n: NDArray[np.float64]) -> float:
    """Magnetic declination [rad], positive east of true north, of a field in ENU."""
    return math.atan2(float(field_n[0]), float(field_n[1]))


def inclination(field_n: NDArray[np.float64]) -> float:
    """Magnetic inclination (dip) [rad], positive downward, of a field in ENU."""
    horizontal = math.hypot(float(field_n[0]), float(field_n[1]))
    return math.atan2(-float(field_n[2]), horizontal)


def rotate_true_to_site(
    vector_true_enu: NDArray[np.float64], azimuth: float
) -> NDArray[np.float64]:
    """Express a true-north ENU vector in site axes whose +northing is at ``azimuth`` [rad]
    (clockwise from true north)."""
    c, s = math.cos(azimuth), math.sin(azimuth)
    e, n, u = vector_true_enu
    # site easting/northing axes are true axes turned clockwise by azimuth.
    return np.array([c * e - s * n, s * e + c * n, u])
