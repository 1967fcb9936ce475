"""``navigate``: a whole session through the filter and the smoother.

Data flow: calibrated IMU (rotated into body axes) -> static detection and initial alignment
-> the aiding sources' control (measurement rows) -> the compiled filter over the whole log
-> the chunked RTS smoother -> trajectories of the coil centre with their uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from sweepmap import rotations
from sweepmap.calibration.alignment import initial_alignment, level
from sweepmap.calibration.model import Calibration, NoiseParameters, apply_calibration
from sweepmap.navigation import filter as kf
from sweepmap.navigation.aiding.magnetometer import magnetometer_control
from sweepmap.navigation.aiding.markers import marker_control
from sweepmap.navigation.aiding.ranging import MAX_SENSORS, range_control
from sweepmap.navigation.aiding.rows import Rows, concatenate
from sweepmap.navigation.aiding.static import detect_static, static_control
from sweepmap.navigation.aiding.tilt import deferred_heading, tilt_control
from sweepmap.navigation.aiding.turns import detect_turns, turn_control
from sweepmap.navigation.config import SOURCES, NavigationConfig
from sweepmap.navigation.screen import screen_imu
from sweepmap.navigation.strapdown import N_ERROR, N_NOMINAL
from sweepmap.physics import earth
from sweepmap.types import (
    FloatArray,
    MarkerFixes,
    NavigationResult,
    NavReset,
    NavSourceStatus,
    NavTelemetry,
    NavTrajectory,
    Session,
)

Progress = Callable[[str, float], None]
#: chunks the compiled smoother sweeps per call from Python (progress granularity)
_CHUNKS_PER_CALL = 64


@dataclass(frozen=True)
class Prepared:
    """Everything the compiled filter needs, in its array form (see :func:`prepare`).

    Attributes
    ----------
    time : (N,) s; gyro_b, acc_b : (N, 3) calibrated body-axis samples.
    gravity_n, earth_rate_n, lever_b : (3,)
    qc : (17,) process-noise densities and the gap terms; corr_len : float, m.
    x0 : (17,) initial nominal state; p0 : (16, 16) its covariance.
    rows : Rows; gates, timeouts : (S,) per source.
    static : (N,) bool; turns : (K,) s.
    imu_rejected : tuple of (t_start, t_end, reason) -- IMU samples left out
        (:func:`sweepmap.navigation.screen.screen_imu`); ``time`` lacks them.
    qx : (N, 6) or (0, 6) -- extra variance of each sample's specific force and rate, body
        axes ((m/s^2)^2, (rad/s)^2): the error of reconstructed clipped samples; (0, 6) when
        none was reconstructed.
    imu_repaired : tuple of (t_start, t_end, reason) -- IMU runs reconstructed.
    heading_referenced : bool -- the initial heading came from the compass (at the start or
        deferred); False: from ``initial_heading`` or unknown (pi).
    rate_bias_b : (3,) rad/s -- the initial static's mean rate (zero without an initial
        static), removed from the gyro before the sweep turns are detected
        (:func:`~sweepmap.navigation.aiding.turns.turn_control`).
    """

    time: FloatArray
    gyro_b: FloatArray
    acc_b: FloatArray
    gravity_n: FloatArray
    earth_rate_n: FloatArray
    lever_b: FloatArray
    qc: FloatArray
    corr_len: float
    x0: FloatArray
    p0: FloatArray
    rows: Rows
    gates: FloatArray
    timeouts: FloatArray
    static: np.ndarray
    turns: FloatArray
    imu_rejected: tuple[tuple[float, float, str], ...] = ()
    qx: FloatArray = field(default_factory=lambda: np.zeros((0, 6)))
    imu_repaired: tuple[tuple[float, float, str], ...] = ()
    heading_referenced: bool = True
    rate_bias_b: FloatArray = field(default_factory=lambda: np.zeros(3))


def noise_parameters(calibration: Calibration | None, config: NavigationConfig) -> NoiseParameters:
    """The IMU noise figures of the process noise: the calibration's own characterisation
    (``Calibration.noise``, Allan variance of a static record) when it has finite densities,
    else the configuration's defaults."""
    if calibration is not None and calibration.noise is not None:
        n = calibration.noise
        if np.all(np.isfinite(n.acc_noise_density)) and np.all(np.isfinite(n.gyro_noise_density)):
            return n
    return NoiseParameters(
        acc_noise_density=np.full(3, config.acc_noise_density),
        acc_bias_instability=np.full(3, config.acc_bias_instability),
        gyro_noise_density=np.full(3, config.gyro_noise_density),
        gyro_bias_instability=np.full(3, config.gyro_bias_instability),
    )


def _field_is_the_sites(
    mag_b: FloatArray, acc_b: FloatArray, field_n: FloatArray, config: NavigationConfig
) -> bool:
    """Whether a static mean field ``mag_b`` (body axes, with the specific force ``acc_b``
    pointing up) has the site's magnitude and dip, within ``align_field_tolerance`` and
    ``align_dip_tolerance`` (looser than the compass rows' tests: an uncalibrated
    magnetometer is a few % off, and its heading still beat none on pinpoint seeds 1-4)."""
    ref = float(np.linalg.norm(field_n))
    mag = float(np.linalg.norm(mag_b))
    if not (ref > 0.0 and abs(mag - ref) < config.align_field_tolerance * ref):
        return False
    up = acc_b / float(np.linalg.norm(acc_b))
    dip = math.asin(max(-1.0, min(1.0, -float(mag_b @ up) / mag)))
    dip_site = math.atan2(-float(field_n[2]), float(np.hypot(field_n[0], field_n[1])))
    return abs(dip - dip_site) < config.align_dip_tolerance


def body_variance(
    var_i: FloatArray, r_bi: FloatArray, calibration: Calibration | None, triad: str
) -> FloatArray:
    """(N, 3) variances of sensor-axis readings carried into calibrated body axes: through the
    calibration's matrix and ``R_bi``, keeping the diagonal (the cross terms of a small
    misalignment are dropped)."""
    cal = getattr(calibration, triad, None) if calibration is not None else None
    m = r_bi @ cal.matrix if cal is not None else r_bi
    return np.asarray(var_i @ (m**2).T)


def prepare(
    session: Session,
    fixes: MarkerFixes | None,
    calibration: Calibration | None,
    config: NavigationConfig,
) -> Prepared:
    """Calibrate, rotate into body axes, detect static periods and turns, align, build rows."""
    cfg_imu = session.config.imu
    r_bi = rotations.as_matrix(cfg_imu.quat_bi)
    # short clipped runs are reconstructed (their error becomes process noise); what cannot be
    # integrated -- longer clips, frozen or garbage samples -- is left out, and the filter
    # bridges it as a gap
    screen = screen_imu(session.imu.time, session.imu.acc_i, session.imu.gyro_i)
    keep = screen.valid
    if keep.sum() < 2:
        raise ValueError(
            f"navigation: {screen.n_invalid} of {keep.size} IMU samples are unusable "
            f"({', '.join(f'{k} {v}' for k, v in screen.counts.items() if v)})"
        )
    raw = session.imu
    if screen.repaired:
        raw = replace(raw, acc_i=screen.acc, gyro_i=screen.gyro)
    imu = apply_calibration(raw, calibration) if calibration is not None else raw
    time = np.ascontiguousarray(imu.time[keep], dtype=float)
    gyro_b = np.ascontiguousarray(imu.gyro_i[keep] @ r_bi.T)
    acc_b = np.ascontiguousarray(imu.acc_i[keep] @ r_bi.T)
    qx = np.zeros((0, 6))
    if screen.repaired:
        qx = np.ascontiguousarray(
            np.column_stack(
                [
                    body_variance(screen.acc_var[keep], r_bi, calibration, "accelerometer"),
                    body_variance(screen.gyro_var[keep], r_bi, calibration, "gyroscope"),
                ]
            )
        )
    mag_b = None if imu.mag_i is None else np.ascontiguousarray(imu.mag_i[keep] @ r_bi.T)
    lever_b = np.asarray(cfg_imu.lever_arm_b, float)
    site = session.config.site
    lat = site.latitude if site is not None else math.radians(45.0)
    alt = site.altitude_m if site is not None else 0.0
    azimuth = site.azimuth if site is not None else 0.0
    g_n = earth.gravity_n(lat, alt)
    w_ie = (
        earth.rotate_true_to_site(earth.earth_rate_n(lat), azimuth)
        if config.earth_rate
        else np.zeros(3)
    )
    field_n = None
    if site is not None and site.date is not None:
        field_n = earth.rotate_true_to_site(
            earth.geomagnetic_field_n(site.latitude, site.longitude, site.altitude_m, site.date),
            azimuth,
        )

    noise = noise_parameters(calibration, config)
    fs = 1.0 / float(np.median(np.diff(time)))
    margin = config.noise_margin
    acc_sd = noise.acc_noise_density * math.sqrt(fs)
    gyro_sd = noise.gyro_noise_density * math.sqrt(fs)
    qc = np.concatenate(
        [
            (margin * noise.acc_noise_density) ** 2,
            (margin * noise.gyro_noise_density) ** 2,
            2.0 * noise.acc_bias_instability**2 / config.bias_correlation_s,
            2.0 * noise.gyro_bias_instability**2 / config.bias_correlation_s,
            [config.ground_roughness_sd**2],
            [1.5 / fs, config.gap_acc_sd**2, config.gap_rate_sd**2, config.gap_time_scale_s],
        ]
    )

    static = detect_static(time, gyro_b, acc_b, gyro_sd, acc_sd, config)
    # initial alignment over the first static period (or the first second)
    first = np.flatnonzero(static)
    if len(first) and first[0] < fs:
        end = first[0] + int(np.argmin(static[first[0] :])) if not static.all() else len(time)
        sl = slice(first[0], max(end, first[0] + 2))
    else:
        sl = slice(0, max(2, round(fs)))
    acc_mean = acc_b[sl].mean(axis=0)
    n_mean = sl.stop - sl.start
    # the gyro's turn-on bias: the initial static's mean rate (zero when the session starts
    # moving); for the deferred heading and the sweep turns
    at_rest = bool(static[sl].all())
    rate_bias_b = gyro_b[sl].mean(axis=0) if at_rest else np.zeros(3)
    calibrated = calibration is not None
    acc_bias_sd = config.acc_bias_sd * (1.0 if calibrated else 2.0)
    gyro_bias_sd = config.gyro_bias_sd * (1.0 if calibrated else 2.0)
    g = float(np.linalg.norm(g_n))
    mag_mean = None
    if mag_b is not None and config.use_magnetometer and np.isfinite(mag_b[sl]).all(axis=1).any():
        mag_mean = np.nanmean(mag_b[sl], axis=0)  # a magnetometer may drop out (NaN)
    if (
        mag_mean is not None
        and field_n is not None
        and not _field_is_the_sites(mag_mean, acc_mean, field_n, config)
    ):
        # a magnetised part or a disturbed magnetometer (tens of uT): the compass would give
        # a wrong heading with a confident sd (pinpoint seed 5 with +30 uT throughout: 305 mm,
        # within 3 sigma on 15 %)
        mag_mean = None
    if mag_mean is not None and field_n is not None and site is not None:
        al = initial_alignment(
            acc_mean,
            mag_mean,
            site,
            declination=earth.declination(field_n),
            acc_sd=acc_sd / math.sqrt(n_mean),
        )
        quat0 = al.quat_nb
        yaw_var = al.covariance[0, 0] + config.yaw_sd**2
        heading_referenced = True
    else:
        pitch, roll = level(acc_mean)
        yaw0, yaw_var = 0.0, math.pi**2
        if mag_b is not None and config.use_magnetometer and field_n is not None:
            # the compass did not read at the start: the heading of the first half sweep it
            # reads undisturbed, carried back with the gyro (bias: the static mean, whose
            # residual drifts by the bias instability; else the turn-on bias sd)
            drift = float(np.max(noise.gyro_bias_instability)) if at_rest else gyro_bias_sd
            found = deferred_heading(
                time,
                gyro_b - rate_bias_b,
                acc_b,
                mag_b,
                field_n,
                detect_turns(time, gyro_b, acc_b, config),
                sl.start,
                config,
                drift,
            )
            if found is not None:
                yaw0, yaw_var = found[0], found[1] ** 2 + config.yaw_sd**2
        heading_referenced = yaw_var < math.pi**2
        if yaw_var >= math.pi**2 and config.initial_heading is not None:
            yaw0, yaw_var = float(config.initial_heading), config.initial_heading_sd**2
        quat0 = rotations.from_euler(yaw0, float(pitch), float(roll))
    r0 = rotations.as_matrix(quat0)

    # initial coil-centre position
    if config.initial_position_n is not None:
        p_coil0 = np.asarray(config.initial_position_n, float)
    else:
        h0 = 0.1
        if session.range is not None and session.config.range_sensors and len(session.range.time):
            vals = session.range.ranges[: max(1, round(session.range.time.size / 20))]
            if np.isfinite(vals).any():
                h0 = float(np.nanmedian(vals)) - float(
                    np.mean([s.position_b[2] for s in session.config.range_sensors])
                )
        p_coil0 = np.array([0.0, 0.0, h0])
    x0 = np.zeros(N_NOMINAL)
    x0[0:3] = p_coil0 + r0 @ lever_b
    x0[6:10] = quat0
    p0 = np.zeros((N_ERROR, N_ERROR))
    p0[0:3, 0:3] = np.diag(np.asarray(config.initial_position_sd, float) ** 2)
    p0[3:6, 3:6] = np.eye(3) * 0.01**2
    tilt_var = (acc_bias_sd / g) ** 2 + float(np.mean(acc_sd**2)) / g**2 / n_mean
    p0[6:9, 6:9] = np.diag([tilt_var, tilt_var, yaw_var])
    p0[9:12, 9:12] = np.eye(3) * acc_bias_sd**2
    p0[12:15, 12:15] = np.eye(3) * gyro_bias_sd**2
    p0[15, 15] = config.ground_roughness_sd**2

    tables: list[Rows] = []
    if config.use_markers:
        pos_rows, speed_rows, height_rows = marker_control(fixes, time, config, session.markers)
        tables += [pos_rows, speed_rows, height_rows]
    if config.use_static:
        vel_rows, rate_rows = static_control(
            static,
            time,
            gyro_b,
            np.full(3, config.static_rate_sd) if config.static_rate_sd else gyro_sd * margin,
            config,
        )
        tables += [vel_rows, rate_rows]
    turns = np.zeros(0)
    if config.use_turn_zupt:
        turn_rows = turn_control(time, gyro_b, acc_b, static, config, rate_bias_b)
        turns = turn_rows.time
        tables.append(turn_rows)
    # re-levelling after long IMU gaps (it needs the turns, and uses them whether or not
    # their zero-velocity rows are fused)
    turns_all = turns if config.use_turn_zupt else detect_turns(time, gyro_b, acc_b, config)
    tables.append(
        tilt_control(
            time,
            gyro_b,
            acc_b,
            turns_all,
            config,
            mag_b if config.use_magnetometer else None,
            field_n,
        )
    )
    if config.use_range:
        tables.append(range_control(session.range, session.config.range_sensors, time, config))
    if config.use_magnetometer:
        tables.append(magnetometer_control(time, mag_b, field_n, config))
    rows = concatenate(tables)
    gates = np.array([config.gate_of(s) for s in SOURCES])
    timeouts = np.array([config.timeout_of(s) for s in SOURCES])
    return Prepared(
        time,
        gyro_b,
        acc_b,
        g_n,
        w_ie,
        lever_b,
        qc,
        config.ground_correlation_m,
        x0,
        p0,
        rows,
        gates,
        timeouts,
        static,
        turns,
        screen.intervals,
        qx,
        screen.repaired,
        heading_referenced,
        rate_bias_b,
    )


def coil_trajectory(
    time: FloatArray,
    nom: FloatArray,
    pdiag: np.ndarray,
    coil_var: np.ndarray,
    gyro_b: FloatArray,
    lever_b: FloatArray,
) -> NavTrajectory:
    """Coil-centre trajectory from IMU-point nominal states.

    Parameters
    ----------
    time : (N,) float, s
    nom : (N, 17) float -- nominal states (position, velocity, quat_nb, biases, ground).
    pdiag : (N, 16) float -- error-state covariance diagonals.
    coil_var : (N, 3) float, m^2 -- coil-centre position variances
        (:func:`sweepmap.navigation.filter.coil_variance`).
    gyro_b : (N, 3) float, rad/s -- calibrated gyro samples, body axes (for the lever arm's
        velocity).
    lever_b : (3,) float, m -- IMU origin from the coil centre, body axes.
    """
    r = rotations.as_matrix(nom[:, 6:10]) if len(nom) else np.zeros((0, 3, 3))
    w_b = gyro_b - nom[:, 13:16]
    sd = np.sqrt(np.maximum(pdiag, 0.0))
    return NavTrajectory(
        time=time,
        position_n=nom[:, 0:3] - r @ lever_b,
        velocity_n=nom[:, 3:6] - np.einsum("nij,nj->ni", r, np.cross(w_b, lever_b)),
        quat_nb=rotations.quat_normalize(nom[:, 6:10]) if len(nom) else np.zeros((0, 4)),
        position_sd_n=np.sqrt(np.maximum(coil_var, 0.0)),
        velocity_sd_n=sd[:, 3:6],
        attitude_sd_n=sd[:, 6:9],
        acc_bias_b=nom[:, 10:13].copy(),
        gyro_bias_b=nom[:, 13:16].copy(),
        acc_bias_sd_b=sd[:, 9:12],
        gyro_bias_sd_b=sd[:, 12:15],
        ground_offset=nom[:, 16].copy(),
    )


def _trajectory(
    prep: Prepared, nom: FloatArray, pdiag: np.ndarray, coil_var: np.ndarray
) -> NavTrajectory:
    """:func:`coil_trajectory` of a prepared session's epochs."""
    return coil_trajectory(prep.time, nom, pdiag, coil_var, prep.gyro_b, prep.lever_b)


@dataclass
class _Forward:
    nom: FloatArray
    pdiag: np.ndarray  # float32 variances
    coil: np.ndarray
    dx: FloatArray
    status: np.ndarray
    tel: FloatArray
    ckpt_x: FloatArray
    ckpt_p: FloatArray
    resets_epoch: np.ndarray
    resets_source: np.ndarray
    resets_dx: FloatArray
    n_resets: int


def _forward(prep: Prepared, chunk: int) -> _Forward:
    n = len(prep.time)
    rows = prep.rows
    m = len(rows)
    nom = np.empty((n, N_NOMINAL))
    # variances only feed the sds: float32 (7 significant digits) halves their storage
    pdiag = np.empty((n, N_ERROR), np.float32)
    coil = np.empty((n, 3), np.float32)
    dx = np.empty((n, N_ERROR))
    nom[0] = prep.x0
    pdiag[0] = np.diag(prep.p0)
    dx[0] = 0.0
    kf.coil_variance(prep.x0, prep.p0, prep.lever_b, np.empty((3, 3)), coil, 0)
    status = np.full(m, kf.NOT_USED, dtype=np.int64)
    tel = np.full((m, 3), np.nan)
    n_ck = (n - 1) // chunk + 1
    ckpt_x = np.zeros((n_ck, N_NOMINAL))
    ckpt_p = np.zeros((n_ck, N_ERROR, N_ERROR))
    ckpt_x[0] = prep.x0
    ckpt_p[0] = prep.p0
    last_fused = np.full(len(SOURCES), prep.time[0])
    dist_last = np.full(MAX_SENSORS + 1, -np.inf)
    dist_last[MAX_SENSORS] = 0.0
    r_epoch = np.zeros(kf.MAX_RESETS, np.int64)
    r_source = np.zeros(kf.MAX_RESETS, np.int64)
    r_dx = np.zeros((kf.MAX_RESETS, N_ERROR))
    n_resets = np.zeros(1, np.int64)
    empty = np.zeros((1, N_ERROR, N_ERROR))
    kf.run_filter(
        prep.time,
        prep.gyro_b,
        prep.acc_b,
        prep.gravity_n,
        prep.earth_rate_n,
        prep.lever_b,
        prep.qc,
        prep.qx,
        prep.corr_len,
        prep.x0,
        prep.p0,
        0,
        n - 1,
        0,
        rows.epoch,
        rows.group,
        rows.source,
        rows.kind,
        rows.z,
        rows.r,
        rows.par,
        prep.gates,
        prep.timeouts,
        False,
        status,
        tel,
        last_fused,
        dist_last,
        r_epoch,
        r_source,
        r_dx,
        n_resets,
        nom,
        pdiag,
        coil,
        dx,
        chunk,
        ckpt_x,
        ckpt_p,
        empty,
        empty,
        empty,
    )
    return _Forward(
        nom, pdiag, coil, dx, status, tel, ckpt_x, ckpt_p, r_epoch, r_source, r_dx, int(n_resets[0])
    )


def _smooth(prep: Prepared, fw: _Forward, chunk: int, progress: Progress) -> tuple[FloatArray, ...]:
    """The RTS smoother over the whole log, chunk by chunk from the end (compiled; Python
    only calls it every ``_CHUNKS_PER_CALL`` chunks, for the progress report).

    Overwrites ``fw.nom`` with the smoothed nominal states (the filtered trajectory must be
    built before); returns ``(nominal, variance diagonals, coil variances)``."""
    n = len(prep.time)
    rows = prep.rows
    sdiag = np.empty_like(fw.pdiag)
    scoil = np.empty_like(fw.coil)
    sdiag[n - 1] = fw.pdiag[n - 1]
    scoil[n - 1] = fw.coil[n - 1]
    e = np.zeros(N_ERROR)
    ps = np.zeros((N_ERROR, N_ERROR))
    buf_post = np.empty((chunk + 1, N_ERROR, N_ERROR))
    buf_prior = np.empty((chunk + 1, N_ERROR, N_ERROR))
    buf_phi = np.empty((chunk + 1, N_ERROR, N_ERROR))
    n_chunks = (n - 2) // chunk + 1
    c_hi = n_chunks - 1
    while c_hi >= 0:
        c_lo = max(0, c_hi - _CHUNKS_PER_CALL + 1)
        kf.run_smoother(
            c_hi, c_lo, chunk, prep.time, prep.gyro_b, prep.acc_b, prep.gravity_n,
            prep.earth_rate_n, prep.lever_b, prep.qc, prep.qx, prep.corr_len, fw.ckpt_x, fw.ckpt_p,
            rows.epoch, rows.group, rows.source, rows.kind, rows.z, rows.r, rows.par,
            prep.gates, prep.timeouts, fw.status, fw.dx, fw.nom, e, ps, sdiag, scoil,
            buf_post, buf_prior, buf_phi,
        )  # fmt: skip
        progress("smoother", 0.5 + 0.5 * (n_chunks - c_lo) / n_chunks)
        c_hi = c_lo - 1
    return fw.nom, sdiag, scoil


def _telemetry(prep: Prepared, fw: _Forward) -> tuple[NavTelemetry, tuple[NavSourceStatus, ...]]:
    rows = prep.rows
    names = np.array(SOURCES)[rows.source] if len(rows) else np.zeros(0, dtype=str)
    tel = NavTelemetry(
        time=prep.time[rows.epoch] if len(rows) else np.zeros(0),
        source=names.astype(str),
        innovation=fw.tel[:, 0].copy(),
        innovation_variance=fw.tel[:, 1].copy(),
        test_ratio=fw.tel[:, 2].copy(),
        status=fw.status.copy(),
    )
    out = []
    for s_id, name in enumerate(SOURCES):
        sel = np.flatnonzero(rows.source == s_id)
        if not len(sel):
            continue
        tried = sel[fw.status[sel] >= 0]
        fused = sel[fw.status[sel] >= 1]
        last = tried[-1] if len(tried) else sel[-1]
        nis = fw.tel[fused, 0] ** 2 / fw.tel[fused, 1] if len(fused) else np.zeros(0)
        out.append(
            NavSourceStatus(
                source=name,
                innovation=float(fw.tel[last, 0]),
                innovation_variance=float(fw.tel[last, 1]),
                test_ratio=float(fw.tel[last, 2]),
                fused=bool(fw.status[last] >= 1),
                time_last_fused=float(prep.time[rows.epoch[fused[-1]]]) if len(fused) else math.nan,
                n_fused=len(fused),
                n_rejected=int(np.sum(fw.status[sel] == kf.REJECTED)),
                n_resets=int(np.sum(fw.resets_source[: fw.n_resets] == s_id)),
                nis_mean=float(np.mean(nis)) if len(nis) else math.nan,
            )
        )
    return tel, tuple(out)


def navigate(
    session: Session,
    fixes: MarkerFixes | None,
    *,
    calibration: Calibration | None = None,
    config: NavigationConfig | None = None,
    progress: Progress | None = None,
    smooth: bool = True,
) -> NavigationResult:
    """Navigate the coil centre through a session: filter, then smoother.

    Parameters
    ----------
    session : Session
        IMU (SI, or raw with ``calibration``), range sensors, site and mounting.
    fixes : MarkerFixes or None
        From the markers stage; None navigates without absolute aiding.
    calibration : Calibration, optional
        Applied to the IMU samples; its noise figures set the process noise.
    config : NavigationConfig, optional
    progress : callable(step, fraction), optional
    smooth : bool
        Run the RTS smoother (default); False gives the causal filter only.

    Returns
    -------
    NavigationResult
        Filtered and smoothed coil-centre trajectories with sds, biases, per-source telemetry
        and status, the resets.

    References
    ----------
    Groves 2013, *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
    Systems*, ch. 5 and 14; Sola 2017, *Quaternion kinematics for the error-state Kalman
    filter*; thesis section 5.1.3 (markers as aiding).
    """
    cfg = config or NavigationConfig()
    say = progress or (lambda step, fraction: None)
    if len(session.imu.time) < 4:
        raise ValueError("navigation needs at least 4 IMU samples")
    if session.config.imu.units == "counts" and calibration is None:
        raise ValueError("the IMU is in raw counts: navigation needs a calibration")
    say("prepare", 0.0)
    prep = prepare(session, fixes, calibration, cfg)
    chunk = max(16, int(cfg.smoother_chunk))
    say("filter", 0.1)
    fw = _forward(prep, chunk)
    filtered = _trajectory(prep, fw.nom, fw.pdiag, fw.coil)
    smoothed = None
    if smooth:
        say("smoother", 0.5)
        snom, sdiag, scoil = _smooth(prep, fw, chunk, say)
        smoothed = _trajectory(prep, snom, sdiag, scoil)
    tel, sources = _telemetry(prep, fw)
    resets = tuple(
        NavReset(
            float(prep.time[fw.resets_epoch[i]]),
            SOURCES[int(fw.resets_source[i])],
            fw.resets_dx[i].copy(),
        )
        for i in range(fw.n_resets)
    )
    say("done", 1.0)
    return NavigationResult(
        filtered=filtered,
        smoothed=smoothed,
        telemetry=tel,
        sources=sources,
        resets=resets,
        static=np.asarray(prep.static, bool),
        turns=prep.turns,
        imu_rejected=prep.imu_rejected,
        imu_repaired=prep.imu_repaired,
        heading_referenced=prep.heading_referenced,
    )
