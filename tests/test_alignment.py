"""Levelling, tilt-compensated compass and initial alignment (thesis section 5.2.2).

The acceptance test repeats the thesis' electronic-compass test (Table II: tilts of 0 and 20 deg
in pitch and roll, 16 headings 22.5 deg apart, each position the mean of 100 samples) on a
simulated ADIS16405 (sweepmap.sim.sensors: accelerometer and magnetometer triad errors, hard
and soft iron, noise, quantisation) in the IGRF field at Prague on 2026-06-01, calibrated from
a separate 36-position routine.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest

from sweepmap import rotations
from sweepmap.calibration import alignment as al
from sweepmap.calibration.magnetometer import (
    MagnetometerCalibrator,
    reference_field_n,
    tumble_orientations,
)
from sweepmap.calibration.scalar import ScalarFieldCalibrator
from sweepmap.conventions import DEG
from sweepmap.physics import earth
from sweepmap.sim import sensors
from sweepmap.types import SiteConfig

PRAGUE = SiteConfig(50.0755 * DEG, 14.4378 * DEG, 250.0, dt.date(2026, 6, 1), azimuth=0.0)


def _random_attitudes(rng: np.random.Generator, n: int, max_pitch: float = 85 * DEG):
    yaw = rng.uniform(-math.pi, math.pi, n)
    pitch = rng.uniform(-max_pitch, max_pitch, n)
    roll = rng.uniform(-math.pi, math.pi, n)
    return yaw, pitch, roll, rotations.from_euler(yaw, pitch, roll)


def _to_body(quat_nb: np.ndarray, v_n: np.ndarray) -> np.ndarray:
    """v_b = R_nb^T v_n for each quaternion."""
    return rotations.rotate(rotations.quat_conjugate(quat_nb), v_n)


def test_level_round_trip_against_rotations() -> None:
    rng = np.random.default_rng(1)
    _, pitch, roll, q = _random_attitudes(rng, 500)
    g = 9.81
    f_b = _to_body(q, np.array([0.0, 0.0, g]))
    p, r = al.level(f_b)
    np.testing.assert_allclose(p, pitch, atol=1e-12)
    np.testing.assert_allclose(al.wrap_angle(r - roll), 0.0, atol=1e-12)
    np.testing.assert_allclose(al.specific_force_at_rest(pitch, roll, g), f_b, atol=1e-12)


def test_level_sign_conventions() -> None:
    g = 9.81
    # nose down (positive pitch): the forward axis points partly down, f_x < 0
    p, r = al.level(al.specific_force_at_rest(10 * DEG, 0.0, g))
    assert al.specific_force_at_rest(10 * DEG, 0.0, g)[0] < 0
    assert p == pytest.approx(10 * DEG) and r == pytest.approx(0.0)
    # left side up (positive roll): +y points partly up, f_y > 0
    assert al.specific_force_at_rest(0.0, 10 * DEG, g)[1] > 0
    # consistent with the rotations module: positive pitch lowers +x
    x_n = rotations.rotate(rotations.from_euler(0.0, 10 * DEG, 0.0), [1.0, 0.0, 0.0])
    assert x_n[2] < 0


@pytest.mark.parametrize("azimuth_deg", [0.0, 17.0, -123.0])
def test_heading_exact_for_igrf_field(azimuth_deg: float) -> None:
    site = SiteConfig(PRAGUE.latitude, PRAGUE.longitude, 250.0, PRAGUE.date, azimuth_deg * DEG)
    b_true = earth.geomagnetic_field_n(site.latitude, site.longitude, 250.0, site.date)
    b_site = earth.rotate_true_to_site(b_true, site.azimuth)
    rng = np.random.default_rng(2)
    yaw, _, _, q = _random_attitudes(rng, 400)
    f_b = _to_body(q, np.array([0.0, 0.0, 9.81]))
    m_b = _to_body(q, b_site)
    p, r = al.level(f_b)
    psi = al.tilt_compensated_heading(m_b, p, r, earth.declination(b_true), site.azimuth)
    np.testing.assert_allclose(al.wrap_angle(psi - yaw), 0.0, atol=1e-10)


def test_heading_points_x_north() -> None:
    # no declination, no site azimuth: a body with x along the horizontal field has yaw 90 deg
    m_b = np.array([20.0, 0.0, -45.0])
    assert float(al.tilt_compensated_heading(m_b, 0.0, 0.0)) == pytest.approx(math.pi / 2)
    # declination 5 deg east: magnetic north is 5 deg clockwise of true north -> yaw 85 deg
    psi = al.tilt_compensated_heading(m_b, 0.0, 0.0, declination=5 * DEG)
    assert float(psi) == pytest.approx(85 * DEG)


def test_initial_alignment_quaternion_and_uncertainty() -> None:
    b_site = reference_field_n(PRAGUE)
    g = earth.normal_gravity(PRAGUE.latitude, PRAGUE.altitude_m)
    q_true = rotations.from_euler(40 * DEG, 12 * DEG, -7 * DEG)
    f_b = _to_body(q_true, np.array([0.0, 0.0, g]))
    m_b = _to_body(q_true, b_site)
    sd_acc, sd_mag = 5e-3, 0.02
    res = al.initial_alignment(f_b, m_b, PRAGUE, acc_sd=sd_acc, mag_sd=sd_mag)
    assert float(rotations.angle_between(res.quat_nb, q_true)) < 1e-9
    # first-order rule of thumb: sd(pitch) ~ sd_acc / g
    assert res.sd_pitch == pytest.approx(sd_acc / g, rel=0.05)
    # Monte Carlo of the same formulas
    rng = np.random.default_rng(3)
    n = 4000
    fa = f_b + rng.normal(0, sd_acc, (n, 3))
    ma = m_b + rng.normal(0, sd_mag, (n, 3))
    p, r = al.level(fa)
    y = al.tilt_compensated_heading(ma, p, r, res.declination, PRAGUE.azimuth)
    emp = np.array([np.std(al.wrap_angle(y - res.yaw)), np.std(p), np.std(r)])
    pred = np.array([res.sd_yaw, res.sd_pitch, res.sd_roll])
    np.testing.assert_allclose(emp, pred, rtol=0.06)


# --- acceptance: the thesis' compass test ------------------------------------------------------


def _adis_device(seed: int):
    spec = sensors.ADIS16405
    device, session = np.random.default_rng(seed), np.random.default_rng(seed + 1000)
    acc = sensors.draw_triad(spec.accelerometer, device, session)
    mag = sensors.draw_triad(spec.magnetometer, device, session)
    iron = sensors.draw_magnetometer(spec, device)
    return spec, acc, mag, iron


def _static_means(q_nb, device, b_site, g, rng, n_avg=100):
    """Accelerometer and magnetometer means (100 samples at 100 Hz, as the thesis averaged)."""
    spec, acc_t, mag_t, iron = device
    acc_out, mag_out = [], []
    for q in np.atleast_2d(q_nb):
        r_bn = rotations.as_matrix(q).T
        f = np.tile(r_bn @ np.array([0.0, 0.0, g]), (n_avg, 1))
        m = np.tile(iron.soft_iron @ (r_bn @ b_site) + iron.hard_iron, (n_avg, 1))
        a, _ = sensors.measure_triad(f, acc_t, spec.accelerometer, 100.0, rng)
        mm, _ = sensors.measure_triad(m, mag_t, spec.magnetometer, 100.0, rng)
        acc_out.append(a.mean(axis=0))
        mag_out.append(mm.mean(axis=0))
    return np.array(acc_out), np.array(mag_out)


def _rmse_deg(err: np.ndarray) -> float:
    return math.degrees(float(np.sqrt(np.mean(np.square(al.wrap_angle(err))))))


def test_compass_acceptance_thesis_table_ii() -> None:
    site = SiteConfig(PRAGUE.latitude, PRAGUE.longitude, 250.0, PRAGUE.date, azimuth=8.0 * DEG)
    b_true = earth.geomagnetic_field_n(site.latitude, site.longitude, 250.0, site.date)
    b_site = earth.rotate_true_to_site(b_true, site.azimuth)
    dec = earth.declination(b_true)
    g = earth.normal_gravity(site.latitude, site.altitude_m)
    device = _adis_device(7)
    rng = np.random.default_rng(11)

    # calibration: the 36-position routine
    acc36, mag36 = _static_means(tumble_orientations(12, yaw0=0.4), device, b_site, g, rng)
    acc_cal = ScalarFieldCalibrator(reference_magnitude=g).fit(acc36)
    mag_cal = MagnetometerCalibrator().fit(mag36, acc_cal.transform(acc36), site)
    mag_noalign = MagnetometerCalibrator(align=False).fit(mag36, acc_cal.transform(acc36), site)
    assert mag_cal.disturbed_.size == 0

    yaws = np.arange(16) * 22.5 * DEG
    table = []
    for tilt_p, tilt_r in ((0, 0), (0, 20), (20, 0), (20, 20)):
        q = rotations.from_euler(yaws, tilt_p * DEG, tilt_r * DEG)
        acc, mag = _static_means(q, device, b_site, g, rng)

        def rmse(a: np.ndarray, m: np.ndarray) -> float:
            p, r = al.level(a)
            return _rmse_deg(al.tilt_compensated_heading(m, p, r, dec, site.azimuth) - yaws)

        with_cal = rmse(acc_cal.transform(acc), mag_cal.transform(mag))
        without = rmse(acc, mag)
        no_align = rmse(acc_cal.transform(acc), mag_noalign.transform(mag))
        table.append((tilt_p, tilt_r, without, no_align, with_cal))
    print("\npitch roll  without  scalar-only  with (heading RMSE, deg)")
    for row in table:
        print("{:4d} {:4d}  {:7.3f}  {:11.3f}  {:6.3f}".format(*row))
    for _, _, without, no_align, with_cal in table:
        assert with_cal <= 0.3  # thesis: 0.46-0.57 deg on hardware
        assert without > 1.0 and without > 5 * with_cal
        assert no_align > with_cal  # the dip alignment removes a real heading error
