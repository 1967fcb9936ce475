"""Configuration of the navigation stage: one frozen dataclass with documented defaults.

Every number has a physical meaning and a unit; the defaults are for an ADIS16405-class MEMS
IMU on a hand-held search head swept at 0.3-1 m/s (thesis section 5.1.1, 5.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

#: Aiding sources, in the order of their integer ids inside the compiled filter.
SOURCES: Final = (
    "marker_position",
    "marker_speed",
    "turn_zupt",
    "range",
    "magnetometer",
    "static_velocity",
    "static_rate",
    "marker_height",
    "gap_tilt",
)
(
    MARKER_POSITION,
    MARKER_SPEED,
    TURN_ZUPT,
    RANGE,
    MAGNETOMETER,
    STATIC_VELOCITY,
    STATIC_RATE,
    MARKER_HEIGHT,
    GAP_TILT,
) = range(len(SOURCES))


@dataclass(frozen=True)
class NavigationConfig:
    """Settings of :func:`sweepmap.navigation.navigate`.

    Noise (used only when the calibration has no noise characterisation)
    --------------------------------------------------------------------
    acc_noise_density : float, m/s^2/sqrt(Hz) -- velocity random walk (ADIS16405: 0.5 mg).
    gyro_noise_density : float, rad/s/sqrt(Hz) -- angle random walk (0.05 deg/s/sqrt(Hz)).
    acc_bias_instability : float, m/s^2 -- in-run bias sigma (0.25 mg).
    gyro_bias_instability : float, rad/s -- (0.03 deg/s, an upper bound as calibrate gives).
    bias_correlation_s : float, s -- turns the bias instability B into a random-walk density
        ``2 B^2 / tau`` (the first-order Gauss-Markov's; the decay itself is not modelled, so
        a constant turn-on residual is held).
    noise_margin : float -- multiplies the white-noise densities (quantisation, residual
        scale and misalignment errors, g-sensitivity).

    Initial uncertainty
    -------------------
    initial_position_n : (3,) tuple or None, m -- coil centre at the start; None = (0, 0, the
        first range-sensor height or 0.1 m).
    initial_position_sd : (3,) tuple, m -- 1-sigma of it (the marker fixes fix the origin).
    acc_bias_sd, gyro_bias_sd : float, m/s^2, rad/s -- 1-sigma residual bias after calibration
        (the turn-on repeatability: ADIS16405 ~5 mg, 0.3 deg/s); doubled without calibration.
    yaw_sd : float, rad -- initial heading sigma when the compass is used (else pi).
    initial_heading : float or None, rad -- heading of the body x axis at the start (from
        east, anticlockwise), used when the compass gives none (no magnetometer); None: pi
        of uncertainty. The pipeline sets it from the marker fixes when nothing else
        references the heading (``sweepmap.pipeline``, docs/markers.md).
    initial_heading_sd : float, rad -- 1-sigma of ``initial_heading``.

    Mechanisation
    -------------
    earth_rate : bool -- include the Earth rate and Coriolis (below MEMS noise, see
        docs/navigation.md; on because it costs nothing and matches the simulator).

    Aiding (each can be switched off)
    ---------------------------------
    use_markers, use_marker_speed, use_marker_height, use_turn_zupt, use_range,
    use_magnetometer, use_static.
    marker_height_sd : float, m -- sigma of the coil height a marker fix carries (the fitted
        height above the disc tops) when the fixes give no ``sd_height``.
    marker_height_sd_floor : float, m -- lower bound of the fixes' own ``sd_height`` (the
        ground under the head is rough by several mm, thesis soil model; 2 mm).
    marker_loose_variance_factor : float -- the variance of each position fix's loose
        principal row (along the head's x line through it) is fused multiplied by this. A
        line fix sits where that line crosses the marker axis, with the fitted |lateral
        offset| in its sd along the line (markers/geometry.py), so that row's error is the
        true lateral offset itself: the same pass after pass while the operator walks one
        line, while the filter takes the fixes as independent. With a marker missing
        (pinpoint seed 5) and the velocity prior of ``MarkerConfig.dv_sd_floor_m_s`` the
        other marker's fixes were 30-40 mm ahead pass after pass, each with a 2-D chi-square
        of 1.6-2.6, and together outweighed their sd (86.9 % of epochs within 3 sigma). 4
        gave 100 % there and for a displaced marker, but with the velocity prior also 85.9 %
        for a false marker 0.25 m from M2 and 88.0 % for a gyroscope hung 1 s (94.5 % and
        95.9 % with 1). Default 1: the rows as the markers stage states them; a factor only
        stands in for a model of the correlated error (docs/markers.md).
    gate_sigma : float -- default innovation gate [sigma] of every source (PX4: 5).
    gates : tuple of (source, gate_sigma) -- per-source overrides. Range: 3 sigma (13 mm),
        because vegetation returns are one-sided and 1.2-4 cm short: with 5 sigma they passed
        and the range NIS was 1.46 (20 pinpoint seeds), with 3 sigma it is 0.89 and the
        pinpoint RMSE falls 10.7 -> 10.1 mm.
    reset_timeout_s : tuple of (source, s) -- a source rejected for longer than this since it
        was last fused resets its states (logged); absent = never.
    static_window_s : float, s -- window of the static detector.
    static_threshold : float -- static when every axis' sd over the window is below this
        multiple of the white-noise sd per sample.
    static_min_s : float, s -- shortest static period used.
    static_velocity_sd : float, m/s -- ZUPT sigma per epoch at rest.
    static_rate_sd : float, rad/s -- zero-angular-rate sigma per epoch (None = the gyro's
        per-sample noise sd).
    turn_min_rate : float, rad/s -- a heading-rate reversal counts as a sweep turn only if the
        rate reaches this on both sides within ``turn_window_s``.
    turn_window_s : float, s
    turn_velocity_sd : float, m/s -- sigma of the along-sweep zero velocity at a turn (timing
        of the detected reversal times the turn's acceleration, plus the epoch rounding).
    range_noise_sd : float, m -- per-reading noise of the ground-distance sensors.
    range_spacing_m : float, m -- a sensor is fused again only after the head has moved this far
        horizontally (successive readings see the same, correlated ground).
    range_tilt_above_sd : float, rad -- the ranges also correct the tilt only while the
        filter's tilt sd (either horizontal axis) exceeds this: their footprints' ground
        difference is a repeatable tilt error of ~2 deg, worth fusing only when the inertial
        tilt is worse, i.e. after an IMU fault (aiding/ranging.py).
    ground_roughness_sd : float, m -- sigma of the local ground height about upward = 0 (a
        filter state, the ground offset under the head).
    ground_correlation_m : float, m -- horizontal travel over which that offset decorrelates.
    mag_heading_sd : float, rad -- compass heading sigma per fused sample.
    mag_interval_s : float, s -- compass heading fused at most this often.
    mag_field_tolerance : float -- reject when |B| deviates from the reference by more than
        this fraction (steel nearby).
    mag_dip_tolerance : float, rad -- reject when the dip deviates by more than this.
    align_field_tolerance : float -- the static start's mean field gives the initial heading
        only when its magnitude is within this fraction of the site's ...
    align_dip_tolerance : float, rad -- ... and its dip within this: looser than the rows'
        tests, since an uncalibrated magnetometer is a few % off yet its heading is still
        usable, while a magnetised part (tens of uT) is not.
    smoother_chunk : int -- epochs per chunk of the fixed-interval smoother (memory ~
        chunk x 3 x 16 x 16 float64).
    gap_acc_sd : float, m/s^2 -- across an IMU gap (a step longer than 1.5 sample periods:
        a dropout, a slow stream, or samples :mod:`~sweepmap.navigation.screen` left out)
        the motion is
        unknown: an acceleration of this sigma per axis enters the covariance (a hand-swept
        head: about 1 m sweeps at 0.5-1 Hz, 2-5 m/s^2).
    gap_rate_sd : float, rad/s -- the same for the rotation rate.
    gap_time_scale_s : float, s -- a gap this short against the motion is bridged well by
        its end points: the gap variances scale as ``min(1, (h / scale)^2)^2`` (a quarter of
        a 1 Hz sweep; the interpolation error of smooth motion grows as h^2).
    realign_gap_s : float, s -- after an IMU gap longer than this the head is re-aligned
        from the specific force between the next two sweep turns and the magnetometer
        (:mod:`~sweepmap.navigation.aiding.tilt`, source ``gap_tilt``). A 0.5 s gap is
        bridged honestly without it (within 3 sigma on 100 % of the epochs, 98 % with it);
        a 1 s gap is not (the trajectory diverged).
    realign_search_s : float, s -- the two turns must follow the gap within this.
    realign_tilt_sd : float, rad -- sigma of each horizontal component of that tilt (measured
        against the simulator's truth at every pair of turns of 3 pinpoint sessions, 105
        pairs: 0.0079 rad rms per component, 0.64 deg of tilt rms; 25 % margin).
    """

    acc_noise_density: float = 0.0049
    gyro_noise_density: float = 8.7e-4
    acc_bias_instability: float = 0.0025
    gyro_bias_instability: float = 5.0e-4
    bias_correlation_s: float = 100.0
    noise_margin: float = 1.6
    initial_position_n: tuple[float, float, float] | None = None
    initial_position_sd: tuple[float, float, float] = (1.0, 1.0, 0.05)
    acc_bias_sd: float = 0.06
    gyro_bias_sd: float = 0.01
    yaw_sd: float = 0.035
    initial_heading: float | None = None
    initial_heading_sd: float = math.radians(5.0)
    earth_rate: bool = True
    use_markers: bool = True
    use_marker_speed: bool = True
    use_marker_height: bool = True
    marker_height_sd: float = 0.01
    marker_height_sd_floor: float = 0.002
    marker_loose_variance_factor: float = 1.0
    use_turn_zupt: bool = True
    use_range: bool = True
    use_magnetometer: bool = True
    use_static: bool = True
    gate_sigma: float = 5.0
    gates: tuple[tuple[str, float], ...] = (("range", 3.0),)
    reset_timeout_s: tuple[tuple[str, float], ...] = (
        ("marker_position", 15.0),
        ("range", 3.0),
        ("magnetometer", 20.0),
        ("turn_zupt", 15.0),
    )
    static_window_s: float = 0.5
    static_threshold: float = 2.0
    static_min_s: float = 1.0
    static_velocity_sd: float = 0.003
    static_rate_sd: float | None = None
    turn_min_rate: float = 0.15
    turn_window_s: float = 0.4
    turn_tilt_window_s: float = 3.0
    turn_timing_sd_s: float = 0.003
    turn_velocity_sd: float = 0.005
    range_noise_sd: float = 0.002
    range_spacing_m: float = 0.1
    range_tilt_above_sd: float = math.radians(0.5)
    ground_roughness_sd: float = 0.008
    ground_correlation_m: float = 0.3
    mag_heading_sd: float = 0.02
    mag_interval_s: float = 0.5
    mag_field_tolerance: float = 0.02
    mag_dip_tolerance: float = 0.02
    align_field_tolerance: float = 0.1
    align_dip_tolerance: float = math.radians(5.0)
    smoother_chunk: int = 512
    gap_acc_sd: float = 3.0
    gap_rate_sd: float = 1.0
    gap_time_scale_s: float = 0.25
    realign_gap_s: float = 0.75
    realign_search_s: float = 4.0
    realign_tilt_sd: float = 0.01

    def gate_of(self, source: str) -> float:
        """The innovation gate [sigma] of ``source``."""
        return dict(self.gates).get(source, self.gate_sigma)

    def timeout_of(self, source: str) -> float:
        """The reset timeout [s] of ``source`` (inf = never reset)."""
        return dict(self.reset_timeout_s).get(source, float("inf"))
