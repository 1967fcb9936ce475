"""Smooth truth trajectories of the coil centre and attitude, and the kinematics at the IMU.

A trajectory is sampled on a dense grid (1 kHz by default) from smooth closed-form functions
and held as quintic splines, so position, velocity and acceleration are C4 and the IMU can be
synthesised at any instant to ~1e-10 relative accuracy (the splines' error on motion below
10 Hz). Attitude comes either from z-y-x Euler angles (sweeps: the head never pitches near
90 deg) or from a chain of single-axis rotations (the calibration routine, which does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline, make_interp_spline

from sweepmap import rotations

FloatArray = NDArray[np.float64]


# --- smooth random signals ------------------------------------------------------------------
@dataclass(frozen=True)
class SmoothNoise:
    """A zero-mean smooth random signal: a sum of sinusoids (C-infinity, with closed-form
    derivatives and integral).

    Attributes
    ----------
    amplitudes, frequencies_hz, phases : (K,) float
    """

    amplitudes: FloatArray
    frequencies_hz: FloatArray
    phases: FloatArray

    @classmethod
    def make(
        cls, rng: np.random.Generator, sd: float, f_min_hz: float, f_max_hz: float, k: int = 6
    ) -> SmoothNoise:
        """Random signal of standard deviation ``sd`` with content in [f_min_hz, f_max_hz]."""
        freqs = np.exp(rng.uniform(math.log(f_min_hz), math.log(f_max_hz), k))
        amps = rng.rayleigh(1.0, k)
        amps *= sd * math.sqrt(2.0) / math.sqrt(np.sum(amps**2)) if sd > 0 else 0.0
        return cls(amps, freqs, rng.uniform(0, 2 * math.pi, k))

    def __call__(self, t: FloatArray) -> FloatArray:
        arg = 2 * math.pi * np.multiply.outer(np.asarray(t, float), self.frequencies_hz)
        return np.asarray(np.sin(arg + self.phases) @ self.amplitudes)

    def integral(self, t: FloatArray) -> FloatArray:
        """Antiderivative, zero at t = 0."""
        w = 2 * math.pi * self.frequencies_hz
        arg = np.multiply.outer(np.asarray(t, float), w)
        return np.asarray((np.cos(self.phases) - np.cos(arg + self.phases)) @ (self.amplitudes / w))


def _g(s: FloatArray) -> FloatArray:
    out = np.zeros_like(s)
    pos = s > 0
    out[pos] = np.exp(-1.0 / s[pos])
    return out


def smooth_transition(s: FloatArray) -> FloatArray:
    """A C-infinity step from 0 (s <= 0) to 1 (s >= 1): ``g(s) / (g(s) + g(1 - s))`` with
    ``g(s) = exp(-1/s)``. Exactly flat outside (0, 1), so static periods are truly static, and
    free of the derivative jumps of a polynomial smoothstep that an IMU would see as shocks."""
    s = np.asarray(s, dtype=float)
    a, b = _g(s), _g(1.0 - s)
    return np.asarray(a / (a + b))


def smooth_transition_rate(s: FloatArray) -> FloatArray:
    """d/ds of :func:`smooth_transition`."""
    s = np.asarray(s, dtype=float)
    a, b = _g(s), _g(1.0 - s)
    inside = (s > 0) & (s < 1)
    da = np.zeros_like(s)
    db = np.zeros_like(s)
    da[inside] = a[inside] / s[inside] ** 2
    db[inside] = b[inside] / (1.0 - s[inside]) ** 2
    return np.asarray((da * b + a * db) / (a + b) ** 2)


# --- trajectory container -------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """Truth motion of the coil centre: splines of position and of attitude.

    Attributes
    ----------
    t0, t1 : float, s -- time span.
    position_spline : BSpline -- site position [m] of the coil centre, quintic.
    quat_spline : BSpline -- the four quaternion components (normalised on evaluation).
    omega_spline : BSpline -- body angular rate [rad/s], quintic.
    """

    t0: float
    t1: float
    position_spline: BSpline
    quat_spline: BSpline
    omega_spline: BSpline

    def position_n(self, t: FloatArray) -> FloatArray:
        """(N, 3) coil-centre position [m]."""
        return np.asarray(self.position_spline(t))

    def velocity_n(self, t: FloatArray) -> FloatArray:
        """(N, 3) coil-centre velocity [m/s]."""
        return np.asarray(self.position_spline(t, 1))

    def acceleration_n(self, t: FloatArray) -> FloatArray:
        """(N, 3) coil-centre acceleration [m/s^2]."""
        return np.asarray(self.position_spline(t, 2))

    def quat_nb(self, t: FloatArray) -> FloatArray:
        """(N, 4) body-to-site attitude, scalar-first."""
        return rotations.quat_normalize(self.quat_spline(t))

    def omega_b(self, t: FloatArray) -> FloatArray:
        """(N, 3) angular rate of the body relative to the site frame, body axes [rad/s]."""
        return np.asarray(self.omega_spline(t))

    def omega_dot_b(self, t: FloatArray) -> FloatArray:
        """(N, 3) angular acceleration, body axes [rad/s^2]."""
        return np.asarray(self.omega_spline(t, 1))


def _spline(t: FloatArray, y: FloatArray) -> BSpline:
    return make_interp_spline(t, y, k=5, axis=0)


def _continuous_quats(q: FloatArray) -> FloatArray:
    """Flip signs so consecutive quaternions stay on one hemisphere (smooth for a spline)."""
    q = q.copy()
    flips = np.sign(np.sum(q[1:] * q[:-1], axis=1))
    flips[flips == 0] = 1.0
    q[1:] *= np.cumprod(flips)[:, None]
    return q


def from_euler_functions(
    t: FloatArray, position_n: FloatArray, yaw: FloatArray, pitch: FloatArray, roll: FloatArray
) -> Trajectory:
    """Trajectory from densely sampled position and z-y-x Euler angles [rad].

    The body rate follows from the Euler rates (Titterton & Weston 2004, eq. 3.52):
    ``w_b = (roll' - yaw' sin(pitch), pitch' cos(roll) + yaw' cos(pitch) sin(roll),
    -pitch' sin(roll) + yaw' cos(pitch) cos(roll))``.
    """
    yaw = np.unwrap(yaw)
    e = _spline(t, np.column_stack([yaw, pitch, roll]))
    de = e(t, 1)
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    omega = np.column_stack(
        [
            de[:, 2] - de[:, 0] * sp,
            de[:, 1] * cr + de[:, 0] * cp * sr,
            -de[:, 1] * sr + de[:, 0] * cp * cr,
        ]
    )
    q = _continuous_quats(rotations.from_euler(yaw, pitch, roll))
    return Trajectory(
        float(t[0]), float(t[-1]), _spline(t, position_n), _spline(t, q), _spline(t, omega)
    )


def from_rotation_chain(
    t: FloatArray,
    position_n: FloatArray,
    quat0_nb: FloatArray,
    segments: list[tuple[float, float, FloatArray, float]],
) -> Trajectory:
    """Trajectory whose attitude is a chain of rotations about fixed body axes.

    Parameters
    ----------
    t : (N,) dense time grid [s]; position_n : (N, 3) [m].
    quat0_nb : (4,) initial attitude.
    segments : list of (start_s, duration_s, axis_b (3,) unit, angle_rad); the angle follows
        :func:`smooth_transition`, so every derivative of the rate is continuous.
    """
    q = np.tile(quat0_nb, (len(t), 1)).astype(float)
    omega = np.zeros((len(t), 3))
    segments = sorted(segments, key=lambda s: s[0])
    q_start = np.asarray(quat0_nb, float)
    for start, duration, axis, angle in segments:
        s = (t - start) / duration
        theta = angle * smooth_transition(s)
        inside = (s > 0) & (s < 1)
        dtheta = angle * smooth_transition_rate(s) / duration
        after = t >= start
        rot = rotations.from_rotvec(np.outer(theta[after], axis))
        q[after] = rotations.quat_multiply(q_start, rot)
        omega[inside] = np.outer(dtheta[inside], axis)
        q_start = rotations.quat_multiply(q_start, rotations.from_rotvec(np.asarray(axis) * angle))
    q = _continuous_quats(q)
    return Trajectory(
        float(t[0]), float(t[-1]), _spline(t, position_n), _spline(t, q), _spline(t, omega)
    )


@dataclass(frozen=True)
class ImuKinematics:
    """True inertial quantities at the IMU: specific force f_b [m/s^2] and rate w_b [rad/s]
    (both (N, 3), body axes, relative to a non-rotating site frame unless Earth rate is added)."""

    specific_force_b: FloatArray
    omega_b: FloatArray


def imu_kinematics(
    traj: Trajectory,
    t: FloatArray,
    lever_arm_b: FloatArray,
    gravity_n: FloatArray,
    earth_rate_n: FloatArray | None = None,
) -> ImuKinematics:
    """Specific force and angular rate at an IMU mounted at ``lever_arm_b`` from the coil centre.

    ``f_b = R_bn (a_imu_n - g_n + 2 W_ie x v_imu_n)`` with
    ``a_imu = a + R_nb (w' x l + w x (w x l))``
    and ``w_ib_b = w_nb_b + R_bn W_ie`` when ``earth_rate_n`` is given (the site frame is then an
    Earth-fixed frame; centripetal acceleration of the Earth's rotation is inside normal gravity).
    """
    q = traj.quat_nb(t)
    r_nb = rotations.as_matrix(q)
    w = traj.omega_b(t)
    wd = traj.omega_dot_b(t)
    lever = np.broadcast_to(lever_arm_b, w.shape)
    a_rel_b = np.cross(wd, lever) + np.cross(w, np.cross(w, lever))
    a_imu_n = traj.acceleration_n(t) + np.einsum("nij,nj->ni", r_nb, a_rel_b)
    f_n = a_imu_n - gravity_n
    w_ib = w.copy()
    if earth_rate_n is not None:
        v_imu_n = traj.velocity_n(t) + np.einsum("nij,nj->ni", r_nb, np.cross(w, lever))
        f_n = f_n + 2.0 * np.cross(earth_rate_n, v_imu_n)
        w_ib = w_ib + np.einsum("nji,j->ni", r_nb, earth_rate_n)
    return ImuKinematics(np.einsum("nji,nj->ni", r_nb, f_n), w_ib)
