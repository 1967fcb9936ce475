"""Static initial alignment: levelling from the accelerometer, tilt-compensated compass heading.

This is the thesis' electronic compass with tilt compensation (section 5.2.2, eqs. 1-4) and
levelling (section 5.2.3, eqs. 1-2), re-derived for the conventions of
:mod:`sweepmap.conventions`: body x forward, y left, z up; site east-north-up; Euler z-y-x
(yaw about up, counter-clockwise from +easting; positive pitch lowers the nose +x; positive
roll raises the left side +y). The thesis' formulas are written for a north-east-down frame
with z down, hence the different signs below.

Derivation
----------
With ``R_nb = Rz(yaw) Ry(pitch) Rx(roll)`` (body to site), a body at rest measures the
specific force ``f_b = R_nb^T (0, 0, g) = Rx(-roll) Ry(-pitch) (0, 0, g)``::

    f_b = g (-sin(pitch), cos(pitch) sin(roll), cos(pitch) cos(roll))

so (levelling, the analogue of the thesis' eqs. 1-2 of 5.2.3 / eqs. 2-3 of 5.2.2)::

    pitch = atan2(-f_x, hypot(f_y, f_z)),    roll = atan2(f_y, f_z).

The field measured in body axes is ``m_b = R_nb^T B_n``. Undoing pitch and roll gives the field
in the *level* frame (the site frame turned by yaw about up)::

    m_l = Ry(pitch) Rx(roll) m_b = Rz(-yaw) B_n
    m_lx = cos(pitch) m_x + sin(pitch) (sin(roll) m_y + cos(roll) m_z)
    m_ly = cos(roll) m_y - sin(roll) m_z

The horizontal field points at the magnetic north, whose direction counter-clockwise from the
site's +easting is ``pi/2 + A - D``: D is the declination (east of true north positive,
:func:`sweepmap.physics.earth.declination`), A the azimuth of the site's +northing from true
north (clockwise, ``[site] azimuth_deg``, :func:`sweepmap.physics.earth.rotate_true_to_site`).
Since ``m_l`` is that direction seen from axes turned by yaw, ``atan2(m_ly, m_lx) = pi/2 + A - D
- yaw``, i.e. (the analogue of the thesis' eq. 4 of 5.2.2)::

    yaw = pi/2 + A - D - atan2(m_ly, m_lx).

Uncertainty
-----------
To first order the tilt error is the accelerometer error across gravity divided by g:
``sd(pitch) ~ sd(f_x) / g``, ``sd(roll) ~ sd(f_y) / g`` near level (the thesis' 50 mg turn-on
bias gives 2.9 deg). The yaw error is the magnetometer error across the horizontal field
divided by ``|B_h|`` plus the tilt error times ``tan(inclination)`` (a tilt error moves the
steep field's vertical component into the horizontal plane). :func:`initial_alignment`
propagates full covariances through these formulas with a numerical Jacobian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sweepmap import rotations
from sweepmap.physics import earth
from sweepmap.types import SiteConfig

FloatArray = NDArray[np.float64]


def _scalar_or_array(x: FloatArray) -> FloatArray:
    return x[()] if x.ndim == 0 else x


def level(acc_mean_b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Pitch and roll from the specific force measured at rest (levelling).

    Parameters
    ----------
    acc_mean_b : (3,) or (N, 3) float, m/s^2
        Calibrated (bias-corrected) accelerometer mean in body axes; at rest and level it reads
        ``(0, 0, +g)``.

    Returns
    -------
    pitch, roll : float or (N,) float, rad
        ``pitch = atan2(-f_x, hypot(f_y, f_z))`` in [-pi/2, pi/2] (positive lowers the nose),
        ``roll = atan2(f_y, f_z)`` in (-pi, pi] (positive raises the left side); thesis
        section 5.2.3, eqs. 1-2, in our axes. Scalars (0-d) for a (3,) input.
    """
    f = np.asarray(acc_mean_b, dtype=float)
    fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
    pitch = np.arctan2(-fx, np.hypot(fy, fz))
    roll = np.arctan2(fy, fz)
    return _scalar_or_array(np.asarray(pitch)), _scalar_or_array(np.asarray(roll))


def specific_force_at_rest(pitch: ArrayLike, roll: ArrayLike, gravity: float) -> FloatArray:
    """Specific force a body at rest with this pitch and roll measures, ``R_nb^T (0, 0, g)``.

    Parameters
    ----------
    pitch, roll : float or (N,) float, rad
    gravity : float, m/s^2
        Magnitude of gravity (:func:`sweepmap.physics.earth.normal_gravity` at the site).

    Returns
    -------
    (3,) or (N, 3) float, m/s^2
        ``g (-sin(pitch), cos(pitch) sin(roll), cos(pitch) cos(roll))``.
    """
    p = np.asarray(pitch, dtype=float)
    r = np.asarray(roll, dtype=float)
    return gravity * np.stack(
        np.broadcast_arrays(-np.sin(p), np.cos(p) * np.sin(r), np.cos(p) * np.cos(r)), axis=-1
    )


def level_frame_field(mag_b: ArrayLike, pitch: ArrayLike, roll: ArrayLike) -> FloatArray:
    """The field in the level frame, ``m_l = Ry(pitch) Rx(roll) m_b`` (site axes turned by yaw).

    Parameters
    ----------
    mag_b : (3,) or (N, 3) float, any unit
        Calibrated magnetometer in body axes.
    pitch, roll : float or (N,) float, rad

    Returns
    -------
    (3,) or (N, 3) float, same unit
    """
    m = np.asarray(mag_b, dtype=float)
    p = np.asarray(pitch, dtype=float)
    r = np.asarray(roll, dtype=float)
    mx, my, mz = m[..., 0], m[..., 1], m[..., 2]
    sr, cr, sp, cp = np.sin(r), np.cos(r), np.sin(p), np.cos(p)
    mzr = sr * my + cr * mz  # z after undoing roll
    return np.stack(
        np.broadcast_arrays(cp * mx + sp * mzr, cr * my - sr * mz, -sp * mx + cp * mzr), axis=-1
    )


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Angle(s) wrapped to (-pi, pi] [rad]."""
    a = np.asarray(angle, dtype=float)
    return _scalar_or_array(np.asarray(-((-a + math.pi) % (2 * math.pi) - math.pi)))


def tilt_compensated_heading(
    mag_b: ArrayLike,
    pitch: ArrayLike,
    roll: ArrayLike,
    declination: float = 0.0,
    azimuth: float = 0.0,
) -> FloatArray:
    """Yaw of the body x axis from a calibrated magnetometer and the tilt (electronic compass).

    Parameters
    ----------
    mag_b : (3,) or (N, 3) float, any unit
        Calibrated magnetometer in body axes (hard/soft iron removed and aligned to the
        accelerometer frame, :class:`sweepmap.calibration.magnetometer.MagnetometerCalibrator`).
    pitch, roll : float or (N,) float, rad
        From :func:`level` (or the inclinometer).
    declination : float, rad
        Magnetic declination, positive east of true north (:func:`sweepmap.physics.earth.
        declination` of the IGRF field).
    azimuth : float, rad
        Azimuth of the site's +northing from true north, clockwise (``SiteConfig.azimuth``).

    Returns
    -------
    float or (N,) float, rad
        Yaw counter-clockwise from the site's +easting, in (-pi, pi]:
        ``yaw = pi/2 + azimuth - declination - atan2(m_ly, m_lx)`` with ``m_l`` from
        :func:`level_frame_field` (thesis section 5.2.2, eqs. 1 and 4, in our axes).
    """
    m_l = level_frame_field(mag_b, pitch, roll)
    yaw = 0.5 * math.pi + azimuth - declination - np.arctan2(m_l[..., 1], m_l[..., 0])
    return wrap_angle(yaw)


@dataclass(frozen=True)
class InitialAlignment:
    """Result of :func:`initial_alignment`.

    Attributes
    ----------
    quat_nb : (4,) float -- scalar-first body-to-site quaternion.
    yaw, pitch, roll : float, rad -- z-y-x Euler angles of ``quat_nb``.
    covariance : (3, 3) float, rad^2 -- of (yaw, pitch, roll), first order.
    declination : float, rad -- the declination used.
    """

    quat_nb: FloatArray
    yaw: float
    pitch: float
    roll: float
    covariance: FloatArray
    declination: float

    @property
    def sd_yaw(self) -> float:
        """Standard deviation of the yaw [rad]."""
        return float(math.sqrt(self.covariance[0, 0]))

    @property
    def sd_pitch(self) -> float:
        """Standard deviation of the pitch [rad]."""
        return float(math.sqrt(self.covariance[1, 1]))

    @property
    def sd_roll(self) -> float:
        """Standard deviation of the roll [rad]."""
        return float(math.sqrt(self.covariance[2, 2]))


def _as_cov(sd: ArrayLike) -> FloatArray:
    s = np.asarray(sd, dtype=float)
    if s.ndim == 0:
        return np.eye(3) * float(s) ** 2
    if s.shape == (3,):
        return np.diag(s**2)
    if s.shape == (3, 3):
        return s
    raise ValueError(f"an uncertainty must be a scalar, (3,) or (3, 3); got shape {s.shape}")


def site_declination(site: SiteConfig) -> float:
    """Magnetic declination [rad] at the site and date from IGRF (positive east)."""
    if site.date is None:
        raise ValueError("the site has no date: pass the declination, or set [site] date")
    b = earth.geomagnetic_field_n(site.latitude, site.longitude, site.altitude_m, site.date)
    return earth.declination(b)


def initial_alignment(
    acc_mean: ArrayLike,
    mag_mean: ArrayLike,
    site: SiteConfig,
    *,
    declination: float | None = None,
    acc_sd: ArrayLike = 0.0,
    mag_sd: ArrayLike = 0.0,
) -> InitialAlignment:
    """Static coarse alignment: levelling from the accelerometer, yaw from the compass.

    Parameters
    ----------
    acc_mean : (3,) float, m/s^2
        Calibrated accelerometer mean over a static interval, body axes.
    mag_mean : (3,) float, uT
        Calibrated and aligned magnetometer mean over the same interval, body axes.
    site : SiteConfig
        Supplies the azimuth of the site's +northing and, with its date, the IGRF declination.
    declination : float, optional, rad
        Overrides the IGRF declination (positive east).
    acc_sd, mag_sd : float, (3,) or (3, 3)
        Standard deviation (or covariance for (3, 3)) of the *means*, m/s^2 and uT; for white
        noise of per-sample sd ``s`` averaged over n samples, ``s / sqrt(n)``. Residual
        calibration errors (bias) may be added in quadrature.

    Returns
    -------
    InitialAlignment
        ``quat_nb = rotations.from_euler(yaw, pitch, roll)`` and the first-order covariance of
        (yaw, pitch, roll), e.g. ``sd_pitch ~ sd_acc / g``.
    """
    acc = np.asarray(acc_mean, dtype=float)
    mag = np.asarray(mag_mean, dtype=float)
    dec = site_declination(site) if declination is None else float(declination)
    az = site.azimuth

    def angles(x: FloatArray) -> FloatArray:
        p, r = level(x[:3])
        y = tilt_compensated_heading(x[3:], p, r, dec, az)
        return np.array([float(y), float(p), float(r)])

    x0 = np.concatenate([acc, mag])
    a0 = angles(x0)
    jac = np.empty((3, 6))
    for k in range(6):
        h = 1e-6 * max(float(np.linalg.norm(x0[:3] if k < 3 else x0[3:])), 1e-9)
        dx = np.zeros(6)
        dx[k] = h
        d = angles(x0 + dx) - angles(x0 - dx)
        d[0] = float(wrap_angle(d[0]))
        jac[:, k] = d / (2 * h)
    cov_in = np.zeros((6, 6))
    cov_in[:3, :3] = _as_cov(acc_sd)
    cov_in[3:, 3:] = _as_cov(mag_sd)
    cov = jac @ cov_in @ jac.T
    yaw, pitch, roll = (float(v) for v in a0)
    return InitialAlignment(
        quat_nb=rotations.from_euler(yaw, pitch, roll),
        yaw=yaw,
        pitch=pitch,
        roll=roll,
        covariance=cov,
        declination=dec,
    )
