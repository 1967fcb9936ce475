"""Typed fault injection in the simulator (issue 10): each kind on a representative sensor.

Every test compares a faulty simulation with the fault-free one of the same scenario and seed:
inside the fault's window the stream shows exactly the fault, outside it the stream is the
fault-free one bit for bit (the faults draw from a generator of their own).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from sweepmap.imaging.georef import clipped_samples, georeference
from sweepmap.io.session import read_session
from sweepmap.sim import faults as F
from sweepmap.sim.faults import FaultSpec, SensorLimits, apply_faults, fault_mask
from sweepmap.sim.scenario import Scenario, ScenarioError, load_scenario
from sweepmap.sim.sensors import ADIS16405
from sweepmap.sim.simulate import INFLUENCE_RADIUS_M, simulate, simulate_to
from sweepmap.sim.truth import truth_navigation
from sweepmap.types import FLAG_SATURATED, Session

T0, DUR = 8.0, 4.0  # the window used by most tests [s]


@pytest.fixture(scope="module")
def base() -> Scenario:
    sc = load_scenario("pinpoint", seed=1, duration_s=20.0)
    return replace(sc, reference_passes=(), inclinometer=replace(sc.inclinometer, enabled=True))


@pytest.fixture(scope="module")
def clean(base: Scenario) -> Session:
    return simulate(base)


def inject(base: Scenario, *faults: FaultSpec) -> Session:
    return simulate(replace(base, faults=faults))


def window(t: np.ndarray, start: float = T0, duration: float = DUR) -> np.ndarray:
    return (t >= start) & (t < start + duration)


# --- values: saturated, stuck, garbage, wrong ----------------------------------------------
def test_accelerometer_saturation_clips_inside_the_window_only(base, clean):
    """GIVEN an accelerometer saturating at 6 m/s^2 from 8 s to 12 s, THEN inside the window
    every axis is the fault-free reading clipped at +-6 (gravity on z is clipped), and outside
    it the IMU is unchanged bit for bit."""
    s = inject(base, FaultSpec("accelerometer", "saturated", T0, DUR, value=6.0))
    w = window(clean.imu.time)
    np.testing.assert_array_equal(s.imu.time, clean.imu.time)
    np.testing.assert_array_equal(s.imu.acc_i[w], np.clip(clean.imu.acc_i[w], -6.0, 6.0))
    assert np.abs(clean.imu.acc_i[w]).max() > 9.0  # there was something to clip
    assert np.sum(np.abs(s.imu.acc_i[w]) == 6.0) > 100
    np.testing.assert_array_equal(s.imu.acc_i[~w], clean.imu.acc_i[~w])
    np.testing.assert_array_equal(s.imu.gyro_i, clean.imu.gyro_i)
    np.testing.assert_array_equal(s.detector.signal, clean.detector.signal)


def test_default_saturation_is_the_sensors_full_scale(base, clean):
    """GIVEN no value, THEN the clip is the preset's full scale (sensor_limits): the ADIS16405's
    300 deg/s gyro, 18 g accelerometer; a preset without one gets +-2 g, +-5 rad/s, +-100 uT."""
    lim = F.sensor_limits(base)
    assert lim.gyroscope == ADIS16405.gyroscope.full_scale
    assert lim.accelerometer == ADIS16405.accelerometer.full_scale
    ideal = F.sensor_limits(replace(base, imu=replace(base.imu, preset="ideal")))
    assert (ideal.accelerometer, ideal.gyroscope, ideal.magnetometer) == (
        2 * 9.80665,
        5.0,
        100.0,
    )
    s = apply_faults(
        clean,
        [FaultSpec("gyroscope", "saturated", T0, DUR)],
        np.random.default_rng(0),
        limits=SensorLimits(gyroscope=0.2),
    )
    w = window(clean.imu.time)
    np.testing.assert_array_equal(s.imu.gyro_i[w], np.clip(clean.imu.gyro_i[w], -0.2, 0.2))
    assert np.abs(clean.imu.gyro_i[w]).max() > 0.2
    np.testing.assert_array_equal(s.imu.gyro_i[~w], clean.imu.gyro_i[~w])


def test_gyroscope_stuck_repeats_the_last_good_sample(base, clean):
    s = inject(base, FaultSpec("gyroscope", "stuck", T0, DUR))
    t = clean.imu.time
    w = window(t)
    last = np.flatnonzero(t < T0)[-1]
    np.testing.assert_array_equal(
        s.imu.gyro_i[w], np.broadcast_to(clean.imu.gyro_i[last], (w.sum(), 3))
    )
    assert np.ptp(clean.imu.gyro_i[w], axis=0).min() > 0.05  # the head was turning meanwhile
    np.testing.assert_array_equal(s.imu.gyro_i[~w], clean.imu.gyro_i[~w])
    np.testing.assert_array_equal(s.imu.acc_i, clean.imu.acc_i)


def test_garbage_is_uniform_over_the_range_and_reproducible(base, clean):
    """GIVEN accelerometer garbage, THEN the window holds values uniform over +-18 g (the
    preset's range; Kolmogorov-Smirnov), the same for the same seed, and outside the window
    nothing changed (the garbage comes from the faults' own generator)."""
    fault = FaultSpec("accelerometer", "garbage", T0, DUR)
    a, b = inject(base, fault), inject(base, fault)
    w = window(clean.imu.time)
    fs = ADIS16405.accelerometer.full_scale
    values = a.imu.acc_i[w].ravel()
    assert np.abs(values).max() <= fs
    assert stats.kstest(values, stats.uniform(-fs, 2 * fs).cdf).pvalue > 1e-3
    np.testing.assert_array_equal(a.imu.acc_i, b.imu.acc_i)
    np.testing.assert_array_equal(a.imu.acc_i[~w], clean.imu.acc_i[~w])
    np.testing.assert_array_equal(a.imu.gyro_i, clean.imu.gyro_i)
    other = simulate(replace(base, seed=2, faults=(fault,)))
    assert not np.array_equal(other.imu.acc_i[w][:50], a.imu.acc_i[w][:50])


def test_detector_garbage_lies_on_the_adc_grid(base, clean):
    s = inject(base, FaultSpec("detector", "garbage", T0, DUR))
    lim = F.sensor_limits(base)
    w = window(clean.detector.time)
    z = s.detector.signal[w]
    for part in (z.real, z.imag):
        assert part.min() >= -lim.detector_full_scale_v
        assert part.max() <= lim.detector_full_scale_v - lim.detector_lsb
        np.testing.assert_array_equal(part, np.round(part / lim.detector_lsb) * lim.detector_lsb)
        assert np.std(part) == pytest.approx(
            2 * lim.detector_full_scale_v / math.sqrt(12), rel=0.15
        )
    np.testing.assert_array_equal(s.detector.signal[~w], clean.detector.signal[~w])


def test_wrong_adds_the_offset_exactly(base, clean):
    """GIVEN a magnetometer reading 5 uT too much and a detector 0.2 V off on re and im,
    THEN inside the window each is the fault-free reading plus the offset."""
    s = inject(
        base,
        FaultSpec("magnetometer", "wrong", T0, DUR, value=5.0),
        FaultSpec("detector", "wrong", T0, DUR, value=0.2),
    )
    w = window(clean.imu.time)
    np.testing.assert_array_equal(s.imu.mag_i[w], clean.imu.mag_i[w] + 5.0)
    np.testing.assert_array_equal(s.imu.mag_i[~w], clean.imu.mag_i[~w])
    wd = window(clean.detector.time)
    z, z0 = s.detector.signal, clean.detector.signal
    np.testing.assert_array_equal(z.real[wd], z0.real[wd] + 0.2)
    np.testing.assert_array_equal(z.imag[wd], z0.imag[wd] + 0.2)
    np.testing.assert_array_equal(z[~wd], z0[~wd])


def test_detector_saturation_is_seen_by_georef(base, clean):
    """GIVEN a detector saturating at 1 V (its marker imprints reach 2 V), THEN the samples
    beyond 1 V are pinned at the 1 V codes, the others are unchanged, clipped_samples finds
    exactly the pinned ones and georeference flags them FLAG_SATURATED; the fault-free session
    has none."""
    s = inject(base, FaultSpec("detector", "saturated", value=1.0))
    lsb = F.sensor_limits(base).detector_lsb
    z, z0 = s.detector.signal, clean.detector.signal
    over = (np.abs(z0.real) >= 1.0) | (np.abs(z0.imag) >= 1.0)
    assert over.sum() >= 10
    np.testing.assert_array_equal(z[~over], z0[~over])
    assert z.real.max() == round(1.0 / lsb) * lsb
    clipped = clipped_samples(z)
    np.testing.assert_array_equal(clipped, over)
    assert not clipped_samples(z0).any()
    nav = truth_navigation(s)
    flags = georeference(s.detector, nav, time_offset=0.0, full_scale_v="auto").flag
    np.testing.assert_array_equal((flags & FLAG_SATURATED) != 0, clipped)
    flags0 = georeference(clean.detector, nav, time_offset=0.0, full_scale_v="auto").flag
    assert not (flags0 & FLAG_SATURATED).any()


def test_default_detector_saturation_is_the_quantisers_extreme_codes(clean):
    """GIVEN an ADC of 0.5 V full scale (14 bits), THEN the saturated readings are exactly
    the extreme codes -0.15 V and 0.15 V - 1 lsb."""
    lim = SensorLimits(detector_full_scale_v=0.15, detector_bits=14)
    s = apply_faults(
        clean, [FaultSpec("detector", "saturated")], np.random.default_rng(0), limits=lim
    )
    re = s.detector.signal.real
    assert re.max() == 0.15 - lim.detector_lsb
    assert re.min() == -0.15
    assert np.sum(re == re.max()) > 10 and np.sum(re == re.min()) >= 3
    pinned = (re == re.max()) | (re == re.min())
    np.testing.assert_array_equal(clipped_samples(s.detector.signal.real + 0j), pinned)


# --- rows: off, slow, delayed, intermittent --------------------------------------------------
def test_imu_off_removes_the_rows_of_both_triads(base, clean):
    """GIVEN the accelerometer off from 8 s to 12 s, THEN the IMU has no rows there (the IMU
    is one stream), every other row is unchanged, a gyroscope off gives the same, and the
    truth is untouched."""
    s = inject(base, FaultSpec("accelerometer", "off", T0, DUR))
    w = window(clean.imu.time)
    np.testing.assert_array_equal(s.imu.time, clean.imu.time[~w])
    for name in ("acc_i", "gyro_i", "mag_i", "temperature"):
        np.testing.assert_array_equal(getattr(s.imu, name), getattr(clean.imu, name)[~w])
    g = inject(base, FaultSpec("gyroscope", "off", T0, DUR))
    np.testing.assert_array_equal(g.imu.acc_i, s.imu.acc_i)
    np.testing.assert_array_equal(g.imu.time, s.imu.time)
    np.testing.assert_array_equal(s.truth.trajectory.position_n, clean.truth.trajectory.position_n)
    assert np.diff(s.imu.time).max() > DUR - 0.02


def test_range_off_gives_no_return_in_that_column(base, clean):
    s = inject(base, FaultSpec("range", "off", T0, DUR, channel=0))
    w = window(clean.range.time)
    assert np.isnan(s.range.ranges[w, 0]).all()
    assert np.isfinite(clean.range.ranges[w, 0]).mean() > 0.5
    np.testing.assert_array_equal(s.range.ranges[:, 1], clean.range.ranges[:, 1])
    np.testing.assert_array_equal(s.range.ranges[~w], clean.range.ranges[~w])
    np.testing.assert_array_equal(s.range.time, clean.range.time)


def test_magnetometer_off_is_nan_and_keeps_the_imu_rows(base, clean):
    s = inject(base, FaultSpec("magnetometer", "off", T0, DUR))
    w = window(clean.imu.time)
    assert np.isnan(s.imu.mag_i[w]).all()
    np.testing.assert_array_equal(s.imu.mag_i[~w], clean.imu.mag_i[~w])
    np.testing.assert_array_equal(s.imu.acc_i, clean.imu.acc_i)


def test_slow_imu_delivers_every_factor_th_sample(base, clean):
    """GIVEN the IMU slowed by 4 in the window, THEN it keeps rows 0, 4, 8, ... of the window
    (a quarter of the rate) and every row outside."""
    s = inject(base, FaultSpec("gyroscope", "slow", T0, DUR, factor=4))
    w = window(clean.imu.time)
    n = int(w.sum())
    ws = window(s.imu.time)
    assert ws.sum() == math.ceil(n / 4)
    np.testing.assert_array_equal(s.imu.time[ws], clean.imu.time[w][::4])
    np.testing.assert_array_equal(s.imu.gyro_i[ws], clean.imu.gyro_i[w][::4])
    np.testing.assert_array_equal(s.imu.acc_i[~ws], clean.imu.acc_i[~w])
    rate = 1.0 / np.median(np.diff(s.imu.time[ws]))
    assert rate == pytest.approx(base.imu.rate_hz / 4, rel=0.01)


def test_slow_magnetometer_holds_its_last_delivered_reading(base, clean):
    s = inject(base, FaultSpec("magnetometer", "slow", T0, DUR, factor=5))
    w = np.flatnonzero(window(clean.imu.time))
    held = s.imu.mag_i[w]
    expected = clean.imu.mag_i[w][(np.arange(w.size) // 5) * 5]
    np.testing.assert_array_equal(held, expected)
    np.testing.assert_array_equal(s.imu.time, clean.imu.time)


def test_delayed_detector_shifts_its_stamps_and_keeps_time_increasing(base, clean):
    """GIVEN the detector's clock 0.5 s late from 8 s to 11 s, THEN the window's samples keep
    their values with stamps 0.5 s later, the samples the shifted block overlaps are dropped,
    time stays strictly increasing and the rest is unchanged."""
    fault = FaultSpec("detector", "delayed", T0, 3.0, delay_s=0.5)
    s = inject(base, fault)
    t0, z0 = clean.detector.time, clean.detector.signal
    w = window(t0, T0, 3.0)
    last = t0[w][-1]
    dropped = (t0 >= T0 + 3.0) & (t0 <= last + 0.5)
    assert dropped.sum() == pytest.approx(0.5 * base.detector.rate_hz, abs=2)
    keep = ~dropped
    np.testing.assert_array_equal(s.detector.time, np.where(w, t0 + 0.5, t0)[keep])
    np.testing.assert_array_equal(s.detector.signal, z0[keep])
    assert np.all(np.diff(s.detector.time) > 0)
    np.testing.assert_array_equal(fault_mask(t0, fault), w | dropped)
    # an infinite window is a permanent clock jump: nothing to drop
    jump = inject(base, FaultSpec("detector", "delayed", T0, delay_s=0.5))
    after = t0 >= T0
    np.testing.assert_array_equal(jump.detector.time, np.where(after, t0 + 0.5, t0))
    np.testing.assert_array_equal(jump.imu.time, clean.imu.time)


def test_delayed_magnetometer_reads_the_field_of_delay_earlier(base, clean):
    s = inject(base, FaultSpec("magnetometer", "delayed", T0, DUR, delay_s=0.3))
    t = clean.imu.time
    w = np.flatnonzero(window(t))
    source = np.searchsorted(t, t[w] - 0.3 + 1e-9, side="right") - 1
    np.testing.assert_array_equal(s.imu.mag_i[w], clean.imu.mag_i[source])
    lag = t[w] - t[source]
    assert np.all(lag > 0.3 - 1e-9) and np.all(lag < 0.3 + 1.5 / base.imu.rate_hz)
    np.testing.assert_array_equal(s.imu.mag_i[~window(t)], clean.imu.mag_i[~window(t)])


def test_intermittent_inclinometer_drops_the_second_half_of_each_cycle(base, clean):
    """GIVEN an intermittent inclinometer (1 s cycles over 6-16 s), THEN in the window only
    samples in the first half of a cycle remain (duty cycle 50 %), and outside it every
    sample is there unchanged."""
    fault = FaultSpec("inclinometer", "intermittent", 6.0, 10.0, period_s=1.0)
    s = inject(base, fault)
    t0 = clean.inclinometer.time
    w0 = window(t0, 6.0, 10.0)
    ws = window(s.inclinometer.time, 6.0, 10.0)
    phase = np.mod(s.inclinometer.time[ws] - 6.0, 1.0)
    assert phase.max() < 0.5
    assert ws.sum() / w0.sum() == pytest.approx(0.5, abs=1.0 / w0.sum() * 10)
    keep = ~fault_mask(t0, fault)
    np.testing.assert_array_equal(s.inclinometer.time, t0[keep])
    np.testing.assert_array_equal(s.inclinometer.pitch, clean.inclinometer.pitch[keep])
    np.testing.assert_array_equal(s.inclinometer.time[~ws], t0[~w0])
    # ten gaps of half a cycle
    gaps = np.diff(s.inclinometer.time)
    assert np.sum(gaps > 0.4) == 10


def test_fault_mask_of_each_row_kind():
    t = np.arange(0.0, 10.0, 0.1)
    off = fault_mask(t, FaultSpec("detector", "off", 2.0, 3.0))
    np.testing.assert_array_equal(off, (t >= 2.0) & (t < 5.0))
    slow = fault_mask(t, FaultSpec("detector", "slow", 2.0, 3.0, factor=3))
    assert slow.sum() == 20 and not slow[np.flatnonzero(off)[::3]].any()
    inter = fault_mask(t, FaultSpec("range", "intermittent", 2.0, math.inf, period_s=2.0))
    assert inter.sum() == 40 and inter[(t >= 3.05) & (t < 3.95)].all()
    assert not inter[(t >= 4.05) & (t < 4.95)].any()


# --- markers -----------------------------------------------------------------------------
def _pass_positions(s: Session, marker_id: str) -> tuple[np.ndarray, np.ndarray]:
    mp, tr = s.truth.marker_passes, s.truth.trajectory
    rows = mp.marker_id == marker_id
    pos = np.column_stack([np.interp(mp.time[rows], tr.time, tr.position_n[:, k]) for k in (0, 1)])
    return pos, mp.lateral_offset[rows]


def _energy_near(
    s: Session, latency: float, east: float, north: float, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    tr = s.truth.trajectory
    t = s.detector.time - latency
    e = np.interp(t, tr.time, tr.position_n[:, 0])
    n = np.interp(t, tr.time, tr.position_n[:, 1])
    return np.hypot(e - east, n - north) < radius, np.hypot(e - east, n - north)


def test_missed_marker_is_declared_but_never_sensed(base, clean):
    """GIVEN M1 physically absent, THEN the session still declares it (markers.toml), the
    truth has no pass of it (the M2 passes are those of the fault-free session), the
    detector over M1 has lost the imprint's energy, and far from M1 nothing changed."""
    s = inject(base, FaultSpec("marker", "off", marker_id="M1"))
    assert [m.id for m in s.markers] == ["M1", "M2"]
    assert s.markers == base.markers
    ids = s.truth.marker_passes.marker_id
    assert "M1" not in ids and "M1" in clean.truth.marker_passes.marker_id
    np.testing.assert_array_equal(
        s.truth.marker_passes.time,
        clean.truth.marker_passes.time[clean.truth.marker_passes.marker_id == "M2"],
    )
    near, dist = _energy_near(clean, base.detector.latency_s, -0.5, 0.0, 0.05)
    assert near.sum() > 20
    z, z0 = s.detector.signal, clean.detector.signal
    floor = np.median(z0.real)
    energy = np.mean(np.abs(z[near] - floor) ** 2)
    assert energy < 0.8 * np.mean(np.abs(z0[near] - floor) ** 2)
    assert np.mean(np.abs(z[near] - z0[near])) > 10 * base.detector.noise_v
    far = dist > INFLUENCE_RADIUS_M + 0.1  # the discs span 0.15 m
    assert far.sum() > 50
    np.testing.assert_array_equal(z[far], z0[far])


def test_displaced_marker_passes_lie_offset_from_its_declaration(base, clean):
    """GIVEN M2 lying (3 cm, 2 cm) from where markers.toml declares it, THEN the truth passes
    cross the physical centre: along the axis the coil centre is 3 cm from the declared
    centre, across it the lateral offset plus 2 cm, while the session declares M2 unmoved."""
    offset = (0.03, 0.02)
    s = inject(base, FaultSpec("marker", "wrong", marker_id="M2", offset_m=offset))
    declared = next(m for m in s.markers if m.id == "M2")
    assert (declared.easting, declared.northing) == (0.5, 0.0)
    pos, lateral = _pass_positions(s, "M2")
    assert len(pos) >= 4
    u = np.array([math.cos(declared.axis), math.sin(declared.axis)])
    w = np.array([-u[1], u[0]])
    d = pos - [declared.easting, declared.northing]
    np.testing.assert_allclose(d @ u, np.dot(offset, u), atol=5e-4)
    np.testing.assert_allclose(d @ w - lateral, np.dot(offset, w), atol=5e-4)
    clean_pos, _ = _pass_positions(clean, "M2")
    np.testing.assert_allclose((clean_pos - [0.5, 0.0]) @ u, 0.0, atol=5e-4)


def test_false_marker_is_in_the_truth_and_the_signal_but_not_declared(base, clean):
    """GIVEN an undeclared FeFeFe marker at (0.25, 0) m, THEN the truth has passes of it, the
    session's markers do not list it, the detector has more energy near it than the
    fault-free session, and beyond the physics' influence radius nothing changed."""
    fault = FaultSpec("marker", "garbage", code="FeFeFe", position_m=(0.25, 0.0, 0.0))
    s = inject(base, fault)
    assert [m.id for m in s.markers] == ["M1", "M2"]
    pos, _ = _pass_positions(s, "false1")
    assert len(pos) >= 4
    np.testing.assert_allclose(pos[:, 0], 0.25, atol=5e-4)
    near, dist = _energy_near(s, base.detector.latency_s, 0.25, 0.0, 0.04)
    assert near.sum() > 20
    z, z0 = s.detector.signal, clean.detector.signal
    floor = np.median(z0.real)
    assert np.mean((z.real[near] - floor) ** 2) > 2 * np.mean((z0.real[near] - floor) ** 2)
    assert np.mean(np.abs(z[near] - z0[near])) > 10 * base.detector.noise_v
    far = dist > INFLUENCE_RADIUS_M + 0.06  # the discs span 0.1 m
    assert far.sum() > 50
    np.testing.assert_array_equal(z[far], z0[far])
    np.testing.assert_array_equal(s.imu.gyro_i, clean.imu.gyro_i)


def test_physical_markers_moves_drops_and_adds():
    sc = load_scenario("pinpoint")
    out = F.physical_markers(
        sc.markers,
        [
            FaultSpec("marker", "off", marker_id="M1"),
            FaultSpec("marker", "wrong", marker_id="M2", offset_m=(0.1, -0.2)),
            FaultSpec(
                "marker",
                "garbage",
                marker_id="X",
                code="AlFe",
                position_m=(1, 2, -0.03),
                axis_deg=90,
            ),
        ],
    )
    assert [m.id for m in out] == ["M2", "X"]
    assert (out[0].easting, out[0].northing) == pytest.approx((0.6, -0.2))
    assert out[1].depth_m == pytest.approx(0.03) and out[1].axis == pytest.approx(math.pi / 2)
    assert out[1].discs == ("Al", "Fe")


# --- scenario files ------------------------------------------------------------------------
FAULTS_TOML = """
base = "pinpoint"
duration_s = 12.0

[[fault]]
sensor = "detector"
kind = "delayed"
start_s = 4.0
delay_s = 0.25

[[fault]]
sensor = "range"
kind = "off"
start_s = 3
duration_s = 2
channel = 1

[[fault]]
sensor = "accelerometer"
kind = "saturated"
duration_s = inf
value = 12.0

[[fault]]
sensor = "marker"
kind = "garbage"
code = "FeAlAl"
position_m = [0.2, 0.05, -0.01]
axis_deg = 45

[[fault]]
sensor = "marker"
kind = "wrong"
marker_id = "M1"
offset_m = [0.02, 0]
"""


def test_scenario_fault_tables_parse_and_round_trip(tmp_path):
    path = tmp_path / "faulty.toml"
    path.write_text(FAULTS_TOML)
    sc = load_scenario(path)
    assert sc.faults == (
        FaultSpec("detector", "delayed", 4.0, delay_s=0.25),
        FaultSpec("range", "off", 3.0, 2.0, channel=1),
        FaultSpec("accelerometer", "saturated", value=12.0),
        FaultSpec("marker", "garbage", code="FeAlAl", position_m=(0.2, 0.05, -0.01), axis_deg=45.0),
        FaultSpec("marker", "wrong", marker_id="M1", offset_m=(0.02, 0.0)),
    )
    text = F.faults_toml(sc.faults)
    assert text.count("\n[[fault]]\n") == len(sc.faults)
    back = tuple(F.parse_fault(e, "x", i) for i, e in enumerate(tomllib.loads(text)["fault"]))
    assert back == sc.faults


def test_simulate_to_records_the_faults_and_the_session_reads_back(tmp_path):
    """GIVEN a faulty scenario written with simulate_to, THEN truth/faults.toml holds its
    [[fault]] tables, the session reads without errors (time still increasing after the clock
    jump), the declared markers are the file's and the false marker's passes are flagged."""
    path = tmp_path / "faulty.toml"
    path.write_text(FAULTS_TOML)
    sc = replace(load_scenario(path), reference_passes=())
    out = tmp_path / "session"
    simulate_to(sc, out, table_format="csv")
    doc = tomllib.loads((out / "truth" / "faults.toml").read_text())
    assert (
        tuple(F.parse_fault(e, "faults.toml", i) for i, e in enumerate(doc["fault"])) == sc.faults
    )
    back = read_session(out)
    assert not [f for f in back.findings if f.severity == "error"]
    assert [m.id for m in back.markers] == ["M1", "M2"]
    assert "false1" in back.truth.marker_passes.marker_id
    assert any(f.column == "marker_id" for f in back.findings)  # an undeclared marker's passes
    assert np.all(np.diff(back.detector.time) > 0)
    assert np.nanmax(np.abs(back.imu.acc_i)) <= 12.0


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ('sensor = "lidar"\nkind = "off"', "sensor = 'lidar' is not a fault sensor"),
        ('sensor = "detector"\nkind = "broken"', "kind = 'broken' is not a fault kind"),
        ('sensor = "detector"\nkind = "off"\nduration_s = -1', "duration_s must be positive"),
        ('sensor = "detector"\nkind = "slow"\nfactor = 1', "factor must be a whole number >= 2"),
        ('sensor = "detector"\nkind = "slow"\nfactor = 2.5', "factor = 2.5 is not a whole number"),
        ('sensor = "detector"\nkind = "wrong"', "needs a finite 'value'"),
        ('sensor = "detector"\nkind = "delayed"', "delay_s must be a positive number"),
        ('sensor = "range"\nkind = "off"\nchanel = 1', "unknown key(s) ['chanel']"),
        ('kind = "off"', "is missing 'sensor'"),
        ('sensor = "detector"\nkind = "off"\nchannel = 1', "channel must be -1"),
        ('sensor = "gyroscope"\nkind = "stuck"\nchannel = 3', "channel = 3; the gyroscope has 3"),
        ('sensor = "marker"\nkind = "off"', "needs marker_id"),
        ('sensor = "marker"\nkind = "off"\nmarker_id = "M9"', "marker_id = 'M9' is not a declared"),
        ('sensor = "marker"\nkind = "stuck"\nmarker_id = "M1"', "a marker fault is one of"),
        (
            'sensor = "marker"\nkind = "off"\nmarker_id = "M1"\nstart_s = 3',
            "last the whole session",
        ),
        (
            'sensor = "marker"\nkind = "garbage"\ncode = "FeCu"',
            "code = 'FeCu' is not made of Fe/Al",
        ),
        (
            'sensor = "marker"\nkind = "garbage"\ncode = "Fe"\nmarker_id = "M2"',
            "is a declared marker",
        ),
        (
            'sensor = "marker"\nkind = "wrong"\nmarker_id = "M1"\noffset_m = [1]',
            "offset_m = [1] is not a list of 2",
        ),
        ('sensor = "detector"\nkind = "off"\nstart_s = "soon"', "start_s = 'soon' is not a number"),
    ],
)
def test_bad_fault_tables_name_file_table_and_key(tmp_path, table, needle):
    path = tmp_path / "bad.toml"
    path.write_text(
        'base = "pinpoint"\n\n[[fault]]\nsensor = "detector"\nkind = "off"\n\n[[fault]]\n'
        + table
        + "\n"
    )
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message and "[[fault]] #1" in message
    assert needle in message


def test_faults_on_missing_streams_or_channels_are_named(base, clean):
    rng = np.random.default_rng(0)
    no_detector = replace(clean, detector=None)
    with pytest.raises(
        ScenarioError, match=r"fault #0 \(detector off\): the session has no detector"
    ):
        apply_faults(no_detector, [FaultSpec("detector", "off", 1.0, 1.0)], rng)
    with pytest.raises(ScenarioError, match="channel = 2; there are 2 range sensors"):
        apply_faults(clean, [FaultSpec("range", "off", channel=2)], rng)
    with pytest.raises(ScenarioError, match=r"fault #0 \(inclinometer stuck\).*no inclinometer"):
        simulate(
            replace(
                base,
                inclinometer=replace(base.inclinometer, enabled=False),
                faults=(FaultSpec("inclinometer", "stuck", 1.0),),
            )
        )
    with pytest.raises(ScenarioError, match="marker_id = 'M7' is not a declared marker"):
        simulate(replace(base, faults=(FaultSpec("marker", "wrong", marker_id="M7"),)))


def test_apply_faults_leaves_the_input_session_alone(clean):
    before = clean.imu.gyro_i.copy()
    out = apply_faults(
        clean, [FaultSpec("gyroscope", "wrong", value=1.0)], np.random.default_rng(0)
    )
    np.testing.assert_array_equal(clean.imu.gyro_i, before)
    np.testing.assert_array_equal(out.imu.gyro_i, before + 1.0)
    assert out.truth is clean.truth
