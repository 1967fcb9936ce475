"""Magnetometer calibration: hard/soft iron, dip-constancy alignment, disturbance check.

Synthetic static positions in the IGRF field at Prague (2026-06-01) seen by simulated
ADIS16405 / consumer-grade magnetometers (sweepmap.sim.sensors), each the mean of 100 samples.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest

from sweepmap import rotations
from sweepmap.calibration import magnetometer as magcal
from sweepmap.calibration.alignment import tilt_compensated_heading, wrap_angle
from sweepmap.calibration.magnetometer import MagnetometerCalibrator, estimate_dip_alignment
from sweepmap.conventions import DEG
from sweepmap.physics import earth
from sweepmap.sim import sensors
from sweepmap.types import SiteConfig

PRAGUE = SiteConfig(50.0755 * DEG, 14.4378 * DEG, 250.0, dt.date(2026, 6, 1))
G = 9.81


@pytest.fixture(scope="module")
def field_n() -> np.ndarray:
    return magcal.reference_field_n(PRAGUE)


def _body(q: np.ndarray, v_n: np.ndarray) -> np.ndarray:
    return rotations.rotate(rotations.quat_conjugate(q), v_n)


def _measure(q, b_n, spec, seed, extra_n=None, n_avg=100):
    """Raw magnetometer means and ideal accelerometer vectors at orientations q."""
    device = np.random.default_rng(seed)
    rng = np.random.default_rng(seed + 1)
    triad = sensors.draw_triad(spec.magnetometer, device, device)
    iron = sensors.draw_magnetometer(spec, device)
    b = np.tile(b_n, (len(q), 1)) if extra_n is None else b_n + extra_n
    b_b = _body(q, b)
    acc = _body(q, np.array([0.0, 0.0, G]))
    out = []
    for v in b_b:
        m = np.tile(iron.soft_iron @ v + iron.hard_iron, (n_avg, 1))
        out.append(sensors.measure_triad(m, triad, spec.magnetometer, 100.0, rng)[0].mean(0))
    offset = np.linalg.solve(triad.correction, iron.hard_iron) + triad.bias
    return np.array(out), acc, b_b, offset


def test_dip_angle_sign(field_n: np.ndarray) -> None:
    # the northern-hemisphere field points below the horizontal: positive dip
    d = magcal.dip_angles(field_n[None], np.array([[0.0, 0.0, G]]))
    assert float(d[0]) == pytest.approx(earth.inclination(field_n), abs=1e-12)
    assert 60 * DEG < float(d[0]) < 70 * DEG


def test_reference_from_igrf_or_user(field_n: np.ndarray) -> None:
    q = magcal.tumble_orientations()
    mag, acc, _, _ = _measure(q, field_n, sensors.ADIS16405, 1)
    cal = MagnetometerCalibrator().fit(mag, acc, PRAGUE)
    assert cal.reference_ut_ == pytest.approx(float(np.linalg.norm(field_n)))
    assert cal.dip_ == pytest.approx(earth.inclination(field_n))
    assert 45 < cal.reference_ut_ < 55  # central Europe, ~49.5 uT
    user = MagnetometerCalibrator(reference_ut=50.0).fit(mag, acc, PRAGUE)
    assert user.reference_ut_ == 50.0


@pytest.mark.parametrize("preset", ["adis16405", "consumer"])
def test_recovers_true_field_in_body_axes(field_n: np.ndarray, preset: str) -> None:
    spec = sensors.IMU_PRESETS[preset]
    mag, acc, _, offset = _measure(magcal.tumble_orientations(), field_n, spec, 5)
    cal = MagnetometerCalibrator().fit(mag, acc, PRAGUE)
    # the hard iron in raw space is recovered
    np.testing.assert_allclose(cal.hard_iron_, offset, atol=0.05 if preset == "adis16405" else 0.3)
    # on fresh orientations the calibrated field is the true field in body axes
    rng = np.random.default_rng(9)
    q_test = rotations.from_euler(
        rng.uniform(-math.pi, math.pi, 40), rng.uniform(-1.2, 1.2, 40), rng.uniform(-3, 3, 40)
    )
    m_test, _, b_true, _ = _measure(q_test, field_n, spec, 5)
    m_cal = cal.transform(m_test)
    cosang = (
        np.sum(m_cal * b_true, 1) / np.linalg.norm(m_cal, axis=1) / np.linalg.norm(b_true, axis=1)
    )
    angle_rms = math.degrees(float(np.sqrt(np.mean(np.arccos(np.clip(cosang, -1, 1)) ** 2))))
    print(f"\n{preset}: |B| RMSE {cal.rmse_before_:.3f} -> {cal.rmse_after_:.4f} uT; "
          f"dip RMSE {math.degrees(cal.dip_rmse_before_):.3f} -> "
          f"{math.degrees(cal.dip_rmse_after_):.3f} deg; direction RMS {angle_rms:.3f} deg; "
          f"alignment {np.degrees(cal.alignment_rotvec_).round(3)} "
          f"+- {np.degrees(cal.alignment_sd_).round(3)} deg")  # fmt: skip
    assert angle_rms < (0.1 if preset == "adis16405" else 0.3)
    assert cal.rmse_after_ < 0.1 * cal.rmse_before_
    assert cal.dip_rmse_after_ < cal.dip_rmse_before_


def test_alignment_recovers_a_known_rotation(field_n: np.ndarray) -> None:
    q = magcal.tumble_orientations()
    acc = _body(q, np.array([0.0, 0.0, G]))
    b_b = _body(q, field_n)
    rot = np.array([0.5, -0.3, 0.8]) * DEG
    r0 = rotations.as_matrix(rotations.from_rotvec(rot))
    mag_frame = b_b @ r0  # = R0^T b: the magnetometer frame is turned by R0^T
    dip = earth.inclination(field_n)
    known = estimate_dip_alignment(mag_frame, acc, dip)
    np.testing.assert_allclose(known.rotvec, rot, atol=1e-8)
    joint = estimate_dip_alignment(mag_frame, acc, None)
    np.testing.assert_allclose(joint.rotvec, rot, atol=1e-8)
    assert joint.dip == pytest.approx(dip, abs=1e-9)
    assert joint.unobservable.shape == (0, 3)
    assert known.rmse_after < 1e-9 < known.rmse_before


def test_turntable_leaves_rotation_about_z_unobservable(field_n: np.ndarray) -> None:
    # a level turntable: only headings change; the dip cannot see a rotation about body z
    yaw = np.arange(24) * 15 * DEG
    q = rotations.from_euler(yaw, 0.0, 0.0)
    acc = _body(q, np.array([0.0, 0.0, G]))
    rot = np.array([0.4, 0.2, 1.0]) * DEG
    mag_frame = _body(q, field_n) @ rotations.as_matrix(rotations.from_rotvec(rot))
    res = estimate_dip_alignment(mag_frame, acc, earth.inclination(field_n))
    assert res.unobservable.shape == (1, 3)
    assert abs(res.unobservable[0, 2]) == pytest.approx(1.0, abs=1e-6)
    assert res.rotvec[2] == 0.0
    # the unmodelled z rotation couples in at second order (1 deg x 0.4 deg ~ 1e-4 rad)
    np.testing.assert_allclose(res.rotvec[:2], rot[:2], atol=2e-4)


def test_disturbed_positions_flagged_and_rejected(field_n: np.ndarray) -> None:
    q = magcal.tumble_orientations()
    extra = np.zeros((len(q), 3))
    steel = [5, 23]
    extra[5] = [0.0, 1.0, 0.0]  # near steel: +1 uT north
    extra[23] = [0.0, -0.8, 0.8]
    mag, acc, _, _ = _measure(q, field_n, sensors.ADIS16405, 3, extra_n=extra)
    cal = MagnetometerCalibrator().fit(mag, acc, PRAGUE)
    assert cal.disturbed_.tolist() == steel
    rep = cal.report_
    assert np.all(np.abs(rep.magnitude_deviation_ut[steel]) > 0.3) or np.all(
        np.abs(rep.dip_deviation[steel]) > 0.2 * DEG
    )
    assert cal.n_used_ == len(q) - 2
    naive = MagnetometerCalibrator(reject_disturbed=False).fit(mag, acc, PRAGUE)
    assert cal.rmse_after_ < 0.5 * naive.rmse_after_
    # headings of clean level positions: the rejecting fit is better
    dec = earth.declination(earth.geomagnetic_field_n(PRAGUE.latitude, PRAGUE.longitude, 250.0,
                                                      PRAGUE.date))  # fmt: skip
    yaws = np.arange(16) * 22.5 * DEG
    qs = rotations.from_euler(yaws, 0.0, 0.0)
    m_test, _, _, _ = _measure(qs, field_n, sensors.ADIS16405, 3)

    def rmse(c: MagnetometerCalibrator) -> float:
        y = tilt_compensated_heading(c.transform(m_test), 0.0, 0.0, dec)
        return float(np.sqrt(np.mean(wrap_angle(y - yaws) ** 2)))

    assert rmse(cal) < 0.2 * DEG
    assert rmse(cal) < rmse(naive)


def test_check_flags_survey_samples_near_steel(field_n: np.ndarray) -> None:
    q = magcal.tumble_orientations()
    mag, acc, _, _ = _measure(q, field_n, sensors.ADIS16405, 4)
    cal = MagnetometerCalibrator().fit(mag, acc, PRAGUE)
    qs = rotations.from_euler(np.linspace(0, 2 * math.pi, 20, endpoint=False), 5 * DEG, -3 * DEG)
    extra = np.zeros((20, 3))
    extra[[3, 11]] = [[0.0, 0.0, 2.0], [-1.0, 1.0, 0.0]]
    m_s, a_s, _, _ = _measure(qs, field_n, sensors.ADIS16405, 4, extra_n=extra)
    report = cal.check(m_s, a_s)
    assert report.indices.tolist() == [3, 11]
    assert report.n_flagged == 2


def test_blind_spot_horizontal_disturbance_across_the_meridian(field_n: np.ndarray) -> None:
    """A disturbance horizontal and perpendicular to the field changes neither |B| nor the dip
    to first order: it turns the heading unseen (documented limitation)."""
    q = magcal.tumble_orientations()
    mag, acc, _, _ = _measure(q, field_n, sensors.ADIS16405, 4)
    cal = MagnetometerCalibrator().fit(mag, acc, PRAGUE)
    across = np.cross([0.0, 0.0, 1.0], field_n)
    across = 1.0 * across / np.linalg.norm(across)  # 1 uT
    qs = rotations.from_euler(np.array([0.3, 1.9]), 0.0, 0.0)
    m_s, a_s, _, _ = _measure(qs, field_n, sensors.ADIS16405, 4, extra_n=np.tile(across, (2, 1)))
    report = cal.check(m_s, a_s)
    assert report.n_flagged == 0
    heading_error = math.atan2(1.0, math.hypot(field_n[0], field_n[1]))
    assert heading_error > 2.5 * DEG  # ~2.9 deg of heading error that no check can see


def test_to_triad_calibration_applies_like_transform(field_n: np.ndarray) -> None:
    mag, acc, _, _ = _measure(magcal.tumble_orientations(), field_n, sensors.ADIS16405, 6)
    cal = MagnetometerCalibrator().fit(mag, acc, PRAGUE)
    triad = cal.to_triad_calibration()
    np.testing.assert_allclose(triad.apply(mag), cal.transform(mag), atol=1e-9)
    assert triad.units == "uT"
    assert triad.static_intervals == 36
    assert triad.reference == pytest.approx(cal.reference_ut_)


def test_without_site_the_dip_is_estimated(field_n: np.ndarray) -> None:
    mag, acc, _, _ = _measure(magcal.tumble_orientations(), field_n, sensors.ADIS16405, 8)
    cal = MagnetometerCalibrator(reference_ut=float(np.linalg.norm(field_n))).fit(mag, acc)
    assert cal.dip_ == pytest.approx(earth.inclination(field_n), abs=0.05 * DEG)
    assert 0 < cal.dip_sd_ < 0.05 * DEG


def test_warns_when_the_accelerometer_frame_is_implausible(field_n: np.ndarray) -> None:
    q = magcal.tumble_orientations()
    mag, acc, _, _ = _measure(q, field_n, sensors.ADIS16405, 10)
    # an accelerometer "calibration" off by 10 deg about x (e.g. a degenerate scalar fit)
    bad = acc @ rotations.as_matrix(rotations.from_rotvec([10 * DEG, 0.0, 0.0])).T
    with pytest.warns(RuntimeWarning, match="accelerometer calibration"):
        MagnetometerCalibrator().fit(mag, bad, PRAGUE)
