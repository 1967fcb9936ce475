"""pyins side of the side-by-side navigation benchmark (issue 4, acceptance 5).

:func:`run_pyins` runs pyins' own error-state INS filter, ``pyins.filters.run_feedback_filter``
(an extended Kalman filter with feedback of the error estimates into the strapdown integrator
and the sensor-bias estimates; PyPI ``python-ins`` 1.0.1, github.com/nmayorov/pyins), on
sweepmap's IMU samples and marker position fixes, and returns the coil-centre trajectory in
sweepmap's site frame at the IMU time stamps with the wall time of the run.

pyins 1.0.1 has no smoother (``transform.smooth_state`` is a zero-phase FIR low-pass of a
finished trajectory, not an RTS smoother), so only the filter is compared.

Conventions mapping (sweepmap -> pyins)
---------------------------------------
* Position: sweepmap's site frame is east-north-up in metres, origin at the site's
  latitude/longitude/ellipsoidal altitude, +northing ``azimuth`` clockwise from true north
  (``SiteConfig.azimuth``). A site vector ``v_s`` is turned to true ENU with
  ``R_ts = [[c, s, 0], [-s, c, 0], [0, 0, 1]]`` (the inverse of
  ``sweepmap.physics.earth.rotate_true_to_site``) and to NED with ``P = [[0, 1, 0],
  [1, 0, 0], [0, 0, -1]]``: ``M = P R_ts`` (site -> NED, a proper rotation). Positions become
  geodetic latitude/longitude (degrees) and altitude with ``pyins.transform.perturb_lla`` from
  the site origin and come back with ``pyins.transform.compute_lla_difference``: the two are
  exact inverses of each other (a local tangent plane with the origin's radii of curvature),
  and the plane's curvature error is below 1e-7 m over the metre-sized site.
* Body axes: pyins' "b" is the IMU-fixed frame the increments are resolved in; its Euler angles
  (roll, pitch, heading = extrinsic x-y-z, ``Rotation.from_euler('xyz', ...)``) presume
  forward-right-down axes. sweepmap's body is forward-left-up, so the pyins body is
  ``b' = D b`` with ``D = diag(1, -1, -1)`` (same x, y and z flipped). The IMU samples are
  rotated from IMU axes into b' with ``D R_bi`` (``R_bi`` from ``quat_bi``), an exact rigid
  rotation; pyins' bias states are then in b' axes. A level head therefore reads roll ~ 0,
  pitch ~ 0 in pyins, not roll 180 deg.
* Attitude: ``C_nb' (NED <- b') = M R_nb D`` where ``R_nb`` is sweepmap's ``quat_nb`` (body ->
  site, scalar-first); back: ``R_nb = M^T C_nb' D``.
* Lever arm: sweepmap's ``lever_arm_b`` is the IMU origin from the coil centre in body axes.
  pyins navigates the IMU point; the fixes are of the coil centre, so they are processed with
  a measurement lever arm ``imu_to_coil_b' = -D lever_arm_b`` (pyins' ``imu_to_antenna_b``,
  with its lever-arm Jacobian ``InsErrorModel.position_error_jacobian``). The returned
  coil-centre trajectory is the IMU trajectory translated by the same vector
  (``pyins.transform.translate_trajectory``). The initial IMU position is the given coil
  position plus ``R_nb lever_arm_b``; the initial IMU velocity is taken equal to the given coil
  velocity (the rotation term ``omega x l`` is left out: the benchmark starts at rest).
* IMU samples: rate-type sensors (``sensor_type='rate'``); pyins forms increments with coning
  and sculling (``strapdown.compute_increments_from_imu``), one fewer than the samples, stamped
  at the later sample; the first sample's time is the initial time. The simulator's specific
  force includes the Earth rate and Coriolis terms, and pyins mechanises on the WGS 84
  ellipsoid with the Earth rate, transport rate and WGS 84 normal gravity, so the models agree
  (gravity differs by < 1e-5 m/s^2).
* Fixes: ``pyins.measurements.Position`` takes one scalar sd for all three axes; marker fixes
  are anisotropic (precise along the marker axis, coarse across) and may be horizontal only,
  so :class:`SitePosition` is a ``pyins.measurements.Measurement`` subclass that does exactly
  what ``Position`` does (same innovation, same lever-arm term, same Jacobian from pyins'
  error model) with a per-fix covariance rotated into NED and, for 2-D fixes, only the north
  and east rows. Nothing else in the filter is replaced.
* Zero-velocity updates (optional, ``zupt_time``): ``pyins.measurements.NedVelocity`` of zero
  at the given times, e.g. during the static start.

Fair configuration (process noise from the same figures as sweepmap's filter)
---------------------------------------------------------------------------
* ``acc_noise_density`` [m/s^2/sqrt(Hz)] and ``gyro_noise_density`` [rad/s/sqrt(Hz)] are
  pyins' ``EstimationModel(noise=...)`` directly: pyins' "root PSD" is the white-noise
  density, its per-sample sd being ``noise / sqrt(dt)``, the simulator's convention too
  (``sd = noise_density * sqrt(rate)``, ``sweepmap.sim.sensors``).
* Bias instability: sweepmap (and its simulator) model the in-run bias as a first-order
  Gauss-Markov process of sd ``sigma`` and correlation time ``tau``; pyins only has a random
  constant plus random walk. The walk is given the Gauss-Markov process's driving intensity,
  ``bias_walk = sigma * sqrt(2 / tau)``, which matches its growth for t << tau (a 60 s session
  against tau = 100 s).
* Initial bias uncertainty (``acc_bias_sd``, ``gyro_bias_sd``) is the random-constant part:
  the residual bias after calibration (turn-on bias and calibration error).
* Scale factor and misalignment are not estimated (``scale_misal_sd=None``): the calibration
  removes them and neither filter is asked to.
* ``time_step`` (covariance propagation step, pyins default 0.1 s) is kept at 0.1 s; every fix
  is processed at its own time regardless (pyins splits the step at measurement times).

pyins 1.0.1 behaviours to know
------------------------------
* A fix at time t between IMU samples is evaluated on the state predicted to t, but the
  correction is applied to the state at the previous IMU sample (up to 10 ms earlier); this is
  pyins' own design and is left as is.
* ``run_feedback_filter`` fails without any measurement (``np.hstack`` of an empty list).
* pyins imports pandas but does not declare it (the ``bench`` extra names it).
* With 2-D fixes nothing aids the vertical channel: with ``with_altitude=True`` it drifts by
  metres in 60 s (harmless to the horizontal result); ``with_altitude=False`` freezes altitude
  and vertical velocity at their initial values instead.
* ``trajectory_sd`` rows exist only at covariance steps (``time_step``) and fix times.
* ``pyins.__version__`` says "1.0" for the 1.0.1 wheel.

Timing
------
``wall_s`` is ``time.perf_counter`` around pyins' processing of the samples:
``compute_increments_from_imu`` plus ``run_feedback_filter`` (``wall_filter_s`` is the filter
alone). Building the pandas inputs and converting the result back to the site frame are
excluded. pyins' strapdown loop is a numba function compiled on first use; :func:`run_pyins`
calls it once on a 3-sample dummy before timing, so JIT compilation is not counted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import pyins
from pyins import filters, inertial_sensor, measurements, strapdown, transform
from pyins.util import LLA_COLS, RPH_COLS, VEL_COLS
from scipy.spatial.transform import Rotation

from sweepmap import rotations
from sweepmap.types import ImuData

__all__ = ["PYINS_VERSION", "NoiseParameters", "SitePosition", "run_pyins", "site_to_ned_matrix"]

PYINS_VERSION = "1.0.1"  # the pinned python-ins; pyins.__version__ itself says "1.0"

#: sweepmap's body (forward-left-up) to pyins' body (forward-right-down).
D_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
#: true east-north-up to north-east-down.
_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class NoiseParameters:
    """The IMU error figures both filters are configured from (SI units, per axis or scalar).

    acc_noise_density : m/s^2/sqrt(Hz); gyro_noise_density : rad/s/sqrt(Hz)
    acc_bias_instability : m/s^2; gyro_bias_instability : rad/s -- Gauss-Markov sd
    bias_correlation_s : s -- the Gauss-Markov correlation time
    acc_bias_sd : m/s^2; gyro_bias_sd : rad/s -- initial (turn-on / residual) bias sd
    """

    acc_noise_density: Any
    gyro_noise_density: Any
    acc_bias_instability: Any
    gyro_bias_instability: Any
    acc_bias_sd: Any
    gyro_bias_sd: Any
    bias_correlation_s: float = 100.0


def site_to_ned_matrix(azimuth: float) -> np.ndarray:
    """``M``: site (east, north, up; +northing ``azimuth`` clockwise of true north) -> NED."""
    c, s = np.cos(azimuth), np.sin(azimuth)
    r_ts = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return _ENU_TO_NED @ r_ts


class SitePosition(measurements.Measurement):
    """pyins' ``Position`` measurement with a per-fix covariance and optional 2-D fixes.

    Parameters
    ----------
    data : DataFrame indexed by time with 'lat', 'lon', 'alt' (alt unused for 2-D fixes).
    cov_ned : (N, k, k) covariance in NED (k = 2: north, east; k = 3: north, east, down).
    imu_to_antenna_b : (3,) lever arm in pyins body axes, IMU -> measured point.
    """

    def __init__(self, data: pd.DataFrame, cov_ned: np.ndarray, imu_to_antenna_b: np.ndarray):
        super().__init__(data[LLA_COLS])
        self.k = cov_ned.shape[1]
        self.cov = {float(t): c for t, c in zip(data.index, cov_ned, strict=True)}
        self.imu_to_antenna_b = np.asarray(imu_to_antenna_b, dtype=float)

    def compute_matrices(self, time, pva, error_model):  # type: ignore[no-untyped-def]
        R = self.cov.get(float(time))
        if R is None:
            return None
        z = transform.compute_lla_difference(pva[LLA_COLS], self.data.loc[time, LLA_COLS])
        z = z + transform.mat_from_rph(pva[RPH_COLS]) @ self.imu_to_antenna_b
        H = error_model.position_error_jacobian(pva, self.imu_to_antenna_b)
        k = self.k if error_model.with_altitude else 2
        return z[:k], H[:k], R[:k, :k]


_WARMED = False


def _warm_up() -> None:
    """Compile pyins' numba strapdown loop once, outside the timed region."""
    global _WARMED
    if _WARMED:
        return
    imu = pd.DataFrame(
        np.tile([0.0, 0.0, 0.0, 0.0, 0.0, -9.81], (3, 1)),
        index=[0.0, 0.01, 0.02],
        columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"],
    )
    inc = strapdown.compute_increments_from_imu(imu, "rate")
    pva = pd.Series([50.0, 14.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], index=LLA_COLS + VEL_COLS + RPH_COLS, name=0.0)
    # pyins 1.0.1 cannot run without measurements (np.hstack of an empty list), so give one
    zero = measurements.NedVelocity(pd.DataFrame([[0.0, 0.0, 0.0]], index=[0.015], columns=VEL_COLS), 1.0)
    filters.run_feedback_filter(pva, 1.0, 1.0, 1.0, 1.0, inc, measurements=[zero])
    _WARMED = True


def _as_quat(initial_quat_nb: Any, heading_pitch_roll: Any) -> np.ndarray:
    if initial_quat_nb is not None:
        return rotations.quat_normalize(np.asarray(initial_quat_nb, dtype=float))
    if heading_pitch_roll is None:
        raise ValueError("give initial_quat_nb or initial_yaw_pitch_roll")
    yaw, pitch, roll = heading_pitch_roll
    return rotations.from_euler(yaw, pitch, roll)


def run_pyins(
    imu: ImuData,
    lever_arm_b: Any,
    quat_bi: Any,
    fix_time: Any,
    fix_position_n: Any,
    fix_sd: Any,
    site_latitude_rad: float,
    site_longitude_rad: float,
    site_altitude_m: float,
    initial_position_n: Any,
    initial_velocity_n: Any,
    noise: NoiseParameters,
    *,
    initial_quat_nb: Any = None,
    initial_yaw_pitch_roll: Any = None,
    site_azimuth_rad: float = 0.0,
    fix_cov: Any = None,
    initial_position_sd: float = 0.1,
    initial_velocity_sd: float = 0.01,
    initial_level_sd_rad: float = np.deg2rad(1.0),
    initial_yaw_sd_rad: float = np.deg2rad(5.0),
    zupt_time: Any = None,
    zupt_sd: float = 0.005,
    time_step: float = 0.1,
    with_altitude: bool = True,
) -> dict[str, Any]:
    """Run pyins' feedback (error-state) filter on sweepmap data; results in the site frame.

    Parameters
    ----------
    imu : ImuData -- SI samples in IMU axes (calibrated or raw; pyins estimates the biases).
    lever_arm_b : (3,) m -- IMU origin from the coil centre, body axes (``ImuConfig``).
    quat_bi : (4,) -- IMU -> body, scalar-first.
    fix_time : (N,) s -- coil-centre position fixes ...
    fix_position_n : (N, 2) or (N, 3) m -- ... easting, northing[, upward] in the site frame,
    fix_sd : (N, 2) or (N, 3) m -- ... their sd along the site axes, unless ``fix_cov``
        (N, k, k), the full site-frame covariance (e.g. along/across a rotated marker axis).
    site_latitude_rad, site_longitude_rad, site_altitude_m : the site origin (WGS 84).
    initial_position_n, initial_velocity_n : (3,) -- coil centre at ``imu.time[0]``, site frame.
    noise : NoiseParameters -- process noise and bias priors (module docstring).
    initial_quat_nb or initial_yaw_pitch_roll : attitude at ``imu.time[0]`` (sweepmap's
        conventions: body -> site; yaw ccw from +easting, z-y-x).
    site_azimuth_rad : azimuth of the site's +northing from true north, clockwise.
    initial_position_sd, initial_velocity_sd, initial_level_sd_rad, initial_yaw_sd_rad :
        the filter's initial covariance.
    zupt_time : (M,) s, optional -- times of zero-velocity updates (sd ``zupt_sd`` m/s).
    time_step : s -- pyins' covariance propagation step.
    with_altitude : bool -- pyins' vertical channel on (True) or frozen (False).

    Returns
    -------
    dict with ``time`` (N_imu,), ``position_n`` (N_imu, 3) coil centre, ``quat_nb`` (N_imu, 4),
    ``imu_position_n`` (N_imu, 3), ``sd_position_n`` (K, 3) with ``sd_time`` (K,) (pyins
    reports sd on its covariance steps only), ``gyro_bias_b``/``acc_bias_b`` (final, pyins
    body axes), ``wall_s``, ``wall_filter_s``, ``us_per_sample``, ``n_samples``,
    ``innovations`` (normalised, per measurement class), ``pyins`` (the raw Bunch).
    """
    _warm_up()
    t = np.asarray(imu.time, dtype=float)
    n = len(t)
    M = site_to_ned_matrix(site_azimuth_rad)
    r_bi = rotations.as_matrix(np.asarray(quat_bi, dtype=float))
    d = D_FLU_TO_FRD
    r_pi = d @ r_bi  # IMU axes -> pyins body axes
    lever = np.asarray(lever_arm_b, dtype=float)
    imu_to_coil_p = -d @ lever

    origin = np.array([np.rad2deg(site_latitude_rad), np.rad2deg(site_longitude_rad), site_altitude_m])

    def site_to_lla(p_n: np.ndarray) -> np.ndarray:
        dr_ned = np.asarray(p_n, dtype=float) @ M.T
        return transform.perturb_lla(np.tile(origin, (len(dr_ned), 1)), dr_ned)

    # --- data preparation (not timed) --------------------------------------------------
    gyro = np.asarray(imu.gyro_i) @ r_pi.T
    acc = np.asarray(imu.acc_i) @ r_pi.T
    imu_df = pd.DataFrame(
        np.hstack([gyro, acc]),
        index=pd.Index(t, name="time"),
        columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"],
    )

    q0 = _as_quat(initial_quat_nb, initial_yaw_pitch_roll)
    r_nb0 = rotations.as_matrix(q0)
    c_nb0 = M @ r_nb0 @ d
    rph0 = Rotation.from_matrix(c_nb0).as_euler("xyz", degrees=True)
    p_imu0 = np.asarray(initial_position_n, dtype=float) + r_nb0 @ lever
    v0_ned = M @ np.asarray(initial_velocity_n, dtype=float)
    initial_pva = pd.Series(
        np.hstack([site_to_lla(p_imu0[None, :])[0], v0_ned, rph0]),
        index=LLA_COLS + VEL_COLS + RPH_COLS,
        name=float(t[0]),
    )

    ft = np.asarray(fix_time, dtype=float)
    fp = np.asarray(fix_position_n, dtype=float)
    k = fp.shape[1]
    if fix_cov is None:
        cov_n = np.zeros((len(ft), k, k))
        idx = np.arange(k)
        cov_n[:, idx, idx] = np.asarray(fix_sd, dtype=float)[:, :k] ** 2
    else:
        cov_n = np.asarray(fix_cov, dtype=float)
    m_k = M[:k, :k] if k == 2 else M  # site (e, n) -> (north, east) block is M[:2, :2]
    cov_ned = np.einsum("ij,njk,lk->nil", m_k, cov_n, m_k)
    fp3 = np.zeros((len(ft), 3))
    fp3[:, :k] = fp
    keep = (ft > t[0]) & (ft <= t[-1])
    fix_df = pd.DataFrame(site_to_lla(fp3[keep]), index=ft[keep], columns=LLA_COLS)
    meas: list[measurements.Measurement] = [SitePosition(fix_df, cov_ned[keep], imu_to_coil_p)]
    if zupt_time is not None and len(zupt_time):
        zt = np.asarray(zupt_time, dtype=float)
        zt = zt[(zt > t[0]) & (zt <= t[-1])]
        zdf = pd.DataFrame(np.zeros((len(zt), 3)), index=zt, columns=VEL_COLS)
        meas.append(measurements.NedVelocity(zdf, zupt_sd))

    tau = float(noise.bias_correlation_s)
    gyro_model = inertial_sensor.EstimationModel(
        bias_sd=noise.gyro_bias_sd,
        noise=noise.gyro_noise_density,
        bias_walk=np.asarray(noise.gyro_bias_instability) * np.sqrt(2.0 / tau),
    )
    accel_model = inertial_sensor.EstimationModel(
        bias_sd=noise.acc_bias_sd,
        noise=noise.acc_noise_density,
        bias_walk=np.asarray(noise.acc_bias_instability) * np.sqrt(2.0 / tau),
    )

    # --- pyins' processing of the samples (timed) --------------------------------------
    t0 = time.perf_counter()
    increments = strapdown.compute_increments_from_imu(imu_df, "rate")
    t1 = time.perf_counter()
    result = filters.run_feedback_filter(
        initial_pva,
        initial_position_sd,
        initial_velocity_sd,
        np.rad2deg(initial_level_sd_rad),
        np.rad2deg(initial_yaw_sd_rad),
        increments,
        gyro_model=gyro_model,
        accel_model=accel_model,
        measurements=meas,
        time_step=time_step,
        with_altitude=with_altitude,
    )
    t2 = time.perf_counter()
    wall = t2 - t0

    # --- back to the site frame (not timed) --------------------------------------------
    traj = result.trajectory
    traj = traj[~traj.index.duplicated(keep="last")]
    coil = transform.translate_trajectory(traj, imu_to_coil_p)

    def lla_to_site(lla: np.ndarray) -> np.ndarray:
        dr_ned = transform.compute_lla_difference(lla, np.broadcast_to(origin, lla.shape))
        return dr_ned @ M  # M^T dr for each row

    c_nb = transform.mat_from_rph(traj[RPH_COLS].to_numpy())
    r_nb = np.einsum("ji,njk,kl->nil", M, c_nb, d)
    sd = result.trajectory_sd
    sd_n = np.sqrt(sd[["north", "east", "down"]].to_numpy() ** 2 @ M**2)  # diagonal part only
    return {
        "time": traj.index.to_numpy(dtype=float),
        "position_n": lla_to_site(coil[LLA_COLS].to_numpy()),
        "imu_position_n": lla_to_site(traj[LLA_COLS].to_numpy()),
        "quat_nb": rotations.from_matrix(r_nb),
        "sd_time": sd.index.to_numpy(dtype=float),
        "sd_position_n": sd_n,
        "gyro_bias_b": result.gyro.iloc[-1].to_numpy(),
        "acc_bias_b": result.accel.iloc[-1].to_numpy(),
        "wall_s": wall,
        "wall_filter_s": t2 - t1,
        "n_samples": n,
        "us_per_sample": wall / n * 1e6,
        "innovations": result.innovations,
        "pyins": result,
        "pyins_module_version": pyins.__version__,
    }
