"""Calibrate a whole recording: ``sweepmap calibrate SESSION --out calib.toml``.

One function, :func:`calibrate_session`, runs the field calibration of thesis section 5.2 on a
multi-position recording (a static start, then static poses between rotations): static
intervals -> accelerometer (scalar field, LM or Thin-Shell) -> gyroscope (imu_tk) ->
magnetometer (IGRF magnitude, hard and soft iron, dip alignment) -> noise (Allan deviation of
the initial static) -> initial alignment. It returns the :class:`Calibration` with everything
needed to report and plot it.
"""

from __future__ import annotations

import datetime as dt
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from sweepmap.calibration.alignment import InitialAlignment, initial_alignment, level
from sweepmap.calibration.gyro import GyroCalibrator
from sweepmap.calibration.magnetometer import MagnetometerCalibrator
from sweepmap.calibration.model import Calibration, NoiseParameters, TriadCalibration
from sweepmap.calibration.noise import (
    FLICKER_FLOOR,
    GM_PEAK,
    characterise_noise,
    noise_parameters,
)
from sweepmap.calibration.scalar import ScalarFieldCalibrator, initial_guess
from sweepmap.calibration.static import (
    CoverageReport,
    StaticIntervals,
    average_intervals,
    detect_static_intervals,
    orientation_coverage,
)
from sweepmap.conventions import STANDARD_GRAVITY
from sweepmap.physics import earth
from sweepmap.types import Session

FloatArray = NDArray[np.float64]
Progress = Callable[[str, float], None]

#: Below this the initial static is too short for an Allan deviation worth storing [s].
MIN_NOISE_STATIC_S = 20.0
#: Fewer distinct gravity directions than this cannot determine the 9 parameters (a Ferraris
#: six-pose routine gives 6) [-].
MIN_DISTINCT_DIRECTIONS = 9


def distinct_directions(vectors: FloatArray, separation_deg: float = 10.0) -> int:
    """How many of the (K, 3) vectors point more than ``separation_deg`` apart (greedy)."""
    u = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
    cos_sep = math.cos(math.radians(separation_deg))
    kept: list[FloatArray] = []
    for v in u:
        if all(float(v @ w) < cos_sep for w in kept):
            kept.append(v)
    return len(kept)


@dataclass(frozen=True)
class CalibrationRun:
    """A calibration and what it was fitted from (for the summary and the plot).

    Attributes
    ----------
    calibration : Calibration
    intervals : StaticIntervals
    gravity : float, m/s^2 -- the reference magnitude used.
    acc_error_before, acc_error_after : (K,) float, m/s^2 -- ``|a| - g`` per interval.
    mag_error_before, mag_error_after : (K,) float, uT, or None
    field_ut : float or None -- the magnetometer's reference magnitude.
    gyro_residual_deg : (M,) float or None -- gravity-direction residual per motion.
    coverage : CoverageReport
    alignment : InitialAlignment or None -- of the initial static.
    warnings : tuple of str
    """

    calibration: Calibration
    intervals: StaticIntervals
    gravity: float
    acc_error_before: FloatArray
    acc_error_after: FloatArray
    mag_error_before: FloatArray | None
    mag_error_after: FloatArray | None
    field_ut: float | None
    gyro_residual_deg: FloatArray | None
    coverage: CoverageReport
    alignment: InitialAlignment | None
    warnings: tuple[str, ...]


def _static_noise(
    static: Session, acc_cal: TriadCalibration, gyro_fit: GyroCalibrator
) -> NoiseParameters:
    """Noise figures of a whole static recording, in this calibration's units."""
    imu = static.imu
    if imu.time.size < 3:
        raise ValueError("the noise recording holds fewer than 3 IMU samples")
    duration = float(imu.time[-1] - imu.time[0])
    if duration < MIN_NOISE_STATIC_S:
        raise ValueError(
            f"the noise recording lasts {duration:.0f} s; it needs >= {MIN_NOISE_STATIC_S:.0f} s "
            "(one to two hours resolve the in-run bias drift)"
        )
    acc = acc_cal.apply(imu.acc_i)
    gyro = gyro_fit.transform(imu.gyro_i)
    if not (np.isfinite(acc).all() and np.isfinite(gyro).all()):
        raise ValueError("the noise recording holds non-finite IMU samples")
    # static: the gravity direction of every second's mean within a degree of the whole mean
    per_s = max(1, round(1.0 / float(np.median(np.diff(imu.time)))))
    blocks = acc[: acc.shape[0] // per_s * per_s].reshape(-1, per_s, 3).mean(axis=1)
    mean = blocks.mean(axis=0)
    cos = blocks @ mean / (np.linalg.norm(blocks, axis=1) * np.linalg.norm(mean))
    tilt = math.degrees(float(np.arccos(np.clip(cos.min(), -1.0, 1.0))))
    if tilt > 1.0:
        raise ValueError(
            f"the noise recording is not static: its gravity direction moves by {tilt:.3g} deg"
        )
    return noise_parameters(
        characterise_noise(imu.time, acc, unit="m/s^2"),
        characterise_noise(imu.time, gyro, unit="rad/s"),
    )


def _drift_aware_uncertainty(
    fit: ScalarFieldCalibrator,
    cal: TriadCalibration,
    intervals: StaticIntervals,
    noise: NoiseParameters,
    notes: list[str],
) -> TriadCalibration:
    """The accelerometer's uncertainties from a noise model of the interval means.

    Each mean carries white noise (its sd over the root of its count) and the in-run bias
    drift, a Gauss-Markov process shared by neighbouring poses (``noise``'s drift model; an
    unresolved one is taken as constant over the session, the cautious reading). Both are
    propagated through the fit's sensitivity
    (:meth:`~sweepmap.calibration.scalar.ScalarFieldCalibrator.parameter_covariance`), so
    the offsets carry the drift's mean over the session, which the poses cannot tell from
    the turn-on bias. If the residuals are larger than the model explains (the observed over
    expected sum of squares above its 99th percentile), the covariance is scaled by that
    ratio and a note says so.
    """
    scale = np.abs(cal.scale)
    drift = np.asarray(noise.acc_bias_drift_sd, dtype=float)
    tau = np.asarray(noise.acc_bias_drift_tau_s, dtype=float)
    if not np.all(np.isfinite(drift)):  # a file from before the drift model: the floor
        drift = np.where(
            np.isfinite(drift), drift, FLICKER_FLOOR * noise.acc_bias_instability / GM_PEAK
        )
    drift = np.nan_to_num(drift, nan=0.0) / scale
    sem = intervals.std / np.sqrt(np.maximum(intervals.count, 1))[:, None]
    if not np.isfinite(sem).any():  # no interval long enough for a spread: keep the fit's
        return cal
    # an interval too short for a spread (one sample) takes the others' typical noise
    sem = np.where(np.isfinite(sem), sem, np.nanmedian(sem))
    times = 0.5 * (intervals.start_time + intervals.end_time)
    args = (intervals.mean, sem, times, drift, tau)
    cov = fit.parameter_covariance(*args)
    ratio = fit.residual_ratio(*args)
    dof = fit.n_samples_ - 9
    limit = float(stats.chi2.ppf(0.99, dof) / dof)
    if ratio > limit:
        cov = cov * ratio
        notes.append(
            f"accelerometer: the residuals are {math.sqrt(ratio):.2f} x what the noise model "
            "explains (white noise and in-run drift); its uncertainties are scaled by that"
        )
    sd = np.sqrt(np.diag(cov))
    return replace(cal, misalignment_sd=sd[0:3], scale_sd=sd[3:6], bias_sd=sd[6:9])


def _reference_gravity(session: Session, gravity: float | None, notes: list[str]) -> float:
    if gravity is not None:
        if not (gravity > 0 and math.isfinite(gravity)):
            raise ValueError(f"gravity must be a positive number of m/s^2, got {gravity!r}")
        return float(gravity)
    site = session.config.site
    if site is None:
        notes.append("no [site] in session.toml: gravity taken as 9.80665 m/s^2 (give --gravity)")
        return STANDARD_GRAVITY
    return earth.normal_gravity(site.latitude, site.altitude_m)


def calibrate_session(
    session: Session,
    *,
    gravity: float | None = None,
    method: str = "lm",
    field_ut: float | None = None,
    initial_static_s: float | None = None,
    sensor: str | None = None,
    noise: NoiseParameters | None = None,
    noise_static: Session | None = None,
    progress: Progress | None = None,
) -> CalibrationRun:
    """Fit accelerometer, gyroscope and magnetometer error models and the noise figures.

    Parameters
    ----------
    session : Session
        A multi-position recording (``kind = "calibration"``): a static start, then static
        poses (>= 2 s, thesis: 36 of them, 3 x 12 about x, y, z) between rotations.
    gravity : float, optional, m/s^2
        Reference |g|; default WGS 84 normal gravity at the session's site.
    method : "lm" or "thin-shell"
        The scalar-field solver (thesis section 5.2.1).
    field_ut : float, optional, uT
        Reference |B|; default IGRF at the site and date.
    initial_static_s : float, optional, s
        Length of the static start (the static detector's reference); default: estimated.
    sensor : str, optional
        Identity written into the calibration.
    noise : NoiseParameters, optional
        The device's noise figures from a long static recording (the ``[noise]`` of an
        earlier calibration, or :func:`sweepmap.calibration.noise.noise_parameters` of an
        hour-long static). Used, and written into the calibration, instead of the figures of
        the session's own static start, which at a minute or two cannot resolve the in-run
        bias drift that the accelerometer's uncertainties must include.
    noise_static : Session, optional
        A long static recording of the same IMU (two hours resolve a 100 s drift): its noise
        figures, through this calibration, take the place of ``noise``.
    progress : callable(step, fraction), optional

    Raises
    ------
    ValueError
        Too few static intervals, or data the fits cannot use; the message says what.
    """
    say = progress or (lambda step, fraction: None)
    notes: list[str] = []
    imu = session.imu
    raw_units = session.config.imu.units
    g = _reference_gravity(session, gravity, notes)

    say("static intervals", 0.05)
    intervals = detect_static_intervals(imu.time, imu.acc_i, initial_static_s=initial_static_s)
    k = len(intervals.mean)
    if k < 10:
        raise ValueError(
            f"only {k} static intervals found; the scalar-field fit needs at least 10 "
            "(the thesis uses 36: hold each pose still for >= 2 s)"
        )
    centred = intervals.mean - initial_guess(intervals.mean)[0]
    n_dirs = distinct_directions(centred)
    if n_dirs < MIN_DISTINCT_DIRECTIONS:
        raise ValueError(
            f"the {k} static intervals hold only {n_dirs} distinct orientations (10 deg apart); "
            f"the 9-parameter fit needs at least {MIN_DISTINCT_DIRECTIONS} (the thesis uses 36: "
            "3 x 12 turns of 30 deg about x, y and z)"
        )
    coverage = orientation_coverage(centred)
    notes.extend(coverage.warnings)

    say("accelerometer", 0.2)
    nominal = None
    if raw_units == "counts":  # 'before' = the best sphere: a bias and one common scale
        b0, radii = initial_guess(intervals.mean)
        nominal = (b0, np.full(3, g / float(np.mean(radii))))
    # sigma=None: the uncertainties scale with the fit's own residuals, which hold every
    # pose-to-pose error (white noise, the in-run bias drift between poses, quantisation);
    # the white noise of the means alone underestimates them
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        acc_fit = ScalarFieldCalibrator(
            reference_magnitude=g, method=method, max_iter=300 if method == "thin-shell" else 100
        ).fit(intervals.mean, sigma=None, nominal=nominal)
    notes.extend(f"accelerometer: {w.message}" for w in caught)
    acc_cal = acc_fit.to_triad_calibration("m/s^2", static_intervals=k)
    acc_means_cal = acc_fit.transform(intervals.mean)
    acc_after = np.linalg.norm(acc_means_cal, axis=1) - g
    acc_before = np.linalg.norm(_nominal_apply(intervals.mean, nominal), axis=1) - g

    say("gyroscope", 0.4)
    # the bias over all poses: a g-sensitive gyro's bias follows the attitude (ADIS16405:
    # 0.05 deg/s/g), which the first pose alone would put into the scale factors
    gyro_fit = GyroCalibrator(bias_from="all").fit(imu.time, imu.gyro_i, intervals, acc_means_cal)
    gyro_cal = TriadCalibration(
        bias=gyro_fit.bias_,
        scale=gyro_fit.scale_,
        misalignment=gyro_fit.misalignment_,
        units="rad/s",
        bias_sd=gyro_fit.bias_sd_,
        scale_sd=gyro_fit.params_sd_[0:3],
        misalignment_sd=gyro_fit.params_sd_[3:6],
        static_intervals=k,
        rmse_before=float(gyro_fit.residual_before_deg_),
        rmse_after=float(gyro_fit.residual_deg_),
        method="imu_tk",
        iterations=int(gyro_fit.n_iter_),
        alignment=np.asarray(gyro_fit.alignment_, dtype=float),
    )

    mag_cal = None
    mag_before = mag_after = None
    ref_field = None
    if imu.mag_i is not None:
        say("magnetometer", 0.6)
        mag_means, _ = average_intervals(intervals, imu.mag_i)
        # a position where the magnetometer dropped out (NaN readings) has no mean
        has_mag = np.isfinite(mag_means).all(axis=1)
        if not has_mag.all():
            notes.append(
                f"magnetometer: {int((~has_mag).sum())} position(s) without readings "
                "(dropouts) were left out of its fit"
            )
        mag_means = mag_means[has_mag]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            mag_fit = MagnetometerCalibrator(reference_ut=field_ut, method=method).fit(  # type: ignore[arg-type]
                mag_means, acc_means_cal[has_mag], site=session.config.site
            )
        notes.extend(f"magnetometer: {w.message}" for w in caught)
        if len(mag_fit.disturbed_):
            notes.append(
                f"magnetometer: {len(mag_fit.disturbed_)} position(s) look magnetically disturbed "
                f"and were left out: {list(map(int, mag_fit.disturbed_))}"
            )
        mag_cal = mag_fit.to_triad_calibration()
        ref_field = float(mag_fit.reference_ut_)
        mag_before = np.linalg.norm(mag_means, axis=1) - ref_field
        mag_after = np.linalg.norm(mag_fit.transform(mag_means), axis=1) - ref_field

    say("noise", 0.8)
    first = slice(int(intervals.core_start_index[0]), int(intervals.core_end_index[0]))
    static_s = float(imu.time[first.stop - 1] - imu.time[first.start])
    if noise_static is not None:
        noise = _static_noise(noise_static, acc_cal, gyro_fit)
    if noise is not None:
        notes.append(f"noise figures given (from {noise.duration_s:.0f} s of static data)")
    elif static_s >= MIN_NOISE_STATIC_S:
        acc_static = acc_cal.apply(imu.acc_i[first])
        gyro_static = gyro_fit.transform(imu.gyro_i[first])
        noise_acc = characterise_noise(imu.time[first], acc_static, unit="m/s^2")
        noise_gyro = characterise_noise(imu.time[first], gyro_static, unit="rad/s")
        noise_mag = None
        if mag_cal is not None and imu.mag_i is not None and np.isfinite(imu.mag_i[first]).all():
            noise_mag = characterise_noise(
                imu.time[first], mag_cal.apply(imu.mag_i[first]), unit="uT"
            )
        noise = noise_parameters(noise_acc, noise_gyro, noise_mag)
    else:
        notes.append(
            f"the initial static lasts {static_s:.0f} s, too short for noise figures "
            f"(>= {MIN_NOISE_STATIC_S:.0f} s; a 10-60 min static recording is best)"
        )

    say("alignment", 0.9)
    alignment = None
    acc0 = acc_means_cal[0]
    if mag_cal is not None and imu.mag_i is not None and session.config.site is not None:
        mag0 = np.nanmean(mag_cal.apply(imu.mag_i[first]), axis=0)
        try:
            if not np.isfinite(mag0).all():
                raise ValueError("no magnetometer reading in the first static interval")
            alignment = initial_alignment(acc0, mag0, session.config.site)
        except ValueError as exc:
            notes.append(f"initial alignment: {exc}")
    else:
        pitch, roll = level(acc0)
        notes.append(
            f"levelled only (no magnetometer or site): pitch {math.degrees(float(pitch)):.2f} deg, "
            f"roll {math.degrees(float(roll)):.2f} deg"
        )

    if noise is not None:
        acc_cal = _drift_aware_uncertainty(acc_fit, acc_cal, intervals, noise, notes)
        # the gyroscope's bias is a mean over the poses: its in-run drift in quadrature
        gyro_cal = replace(
            gyro_cal,
            bias_sd=np.hypot(gyro_cal.bias_sd, noise.gyro_bias_instability / gyro_cal.scale),
        )

    calibration = Calibration(
        sensor=sensor or "unnamed IMU",
        created=dt.datetime.now(dt.UTC).replace(microsecond=0),
        source=str(session.path) if session.path else "",
        raw_units=raw_units,
        accelerometer=acc_cal,
        gyroscope=gyro_cal,
        magnetometer=mag_cal,
        noise=noise,
    )
    say("done", 1.0)
    return CalibrationRun(
        calibration=calibration,
        intervals=intervals,
        gravity=g,
        acc_error_before=acc_before,
        acc_error_after=acc_after,
        mag_error_before=mag_before,
        mag_error_after=mag_after,
        field_ut=ref_field,
        gyro_residual_deg=np.asarray(gyro_fit.motion_residual_deg_),
        coverage=coverage,
        alignment=alignment,
        warnings=tuple(notes),
    )


def _nominal_apply(raw: FloatArray, nominal: tuple[FloatArray, FloatArray] | None) -> FloatArray:
    if nominal is None:
        return raw
    bias, scale = nominal
    return np.asarray((raw - bias) * scale)
