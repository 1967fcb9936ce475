"""Ground-distance sensors: coil height above the ground from the slant ranges.

Model. Sensor k sits at ``s_b`` (body) and looks along the unit ``d_b``; the ground under the
head is level at ``upward = g`` (g, the ground offset, is a filter state: the local height of
the rough surface about the mean ``upward = 0``, a first-order Gauss-Markov process in the
distance travelled, sd ``ground_roughness_sd``, correlation ``ground_correlation_m``). With
``a = R (s_b - l)`` and ``d = R d_b``::

    range = -(p_up + a_up - g) / d_up

so the tilt correction is exact (not a cosine approximation). The Jacobian always has the
position and the ground offset; the attitude columns (``d(a_up)/d phi = (a_n, -a_e, 0)``,
``R = (I + [phi]x) R_hat``) only while the filter's tilt is worse than ``par[8]``
(``range_tilt_above_sd``, 0.5 deg). The two footprints lie 0.24 m apart on a surface rough
by about 1 cm, so their difference reads the tilt ~2 deg wrong, and the same spots return
every sweep: the error repeats instead of averaging. Fused all the time, it became a
confident tilt bias that the accelerometers turned into a drift along the head's x axis, the
one direction the marker lines do not see (pinpoint seed 6: 24.7 mm horizontal RMSE with the
attitude columns always on, 9.5 mm without; docs/navigation.md, "Ground range"). The inertial
tilt is 0.13-0.35 deg (sd) in a sweep, so the ranges then add only that bias; after an IMU
fault (a dropout, a stuck gyro) the tilt sd reaches degrees, and there the ranges are what
levels the head again (without them seed 5 diverged after a 0.3 s stuck gyro). The
attitude's own error enters the range through ``a`` by about 1 mm (sensors 0.06-0.18 m from
the IMU, tilt sd 0.3 deg), small against the 4 mm of roughness in the noise; it is not added.

Noise: the sensor's own noise plus half the roughness (the part the two footprints, 0.24 m
apart, do not share). Vegetation returns short by centimetres: rejected by the innovation
gate (default 5 sigma; ``gates = (("range", 3.0),)`` tightens it). Control: the compiled
filter fuses a sensor again
only after the head moved ``range_spacing_m`` (consecutive readings over one spot carry the
same ground error) and only when the sensor looks down (``d_up < -0.5``).

Row parameters: ``par[0:3]`` s_b, ``par[3:6]`` d_b, ``par[6]`` sensor index, ``par[7]`` the
spacing [m], ``par[8]`` the tilt sd [rad] above which the range also corrects the tilt.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sweepmap.navigation.aiding.rows import KIND_RANGE, Rows, empty_rows, make_rows, nearest_epoch
from sweepmap.navigation.config import RANGE, NavigationConfig
from sweepmap.types import FloatArray, RangeData, RangeSensorConfig

MAX_SENSORS = 16


def range_control(
    data: RangeData | None,
    sensors: tuple[RangeSensorConfig, ...],
    imu_time: FloatArray,
    config: NavigationConfig,
) -> Rows:
    """One row per finite reading inside the IMU log (each its own group)."""
    if data is None or not sensors or len(data.time) == 0:
        return empty_rows()
    tables = []
    t = np.asarray(data.time, float)
    inside = (t > imu_time[0]) & (t < imu_time[-1])
    var = config.range_noise_sd**2 + (0.5 * config.ground_roughness_sd) ** 2
    for k, s in enumerate(sensors[:MAX_SENSORS]):
        ok = inside & np.isfinite(data.ranges[:, k]) & (data.ranges[:, k] > 0)
        idx = np.flatnonzero(ok)
        n = len(idx)
        par = np.zeros((n, 9))
        par[:, 0:3] = s.position_b
        par[:, 3:6] = s.direction_b
        par[:, 6] = k
        par[:, 7] = config.range_spacing_m
        par[:, 8] = config.range_tilt_above_sd
        tables.append(
            make_rows(
                nearest_epoch(imu_time, t[idx]),
                np.arange(n) + k * len(t),
                RANGE,
                KIND_RANGE,
                data.ranges[idx, k],
                np.full(n, var),
                par,
                t[idx],
            )
        )
    from sweepmap.navigation.aiding.rows import concatenate

    return concatenate(tables)


@njit(cache=True)
def range_model(  # type: ignore[no-untyped-def]
    x, r, par, z, lever_b, h, p
):
    """Innovation of a slant range; Jacobian into the zeroed ``h`` (numba). ``p`` is the
    filter's covariance: the attitude columns only while its tilt sd exceeds ``par[8]``."""
    s0, s1, s2 = par[0] - lever_b[0], par[1] - lever_b[1], par[2] - lever_b[2]
    a2 = r[2, 0] * s0 + r[2, 1] * s1 + r[2, 2] * s2
    den = r[2, 0] * par[3] + r[2, 1] * par[4] + r[2, 2] * par[5]
    num = x[2] + a2 - x[16]
    pred = -num / den
    h[2] = -1.0 / den
    h[15] = 1.0 / den
    lim = par[8] * par[8]
    if p[6, 6] > lim or p[7, 7] > lim:
        # the footprints' ground difference is a repeatable tilt error (module docstring):
        # worth fusing only when the inertial tilt is worse than it
        a0 = r[0, 0] * s0 + r[0, 1] * s1 + r[0, 2] * s2
        a1 = r[1, 0] * s0 + r[1, 1] * s1 + r[1, 2] * s2
        d0 = r[0, 0] * par[3] + r[0, 1] * par[4] + r[0, 2] * par[5]
        d1 = r[1, 0] * par[3] + r[1, 1] * par[4] + r[1, 2] * par[5]
        h[6] = -a1 / den + num / den**2 * d1
        h[7] = a0 / den - num / den**2 * d0
    return z - pred


@njit(cache=True)
def range_looks_down(r, par) -> bool:  # type: ignore[no-untyped-def]
    """Control: the sensor's direction is within 60 deg of straight down (numba)."""
    return bool(r[2, 0] * par[3] + r[2, 1] * par[4] + r[2, 2] * par[5] < -0.5)
