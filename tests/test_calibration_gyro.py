"""Gyroscope calibration by gravity-direction matching (sweepmap.calibration.gyro).

A synthetic routine with known errors, the simulator's 36-position routine (device errors
replicated from its seed), and the real Xsens recording shipped with imu_tk (Tedaldi et al.,
ICRA 2014).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.optimize import least_squares

from sweepmap import rotations
from sweepmap.calibration.gyro import GyroCalibrator, integrate_rk4, misalignment_matrix
from sweepmap.calibration.static import StaticIntervals, detect_static_intervals
from sweepmap.conventions import DEG
from sweepmap.sim.motion import smooth_transition, smooth_transition_rate

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
XSENS = DATA / "imu_tk-xsens"
XSENS_G = 9.81744  # imu_tk's apps/test_imu_calib.cpp

FloatArray = NDArray[np.float64]


# --- integration ------------------------------------------------------------------------------
def test_rk4_constant_rate_is_exact_rotation() -> None:
    axis = np.array([1.0, -2.0, 0.5]) / math.sqrt(5.25)
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    omega = np.tile(0.8 * axis, (t.size, 1))
    q = integrate_rk4(omega, np.diff(t))
    expected = rotations.from_rotvec(1.6 * axis)
    assert float(rotations.angle_between(q, expected)) < 1e-10  # RK4: O(h^4), 200 steps


def test_rk4_batches_pads_and_time_varying_rate() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 1.5, 0.01)
    s = t / 1.5
    axes = rng.normal(size=(3, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rate = 2.0 * smooth_transition_rate(s) / 1.5  # 2 rad about a fixed axis, smooth profile
    omega = axes[:, None, :] * rate[None, :, None]
    dt = np.tile(np.diff(t), (3, 1))
    # pad the second motion with zero steps: same result
    omega_p = np.concatenate([omega, np.zeros((3, 40, 3))], axis=1)
    dt_p = np.concatenate([dt, np.zeros((3, 40))], axis=1)
    q = integrate_rk4(omega, dt)
    q_p = integrate_rk4(omega_p, dt_p)
    np.testing.assert_allclose(q_p, q, atol=1e-14)
    angle = 2.0 * smooth_transition(np.array([s[-1]]))[0]
    expected = rotations.from_rotvec(axes * angle)
    assert float(np.max(rotations.angle_between(q, expected))) < 1e-9
    # the quaternion takes vectors from the end frame to the start frame
    g0 = np.array([0.0, 0.0, 1.0])
    g1 = rotations.rotate(rotations.quat_conjugate(q[0]), g0)
    np.testing.assert_allclose(g1, rotations.as_matrix(expected[0]).T @ g0, atol=1e-9)
    one = integrate_rk4(np.zeros((1, 3)), np.zeros(0))
    np.testing.assert_array_equal(one, [1.0, 0.0, 0.0, 0.0])


# --- a synthetic routine with known errors ----------------------------------------------------
def _routine(
    seed: int,
    n_poses: int = 24,
    fs: float = 100.0,
    noise: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """time, true rate (N, 3) [rad/s] and true specific-force direction (N, 3) of a routine of
    smooth 60-150 deg turns about random body axes, 2.5 s static between them, 10 s at the
    start."""
    rng = np.random.default_rng(seed)
    move, static, initial = 1.5, 2.5, 10.0
    duration = initial + (n_poses - 1) * (move + static)
    t = np.arange(0.0, duration, 1.0 / fs)
    omega = np.zeros((t.size, 3))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    q_pose = rotations.from_euler(0.3, 0.2, -0.1)
    q[:] = q_pose
    t0 = initial
    for _ in range(n_poses - 1):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(60, 150) * DEG * rng.choice([-1.0, 1.0])
        s = (t - t0) / move
        inside = (s > 0) & (s < 1)
        omega[inside] = np.outer(angle * smooth_transition_rate(s[inside]) / move, axis)
        after = t > t0
        turn = rotations.from_rotvec(np.outer(angle * smooth_transition(s[after]), axis))
        q[after] = rotations.quat_multiply(q_pose, turn)
        q_pose = rotations.quat_multiply(q_pose, rotations.from_rotvec(angle * axis))
        t0 += move + static
    up = rotations.rotate(rotations.quat_conjugate(q), np.array([0.0, 0.0, 1.0]))
    if noise:
        omega = omega + rng.normal(0.0, noise, omega.shape)
    return t, omega, up


SCALE = np.array([1.0 / 1.02, 1.0 / 0.985, 1.0 / 1.01])  # SF_g (true = T SF (m - b))
ALPHA = np.array([0.4, -0.3, 0.6]) * DEG
BIAS = np.array([0.02, -0.015, 0.01])  # rad/s
RHO = np.array([0.5, -0.8, 0.3]) * DEG  # gyro-to-accelerometer rotation


def _measure(omega: FloatArray, rho: FloatArray | None = None) -> FloatArray:
    m = misalignment_matrix(ALPHA) @ np.diag(SCALE)
    if rho is not None:
        m = rotations.as_matrix(rotations.from_rotvec(rho)) @ m
    return np.asarray(np.linalg.solve(m, omega.T).T + BIAS)


@pytest.fixture(scope="module")
def routine() -> tuple[FloatArray, FloatArray, FloatArray, StaticIntervals]:
    t, omega, up = _routine(1)
    rng = np.random.default_rng(2)
    acc = 9.8 * up + rng.normal(0.0, 0.005, up.shape)
    intervals = detect_static_intervals(t, acc, initial_static_s=10.0)
    assert len(intervals) == 24
    return t, omega, up, intervals


def _directions(up: FloatArray, iv: StaticIntervals) -> FloatArray:
    return np.array(
        [up[a:b].mean(axis=0) for a, b in zip(iv.core_start_index, iv.core_end_index, strict=True)]
    )


def test_recovers_known_errors_without_noise(routine: tuple) -> None:
    t, omega, up, iv = routine
    gyro = _measure(omega)
    cal = GyroCalibrator(estimate_rotation=False).fit(t, gyro, iv, _directions(up, iv))
    assert cal is not None and cal.success_
    np.testing.assert_allclose(cal.bias_, BIAS, atol=1e-12)
    np.testing.assert_allclose(cal.bias_all_, BIAS, atol=1e-12)
    np.testing.assert_allclose(cal.scale_, SCALE, rtol=2e-6)
    np.testing.assert_allclose(cal.misalignment_, ALPHA, atol=2e-6)
    np.testing.assert_array_equal(cal.rotation_, np.zeros(3))
    assert cal.residual_deg_ < 1e-4
    assert cal.n_motions_ == 23 and cal.motion_residual_deg_.shape == (23,)
    assert cal.motion_angle_deg_.min() > 10.0
    assert cal.n_iter_ >= 2
    np.testing.assert_allclose(cal.transform(gyro), omega, atol=1e-5)
    np.testing.assert_allclose(cal.matrix_, misalignment_matrix(ALPHA) @ np.diag(SCALE), atol=3e-6)
    assert cal.params_sd_.shape == (6,) and np.all(cal.params_sd_ < 1e-5)


def test_rotation_between_triads(routine: tuple) -> None:
    t, omega, up, iv = routine
    gyro = _measure(omega, RHO)
    dirs = _directions(up, iv)
    full = GyroCalibrator().fit(t, gyro, iv, dirs)  # estimate_rotation=True is the default
    np.testing.assert_allclose(full.rotation_, RHO, atol=3e-6)
    np.testing.assert_allclose(full.scale_, SCALE, rtol=3e-6)
    np.testing.assert_allclose(full.misalignment_, ALPHA, atol=3e-6)
    assert full.residual_deg_ < 1e-4
    np.testing.assert_allclose(full.transform(gyro), omega, atol=1e-5)
    assert full.covariance_.shape == (9, 9) and full.rotation_sd_.shape == (3,)
    np.testing.assert_allclose(
        rotations.as_matrix(full.alignment_)
        @ misalignment_matrix(full.misalignment_)
        @ np.diag(full.scale_),
        full.matrix_,
        atol=1e-15,
    )
    # without the rotation, a lower-triangular T cannot absorb it all
    tri = GyroCalibrator(estimate_rotation=False).fit(t, gyro, iv, dirs)
    assert tri.residual_deg_ > 100 * full.residual_deg_
    np.testing.assert_array_equal(tri.alignment_, [1.0, 0.0, 0.0, 0.0])


def test_poor_seed_and_solver(routine: tuple) -> None:
    """The data-driven start makes the fit independent of a seed 30 % off (imu_tk's Xsens
    example), and both solvers agree."""
    t, omega, up, iv = routine
    gyro = _measure(omega)
    dirs = _directions(up, iv)
    ref = GyroCalibrator(estimate_rotation=False).fit(t, gyro, iv, dirs)
    assert ref.initial_scale_ == pytest.approx(np.full(3, ref.initial_scale_[0]))
    np.testing.assert_allclose(ref.initial_scale_, SCALE, rtol=0.05)
    for kw in ({"initial_scale": 1.3 * SCALE.mean()}, {"method": "trf"}):
        other = GyroCalibrator(estimate_rotation=False, **kw).fit(t, gyro, iv, dirs)
        np.testing.assert_allclose(other.scale_, ref.scale_, rtol=1e-7)
        np.testing.assert_allclose(other.misalignment_, ref.misalignment_, atol=1e-7)


def test_uncertainty_is_calibrated_on_noise(routine: tuple) -> None:
    """White rate noise: errors within 3 sigma and sigma of the right size (8 noise draws)."""
    t, omega, up, iv = routine
    dirs = _directions(up, iv)
    z = []
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        gyro = _measure(omega + rng.normal(0.0, 0.5 * DEG, omega.shape))
        cal = GyroCalibrator(estimate_rotation=False).fit(t, gyro, iv, dirs)
        err = np.r_[cal.scale_ - SCALE, cal.misalignment_ - ALPHA]
        z.append(err / cal.params_sd_)
    z_arr = np.array(z)
    assert np.abs(z_arr).max() < 3.5
    assert 0.6 < float(np.sqrt(np.mean(z_arr**2))) < 1.4


def test_acc_directions_from_a_calibration_object(routine: tuple) -> None:
    t, omega, _, iv = routine
    gyro = _measure(omega)

    class Doubling:
        def transform(self, raw: Any) -> Any:
            return 2.0 * np.asarray(raw)

    a = GyroCalibrator(estimate_rotation=False).fit(t, gyro, iv, Doubling())
    b = GyroCalibrator(estimate_rotation=False).fit(t, gyro, iv, iv.mean)
    np.testing.assert_allclose(a.matrix_, b.matrix_, rtol=1e-9)


def test_estimator_contract(routine: tuple) -> None:
    t, omega, up, iv = routine
    cal = GyroCalibrator(bias_from="nonsense", method="lm")  # type: ignore[arg-type]
    assert cal.get_params() == {
        "bias_from": "nonsense",
        "method": "lm",
        "estimate_rotation": True,
        "initial_scale": None,
    }
    assert repr(cal).startswith("GyroCalibrator(bias_from='nonsense'")
    with pytest.raises(RuntimeError, match="not fitted"):
        cal.transform(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="bias_from"):
        cal.fit(t, omega, iv, _directions(up, iv))
    assert cal.set_params(bias_from="all") is cal and cal.bias_from == "all"
    with pytest.raises(ValueError, match="unknown"):
        cal.set_params(colour="red")
    with pytest.raises(ValueError, match=r"\(24, 3\)"):
        cal.fit(t, omega, iv, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="not observable"):
        cal.fit(t, omega, iv, np.tile([0.0, 0.0, 9.8], (24, 1)))


# --- the simulator's 36-position routine ------------------------------------------------------
@pytest.fixture(scope="module")
def simulated() -> tuple[Any, Any, StaticIntervals, FloatArray]:
    from sweepmap.sim import sensors
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    scenario = load_scenario("calibration", seed=0)
    session = simulate(scenario)
    # the device's scale and misalignment come from device_rng only (sim.simulate draws acc,
    # then gyro, then mag with draw_triad); the session rng only adds the turn-on bias
    spec = sensors.IMU_PRESETS[scenario.imu.preset]
    device_rng = np.random.default_rng(scenario.imu.device_seed)
    unused = np.random.default_rng(0)
    sensors.draw_triad(spec.accelerometer, device_rng, unused)
    truth = sensors.draw_triad(spec.gyroscope, device_rng, unused)
    imu = session.imu
    iv = detect_static_intervals(imu.time, imu.acc_i, 10.0, gyro=imu.gyro_i)
    assert len(iv) == 37
    # gravity in IMU axes at each pose, from the truth attitude
    assert session.truth is not None
    mid = (iv.core_start_index + iv.core_end_index) // 2
    q_ni = rotations.quat_multiply(
        session.truth.trajectory.quat_nb[mid], session.config.imu.quat_bi
    )
    up_i = rotations.rotate(rotations.quat_conjugate(q_ni), np.array([0.0, 0.0, 1.0]))
    return session, truth, iv, up_i


@pytest.mark.parametrize("estimate_rotation", [False, True])
def test_simulated_adis16405(simulated: tuple, estimate_rotation: bool) -> None:
    """The bias over all static intervals: the ADIS16405's g-sensitivity (0.05 deg/s/g) moves
    the bias with the attitude, which the initial-interval bias does not follow."""
    session, truth, iv, up_i = simulated
    imu = session.imu
    cal = GyroCalibrator(bias_from="all", estimate_rotation=estimate_rotation)
    cal.fit(imu.time, imu.gyro_i, iv, up_i)
    assert cal.n_motions_ == 36
    assert cal.residual_deg_ < 0.15  # angle random walk 0.05 deg/sqrt(Hz) over ~2.5 s
    err = np.r_[cal.scale_ - truth.scale, cal.misalignment_ - truth.misalignment]
    assert np.all(np.abs(err) < 3.0 * cal.params_sd_), err / cal.params_sd_
    assert np.all(cal.params_sd_[:3] < 1.5e-3) and np.all(cal.params_sd_[3:] < 0.15 * DEG)
    # the simulated triads share one frame: no rotation between them
    assert np.all(np.abs(cal.rotation_) < 3.0 * cal.rotation_sd_ + 1e-15)
    # the two bias estimates agree to the g-sensitivity's size
    assert np.all(np.abs(cal.bias_initial_ - cal.bias_all_) < 0.1 * DEG)


def test_simulated_adis16405_initial_bias(simulated: tuple) -> None:
    """imu_tk's default (bias over the initial static period) on the same session: still
    within 0.5 % and 0.5 deg, though the g-sensitivity biases it beyond its sigma."""
    session, truth, iv, up_i = simulated
    imu = session.imu
    cal = GyroCalibrator().fit(imu.time, imu.gyro_i, iv, up_i)
    assert cal.bias_from == "initial" and cal.estimate_rotation
    np.testing.assert_array_equal(cal.bias_, cal.bias_initial_)
    assert cal.residual_deg_ < 0.15
    np.testing.assert_allclose(cal.scale_, truth.scale, atol=5e-3)
    np.testing.assert_allclose(cal.misalignment_, truth.misalignment, atol=0.5 * DEG)


# --- the real Xsens recording of imu_tk ---------------------------------------------------------
@pytest.fixture(scope="module")
def xsens() -> tuple[FloatArray, FloatArray, FloatArray, StaticIntervals]:
    acc_path, gyro_path = XSENS / "xsens_acc.mat", XSENS / "xsens_gyro.mat"
    if not (acc_path.is_file() and gyro_path.is_file()):
        pytest.skip(f"real data not available: {XSENS} (../shared/data is absent)")
    acc = np.loadtxt(acc_path)
    gyro = np.loadtxt(gyro_path)
    np.testing.assert_array_equal(acc[:, 0], gyro[:, 0])  # one time base
    iv = detect_static_intervals(acc[:, 0], acc[:, 1:], initial_static_s=50.0)
    return acc[:, 0], acc[:, 1:], gyro[:, 1:], iv


def _inline_acc_calibration(means: FloatArray) -> FloatArray:
    """9-parameter least squares on |T SF (a - b)| = g over the interval means (counts)."""

    def model(p: FloatArray) -> FloatArray:
        m = np.array([[1, 0, 0], [p[6], 1, 0], [p[7], p[8], 1]]) @ np.diag(p[3:6])
        return np.asarray((means - p[:3]) @ m.T)

    p0 = np.r_[np.full(3, 32768.0), np.full(3, 1 / 415), np.zeros(3)]
    scale = np.r_[np.full(3, 100.0), np.full(3, 1e-5), np.full(3, 1e-3)]
    res = least_squares(
        lambda p: np.linalg.norm(model(p), axis=1) - XSENS_G, p0, x_scale=scale, method="lm"
    )
    return model(res.x)


def _acc_directions(source: str, means: FloatArray) -> FloatArray:
    if source == "inline":
        return _inline_acc_calibration(means)
    scalar = pytest.importorskip("sweepmap.calibration.scalar")
    calibrator = scalar.ScalarFieldCalibrator(XSENS_G).fit(means)
    return np.asarray(calibrator.transform(means))


@pytest.mark.parametrize("acc_source", ["scalar", "inline"])
def test_xsens(xsens: tuple, acc_source: str) -> None:
    """imu_tk's model (a general gyro matrix: here T, SF and the rotation between the
    triads, the default)."""
    time, _, gyro, iv = xsens
    dirs = _acc_directions(acc_source, iv.mean)
    cal = GyroCalibrator().fit(time, gyro, iv, dirs)
    inverse = 1.0 / cal.scale_
    assert np.all((inverse > 4600) & (inverse < 4950)), inverse  # counts / (rad/s)
    assert cal.residual_deg_ <= 0.55  # published re-analyses: about 0.53 deg
    assert cal.n_motions_ == len(iv) - 1 == 37
    # the bias of the 50 s initial period, near mid-scale
    assert np.all(np.abs(cal.bias_ - 32768) < 400)
    np.testing.assert_allclose(cal.bias_, [32777.2, 32459.85, 32511.86], atol=0.05)
    # the y-z pair of the gyro is 3.2 deg from orthogonal, 1.8 deg turned about x
    assert cal.misalignment_[2] == pytest.approx(-3.22 * DEG, abs=0.05 * DEG)
    assert cal.rotation_[0] == pytest.approx(1.84 * DEG, abs=0.05 * DEG)
    assert np.all(cal.params_sd_[3:] < 0.15 * DEG)


def test_xsens_needs_the_triad_rotation_not_a_good_seed(xsens: tuple) -> None:
    time, _, gyro, iv = xsens
    dirs = _inline_acc_calibration(iv.mean)
    ref = GyroCalibrator(estimate_rotation=True).fit(time, gyro, iv, dirs)
    seeded = GyroCalibrator(estimate_rotation=True, initial_scale=1 / 6258).fit(
        time, gyro, iv, dirs
    )
    np.testing.assert_allclose(seeded.scale_, ref.scale_, rtol=1e-6)
    np.testing.assert_allclose(1.0 / ref.initial_scale_, 4800, rtol=0.02)  # data-driven start
    assert ref.residual_before_deg_ > 3 * ref.residual_deg_
    tri = GyroCalibrator(estimate_rotation=False).fit(time, gyro, iv, dirs)
    assert tri.residual_deg_ > 1.2
    inverse = 1.0 / tri.scale_
    assert np.all((inverse > 4600) & (inverse < 4950)), inverse
