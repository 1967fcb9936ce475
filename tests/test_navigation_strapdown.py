"""Strapdown mechanisation: physical identities against the simulator's kinematics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sweepmap import rotations
from sweepmap.navigation.strapdown import integrate
from sweepmap.physics import earth
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate


@pytest.fixture(scope="module")
def ideal_session():
    sc = load_scenario("pinpoint")
    sc = dataclasses.replace(
        sc,
        seed=3,
        duration_s=16.0,
        reference_passes=(),
        imu=dataclasses.replace(sc.imu, preset="ideal"),
        detector=dataclasses.replace(sc.detector, enabled=False),
    )
    return simulate(sc)


def test_ideal_imu_navigates_to_micrometres(ideal_session):
    """GIVEN an error-free IMU at a lever arm, with Earth rate and Coriolis in its output,
    WHEN it is integrated unaided from the truth at the start for 16 s (10 s of sweeps),
    THEN the coil centre stays within 0.05 mm and the attitude within 3e-7 rad."""
    s = ideal_session
    tr = s.truth.trajectory
    site = s.config.site
    r_bi = rotations.as_matrix(s.config.imu.quat_bi)
    lever = s.config.imu.lever_arm_b
    p0 = tr.position_n[0] + rotations.as_matrix(tr.quat_nb[0]) @ lever
    p, _, q = integrate(
        s.imu.time,
        s.imu.gyro_i @ r_bi.T,
        s.imu.acc_i @ r_bi.T,
        p0,
        np.zeros(3),
        tr.quat_nb[0],
        earth.gravity_n(site.latitude, site.altitude_m),
        earth.rotate_true_to_site(earth.earth_rate_n(site.latitude), site.azimuth),
    )
    coil = p - np.einsum("nij,j->ni", rotations.as_matrix(q), lever)
    assert np.max(np.linalg.norm(coil - tr.position_n, axis=1)) < 5e-5
    assert np.max(rotations.angle_between(q, tr.quat_nb)) < 3e-7


def test_ignoring_earth_rate_is_visible_but_small(ideal_session):
    """GIVEN the same ideal log, WHEN the Earth rate is left out of the mechanisation but the
    gyro bias is taken from the static start (as the filter's ZARU does, absorbing the Earth
    rate), THEN the error is larger than with it but stays below 5 mm in 16 s."""
    s = ideal_session
    tr = s.truth.trajectory
    site = s.config.site
    p0 = tr.position_n[0] + rotations.as_matrix(tr.quat_nb[0]) @ s.config.imu.lever_arm_b
    static = s.imu.time < 4.0
    gyro = s.imu.gyro_i - s.imu.gyro_i[static].mean(axis=0)
    p, _, _ = integrate(
        s.imu.time,
        gyro,
        s.imu.acc_i,
        p0,
        np.zeros(3),
        tr.quat_nb[0],
        earth.gravity_n(site.latitude, site.altitude_m),
        None,
    )
    err = np.linalg.norm(p[-1] - p0 - (tr.position_n[-1] - tr.position_n[0]))
    assert 1e-6 < err < 5e-3


def test_coning_motion_matches_analytic_attitude():
    """GIVEN classical coning (rotation vector of 5 deg precessing at 1 Hz, rates 0.5 rad/s,
    faster than any sweep), WHEN integrated at 100 Hz from point samples,
    THEN the attitude after 10 s matches the closed form within 1e-5 rad."""
    fs, dur = 100.0, 10.0
    t = np.arange(0, dur + 1e-9, 1 / fs)
    a, w = math.radians(5.0), 2 * math.pi * 1.0

    # q(t) = exp(a (cos wt, sin wt, 0)): body rate from q* dq/dt * 2
    def quat(tt: np.ndarray) -> np.ndarray:
        rv = a * np.column_stack([np.cos(w * tt), np.sin(w * tt), np.zeros_like(tt)])
        return rotations.from_rotvec(rv)

    q = quat(t)
    h = 1e-6
    dq = (quat(t + h) - quat(t - h)) / (2 * h)
    # sign continuity for the finite difference
    omega = 2 * rotations.quat_multiply(rotations.quat_conjugate(q), dq)[:, 1:]
    g_n = np.zeros(3)
    acc = np.zeros_like(omega)
    _, _, q_est = integrate(t, omega, acc, np.zeros(3), np.zeros(3), q[0], g_n, None)
    assert rotations.angle_between(q_est[-1], q[-1]) < 1e-5
