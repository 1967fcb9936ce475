"""Truth motion and IMU synthesis: identities a faithful simulator must satisfy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from sweepmap import rotations
from sweepmap.physics import earth
from sweepmap.sim import patterns
from sweepmap.sim.motion import imu_kinematics

LAT = math.radians(50.08)


def reference_strapdown(t, f_b, w_b, p0, v0, q0, g_n, w_ie_n):
    """Classical RK4 strapdown in a local-level Earth-fixed frame, inputs interpolated by a
    cubic spline through the samples (an independent integrator, not the navigation's)."""
    fs = CubicSpline(t, f_b)
    ws = CubicSpline(t, w_b)

    def deriv(tt, p, v, q):
        r = rotations.as_matrix(q)
        w = ws(tt) - r.T @ w_ie_n
        a = r @ fs(tt) + g_n - 2 * np.cross(w_ie_n, v)
        qd = 0.5 * rotations.quat_multiply(q, np.r_[0.0, w])
        return v, a, qd

    p, v, q = p0.copy(), v0.copy(), q0.copy()
    out = [p.copy()]
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        k1 = deriv(t[k], p, v, q)
        k2 = deriv(t[k] + h / 2, p + h / 2 * k1[0], v + h / 2 * k1[1], q + h / 2 * k1[2])
        k3 = deriv(t[k] + h / 2, p + h / 2 * k2[0], v + h / 2 * k2[1], q + h / 2 * k2[2])
        k4 = deriv(t[k] + h, p + h * k3[0], v + h * k3[1], q + h * k3[2])
        p = p + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        q = q + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        q = q / np.linalg.norm(q)
        out.append(p.copy())
    return np.array(out), q


@pytest.mark.parametrize("pattern", ["pinpoint", "area-scan"])
def test_ideal_imu_reproduces_trajectory_within_1mm_over_60s(pattern):
    """GIVEN an ideal IMU synthesised at a lever arm from a sweep trajectory,
    WHEN a reference strapdown integrates it for 60 s from the true initial state,
    THEN the coil centre it gives stays within 1 mm of the truth."""
    traj = patterns.PATTERNS[pattern]({}, 60.0, np.random.default_rng(3))
    lever = np.array([-0.06, 0.02, 0.045])
    t = np.arange(0.0, 60.0 + 1e-9, 0.01)
    g_n = earth.gravity_n(LAT, 250.0)
    w_ie = earth.earth_rate_n(LAT)
    kin = imu_kinematics(traj, t, lever, g_n, w_ie)
    q = traj.quat_nb(t)
    r = rotations.as_matrix(q)
    w = traj.omega_b(t)
    p_imu = traj.position_n(t) + np.einsum("nij,j->ni", r, lever)
    v_imu = traj.velocity_n(t) + np.einsum("nij,nj->ni", r, np.cross(w, lever))
    p_est, _ = reference_strapdown(
        t, kin.specific_force_b, kin.omega_b, p_imu[0], v_imu[0], q[0], g_n, w_ie
    )
    coil_est = p_est - np.einsum("nij,j->ni", r, lever)
    err = np.linalg.norm(coil_est - traj.position_n(t), axis=1)
    assert err.max() < 1e-3, f"max error {err.max() * 1e3:.3f} mm"


def test_static_head_senses_gravity_and_earth_rate():
    """A level head at rest measures +g on body z and the Earth rate, nothing else."""
    traj = patterns.static({"yaw_deg": 90.0}, 5.0, np.random.default_rng(0))
    t = np.linspace(0, 5, 11)
    g_n = earth.gravity_n(LAT)
    kin = imu_kinematics(traj, t, np.zeros(3), g_n, earth.earth_rate_n(LAT))
    np.testing.assert_allclose(kin.specific_force_b, np.tile([0, 0, -g_n[2]], (11, 1)), atol=1e-9)
    # yaw 90 deg: body x points north, so the Earth rate's north part appears on body +x
    np.testing.assert_allclose(
        kin.omega_b[0],
        [earth.EARTH_RATE * math.cos(LAT), 0, earth.EARTH_RATE * math.sin(LAT)],
        atol=1e-12,
    )


def test_body_rate_matches_attitude_derivative():
    """w_b from the Euler rates equals 2 conj(q) dq/dt computed numerically."""
    traj = patterns.pinpoint({}, 20.0, np.random.default_rng(1))
    t = np.linspace(6.0, 18.0, 200)
    h = 1e-5
    dq = (traj.quat_nb(t + h) - traj.quat_nb(t - h)) / (2 * h)
    w_num = 2 * rotations.quat_multiply(rotations.quat_conjugate(traj.quat_nb(t)), dq)[:, 1:]
    np.testing.assert_allclose(traj.omega_b(t), w_num, atol=1e-6)


def test_pinpoint_motion_stays_in_the_thesis_envelope():
    """Heights 50-150 mm, tilt within 20 deg, 1-2 s per pass, static start."""
    traj = patterns.pinpoint({}, 120.0, np.random.default_rng(7))
    t = np.arange(0, 120, 0.01)
    p = traj.position_n(t)
    assert 0.05 <= p[:, 2].min() and p[:, 2].max() <= 0.15
    _, pitch, roll = rotations.to_euler(traj.quat_nb(t))
    assert np.abs(np.degrees(pitch)).max() <= 20 and np.abs(np.degrees(roll)).max() <= 20
    v_e = traj.velocity_n(t)[:, 0]
    moving = t > 7
    turns = np.flatnonzero(np.diff(np.sign(v_e[moving])) != 0)
    pass_s = np.diff(t[moving][turns])
    assert 1.0 <= np.median(pass_s) <= 2.0, np.median(pass_s)
    assert np.abs(traj.velocity_n(t[t < 4.9])).max() < 1e-6


def test_calibration_routine_has_36_static_positions():
    traj = patterns.calibration({}, 180.0, np.random.default_rng(2))
    t = np.arange(0, 180, 0.01)
    rate = np.linalg.norm(traj.omega_b(t), axis=1)
    still = rate < 1e-3
    starts = np.flatnonzero(np.diff(still.astype(int)) == 1)
    assert len(starts) == 36
    # each static period lasts at least 2 s
    ends = np.flatnonzero(np.diff(still.astype(int)) == -1)
    assert np.all((t[ends[1:]] - t[starts[: len(ends) - 1]]) >= 2.0)
